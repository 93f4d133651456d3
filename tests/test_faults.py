"""Hostile and unlucky files, reruns after an export, read-only stores and store-path
mistakes: each is an error row or a clear message, never a hung or failed stage, and nothing
is lost."""

import json
import os
import sqlite3
import stat

import cv2
import numpy as np
import pytest

from curator.app import review
from curator.app.services import open_services
from curator.executors.local import ProcessExecutor
from curator.report.truth import views_report
from curator.stages.registry import run_stage
from curator.store import ReadOnlyStore, Store, StoreError
from tests.conftest import copy_store, jpeg_bytes, query, run_cli


@pytest.fixture
def hostile(tmp_path):
    """An archive with a FIFO, a link to /dev/zero, a 1 x 100000 PNG, a file over the size
    cap, a looping camera link and a duplicate camera link beside two good cameras."""
    arch = tmp_path / "arch"
    for cam in ("good1", "good2"):
        (arch / cam).mkdir(parents=True)
        for i in range(3):
            (arch / cam / f"2019010{i + 1}_120000.jpg").write_bytes(jpeg_bytes(800, 720, i))
    os.mkfifo(arch / "good1" / "y.jpg")
    os.symlink("/dev/zero", arch / "good1" / "z.jpg")
    cv2.imwrite(str(arch / "good2" / "wide.png"), np.zeros((1, 100000), np.uint8))
    (arch / "good2" / "big.jpg").write_bytes(jpeg_bytes(800, 720, 9) + b"\0" * 5000)
    os.symlink(".", arch / "loopcam")
    os.symlink("good1", arch / "again")
    return arch


def test_hostile_files_are_error_rows_and_the_stage_completes(hostile, tmp_path):
    r = run_cli(
        "ingest", hostile, "--db", tmp_path / "s.db", "--set", "max_bytes=30000", timeout=120
    )  # a FIFO once hung ingest forever
    assert r.returncode == 0, r.stderr
    assert "skipped loopcam: a link to the archive itself" in r.stdout
    assert "skipped again: a link to camera good1's folder" in r.stdout
    store = Store(str(tmp_path / "s.db"))
    assert [c.id for c in store.cameras()] == ["good1", "good2"]
    errors = {e.path: e.error for e in store.image_errors()}
    assert "a FIFO" in errors["y.jpg"] and "a character device" in errors["z.jpg"]
    assert "too small" in errors["wide.png"] and "too large" in errors["big.jpg"]
    r = run_cli("filter", "--db", tmp_path / "s.db", timeout=120)  # used to fail every rerun
    assert r.returncode == 0, r.stderr


def test_a_file_that_breaks_opencv_is_an_error_row(tmp_path):
    from pipeline.filters import StatsConfig, camera_statistics

    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "bad.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 64 + b"IEND")
    (tmp_path / "c" / "ok.jpg").write_bytes(jpeg_bytes(800, 720))
    stats = camera_statistics(str(tmp_path / "c"), [(1, "bad.png"), (2, "ok.jpg")], StatsConfig())
    assert stats[0].error and stats[1].error is None and stats[1].lap_var > 0


def test_reruns_after_an_export_work_and_the_export_stays_valid(exported, tmp_path):
    """An exported camera's views replaced by a rerun (its clusters forgotten, as when it is
    rejected and later kept again: cluster, views and register then redo it) used to fail on
    the exported sets' foreign key to the views."""
    src, _, r = exported
    store = copy_store(src, str(tmp_path / "s.db"))
    manifest = json.load(open(os.path.join(r.summary["path"], "manifest.json")))
    camera = store.usable_views()[0].camera_id  # exported: its sets point at its views
    exported_sets = query(store, "SELECT COUNT(*) AS n FROM patch_sets")[0]["n"]
    store.forget_clusters(camera)
    assert not store.views(camera_id=camera)  # used to fail here: FOREIGN KEY constraint
    with ProcessExecutor(2) as ex:
        for stage in ("cluster", "views", "register"):
            assert run_stage(store, stage, executor=ex).n_computed >= 1, stage
    assert any(v.registered == 1 for v in store.views(camera_id=camera))
    assert views_report(store)["funnel"]["views_registered"] > 0
    assert query(store, "SELECT COUNT(*) AS n FROM patch_sets")[0]["n"] == exported_sets  # kept
    for rel, _digest in manifest["files"].items():  # the export folder is untouched
        assert os.path.exists(os.path.join(r.summary["path"], rel)), rel


def test_a_read_only_store_reports_and_refuses_decisions(views_store, tmp_path):
    path = str(tmp_path / "ro.db")
    views_store[0].backup(path)
    os.chmod(path, stat.S_IRUSR | stat.S_IRGRP)
    ro = Store(path, read_only=True)
    assert ro.views() and ro.schema_version() > 0
    with pytest.raises(ReadOnlyStore, match="open read-only"):
        ro.add_cameras([("x", "/x")])
    sheet = tmp_path / "sheet.png"
    r = run_cli("report", "--db", path, "--sheet", sheet)  # reading never writes the store
    assert r.returncode == 0 and sheet.exists(), r.stderr
    sv = open_services(path, read_only=True)
    first = sv.store.view_page("to review", limit=1)[0].id
    said = review.act(sv, first, "accept")
    assert said.startswith("⚠") and "read-only" in said
    assert Store(path, read_only=True).view(first).status == "auto"


def test_an_old_store_opened_read_only_says_it_needs_migrating(tmp_path):
    path = str(tmp_path / "old.db")
    Store(path)
    conn = sqlite3.connect(path)
    conn.execute("PRAGMA user_version=3")
    conn.close()
    with pytest.raises(StoreError, match="needs migrating"):
        Store(path, read_only=True)


@pytest.mark.parametrize("args", [["filter"], ["worker", "--once"], ["report", "--sheet", "x"]])
def test_commands_on_a_missing_store_are_one_line_errors(tmp_path, args):
    db = tmp_path / "no_such_dir" / "store.db"
    r = run_cli(*args, "--db", db)
    assert r.returncode == 2 and "no store at" in r.stderr and "Traceback" not in r.stderr
    assert not db.parent.exists()


@pytest.mark.parametrize("kind", ["fifo", "zero", "deep", "huge_int", "latin1", "big"])
def test_hostile_preset_and_truth_files_are_one_line_errors(tmp_path, kind):
    """A --preset or --truth file that is a FIFO, /dev/zero, nested 100 000 deep, holds a
    100 000-digit integer, is not UTF-8 or is huge: a clear error at once, no traceback,
    no hang, no memory blow-up."""
    path = tmp_path / "f.json"
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "zero":
        os.symlink("/dev/zero", path)
    elif kind == "deep":
        path.write_text("[" * 100_000 + "]" * 100_000)
    elif kind == "huge_int":
        path.write_text('{"stats": {"seed": ' + "9" * 100_000 + "}}")
    elif kind == "latin1":
        path.write_bytes('{"note": "caf\xe9"}'.encode("latin-1"))
    else:
        path.write_text('{"x": "' + "a" * (2 << 20) + '"}')
    db = tmp_path / "s.db"
    Store(str(db))
    for args in (("filter", "--db", db, "--preset", path), ("report", "--db", db, "--truth", path)):
        r = run_cli(*args, timeout=60)
        assert r.returncode == 2, (args, r.stdout, r.stderr)
        assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_a_store_on_a_read_only_disk_still_shows_thumbnails_and_views(
    views_store, tmp_path, monkeypatch
):
    """Thumbnails and previews are made on demand; on a read-only disk (EROFS, which root
    meets too) they go to a scratch folder the app serves, so every tab still shows."""
    from curator.app import cameras
    from curator.workspace import Workspace

    path = str(tmp_path / "ro.db")
    views_store[0].backup(path)
    monkeypatch.setattr(Workspace, "cache_writable", lambda self: False)
    sv = open_services(path, read_only=True)
    assert sv.workspace.scratch and any(sv.workspace.scratch.startswith(a) for a in sv.allowed)
    items, cams, _ = cameras.camera_grid(sv)
    assert items and all(p.startswith(sv.workspace.scratch) for p, _ in items)
    first = review.neighbour(sv, None, 1, "to review")
    page = review.view_page(sv, first, 1, "difference")
    assert page["image"] is not None and not os.path.exists(Workspace(path).cache + "/thumbs")
