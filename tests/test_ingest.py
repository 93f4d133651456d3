"""Ingest: layouts, timestamps, every kind of bad file, idempotent reruns, new files."""

import json
import os
import shutil
import subprocess
import sys
import tempfile

import cv2
import numpy as np

from curator.stages.registry import run_stage
from curator.store import Store
from pipeline.archive import parse_timestamp
from tests.conftest import REPO, jpeg_bytes
from tests.test_imageio import jpeg_with_declared_size


def write(path, data):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "wb") as f:
        f.write(data)


def test_parse_timestamp():
    assert parse_timestamp("20190301_120501.jpg") == "2019-03-01T12:05:01Z"
    assert parse_timestamp("cam_20190301_120501_x.png") == "2019-03-01T12:05:01Z"
    assert parse_timestamp("20191301_120501.jpg") is None  # month 13
    assert parse_timestamp("snapshot.jpg") is None


def bad_archive(root):
    """One camera per kind of trouble, plus a good AMOS-layout and a flat-layout camera."""
    write(f"{root}/00000001/2019.03/20190301_120000.jpg", jpeg_bytes(64, 48, 1))
    write(f"{root}/00000001/2019.03/20190301_123000.JPG", jpeg_bytes(64, 48, 2))
    write(f"{root}/00000001/2019.03/notes.txt", b"not an image")
    write(
        f"{root}/00000002/20190301_120000.png",
        cv2.imencode(".png", np.zeros((8, 8), np.uint8))[1].tobytes(),
    )
    write(f"{root}/00000003/2019.03/20190301_120000.jpg", b"")
    write(f"{root}/00000003/2019.03/20190301_121000.jpg", jpeg_bytes(200, 150)[:4000])
    write(f"{root}/00000003/2019.03/20190301_122000.jpg", b"<html>503 Service Unavailable</html>")
    write(f"{root}/00000003/2019.03/20190301_123000.jpg", jpeg_with_declared_size(30000, 30000))
    write(os.fsencode(f"{root}/00000003/2019.03/") + b"caf\xe9_20190301_124000.jpg", jpeg_bytes())
    os.makedirs(f"{root}/00000004")  # empty camera folder


def test_every_bad_file_is_a_row_with_a_clear_error(tmp_path):
    root = str(tmp_path / "archive")
    bad_archive(root)
    store = Store(str(tmp_path / "s.db"))
    r = run_stage(store, "ingest", archive=root)
    assert (r.n_units, r.n_computed, r.summary["errors"], r.summary["ignored"]) == (4, 8, 5, 1)
    errors = {e.path: e.error for e in store.image_errors()}
    assert errors == {
        "2019.03/20190301_120000.jpg": "empty file (0 bytes)",
        "2019.03/20190301_121000.jpg": "truncated JPEG: no end-of-image marker",
        "2019.03/20190301_122000.jpg": "not an image: the content is not a recognised image format",
        "2019.03/20190301_123000.jpg": errors["2019.03/20190301_123000.jpg"],
        "2019.03/caf\\xe9_20190301_124000.jpg": "file name is not valid UTF-8; rename the file",
    }
    assert "too large" in errors["2019.03/20190301_123000.jpg"]
    cams = {c.id: c for c in store.cameras()}
    assert cams["00000004"].n_images == 0
    assert cams["00000004"].reason == "camera folder contains no images"
    assert cams["00000003"].n_unreadable == 5
    good = store.camera_images("00000001")
    assert [(g.taken_at, g.width, g.height, g.format) for g in good] == [
        ("2019-03-01T18:00:00Z", 64, 48, "JPEG"),
        ("2019-03-01T18:30:00Z", 64, 48, "JPEG"),
    ]
    flat = store.camera_images("00000002")
    assert flat[0].path == "20190301_120000.png" and flat[0].format == "PNG"


def test_rerun_is_idempotent_and_picks_up_new_files(tmp_path):
    root = str(tmp_path / "archive")
    bad_archive(root)
    store = Store(str(tmp_path / "s.db"))
    run_stage(store, "ingest", archive=root)
    before = store.counts()
    assert run_stage(store, "ingest", archive=root).n_computed == 0
    assert store.counts()["images"] == before["images"]
    write(f"{root}/00000004/2019.04/20190401_080000.jpg", jpeg_bytes())
    write(f"{root}/00000005/2019.04/20190401_080000.jpg", jpeg_bytes())
    r = run_stage(store, "ingest", archive=root)
    assert (r.n_units, r.n_computed) == (5, 2)
    cams = {c.id: c for c in store.cameras()}
    assert cams["00000004"].n_images == 1 and cams["00000005"].n_images == 1


def test_changed_file_is_reprobed(tmp_path):
    root = str(tmp_path / "archive")
    path = f"{root}/00000001/2019.03/20190301_120000.jpg"
    write(path, b"")
    store = Store(str(tmp_path / "s.db"))
    run_stage(store, "ingest", archive=root)
    write(path, jpeg_bytes(64, 48))  # the server finished uploading it
    os.utime(path, ns=(1, 10**18))
    assert run_stage(store, "ingest", archive=root).n_computed == 1
    (row,) = store.camera_images("00000001")
    assert row.error is None and row.width == 64


def test_missing_archive_is_a_clear_cli_error(tmp_path):
    from tests.conftest import run_cli

    r = run_cli("ingest", tmp_path / "nope", "--db", tmp_path / "s.db")
    assert r.returncode == 2
    assert "archive folder not found" in r.stderr and "Traceback" not in r.stderr


def test_unreadable_permissions(tmp_path):
    """A file the process may not read is recorded with the OS reason."""
    root = tempfile.mkdtemp(prefix="amos-perm-")
    os.chmod(root, 0o755)
    write(f"{root}/cam/2019.03/20190301_120000.jpg", jpeg_bytes())
    secret = f"{root}/cam/2019.03/20190301_121000.jpg"
    write(secret, jpeg_bytes())
    for d in (f"{root}/cam", f"{root}/cam/2019.03"):
        os.chmod(d, 0o755)
    os.chmod(secret, 0o000)
    # root ignores permission bits, so the scan runs as `nobody` when the tests run as root
    # (after importing everything: the interpreter itself may live in root's home).
    drop = "os.setgid(65534); os.setuid(65534); " if os.geteuid() == 0 else ""
    code = (
        "import json, os, sys; from PIL import Image; Image.init(); "
        "from pipeline.archive import parse_timestamp, scan_camera; "
        "parse_timestamp('20190101_000000'); " + drop + "s = scan_camera('cam', sys.argv[1]); "
        "print(json.dumps({r.path: r.error for r in s.records}))"
    )
    try:
        out = subprocess.run(
            [sys.executable, "-c", code, f"{root}/cam"],
            cwd=REPO,
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    finally:
        shutil.rmtree(root)
    errors = json.loads(out)
    assert errors["2019.03/20190301_120000.jpg"] is None
    assert errors["2019.03/20190301_121000.jpg"] == "cannot read file: Permission denied"
