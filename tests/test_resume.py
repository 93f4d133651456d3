"""A stage killed with SIGKILL at a random moment and run again gives the same store as an
uninterrupted run: no duplicates, nothing lost."""

import os
import random
import signal
import sqlite3
import subprocess
import sys
import time

import pytest

from curator.workspace import Workspace
from tests.conftest import REPO, assert_same_stores, copy_db, run_cli

SESSION_ONLY = ("stage_runs",)  # when and how long: differs between any two runs

# stage -> (stages run before it, SQL counting its finished units)
STAGES = {
    "ingest": ((), "SELECT COUNT(DISTINCT camera_id) FROM images"),
    "filter": (("ingest",), "SELECT COUNT(*) FROM camera_verdicts"),
    "views": (
        ("ingest", "filter", "cluster"),
        "SELECT COUNT(*) FROM stage_state WHERE stage = 'views'",
    ),
    "register": (
        ("ingest", "filter", "cluster", "views"),
        "SELECT COUNT(*) FROM stage_state WHERE stage = 'register'",
    ),
}


def progress(db, sql):
    try:
        conn = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=1)
        n = conn.execute(sql).fetchone()[0]
        conn.close()
        return n
    except sqlite3.Error:
        return 0


def stage_args(stage, archive):
    return [stage, archive] if stage == "ingest" else [stage]


def kill_midway(args, db, sql, rng):
    """Start the CLI, SIGKILL it soon after its first commit; the progress it had made."""
    p = subprocess.Popen(
        [sys.executable, "-m", "curator", *args],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.time() + 120
    while p.poll() is None and progress(db, sql) == 0 and time.time() < deadline:
        time.sleep(0.002)
    time.sleep(rng.uniform(0, 0.05))
    p.send_signal(signal.SIGKILL)
    p.wait()
    return p.returncode == -signal.SIGKILL, progress(db, sql)


def with_features(db: str, store) -> str:
    """`db` reading the session store's SIFT features (`features/`, keyed by settings,
    camera and image: the same ids in every copy), as a rerun reads what its killed run
    cached: the views stage then measures resuming, not SIFT."""
    cache = Workspace(db).cache
    os.makedirs(cache, exist_ok=True)
    os.symlink(
        os.path.join(os.path.realpath(Workspace(store.path).cache), "features"),
        os.path.join(cache, "features"),
    )
    return db


@pytest.mark.parametrize("stage", list(STAGES))
def test_sigkill_then_rerun_equals_clean_run(stage, small_archive, pipeline_runs, tmp_path):
    archive, _ = small_archive
    rng = random.Random(stage)
    before, sql = STAGES[stage]
    # the store before the stage and after an uninterrupted run of it, as the session ran
    # them once (in-process, 2 workers): the CLI's rerun must give the same store
    snapshots = pipeline_runs[1]
    base = snapshots[stage]
    order = list(snapshots)
    after = snapshots[order[order.index(stage) + 1]]
    clean = str(tmp_path / "clean.db")
    copy_db(after, clean)
    total = progress(clean, sql)

    for attempt in range(5):
        killed = str(tmp_path / f"killed{attempt}.db")
        if before:
            copy_db(base, killed)
            with_features(killed, pipeline_runs[0])
        was_killed, done = kill_midway(
            [*stage_args(stage, archive), "--db", killed, "--workers", "1"], killed, sql, rng
        )
        if was_killed and 0 < done < total:
            break
    else:
        pytest.fail("could not interrupt the stage midway in 5 attempts")
    r = run_cli(*stage_args(stage, archive), "--db", killed, "--workers", "2")
    assert r.returncode == 0, r.stderr
    assert_same_stores(killed, clean, skip=SESSION_ONLY)
