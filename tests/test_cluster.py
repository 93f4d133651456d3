"""Stages on a Dask cluster: the same stores as on the local pool, through worker deaths,
a scheduler that goes away, and workers that cannot see the files."""

import hashlib
import os
import signal
import threading
import time

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")  # the cluster extra (make installs it)

from curator.executors.base import ClusterLost, ExecutorSpec, parse_executor  # noqa: E402
from curator.executors.dask_cluster import DaskExecutor  # noqa: E402
from curator.executors.local import make_executor  # noqa: E402
from curator.stages.export.stage import ExportConfig  # noqa: E402
from curator.stages.registry import run_stage  # noqa: E402
from curator.store import Store  # noqa: E402
from pipeline.config import ConfigError  # noqa: E402
from pipeline.synth.archive import SynthConfig, generate_archive  # noqa: E402
from tests.conftest import assert_same_stores  # noqa: E402
from trainer.data import load_patches  # noqa: E402

STAGES = ("ingest", "filter", "cluster", "embed", "views", "register", "places")


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("cluster") / "archive")
    generate_archive(
        out,
        SynthConfig(cameras=3, images_per_camera=24, seed=5, kinds=("static", "jitter", "broken")),
    )
    return out


@pytest.fixture(scope="module")
def pool(archive, tmp_path_factory):
    """The pipeline on the default process pool (`local:2`), a copy of the store kept after
    each stage: what every cluster run below must equal."""
    folder = tmp_path_factory.mktemp("pool")
    store, after = Store(str(folder / "s.db")), {}
    with make_executor(spec="local:2") as ex:
        for name in STAGES:
            _pipeline(archive, folder, ex, stages=(name,))
            after[name] = str(folder / f"after-{name}.db")
            store.backup(after[name])
    return store, after


def _pipeline(archive, folder, ex, progress=None, stages=STAGES) -> Store:
    store = Store(str(folder / "s.db"))
    for name in stages:
        run_stage(
            store,
            name,
            executor=ex,
            progress=progress,
            **({"archive": archive} if name == "ingest" else {}),
        )
    return store


def _export_hashes(store, folder) -> dict:
    r = run_stage(store, "export", ExportConfig(test_views=1), out=str(folder / "out"))
    pa = load_patches(os.path.join(r.summary["path"], "train_patches.pt"))
    assert len(pa["patch_sets"]) > 0
    return {
        k: hashlib.sha256(np.ascontiguousarray(pa[k]).tobytes()).hexdigest()
        for k in ("patch_sets", "LAFs")
    }


SKIP = ("stage_runs", "exports")  # timestamps and output paths


def test_dask_cluster_gives_the_local_pools_store(archive, pool, tmp_path):
    """ingest -> export on `dask-local:2` and on `local:2`: the same rows (homographies to
    1e-9) and byte-equal patch arrays."""
    (tmp_path / "pool").mkdir()
    (tmp_path / "dask").mkdir()
    with make_executor(spec="dask-local:2") as ex:
        assert isinstance(ex, DaskExecutor) and ex.workers == 2
        dask = _pipeline(archive, tmp_path / "dask", ex)
    assert len(dask.usable_views()) >= 2
    assert_same_stores(pool[0].path, dask.path, skip=SKIP)
    assert _export_hashes(pool[0], tmp_path / "pool") == _export_hashes(dask, tmp_path / "dask")


def _kill_a_busy_worker(ex: DaskExecutor, killed: list) -> threading.Thread:
    """Beside the stage: as soon as a worker runs a unit, SIGKILL its process (the nanny
    starts a new one)."""

    def watch():
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not killed:
            busy = [w for w, keys in ex.client.processing().items() if keys]
            if busy:
                pid = ex.client.run(os.getpid, workers=busy[:1])[busy[0]]
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
            time.sleep(0.05)

    thread = threading.Thread(target=watch, daemon=True)
    thread.start()
    return thread


def test_a_killed_worker_changes_nothing(archive, pool, tmp_path):
    """A worker killed mid-stage: its units run again elsewhere, the stages complete, the
    store is the one of an undisturbed run."""
    (tmp_path / "killed").mkdir()
    killed = []
    with make_executor(spec="dask-local:2") as ex:
        store = _pipeline(archive, tmp_path / "killed", ex, stages=STAGES[:4])
        watcher = _kill_a_busy_worker(ex, killed)
        _pipeline(archive, tmp_path / "killed", ex, stages=("views",))
        watcher.join()
        assert killed and killed[0] not in ex.client.run(os.getpid).values()  # a new one
    assert killed
    assert_same_stores(pool[1]["views"], store.path, skip=SKIP)


def test_scheduler_gone_stops_the_stage_and_a_rerun_resumes(archive, pool, tmp_path):
    (tmp_path / "cut").mkdir()
    cluster = distributed.LocalCluster(
        n_workers=1,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address="127.0.0.1:0",
    )
    try:
        spec = parse_executor("dask://" + cluster.scheduler_address.removeprefix("tcp://"))
        ex = DaskExecutor(spec, window=1)

        def cut(results, n):
            for i, r in enumerate(results):
                if i == 0:
                    cluster.close()
                yield r

        store = _pipeline(archive, tmp_path / "cut", ex, stages=STAGES[:1])
        with pytest.raises(ClusterLost, match="rerun the stage"):
            _pipeline(archive, tmp_path / "cut", ex, cut, stages=("filter",))
        ex.close()
    finally:
        cluster.close()
    done = [r for r in store.cameras() if r.status != "pending"]
    assert 0 < len(done) < 3  # stopped mid-stage, what arrived is kept
    _pipeline(archive, tmp_path / "cut", make_executor(1), stages=("filter",))
    assert_same_stores(pool[1]["filter"], store.path, skip=SKIP)


class _BlindClient:
    """A client whose one worker mounts nothing of ours."""

    def run(self, fn, probe, token, reads):
        return {"tcp://10.0.0.7:4001": [os.path.dirname(probe), *reads]}


def test_workers_that_cannot_see_the_files_are_refused_before_the_stage(tmp_path):
    (tmp_path / "archive").mkdir()
    ex = DaskExecutor.__new__(DaskExecutor)
    ex.client = _BlindClient()
    with pytest.raises(ConfigError, match="10.0.0.7:4001 misses .*storage every worker mounts"):
        ex.check_sees(str(tmp_path / "s.cache"), [str(tmp_path / "archive")])
    assert not os.listdir(tmp_path / "s.cache")  # the probe is gone again
    with make_executor(spec="dask-local:1") as real:  # a real worker, the probe's own code
        real.check_sees(str(tmp_path / "s.cache"), [str(tmp_path / "archive")])
        real.check_sees(str(tmp_path / "s.cache"), [str(tmp_path / "moved")])  # not here
        os.chmod(tmp_path / "s.cache", 0o500)  # read-only for its owner (units write here)
        try:
            if os.geteuid() != 0:  # root writes anyway
                with pytest.raises(ConfigError, match="read and write"):
                    real.check_sees(str(tmp_path / "s.cache"), [])
        finally:
            os.chmod(tmp_path / "s.cache", 0o700)


@pytest.mark.parametrize(
    "text, spec",
    [
        (None, ExecutorSpec("local", None)),
        ("local", ExecutorSpec("local", None)),
        ("local:3", ExecutorSpec("local", 3)),
        ("dask-local:2", ExecutorSpec("dask-local", 2)),
        (
            "dask://sched.example.org:8786",
            ExecutorSpec("dask", None, "tcp://sched.example.org:8786"),
        ),
    ],
)
def test_executor_specs(text, spec):
    assert parse_executor(text) == spec
    assert parse_executor(str(spec)) == spec


@pytest.mark.parametrize(
    "text",
    [
        "local:0",
        "local:9999",
        "local:two",
        "dask-local",
        "dask://host",
        "dask://host:0",
        "dask://host:99999",
        "dask://ho st:8786",
        "dask://;rm -rf /:8786",
        "ray://x:1",
        "x" * 400,
    ],
)
def test_bad_executor_specs_are_clear_errors(text):
    with pytest.raises(ConfigError, match="executor|workers"):
        parse_executor(text)


def test_jobs_choose_an_executor_but_never_a_scheduler_address(archive, tmp_path):
    from curator.jobs import run_worker, submit
    from curator.roots import DataRoots

    store = Store(str(tmp_path / "s.db"))
    roots = DataRoots.of(store, [os.path.dirname(archive)])
    for bad in ("dask://evil.example:1", "dask-local:64"):  # no address, no new cluster
        with pytest.raises(ConfigError, match="cannot choose"):
            submit(store, "ingest", roots=roots, archive=archive, executor=bad)
    with pytest.raises(ConfigError, match="executor"):
        submit(store, "ingest", roots=roots, archive=archive, executor="local:0")
    with pytest.raises(ConfigError, match="takes no executor"):
        submit(store, "export", roots=roots, executor="local:2")
    jid = submit(store, "ingest", roots=roots, archive=archive, executor="cluster")
    local = submit(store, "filter", executor="local", workers=2)
    assert run_worker(store.path, once=True, data_roots=(os.path.dirname(archive),)) == 2
    jobs = {j.id: j for j in store.jobs()}
    assert jobs[jid].state == "failed"  # this worker has no cluster
    assert "without --executor dask://" in jobs[jid].message
    assert jobs[local].state == "done" and jobs[local].executor == "local:2"
    jid = submit(store, "ingest", roots=roots, archive=archive, executor="cluster")
    assert (
        run_worker(
            store.path, once=True, data_roots=(os.path.dirname(archive),), executor="dask-local:2"
        )
        == 1
    )
    job = {j.id: j for j in store.jobs()}[jid]
    assert job.state == "done" and job.executor == "dask-local:2"


def test_the_jobs_tab_links_only_well_formed_dashboards(tmp_path):
    from curator.app import jobs as app_jobs

    store = Store(str(tmp_path / "s.db"))
    good, bad = store.enqueue_job("filter", {}), store.enqueue_job("views", {})
    for _ in range(2):
        store.claim_job("w", os.getpid())
    store.job_runs_on(good, "dask://sched:8786", "http://sched:8787/status")
    store.job_runs_on(bad, "dask://sched:8786", "javascript:alert(1)")
    sv = type("Sv", (), {"store": store})()
    md = app_jobs.dashboards(sv)
    assert md == (
        "Watch the cluster (`dask://sched:8786`): [Dask dashboard](http://sched:8787/status)"
    )
    table = app_jobs.jobs_table(sv)
    assert list(table["runs on"]) == ["dask://sched:8786"] * 2
