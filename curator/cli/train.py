"""`amos-curator train`: a training job submitted to the store and run in this process, as
a worker would run it (so it shows in the app), watched with a progress bar; a finished run
of the same config on the same data is reused. With `--queue` the job is only queued, for
the worker beside the app (`make demo` opens the app while it trains)."""

from __future__ import annotations

import dataclasses
import json
import os
import socket
import sys
import threading
import time

from tqdm import tqdm

from curator.roots import DataRoots
from curator.store import Store
from curator.store.types import Run
from pipeline.config import ConfigError
from trainer.config import TrainConfig


def cmd_train(a, store: Store) -> int:
    """Train on the store's latest export (or `a.data`) with `a.config` and `a.overrides`."""
    from curator.jobs import execute, submit
    from curator.runs import test_file_of, train_files

    data = a.data or next(iter(train_files(store)), None)
    if not data:
        raise ConfigError("no export to train on: run `amos-curator export` first or --data")
    test = test_file_of(data)
    cfg = TrainConfig.load(
        a.config,
        [
            f"datasets={json.dumps([data])}",
            f"test={json.dumps([test] if test else [])}",
            *a.overrides,
        ],
    )
    if cfg.matching:  # folders as the worker will read them, whatever its working folder
        matching = [m if m == "real" else os.path.abspath(m) for m in cfg.matching]
        cfg = dataclasses.replace(cfg, matching=tuple(matching))
    wanted = json.loads(cfg.to_json())  # as the run directory stores it (lists, not tuples)
    # the same config on the same data: a re-export to the same folder is new data
    if not os.path.exists(data):
        raise ConfigError(f"no training data at {data}")
    # (an export that rewrote the same content keeps the files' times: see export)
    newest = max(os.path.getmtime(p) for p in (data, test) if p and os.path.exists(p))
    same = [
        r
        for r in store.runs()
        if r.state == "done" and r.config == wanted and r.created_at > newest
    ]
    if same and not a.again:  # a rerun of `make demo` reuses the finished run
        print(
            f"train: run #{same[0].id} already trained this config "
            f"({same[0].run_dir}); --again trains anew"
        )
        _print_run(same[0])
        return 0
    inputs = {"run_dir": os.path.abspath(a.out)} if a.out else {}
    # the command line is the operator's own hand: the folders it names are allowed here
    named = [
        os.path.dirname(os.path.abspath(p))
        for p in (data, test, a.out and os.path.abspath(a.out))
        if p
    ]
    # matching sources are only read: allowed for this run, never recorded as data roots
    # (a data root is a place jobs from the app may write to); the worker allows the
    # store's own folder, where `make demo`'s archive lies
    roots = DataRoots.of(store, named + [m for m in cfg.matching if m != "real"])
    waiting = [
        j
        for j in store.jobs(kind="train")
        if j.state in ("queued", "running") and j.params.get("config") == wanted
    ]
    if waiting and a.queue:  # a `make demo` stopped before its training ran
        print(f"train: job #{waiting[0].id} with this config is already {waiting[0].state}")
        return 0
    jid = submit(store, "train", cfg.to_dict(), roots=roots, **inputs)
    if a.queue:  # another process runs it: it must be allowed those folders too
        for folder in dict.fromkeys(named):
            store.add_data_root(os.path.realpath(folder), "train")
        print(
            f"train: queued as job #{jid}; a worker runs it (`amos-curator serve` starts one): "
            "watch it in the app's Train tab"
        )
        return 0
    # run it here, in this process's thread, as a worker would (it shows in the app)
    job = store.claim_job(f"{socket.gethostname()}:{os.getpid()}", os.getpid(), job_id=jid)
    runner = threading.Thread(target=execute, args=(store, job, roots)) if job else None
    if runner:  # else a worker beside the app claimed it first: just watch
        runner.start()
    with tqdm(total=100, desc="train", unit="%", file=sys.stderr) as bar:
        while (runner and runner.is_alive()) or store.job(jid).state in ("queued", "running"):
            time.sleep(1.0)
            j = store.job(jid)
            bar.n = round(100 * (j.progress or 0))
            bar.set_postfix_str(j.message or "")
            bar.refresh()
    j = store.job(jid)
    run = next((r for r in store.runs() if r.job_id == jid), None)
    print(f"train: job #{jid} {j.state}: {j.message}")
    if run:
        _print_run(run)
    return 0 if j.state == "done" else 1


def _print_run(run: Run) -> None:
    for name, res in ((run.summary or {}).get("eval") or {}).items():
        print(f"  {name:10s} " + ", ".join(f"{k} {100 * v:.2f}" for k, v in res.items()))
    print(f"  run directory: {run.run_dir}")
