"""`amos-curator`: one sub-command per stage, plus `run-all`. A thin layer over the stage
functions: it parses arguments, builds typed configs, shows progress and prints results.
"""
from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time

from tqdm import tqdm

from curator.appearance_stage import ClusterConfig, run_cluster
from curator.camera_selection import rethreshold, run_filter
from curator.register_stage import RegisterConfig, run_register
from curator.views_stage import ViewsConfig, run_views
from curator.config import ConfigError, apply_overrides, describe, to_dict
from curator.executor import make_executor
from curator.export import ExportConfig
from curator.ingest import IngestConfig, run_ingest
from curator.report import (format_report, format_views_report, selection_report,
                            selection_sheet, views_report)
from curator.store import Store
from pipeline.filters import FilterConfig
from pipeline.synth import SynthConfig, generate_archive

# Stages that run over the store with nothing but a config: name -> (config, runner, unit, help)
STORE_STAGES = {
    "cluster": (ClusterConfig, run_cluster, "camera",
                "appearance clustering (global descriptor + K-means) of kept cameras"),
    "views": (ViewsConfig, run_views, "camera",
              "viewpoint clustering (SIFT + MAGSAC, greedy) of each camera's representatives"),
    "register": (RegisterConfig, run_register, "view",
                 "precise registration (ECC) of every kept view, and its mask"),
}
CONFIGS = {"synth": SynthConfig, "ingest": IngestConfig, "filter": FilterConfig,
           "export": ExportConfig,
           **{name: spec[0] for name, spec in STORE_STAGES.items()}}


def _bar(desc: str, unit: str = "camera"):
    return lambda it, n: tqdm(it, total=n, desc=desc, unit=unit, file=sys.stderr,
                              disable=None if n > 1 else True)


def _workers(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workers", type=int, default=None,
                   help="parallel processes, one camera per task (default: one per core)")


def _db(p: argparse.ArgumentParser) -> None:
    p.add_argument("--db", required=True, help="the SQLite store (created if missing)")


def _settings(p: argparse.ArgumentParser) -> None:
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="NAME=VALUE",
                   help="override a setting, e.g. thresholds.min_lap_var=150 "
                        "(see `amos-curator config`)")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="amos-curator", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("synth", help="write a synthetic AMOS-like archive with truth.json")
    p.add_argument("out")
    p.add_argument("--cameras", type=int, default=SynthConfig.cameras)
    p.add_argument("--images-per-camera", type=int, default=SynthConfig.images_per_camera)
    p.add_argument("--seed", type=int, default=SynthConfig.seed)
    _workers(p)

    p = sub.add_parser("ingest", help="record the cameras and image files of an archive")
    p.add_argument("archive")
    _db(p), _workers(p), _settings(p)

    p = sub.add_parser("filter", help="automatic filters f1..f5 and camera selection")
    p.add_argument("--rethreshold", action="store_true",
                   help="only re-apply thresholds to stored statistics (no decoding)")
    _db(p), _workers(p), _settings(p)

    for name, (_, _, _, text) in STORE_STAGES.items():
        p = sub.add_parser(name, help=text)
        _db(p), _workers(p), _settings(p)

    p = sub.add_parser("export", help="AMOS Patches files, AMOS Views folders and manifest")
    _db(p)
    p.add_argument("--out", required=True, help="export folder (refused if it exists)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing export")
    _settings(p)

    p = sub.add_parser("serve", help="the review web app on the store")
    _db(p)
    p.add_argument("--host", default="127.0.0.1",
                   help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=7860)
    p.add_argument("--auth", default=None, metavar="USER:PASSWORD",
                   help="require a login (or give a file holding USER:PASSWORD with @FILE)")
    p.add_argument("--export", default=None, help="export folder the app may also serve")
    p.add_argument("--no-worker", action="store_true",
                   help="do not start a job worker beside the app (run `worker` yourself)")

    p = sub.add_parser("train", help="train a descriptor on an export, as a job of the store "
                       "(mirrored into the app: curves, evaluations, loss heatmaps)")
    _db(p)
    p.add_argument("--config", default="demo-cpu",
                   help="trainer preset (demo-cpu, thesis-sgd, final-onecycle) or JSON file")
    p.add_argument("--data", default=None,
                   help="train_patches.pt to use (default: the newest export's)")
    p.add_argument("--out", default=None, help="run directory (default <store dir>/runs/job-N)")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="KEY=VALUE", help="override a training setting (JSON value)")
    p.add_argument("--again", action="store_true",
                   help="train even if a finished run has exactly this config")

    p = sub.add_parser("worker", help="run queued jobs (stages, exports, training)")
    _db(p)
    p.add_argument("--once", action="store_true", help="exit when the queue is empty")
    p.add_argument("--stale", type=float, default=30.0,
                   help="seconds without a heartbeat after which a running job is orphaned")

    p = sub.add_parser("config", help="print the settings of a stage with their defaults")
    p.add_argument("stage", nargs="?", choices=sorted(CONFIGS), default=None)
    p.add_argument("--json", action="store_true")
    _settings(p)

    p = sub.add_parser("report", help="accuracy against a synthetic archive's truth.json")
    p.add_argument("--truth", default=None, help="truth.json of a synthetic archive")
    p.add_argument("--json", action="store_true")
    p.add_argument("--sheet", default=None, metavar="PNG",
                   help="also draw every camera with its verdict into this PNG")
    _db(p)

    p = sub.add_parser("run-all", help="every stage in order, then (with --truth/--sheet) "
                                       "the report")
    p.add_argument("archive")
    p.add_argument("--truth", default=None)
    p.add_argument("--sheet", default=None, metavar="PNG")
    _db(p), _workers(p), _settings(p)
    return ap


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


def cmd_ingest(a) -> int:
    cfg = apply_overrides(IngestConfig(), a.overrides)
    with make_executor(a.workers) as ex:
        r = run_ingest(Store(a.db), a.archive, cfg, ex, _bar("ingest"))
    print(f"ingest: {r.n_cameras} cameras, {r.n_new} new or changed files "
          f"({r.n_errors} unreadable, {r.n_ignored} other files ignored)")
    return 0


def _filter_config(overrides) -> FilterConfig:
    return apply_overrides(FilterConfig(), overrides)


def cmd_filter(a) -> int:
    cfg, store = _filter_config(a.overrides), Store(a.db)
    if a.rethreshold:
        r = rethreshold(store, cfg)
    else:
        with make_executor(a.workers) as ex:
            r = run_filter(store, cfg, ex, _bar("filter"))
    print(f"filter: {r.n_cameras} cameras, {r.n_computed} measured now; "
          f"kept {r.n_kept}, rejected {r.n_rejected}")
    return 0


def cmd_store_stage(a) -> int:
    cls, runner, unit, _ = STORE_STAGES[a.command]
    cfg = apply_overrides(cls(), a.overrides)
    with make_executor(a.workers) as ex:
        r = runner(Store(a.db), cfg, ex, _bar(a.command, unit))
    details = ", ".join(f"{k} {v}" for k, v in r.summary.items())
    print(f"{a.command}: {r.n_units} {unit}s, {r.n_computed} computed now; {details}")
    return 0


def cmd_export(a) -> int:
    from curator.export import ExportError, run_export
    cfg = apply_overrides(ExportConfig(), a.overrides)
    try:
        r = run_export(Store(a.db), a.out, cfg, a.overwrite, _bar("export", "view"))
    except ExportError as exc:
        raise ConfigError(str(exc)) from None
    c = r.counts
    print(f"export: {c['train_sets']} train sets from {c['train_views']} views, "
          f"{c['test_sets']} test sets from {c['test_views']} views -> {r.path}\n  {r.note}")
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
    if a.host not in ("127.0.0.1", "localhost") and not auth:
        print("warning: serving on a network address without --auth", file=sys.stderr)
    worker = None
    if not a.no_worker:  # its own process: jobs never run inside (or fork) the web server
        worker = subprocess.Popen([sys.executable, "-m", "curator", "worker", "--db", a.db])
    _, url = serve(open_services(a.db, a.export), a.host, a.port, auth, block=False)
    print(f"AMOS Curator is running at {url} (Ctrl-C to stop)", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        return 0
    finally:
        if worker is not None:
            worker.terminate()


def cmd_train(a) -> int:
    import threading
    from curator.jobs import execute, submit
    from curator.runs import train_files
    from trainer.config import TrainConfig, TrainConfigError
    store = Store(a.db)
    data = a.data or next(iter(train_files(store)), None)
    if not data:
        raise ConfigError("no export to train on: run `amos-curator export` first or --data")
    test = os.path.join(os.path.dirname(data), "test_patches.pt")
    tests = [test] if os.path.exists(test) else []
    try:
        cfg = TrainConfig.load(a.config, [f"datasets={json.dumps([data])}",
                                          f"test={json.dumps(tests)}", *a.overrides])
    except TrainConfigError as exc:
        raise ConfigError(str(exc)) from None
    wanted = json.loads(cfg.to_json())  # as the run directory stores it (lists, not tuples)
    same = [r for r in store.runs() if r["state"] == "done" and r["config"] == wanted]
    if same and not a.again:  # a rerun of `make demo` reuses the finished run
        print(f"train: run #{same[0]['id']} already trained this config "
              f"({same[0]['run_dir']}); --again trains anew")
        _print_run(same[0])
        return 0
    inputs = {"run_dir": os.path.abspath(a.out)} if a.out else {}
    jid = submit(store, "train", cfg.to_dict(), **inputs)
    # run it here, in this process's thread, as a worker would (it shows in the app)
    job = store.claim_job(f"{socket.gethostname()}:{os.getpid()}", os.getpid(), job_id=jid)
    runner = threading.Thread(target=execute, args=(store, job)) if job else None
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
    Store(a.db)  # migrate before the first claim
    n = run_worker(a.db, once=a.once, stale_s=a.stale)
    print(f"worker: {n} jobs run")
    return 0


def cmd_config(a) -> int:
    stages = [a.stage] if a.stage else sorted(CONFIGS)
    cfgs = {s: apply_overrides(CONFIGS[s](), a.overrides if a.stage else []) for s in stages}
    if a.json:
        print(json.dumps({s: to_dict(c) for s, c in cfgs.items()}, indent=2))
        return 0
    for s, c in cfgs.items():
        print(f"[{s}]")
        print("\n".join(describe(c)))
    return 0


def cmd_report(a) -> int:
    if not a.truth and not a.sheet:
        raise ConfigError("report needs --truth (accuracy) and/or --sheet (picture)")
    truth = None
    if a.truth:
        with open(a.truth) as f:
            truth = json.load(f)
    store = Store(a.db)
    if truth:
        rep = selection_report(store, truth)
        views = views_report(store, truth) if store.views() else None
        if a.json:
            print(json.dumps({**rep, "views": views}, indent=2))
        else:
            print(format_report(rep))
            if views:
                print(format_views_report(views))
    if a.sheet:
        print(f"contact sheet: {selection_sheet(store, a.sheet, truth)}",
              file=sys.stderr if a.json else sys.stdout)
    return 0


def cmd_run_all(a) -> int:
    # --set name=value applies to the stage whose config has that name (filter, views, ...)
    def own(stage):
        names = set(CONFIGS[stage].__dataclass_fields__)
        return [o for o in a.overrides if o.split("=", 1)[0].split(".")[0] in names]

    stray = [o for o in a.overrides if not any(o in own(s) for s in ("ingest", "filter",
                                                                       *STORE_STAGES))]
    if stray:
        raise ConfigError(f"no stage has the setting(s) {', '.join(stray)}; "
                          "see `amos-curator config`")

    cmd_ingest(argparse.Namespace(**{**vars(a), "overrides": own("ingest")}))
    cmd_filter(argparse.Namespace(**{**vars(a), "rethreshold": False, "overrides": own("filter")}))
    for stage in STORE_STAGES:
        cmd_store_stage(argparse.Namespace(**{**vars(a), "command": stage,
                                              "overrides": own(stage)}))
    if a.truth or a.sheet:
        cmd_report(argparse.Namespace(db=a.db, truth=a.truth, json=False, sheet=a.sheet))
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of `amos-curator` / `python -m curator`; returns the exit status."""
    a = build_parser().parse_args(argv)
    handlers = {"synth": cmd_synth, "ingest": cmd_ingest, "filter": cmd_filter,
                "serve": cmd_serve, "export": cmd_export, "worker": cmd_worker,
                "train": cmd_train,
                "config": cmd_config, "report": cmd_report, "run-all": cmd_run_all}
    handler = handlers.get(a.command, cmd_store_stage)
    try:
        return handler(a)
    except (FileNotFoundError, FileExistsError, ConfigError, json.JSONDecodeError) as exc:
        print(f"amos-curator {a.command}: error: {exc}", file=sys.stderr)
        return 2
