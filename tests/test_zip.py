"""AMOS as distributed: one zip per camera and month, read in place; the file names' clock."""

import hashlib
import os
import zipfile

import numpy as np
import pytest

from curator.stages.export.stage import ExportConfig
from curator.stages.ingest import ArchiveConfig, IngestConfig
from curator.stages.registry import run_stage
from curator.store import Store
from curator.workspace import Workspace
from curator.workspace.thumbnails import original
from pipeline.archive import pack_like_amos, parse_timestamp, timezone
from pipeline.config import ConfigError
from pipeline.imageio import ImageError, read_file, read_gray
from pipeline.patchsets.file import load_patches
from pipeline.synth.archive import SynthConfig, generate_archive
from tests.conftest import jpeg_bytes, query

CHICAGO = timezone("America/Chicago")


def zip_month(path, members):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in members:
            z.writestr(name, data)


def troubled_zips(root):
    """A camera whose month zips hold every kind of trouble AMOS downloads have."""
    zip_month(
        f"{root}/00000001/2019.03.zip",
        [
            ("20190301_120000.jpg", jpeg_bytes(64, 48, 1)),
            ("20190301_123000.jpg", jpeg_bytes(64, 48, 2)),
            ("20190301_124000.jpg", b""),  # zero-byte member
            ("20190301_125000.jpg", jpeg_bytes(200, 150)[:4000]),  # cut off by the server
            ("../../20190301_130000.jpg", jpeg_bytes(64, 48, 3)),  # hostile name
            ("readme.txt", b"not an image"),
            ("20190301_131000.jpg", b"\xff\xd8" + bytes(2**22) + b"\xff\xd9"),
        ],
    )  # a bomb
    good = open(f"{root}/00000001/2019.03.zip", "rb").read()
    with open(f"{root}/00000001/2019.04.zip", "wb") as f:  # download cut short
        f.write(good[: len(good) // 2])


def test_zip_members_are_rows_and_bad_zips_are_error_rows(tmp_path):
    root = str(tmp_path / "archive")
    troubled_zips(root)
    store = Store(str(tmp_path / "s.db"))
    r = run_stage(store, "ingest", archive=root)
    assert (r.n_computed, r.summary["errors"], r.summary["ignored"]) == (7, 5, 1)
    errors = {e.path: e.error for e in store.image_errors()}
    assert errors["2019.03.zip/20190301_124000.jpg"] == "empty file (0 bytes)"
    assert errors["2019.03.zip/20190301_125000.jpg"] == "truncated JPEG: no end-of-image marker"
    assert "unsafe name" in errors["2019.03.zip/#4"] and "../../" in errors["2019.03.zip/#4"]
    assert errors["2019.04.zip"].startswith("corrupt or truncated zip")
    assert "inflates" in errors["2019.03.zip/20190301_131000.jpg"]
    good = [g for g in store.camera_images("00000001") if not g.error]
    assert [(g.path, g.taken_at, g.width) for g in good] == [
        ("2019.03.zip/20190301_120000.jpg", "2019-03-01T18:00:00Z", 64),  # CST = UTC-6
        ("2019.03.zip/20190301_123000.jpg", "2019-03-01T18:30:00Z", 64),
    ]
    # a member reads like a file, through the zip, nothing extracted
    member = os.path.join(root, "00000001", good[0].path)
    assert read_gray(member, 0).shape == (48, 64)
    assert not any(n.endswith(".jpg") for _, _, f in os.walk(root) for n in f)
    # rerun: nothing new; the month's zip grows on the server: only the new member is read
    assert run_stage(store, "ingest", archive=root).n_computed == 0
    with zipfile.ZipFile(f"{root}/00000001/2019.03.zip", "a") as z:
        z.writestr("20190301_140000.jpg", jpeg_bytes(64, 48, 4))
    r = run_stage(store, "ingest", archive=root)
    assert r.n_computed == 1 and len(store.camera_images("00000001")) == 8


def test_reads_through_a_zip_never_leave_it(tmp_path):
    root = str(tmp_path)
    zip_month(f"{root}/cam/2019.03.zip", [("a.jpg", jpeg_bytes())])
    with open(f"{root}/secret.jpg", "wb") as f:
        f.write(jpeg_bytes())
    for path, why in (
        (f"{root}/cam/2019.03.zip/../../secret.jpg", "cannot read"),
        (f"{root}/cam/2019.03.zip/b.jpg", "no member b.jpg"),
    ):
        with pytest.raises(ImageError, match=why):
            read_file(path)
    # the app serves a member as a copy in the cache (the browser cannot open a zip)
    ws = Workspace(str(tmp_path / "s.db"))
    served = original(ws, f"{root}/cam/2019.03.zip/a.jpg", None)
    assert served.startswith(ws.cache) and open(served, "rb").read() == jpeg_bytes()
    assert original(ws, f"{root}/secret.jpg", None) == f"{root}/secret.jpg"


def test_amos_file_names_are_us_central_with_daylight_saving(tmp_path):
    assert parse_timestamp("20190701_120000.jpg", CHICAGO) == "2019-07-01T17:00:00Z"  # CDT
    assert parse_timestamp("20190101_120000.jpg", CHICAGO) == "2019-01-01T18:00:00Z"  # CST
    # 3 Nov 2019: 01:00-02:00 twice; the zip's order tells the second 01:10 from the first
    first = parse_timestamp("20191103_013000.jpg", CHICAGO)
    assert first == "2019-11-03T06:30:00Z"
    assert parse_timestamp("20191103_011000.jpg", CHICAGO, after=first) == "2019-11-03T07:10:00Z"
    assert parse_timestamp("20191103_011000.jpg", CHICAGO) == "2019-11-03T06:10:00Z"
    assert parse_timestamp("20190301_120000.jpg") == "2019-03-01T12:00:00Z"  # UTC
    zip_month(
        f"{tmp_path}/a/cam/2019.11.zip",
        [
            (n, jpeg_bytes(seed=i))
            for i, n in enumerate(
                ("20191103_013000.jpg", "20191103_015000.jpg", "20191103_011000.jpg")
            )
        ],
    )
    store = Store(str(tmp_path / "s.db"))
    run_stage(store, "ingest", archive=str(tmp_path / "a"))
    times = [r.taken_at for r in store.camera_images("cam")]
    assert times == sorted(times) and times[-1] == "2019-11-03T07:10:00Z"  # after 01:50 CDT
    utc = Store(str(tmp_path / "u.db"))
    run_stage(
        utc,
        "ingest",
        IngestConfig(archive=ArchiveConfig(timezone="UTC")),
        archive=str(tmp_path / "a"),
    )
    assert utc.camera_images("cam")[0].taken_at == "2019-11-03T01:10:00Z"
    with pytest.raises(ConfigError, match="unknown time zone 'Mars/Olympus'"):
        run_stage(
            utc,
            "ingest",
            IngestConfig(archive=ArchiveConfig(timezone="Mars/Olympus")),
            archive=str(tmp_path / "a"),
        )


STAGES = ("ingest", "filter", "cluster", "views", "register")


def _through_export(archive: str, folder) -> tuple[Store, dict]:
    store = Store(str(folder / "s.db"))
    for stage in STAGES:
        run_stage(store, stage, **({"archive": archive} if stage == "ingest" else {}))
    r = run_stage(store, "export", ExportConfig(test_views=1), out=str(folder / "out"))
    return store, r.summary


def _rows(store: Store) -> dict:
    """What the pipeline decided, keyed by camera and frame name (not by where it lies)."""
    name = "substr(i.path, length(rtrim(i.path, replace(i.path, '/', ''))) + 1)"
    out = {
        "cameras": query(
            store,
            "SELECT camera_id, n_images, n_unreadable, n_passed, kept, "
            "reason FROM camera_verdicts ORDER BY camera_id",
        )
    }
    out["images"] = query(
        store,
        f"SELECT i.camera_id, {name} AS name, i.taken_at, i.width, "
        "i.sha1, i.error, v.passed, v.fails FROM images i LEFT JOIN "
        "image_verdicts v ON v.image_id = i.id ORDER BY 1, 2",
    )
    out["views"] = query(
        store,
        f"SELECT w.camera_id, {name} AS ref, w.status, w.quality "
        "FROM views w JOIN images i ON i.id = w.reference_image_id "
        "ORDER BY 1, 2",
    )
    out["members"] = query(
        store,
        f"SELECT i.camera_id, {name} AS name, m.status, "
        "m.h_refined FROM view_images m JOIN images i ON "
        "i.id = m.image_id ORDER BY 1, 2",
    )
    return out


def test_a_zipped_archive_gives_the_same_store_as_unpacked(tmp_path):
    loose = str(tmp_path / "loose")
    generate_archive(
        loose,
        SynthConfig(cameras=3, images_per_camera=24, seed=5, kinds=("static", "jitter", "broken")),
    )
    zipped = str(tmp_path / "zipped")
    assert pack_like_amos(loose, zipped) == 72
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a, export_a = _through_export(loose, tmp_path / "a")
    b, export_b = _through_export(zipped, tmp_path / "b")
    ra, rb = _rows(a), _rows(b)
    assert sum(r["kept"] for r in ra["cameras"]) == 2 and len(ra["views"]) >= 2
    assert any(r["error"] for r in ra["images"])  # the broken camera's files
    for key in ra:  # registration is deterministic (register_robust.structure_image)
        assert ra[key] == rb[key], key
    pa = load_patches(os.path.join(export_a["path"], "train_patches.pt"))
    pb = load_patches(os.path.join(export_b["path"], "train_patches.pt"))
    assert len(pa["patch_sets"]) > 0
    for k in ("patch_sets", "LAFs"):
        assert (
            hashlib.sha256(np.ascontiguousarray(pa[k]).tobytes()).hexdigest()
            == hashlib.sha256(np.ascontiguousarray(pb[k]).tobytes()).hexdigest()
        ), k


def test_a_month_zip_that_is_a_device_or_a_fifo_is_an_error_row(tmp_path):
    """A `.zip` linked to /dev/zero was read whole looking for its directory (the kernel
    killed ingest at 19.7 GB); a FIFO named `.zip` would block the open. Both are error
    rows, found in well under a second, and the good month beside them is ingested."""
    import resource
    import time

    root = tmp_path / "archive"
    zip_month(f"{root}/cam/2019.03.zip", [("20190301_120000.jpg", jpeg_bytes(64, 48, 1))])
    os.symlink("/dev/zero", root / "cam" / "2019.04.zip")
    os.mkfifo(root / "cam" / "2019.05.zip")
    store = Store(str(tmp_path / "s.db"))
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    start = time.monotonic()
    r = run_stage(store, "ingest", archive=str(root))
    assert time.monotonic() - start < 20
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 200_000  # KiB
    errors = {e.path: e.error for e in store.image_errors()}
    assert "a character device" in errors["2019.04.zip"]
    assert "a FIFO" in errors["2019.05.zip"]
    assert r.n_computed == 3 and len([g for g in store.camera_images("cam") if not g.error]) == 1
    assert run_stage(store, "ingest", archive=str(root)).n_computed == 0  # reruns too
