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

from tests.conftest import REPO, copy_db, dump, run_cli


def progress(db, table):
    try:
        conn = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=1)
        n = conn.execute(f"SELECT COUNT(*) FROM {table}").fetchone()[0]
        conn.close()
        return n
    except sqlite3.Error:
        return 0


def kill_midway(args, db, table, total, rng):
    """Start the CLI, SIGKILL it soon after its first commit; True if it died mid-run."""
    p = subprocess.Popen([sys.executable, "-m", "curator", *args], cwd=REPO,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while p.poll() is None and progress(db, table) == 0 and time.time() < deadline:
        time.sleep(0.002)
    time.sleep(rng.uniform(0, 0.05))
    p.send_signal(signal.SIGKILL)
    p.wait()
    return p.returncode == -signal.SIGKILL and 0 < progress(db, table) < total


@pytest.mark.parametrize("stage", ["ingest", "filter"])
def test_sigkill_then_rerun_equals_clean_run(stage, small_archive, tmp_path):
    archive, truth = small_archive
    rng = random.Random(stage)
    base = str(tmp_path / "base.db")
    if stage == "filter":
        assert run_cli("ingest", archive, "--db", base, "--workers", "1").returncode == 0
    args = {"ingest": ["ingest", archive], "filter": ["filter"]}[stage]
    table, total = {"ingest": ("images", sum(len(c["images"]) for c in truth["cameras"].values())),
                    "filter": ("camera_verdicts", len(truth["cameras"]))}[stage]

    clean = str(tmp_path / "clean.db")
    if stage == "filter":
        copy_db(base, clean)
    assert run_cli(*args, "--db", clean, "--workers", "1").returncode == 0

    for attempt in range(5):
        killed = str(tmp_path / f"killed{attempt}.db")
        if stage == "filter":
            copy_db(base, killed)
        if kill_midway([*args, "--db", killed, "--workers", "1"], killed, table, total, rng):
            break
    else:
        pytest.fail("could not interrupt the stage midway in 5 attempts")
    r = run_cli(*args, "--db", killed, "--workers", "1")
    assert r.returncode == 0, r.stderr
    assert dump(killed) == dump(clean)
