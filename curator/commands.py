"""The commands of `amos-curator` that are not stages: `synth`, `serve`, `train`,
`worker`, `config` and `report` (parsers and handlers), and what every command shares."""
from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import threading
import time

from tqdm import tqdm

from curator.executor import make_executor
from curator.report import (
    format_report,
    format_views_report,
    selection_report,
    selection_sheet,
    views_report,
)
from curator.report_conditions import (
    condition_funnel,
    format_condition_funnel,
    format_light_table,
    light_table,
)
from curator.roots import DataRoots
from curator.stages.registry import STAGES
from curator.store import Store
from pipeline.config import ConfigError, describe, override, to_dict
from pipeline.synth import SynthConfig, generate_archive
from trainer.config import TrainConfig, presets


def progress_bar(desc: str, unit: str = "camera"):
    """A tqdm progress hook for stages (hidden for a single unit)."""
    return lambda it, n: tqdm(it, total=n, desc=desc, unit=unit, file=sys.stderr,
                              disable=None if n > 1 else True)


def open_store(path: str, create: bool = False, read_only: bool = False) -> Store:
    """The store at `path`; only commands that create stores may start a new one, so a
    mistyped --db is an error instead of a new empty store. `read_only` never writes (no
    journal switch, no migration): it works on stores nobody may change."""
    if not create and not os.path.exists(path):
        raise ConfigError(f"no store at {path} (run `amos-curator ingest` or `run-all` "
                          "first, or check --db)")
    folder = os.path.dirname(os.path.abspath(path))
    if create and not os.path.isdir(folder):
        raise ConfigError(f"no folder {folder} for the store {path}")
    return Store(path, read_only=read_only)


def _lease_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not 0 <= value <= 86400:  # also refuses nan and inf
        raise argparse.ArgumentTypeError(f"--lease wants seconds from 0 to 86400, not {text!r}")
    return value


def _roots(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data-root", dest="data_roots", action="append", default=[],
                   metavar="DIR", help="also allow jobs to read and write in DIR (repeatable; "
                   "the archives ingested from the command line are always allowed)")


def add_parsers(sub, db, stage_names: list[str]) -> None:
    """The sub-commands of this module (`db(parser)` adds the --db option)."""
    p = sub.add_parser("serve", help="the review web app on the store")
    db(p)
    p.add_argument("--host", default="127.0.0.1",
                   help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=7860)
    p.add_argument("--auth", default=None, metavar="USER:PASSWORD",
                   help="require a login (or give a file holding USER:PASSWORD with @FILE)")
    p.add_argument("--export", default=None, help="export folder the app may also serve")
    p.add_argument("--no-worker", action="store_true",
                   help="do not start a job worker beside the app (run `worker` yourself)")
    p.add_argument("--allowed-host", dest="allowed_hosts", action="append", default=[],
                   metavar="NAME", help="a host name the app answers to besides the bound "
                   "address and localhost (e.g. the public name behind a reverse proxy)")
    p.add_argument("--lease", type=_lease_seconds, default=0.0, metavar="SECONDS",
                   help="hand each reviewer views no other reviewer holds, for this long "
                        "(e.g. 120; 0: off, everyone walks the same queue)")
    p.add_argument("--read-only", action="store_true",
                   help="open the store read-only: browse and inspect, decide nothing")
    _roots(p)

    p = sub.add_parser("train", help="train a descriptor on an export, as a job of the store "
                       "(mirrored into the app: curves, evaluations, loss heatmaps)")
    db(p)
    p.add_argument("--config", default="demo-cpu", help="trainer preset (" +
                   ", ".join(presets()) + ") or JSON file")
    p.add_argument("--data", default=None,
                   help="train_patches.pt to use (default: the newest export's)")
    p.add_argument("--out", default=None, help="run directory (default <store dir>/runs/job-N)")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="KEY=VALUE", help="override a training setting")
    p.add_argument("--again", action="store_true",
                   help="train even if a finished run has exactly this config")

    p = sub.add_parser("worker", help="run queued jobs (stages, exports, training)")
    db(p)
    p.add_argument("--once", action="store_true", help="exit when the queue is empty")
    p.add_argument("--stale", type=float, default=30.0,
                   help="seconds without a heartbeat after which a running job is orphaned")
    _roots(p)

    p = sub.add_parser("config", help="print the settings of a stage with their defaults")
    p.add_argument("stage", nargs="?", choices=sorted(["synth", *stage_names]), default=None)
    p.add_argument("--json", action="store_true")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="NAME=VALUE")

    p = sub.add_parser("report", help="accuracy against a synthetic archive's truth.json")
    p.add_argument("--truth", default=None, help="truth.json of a synthetic archive")
    p.add_argument("--json", action="store_true")
    p.add_argument("--sheet", default=None, metavar="PNG",
                   help="also draw every camera with its verdict into this PNG")
    db(p)


def cmd_synth(a) -> int:
    cfg = SynthConfig(cameras=a.cameras, images_per_camera=a.images_per_camera, seed=a.seed)
    t0 = time.perf_counter()
    with make_executor(a.workers) as ex:
        truth = generate_archive(a.out, cfg, ex.map, lambda it: tqdm(
            it, total=cfg.cameras, desc="synth", unit="camera", file=sys.stderr))
    n = sum(len(c["images"]) for c in truth["cameras"].values())
    print(f"synth: {len(truth['cameras'])} cameras, {n} images in {a.out} "
          f"({time.perf_counter() - t0:.1f} s); ground truth in "
          f"{os.path.join(a.out, 'truth.json')}")
    return 0


def parse_auth(text: str | None) -> tuple[str, str] | None:
    """`user:password` or `@file` (whose first line is user:password) -> (user, password)."""
    if not text:
        return None
    if text.startswith("@"):
        with open(text[1:]) as f:
            text = f.readline().strip()
    user, sep, password = text.partition(":")
    if not sep or not user or not password:
        raise ConfigError("--auth needs USER:PASSWORD (or @FILE holding it)")
    return user, password


def cmd_serve(a) -> int:
    from curator.app import serve  # gradio only when serving
    from curator.app.services import open_services
    auth = parse_auth(a.auth)
    if a.host not in ("127.0.0.1", "localhost", "::1") and not auth:
        print("warning: serving on a network address without --auth", file=sys.stderr)
    read_only = a.read_only or not os.access(a.db, os.W_OK) or \
        not os.access(os.path.dirname(os.path.abspath(a.db)), os.W_OK)
    open_store(a.db, read_only=read_only)
    worker = None
    if not a.no_worker and not read_only:  # its own process: jobs never run in the server
        roots = [arg for d in a.data_roots for arg in ("--data-root", d)]
        worker = subprocess.Popen([sys.executable, "-m", "curator", "worker", "--db", a.db,
                                   *roots])
    sv = open_services(a.db, a.export, a.data_roots, read_only)
    sv.lease_s = a.lease
    _, url = serve(sv, a.host, a.port, auth, block=False, allowed_hosts=a.allowed_hosts)
    print(f"AMOS Curator is running at {url}" + (" (read-only)" if read_only else "") +
          " (Ctrl-C to stop)", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        return 0
    finally:
        if worker is not None:
            worker.terminate()


def cmd_train(a) -> int:
    from curator.jobs import execute, submit
    from curator.runs import test_file_of, train_files
    store = open_store(a.db)
    data = a.data or next(iter(train_files(store)), None)
    if not data:
        raise ConfigError("no export to train on: run `amos-curator export` first or --data")
    test = test_file_of(data)
    cfg = TrainConfig.load(a.config, [f"datasets={json.dumps([data])}",
                                      f"test={json.dumps([test] if test else [])}",
                                      *a.overrides])
    wanted = json.loads(cfg.to_json())  # as the run directory stores it (lists, not tuples)
    # the same config on the same data: a re-export to the same folder is new data
    newest = max(os.path.getmtime(p) for p in (data, test) if p and os.path.exists(p))
    same = [r for r in store.runs() if r["state"] == "done" and r["config"] == wanted
            and r["created_at"] > newest]
    if same and not a.again:  # a rerun of `make demo` reuses the finished run
        print(f"train: run #{same[0]['id']} already trained this config "
              f"({same[0]['run_dir']}); --again trains anew")
        _print_run(same[0])
        return 0
    inputs = {"run_dir": os.path.abspath(a.out)} if a.out else {}
    # the command line is the operator's own hand: the folders it names are allowed here
    roots = DataRoots.of(store, [os.path.dirname(os.path.abspath(p)) for p in
                                 (data, test, a.out and os.path.abspath(a.out)) if p])
    jid = submit(store, "train", cfg.to_dict(), roots=roots, **inputs)
    # run it here, in this process's thread, as a worker would (it shows in the app)
    job = store.claim_job(f"{socket.gethostname()}:{os.getpid()}", os.getpid(), job_id=jid)
    runner = threading.Thread(target=execute, args=(store, job, roots)) if job else None
    if runner:  # else a worker beside the app claimed it first: just watch
        runner.start()
    with tqdm(total=100, desc="train", unit="%", file=sys.stderr) as bar:
        while (runner and runner.is_alive()) or store.job(jid)["state"] in ("queued",
                                                                            "running"):
            time.sleep(1.0)
            j = store.job(jid)
            bar.n = round(100 * (j["progress"] or 0))
            bar.set_postfix_str(j["message"] or "")
            bar.refresh()
    j = store.job(jid)
    run = next((r for r in store.runs() if r["job_id"] == jid), None)
    print(f"train: job #{jid} {j['state']}: {j['message']}")
    if run:
        _print_run(run)
    return 0 if j["state"] == "done" else 1


def _print_run(run: dict) -> None:
    for name, res in ((run["summary"] or {}).get("eval") or {}).items():
        print(f"  {name:10s} " + ", ".join(f"{k} {100 * v:.2f}" for k, v in res.items()))
    print(f"  run directory: {run['run_dir']}")


def cmd_worker(a) -> int:
    from curator.jobs import run_worker
    os.nice(5)  # stage jobs run here: below the web server, so its pages stay quick
    open_store(a.db)  # migrate before the first claim
    n = run_worker(a.db, once=a.once, stale_s=a.stale, data_roots=tuple(a.data_roots))
    print(f"worker: {n} jobs run")
    return 0


def cmd_config(a) -> int:
    configs = {"synth": SynthConfig, **{n: s.config for n, s in STAGES.items()}}
    names = [a.stage] if a.stage else sorted(configs)
    cfgs = {n: override(configs[n](), a.overrides if a.stage else []) for n in names}
    if a.json:
        print(json.dumps({n: to_dict(c) for n, c in cfgs.items()}, indent=2))
        return 0
    for n, c in cfgs.items():
        presets_ = STAGES[n].presets() if n in STAGES else {}
        print(f"[{n}]" + (f"  presets: {', '.join(presets_)}" if presets_ else ""))
        print("\n".join(describe(c)))
    return 0


def cmd_report(a) -> int:
    if not a.truth and not a.sheet:
        raise ConfigError("report needs --truth (accuracy) and/or --sheet (picture)")
    truth = None
    if a.truth:
        with open(a.truth) as f:
            truth = json.load(f)
    store = open_store(a.db, read_only=True)
    if truth:
        rep = selection_report(store, truth)
        views = views_report(store, truth) if store.views() else None
        conditions = condition_funnel(store, truth) if store.views() else None
        light = light_table(store, truth) if store.views() else None
        if a.json:
            print(json.dumps({**rep, "views": views, "conditions": conditions,
                              "light": light}, indent=2))
        else:
            print(format_report(rep))
            if views:
                print(format_views_report(views))
                print(format_condition_funnel(conditions))
                print(format_light_table(light))
    if a.sheet:
        print(f"contact sheet: {selection_sheet(store, a.sheet, truth)}",
              file=sys.stderr if a.json else sys.stdout)
    return 0


HANDLERS = {"synth": cmd_synth, "serve": cmd_serve, "train": cmd_train, "worker": cmd_worker,
            "config": cmd_config, "report": cmd_report}
