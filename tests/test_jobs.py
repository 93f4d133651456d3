"""The job queue: atomic claims across processes, cancel, orphaned jobs after SIGKILL of the
worker (failed or requeued, nothing else touched, never two attempts at once), and the
mirroring of training runs into the store with loss heatmaps."""

import json
import multiprocessing as mp
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import types

import numpy as np
import pytest

from curator.app import matching as app_matching
from curator.heatmaps import heatmap, view_losses, write_heatmaps
from curator.jobs import orphan_test, run_worker, submit
from curator.runs import mirror_run
from curator.store import Store
from trainer.config import DatasetSpec, TrainConfig
from trainer.train import train

from .conftest import REPO
from .test_matching import write_hpatches
from .test_trainer_data import amos_file


def _claimer(db, out, barrier):
    store = Store(db)
    barrier.wait()
    got = []
    while (job := store.claim_job(f"w{os.getpid()}", os.getpid())) is not None:
        got.append(job.id)
        time.sleep(0.003)  # a little work between claims, so the claimers interleave
    out.put(got)


def test_two_workers_never_claim_the_same_job(tmp_path):
    db = str(tmp_path / "q.db")
    store = Store(db)
    ids = [store.enqueue_job("filter", {"config": {}}) for _ in range(200)]
    ctx = mp.get_context("spawn")
    out, barrier = ctx.Queue(), ctx.Barrier(4)
    procs = [ctx.Process(target=_claimer, args=(db, out, barrier)) for _ in range(4)]
    for p in procs:
        p.start()
    claimed = [out.get(timeout=120) for _ in procs]
    for p in procs:
        p.join(timeout=60)
    flat = [i for c in claimed for i in c]
    assert sorted(flat) == ids  # every job once, none twice
    assert sum(1 for c in claimed if c) >= 2  # they really competed
    assert {j.state for j in store.jobs(300)} == {"running"}


def test_cancel_queued_and_unknown_kinds(tmp_path):
    store = Store(str(tmp_path / "q.db"))
    jid = submit(store, "export", {"test_views": 1}, out=str(tmp_path / "e"))
    assert store.job(jid).params["config"]["test_views"] == 1
    assert store.cancel_job(jid) == "cancelled"
    assert store.claim_job("w", 1) is None
    with pytest.raises(ValueError, match="unknown stage 'paint'"):
        submit(store, "paint")
    with pytest.raises(ValueError, match="unknown setting.*no_such_setting"):
        submit(store, "filter", {"no_such_setting": 1})
    with pytest.raises(ValueError, match="ingest needs archive"):
        submit(store, "ingest")
    with pytest.raises(ValueError, match="export takes no input.*bogus"):
        submit(store, "export", bogus=1)
    with pytest.raises(ValueError, match="thresholds.min_lap_var must be a finite number"):
        submit(store, "filter", {"thresholds": {"min_lap_var": float("nan")}})
    with pytest.raises(ValueError, match="workers must be a whole number"):
        submit(store, "filter", workers=-5)


def _train_cfg(path, steps, **kw):
    return TrainConfig(
        datasets=(DatasetSpec(path),),
        batch_size=8,
        pairs_per_epoch=8 * steps,
        epochs=1,
        lr=0.5,
        augment=False,
        threads=1,
        log_every=1,
        **kw,
    ).to_dict()


def _wait(pred, timeout=120, what="condition"):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if pred():
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def test_a_running_training_job_cancels_within_seconds(tmp_path):
    db = str(tmp_path / "q.db")
    store = Store(db)
    data = amos_file(tmp_path / "d.pt", n_views=2, sets_per_view=12, n_imgs=3)
    jid = submit(store, "train", _train_cfg(data, 3000))
    stop = threading.Event()
    t = threading.Thread(target=run_worker, args=(db,), kwargs={"stop": stop, "poll_s": 0.1})
    t.start()
    try:
        _wait(lambda: store.job(jid).progress > 0, what="progress")
        t0 = time.time()
        store.cancel_job(jid)
        _wait(lambda: store.job(jid).state == "cancelled", 30, "cancel")
        assert time.time() - t0 < 15
        run = store.runs()[0]
        assert run.state == "cancelled" and run.job_id == jid
    finally:
        stop.set()
        t.join(timeout=60)


@pytest.mark.parametrize("on_orphan", ["fail", "requeue"])
def test_sigkill_of_the_worker_mid_job(tmp_path, on_orphan):
    db = str(tmp_path / "q.db")
    store = Store(db)
    data = amos_file(tmp_path / "d.pt", n_views=2, sets_per_view=12, n_imgs=3)
    done = store.enqueue_job("filter", {"config": {}})
    store.claim_job("old", 1)
    store.finish_job(done, "done", "done")
    jid = submit(store, "train", _train_cfg(data, 60), on_orphan=on_orphan)
    later = submit(store, "filter", {})
    env = {**os.environ, "PYTHONPATH": REPO}
    # a worker that only takes training jobs, so `later` stays queued
    code = (
        "import sys; from curator.store import Store; from curator.jobs import execute;"
        "s = Store(sys.argv[1]); "
        f"j = s.claim_job('{socket.gethostname()}:' + str(__import__('os').getpid()),"
        " __import__('os').getpid(), ('train',)); execute(s, j)"
    )
    w = subprocess.Popen([sys.executable, "-c", code, db], env=env, cwd=str(tmp_path))
    _wait(lambda: store.job(jid).progress > 0.1, what="training progress")
    run_dir = store.job(jid).log_path.rsplit("/", 1)[0]
    trainer_pid = json.load(open(os.path.join(run_dir, "status.json")))["pid"]
    w.send_signal(signal.SIGKILL)
    w.wait()
    _wait(lambda: not _alive(trainer_pid), 30, "the orphaned trainer to stop")
    before = {j.id: (j.state, j.message) for j in store.jobs() if j.id != jid}
    assert store.reap_orphans(orphan_test(socket.gethostname())) == [jid]
    assert {
        j.id: (j.state, j.message) for j in store.jobs() if j.id != jid
    } == before  # no other job changed
    job = store.job(jid)
    if on_orphan == "fail":
        assert job.state == "failed" and "died" in job.message
        return
    assert job.state == "queued"
    j = store.claim_job(f"{socket.gethostname()}:{os.getpid()}", os.getpid(), ("train",))
    from curator.jobs import execute

    execute(store, j)  # resumes the same run directory from its last checkpoint
    job = store.job(jid)
    assert job.state == "done" and job.attempts == 2
    assert "resumed at step" in open(os.path.join(run_dir, "train.log")).read()
    assert store.job(later).state == "queued"


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie counts as gone
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def test_runs_are_mirrored_with_loss_heatmaps(exported, exported_store, tmp_path):
    store, r = exported_store, exported[2]
    cfg = TrainConfig(
        datasets=(DatasetSpec(os.path.join(r.summary["path"], "train_patches.pt")),),
        test=(os.path.join(r.summary["path"], "test_patches.pt"),),
        batch_size=32,
        pairs_per_epoch=32 * 3,
        epochs=1,
        lr=1.0,
        augment=False,
        threads=2,
        sampler="uniform",
        eval_max_sets=20,
        matching=(str(tmp_path / "hp"),),  # image matching of the finished model
    )
    write_hpatches(str(tmp_path / "hp"), names=("i_one", "v_two"))
    run_dir = str(tmp_path / "run")
    train(cfg, run_dir)
    run_id = mirror_run(store, run_dir)
    n = len(store.run_metrics(run_id))
    assert mirror_run(store, run_dir) == run_id and len(store.run_metrics(run_id)) == n
    keys = {m.key for m in store.run_metrics(run_id)}
    assert {
        "loss",
        "lr",
        "pairs_per_s",
        "eval/sift/amos_map/test_patches.pt",
        "eval/model/amos_map/test_patches.pt",
    } <= keys
    run = store.run(run_id)
    assert run.state == "done" and "sift" in run.summary["eval"]
    rows = view_losses(store, run_id)
    assert rows and all(r["view_id"] for r in rows)
    assert [r["high_share"] for r in rows] == sorted((r["high_share"] for r in rows), reverse=True)
    img = heatmap(store, run_id, rows[0]["view"])
    assert img.ndim == 3 and img.shape[1] > img.shape[0] * 0.5
    assert (img[:, -50:-40] != 255).any()  # the colour bar
    paths = write_heatmaps(store, run_id)
    assert len(paths) == len(rows) and all(os.path.exists(p) for p in paths)
    assert np.isfinite([r["mean_loss"] for r in rows]).all()
    # the matching results reach the Train tab: a table per group, MMA against the threshold
    sv = types.SimpleNamespace(store=store)
    table = app_matching.matching_table(sv, run_id)
    assert list(table["descriptor"][:3]) == ["sift", "rootsift", "model"]
    assert set(table["pairs"]) == {
        "hpatches: hp: illum (5)",
        "hpatches: hp: view (5)",
        "hpatches: hp: all (10)",
    }
    assert table["MMA@3 %"].between(0, 100).all() and (table["matches"] > 0).all()
    curves = app_matching.mma_curves(sv, run_id)
    assert len(curves) == 3 * 10 and curves["threshold (px)"].max() == 10
    sift = curves[curves["descriptor"] == "sift · hpatches: hp"]["MMA %"]
    assert sift.is_monotonic_increasing and sift.iloc[-1] > 80
    assert json.load(open(os.path.join(run_dir, "matching.json")))["hpatches: hp"]["all"]["model"]


def test_cli_train_runs_a_job_and_reuses_a_finished_run(exported, exported_store, tmp_path, capsys):
    from curator.cli.main import main

    db, r = exported_store.path, exported[2]
    args = [
        "train",
        "--db",
        db,
        "--data",
        os.path.join(r.summary["path"], "train_patches.pt"),
        "--set",
        "batch_size=16",
        "--set",
        "pairs_per_epoch=32",
        "--set",
        "epochs=1",
        "--set",
        "eval_max_sets=20",
        "--set",
        "threads=1",
        "--set",
        "matching=[]",  # the demo preset's matching on photographs: tested elsewhere
    ]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "job #1 done" in out and "sift" in out and "model" in out
    store = Store(db)
    run = store.runs()[0]
    assert run.state == "done" and os.path.isdir(os.path.join(run.run_dir, "heatmaps"))
    assert main(args) == 0
    assert "already trained this config" in capsys.readouterr().out
    assert len(store.runs()) == 1
    # a re-export to the same folder is new data: the same config trains again
    data = os.path.join(r.summary["path"], "train_patches.pt")
    os.utime(data, (time.time() + 1, time.time() + 1))
    assert main(args) == 0
    assert "already trained" not in capsys.readouterr().out and len(store.runs()) == 2


def test_train_queue_only_queues_once_for_the_worker(exported_store):
    """`make demo` queues its training for the app's worker and opens the app at once; a
    second `make demo` before it ran queues nothing more."""
    from tests.conftest import run_cli

    db = exported_store.path
    r = run_cli("train", "--db", db, "--queue", "--set", "epochs=1", timeout=120)
    assert r.returncode == 0, r.stderr
    assert "queued as job #1" in r.stdout
    r = run_cli("train", "--db", db, "--queue", "--set", "epochs=1", timeout=120)
    assert r.returncode == 0 and "job #1 with this config is already queued" in r.stdout
    jobs = exported_store.jobs(kind="train")
    assert [(j.id, j.state) for j in jobs] == [(1, "queued")]


def test_stopping_serve_stops_its_worker(tmp_path):
    """SIGTERM to `serve` (a service manager, `kill`) once left its job worker running."""
    from tests.test_app import free_port

    db = str(tmp_path / "s.db")
    Store(db)
    p = subprocess.Popen(
        [sys.executable, "-m", "curator", "serve", "--db", db, "--port", str(free_port())],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONPATH": REPO},
    )
    children: list[int] = []
    try:
        deadline = time.monotonic() + 120
        while "running at" not in p.stdout.readline():
            assert time.monotonic() < deadline and p.poll() is None, "serve did not start"
        with open(f"/proc/{p.pid}/task/{p.pid}/children") as f:
            children += [int(c) for c in f.read().split()]
        assert children, "serve starts a worker"
        p.send_signal(signal.SIGTERM)
        assert p.wait(timeout=60) == 0
        deadline = time.monotonic() + 30
        while any(_alive(c) for c in children) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not any(_alive(c) for c in children)
    finally:
        p.kill()
        for c in children:  # never leave one behind
            if _alive(c):
                os.kill(c, signal.SIGKILL)
