"""The store: schema versioning, WAL, foreign keys, and two writers at once."""

import multiprocessing as mp
import sqlite3
import threading

import pytest

from curator.store import MIGRATIONS, Store
from pipeline.archive import ImageRecord


def rec(path, error=None):
    return ImageRecord(path, None, 800, 720, "JPEG", 10, 1, "h" + path, error)


def test_new_store_is_migrated_with_wal_and_foreign_keys(tmp_path):
    s = Store(str(tmp_path / "s.db"))
    assert s.schema_version() == len(MIGRATIONS)
    assert s._db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert s._db.execute("PRAGMA foreign_keys").fetchone()[0] == 1
    with pytest.raises(sqlite3.IntegrityError), s.write() as db:
        db.execute("INSERT INTO images (camera_id, path) VALUES ('nope', 'a.jpg')")
    Store(str(tmp_path / "s.db"))  # reopening does not re-run migrations
    assert s.schema_version() == len(MIGRATIONS)


def test_failed_write_group_leaves_nothing(tmp_path):
    s = Store(str(tmp_path / "s.db"))
    s.add_cameras([("c1", "/x")])
    with pytest.raises(RuntimeError), s.write() as db:
        db.execute("INSERT INTO images (camera_id, path) VALUES ('c1', 'a.jpg')")
        raise RuntimeError("killed halfway")
    assert s.counts()["images"] == 0


def test_add_images_counts_and_unique_paths(tmp_path):
    s = Store(str(tmp_path / "s.db"))
    s.add_cameras([("c1", "/x")])
    s.add_images("c1", [rec("a.jpg"), rec("b.jpg", "empty file (0 bytes)")])
    s.add_images("c1", [rec("a.jpg")])  # same path again: updated, not duplicated
    (cam,) = s.cameras()
    assert (cam.n_images, cam.n_unreadable) == (2, 1)
    assert s.image_index("c1") == {"a.jpg": (10, 1), "b.jpg": (10, 1)}


def _writer(path, cam, n):
    s = Store(path)
    for i in range(n):
        s.add_images(cam, [rec(f"{i}.jpg")])


def test_two_writer_processes_lose_nothing(tmp_path):
    path = str(tmp_path / "s.db")
    s = Store(path)
    s.add_cameras([("c1", "/x"), ("c2", "/y")])
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=_writer, args=(path, c, 60)) for c in ("c1", "c2")]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
        assert p.exitcode == 0
    assert {c.id: c.n_images for c in s.cameras()} == {"c1": 60, "c2": 60}


def test_threads_share_a_store_with_a_connection_each(tmp_path):
    s = Store(str(tmp_path / "s.db"))
    s.add_cameras([(f"c{i}", "/x") for i in range(4)])
    errors = []

    def work(i):
        try:
            for j in range(25):
                s.add_images(f"c{i}", [rec(f"{j}.jpg")])
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert s.counts()["images"] == 100
