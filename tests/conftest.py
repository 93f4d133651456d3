"""Shared fixtures: a small seeded synthetic archive (generated once per session) and the
stores made from it.

`make test` runs the suite on two xdist workers; the expensive session fixtures are built
once for both (`shared`: the first worker to ask builds, under a file lock, into the run's
common temporary folder, the other waits and reuses the files), and each worker then works
on private copies of the stores.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
import sqlite3
import sys

import cv2
import numpy as np
import pytest

from curator.executors.local import ProcessExecutor
from curator.stages.registry import run_stage
from curator.store import Store
from curator.workspace import Workspace
from pipeline.synth.archive import SynthConfig, generate_archive

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SMALL = SynthConfig(cameras=16, images_per_camera=24, seed=3)


def shared(tmp_path_factory, name: str, build):
    """`build(folder)`'s value, built once per test run: alone, into a new temporary folder;
    under xdist, by the first worker to ask, into a folder all workers share (the others
    wait on its lock and read the pickled value). What `build` writes must then only be read,
    or copied first: every worker sees the same files."""
    from filelock import FileLock

    if os.environ.get("PYTEST_XDIST_WORKER") is None:
        return build(tmp_path_factory.mktemp(name))
    folder = tmp_path_factory.getbasetemp().parent / f"shared-{name}"
    with FileLock(f"{folder}.lock"):
        done = folder / "value.pickle"
        if not done.exists():
            shutil.rmtree(folder, ignore_errors=True)  # what a failed build left
            folder.mkdir()
            value = build(folder)
            with open(f"{done}.tmp", "wb") as f:
                pickle.dump(value, f)
            os.replace(f"{done}.tmp", done)
        with open(done, "rb") as f:
            return pickle.load(f)


@pytest.fixture(scope="session")
def small_archive(tmp_path_factory):
    """(archive folder, truth dict) of a 16-camera archive covering every camera kind."""

    def build(folder):
        out = str(folder / "archive")
        with ProcessExecutor(2) as ex:
            return out, generate_archive(out, SMALL, ex.map)

    return shared(tmp_path_factory, "synth", build)


def run_cli(*args, **kw):
    """Run `python -m curator ARGS` in a subprocess; returns CompletedProcess."""
    import subprocess

    return subprocess.run(
        [sys.executable, "-m", "curator", *map(str, args)],
        cwd=REPO,
        capture_output=True,
        text=True,
        **kw,
    )


def jpeg_bytes(w=64, h=48, seed=0) -> bytes:
    """A small valid JPEG with random content."""
    img = np.random.default_rng(seed).integers(0, 255, (h, w, 3), dtype=np.uint8)
    return cv2.imencode(".jpg", img)[1].tobytes()


def _close(a, b, tol: float) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return abs(a - b) <= tol
    if isinstance(a, str) and isinstance(b, str) and a.startswith("[") and b.startswith("["):
        try:
            x, y = json.loads(a), json.loads(b)
            return len(x) == len(y) and np.allclose(x, y, rtol=0, atol=tol)
        except (ValueError, TypeError):
            pass
    return a == b


def assert_same_stores(
    db_a: str, db_b: str, tol: float = 1e-9, skip=("stage_runs",), tables=None
) -> None:
    """Two stores hold the same rows (in key order), floats equal within `tol` (the stages
    are deterministic: a resumed run repeats a clean one to the last digit stored)."""
    ca, cb = sqlite3.connect(db_a), sqlite3.connect(db_b)
    tables = tables or [
        r[0]
        for r in ca.execute(
            "SELECT name FROM sqlite_master WHERE type='table' AND name NOT LIKE 'sqlite_%'"
        )
    ]
    for t in tables:
        if t in skip:
            continue
        ra = ca.execute(f"SELECT * FROM [{t}] ORDER BY 1, 2").fetchall()
        rb = cb.execute(f"SELECT * FROM [{t}] ORDER BY 1, 2").fetchall()
        assert len(ra) == len(rb), f"{t}: {len(ra)} rows != {len(rb)}"
        for x, y in zip(ra, rb):
            assert len(x) == len(y) and all(_close(a, b, tol) for a, b in zip(x, y)), (
                f"{t}: {x} != {y}"
            )
    ca.close()
    cb.close()


def query(store: Store, sql: str, params=()) -> list[dict]:
    """Rows of a read-only query on a store's file (tests look at tables directly; the
    application never does outside `curator.store`)."""
    conn = sqlite3.connect(store.path)
    try:
        cur = conn.execute(sql, tuple(params))
        cols = [c[0] for c in cur.description]
        return [dict(zip(cols, r)) for r in cur.fetchall()]
    finally:
        conn.close()


def copy_db(src: str, dst: str) -> None:
    """Consistent copy of a (WAL) store."""
    Store(src).backup(dst)


def copy_store(src: Store, dst: str) -> Store:
    """A private copy of `src` at `dst` that shares its derived-file cache (linked, read by
    the copy as its own `<dst>.cache`)."""
    src.backup(dst)
    os.symlink(Workspace(src.path).cache, Workspace(dst).cache)
    return Store(dst)


PIPELINE = ("ingest", "filter", "cluster", "views", "register")


@pytest.fixture(scope="session")
def pipeline_runs(small_archive, tmp_path_factory):
    """The small archive through every stage up to registration, once per session:
    (final store, {stage: path of a copy of the store just before that stage, "end": a copy
    after the last one})."""
    archive, _ = small_archive

    def build(folder):
        store = Store(str(folder / "store.db"))
        before = {}
        with ProcessExecutor(2) as ex:
            for stage in PIPELINE:
                before[stage] = str(folder / f"before-{stage}.db")
                store.backup(before[stage])
                run_stage(
                    store, stage, executor=ex, **({"archive": archive} if stage == "ingest" else {})
                )
        before["end"] = str(folder / "after-register.db")
        store.backup(before["end"])
        return store.path, before

    path, before = shared(tmp_path_factory, "views", build)
    # tests may change the live store: this worker's own copy
    return copy_store(Store(path), str(tmp_path_factory.mktemp("live") / "store.db")), before


REAL_KINDS = ("static", "duplicate", "neighbour", "logo", "clock", "moved", "jitter")


@pytest.fixture(scope="session")
def real_kinds(tmp_path_factory):
    """(store through `places`, truth) of an archive of what real archives hold and the
    small one does not: burnt-in overlays (logo, clock, a camera moved with its clock), a
    duplicate stream and a neighbouring camera of one static camera, and a jittering one."""

    def build(tmp):
        truth = generate_archive(
            str(tmp / "a"),
            SynthConfig(
                cameras=len(REAL_KINDS),
                images_per_camera=24,
                seed=2,
                corrupt_rate=0,
                kinds=REAL_KINDS,
            ),
        )
        store = Store(str(tmp / "s.db"))
        with ProcessExecutor(2) as ex:
            for stage in (*PIPELINE, "places"):
                run_stage(
                    store,
                    stage,
                    executor=ex,
                    **({"archive": str(tmp / "a")} if stage == "ingest" else {}),
                )
        return store.path, truth

    path, truth = shared(tmp_path_factory, "real-kinds", build)
    return copy_store(Store(path), str(tmp_path_factory.mktemp("real-kinds") / "s.db")), truth


@pytest.fixture(scope="session")
def views_store(small_archive, pipeline_runs):
    """(store, truth) after every stage up to registration on the small archive."""
    return pipeline_runs[0], small_archive[1]


def register_strictly(store: Store, **settings) -> set[int]:
    """Rerun `register` so that some members fail (intensity ρ above the 10th percentile of
    the members' ρ, no structure path): the small archive's views all register now, and the
    failure paths need failures. Returns the ids of the views with a failed member."""
    from curator.stages.register import RegisterConfig
    from pipeline.register import EccConfig
    from pipeline.register_robust import RobustConfig

    rhos = [
        r["ecc_rho"]
        for r in query(
            store, "SELECT ecc_rho FROM view_images WHERE status = 'ok' AND ecc_rho IS NOT NULL"
        )
    ]
    strict = float(np.quantile(rhos, 0.1))
    run_stage(
        store,
        "register",
        RegisterConfig(
            ecc=EccConfig(min_rho=strict), robust=RobustConfig(enabled=False), **settings
        ),
    )
    return {
        r["view_id"]
        for r in query(
            store, "SELECT view_id FROM view_images WHERE status IN ('failed', 'dropped')"
        )
    }


@pytest.fixture
def views_copy(views_store, tmp_path):
    """Path of a private copy of the registered small store (tests may change it)."""
    src, _ = views_store
    path = str(tmp_path / "copy.db")
    src.backup(path)
    return path


@pytest.fixture(scope="session")
def exported(views_store, tmp_path_factory):
    """(store, truth, export result) of `run_export` on a copy of the registered store,
    one view held out as test."""
    from curator.stages.export.stage import ExportConfig

    src, truth = views_store

    def build(tmp):
        store = copy_store(src, str(tmp / "s.db"))
        return store.path, run_stage(
            store, "export", ExportConfig(test_views=1), out=str(tmp / "out")
        )

    path, r = shared(tmp_path_factory, "export", build)
    # the export folder is shared (read it only); the store is this worker's copy
    return copy_store(Store(path), str(tmp_path_factory.mktemp("export") / "s.db")), truth, r


@pytest.fixture
def exported_store(exported, tmp_path):
    """A private copy of the `exported` store (same cache), for tests that write runs or jobs:
    the session store stays as the export left it, whatever order tests run in."""
    return copy_store(exported[0], str(tmp_path / "s.db"))
