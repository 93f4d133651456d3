"""The commands of `amos-curator` that are not stages: `synth`, `serve`, `train`,
`worker`, `config` and `report` (parsers and handlers), and what every command shares."""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time

from tqdm import tqdm

from curator.executors.base import parse_executor
from curator.executors.local import make_executor
from curator.report.accuracy import accuracy, format_accuracy
from curator.report.summary import format_summary, summary, write_html
from curator.report.truth import selection_sheet
from curator.stages.registry import STAGES
from curator.store import Store
from pipeline.config import ConfigError, describe, override, read_json, to_dict
from pipeline.synth.archive import SynthConfig, camera_specs, generate_archive
from trainer.config import presets


def progress_bar(desc: str, unit: str = "camera"):
    """A tqdm progress hook for stages (hidden for a single unit)."""
    return lambda it, n: tqdm(
        it, total=n, desc=desc, unit=unit, file=sys.stderr, disable=None if n > 1 else True
    )


def open_store(path: str, create: bool = False, read_only: bool = False) -> Store:
    """The store at `path`; only commands that create stores may start a new one, so a
    mistyped --db is an error instead of a new empty store. `read_only` never writes (no
    journal switch, no migration): it works on stores nobody may change."""
    if not create and not os.path.exists(path):
        raise ConfigError(
            f"no store at {path} (run `amos-curator ingest` or `run-all` first, or check --db)"
        )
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


def executor_option(p: argparse.ArgumentParser, jobs: bool = False) -> None:
    """`--executor SPEC` (stages, run-all, the job worker and the app's worker)."""
    p.add_argument(
        "--executor",
        default=None,
        metavar="SPEC",
        help="where " + ("jobs' units run by default" if jobs else "units run") + ": local[:N] "
        "(default), dask://HOST:PORT (a Dask scheduler; the archive and the store's "
        "cache on storage every worker mounts) or dask-local:N (a Dask cluster on "
        "this machine)" + ("; jobs asking for 'cluster' use a dask:// one" if jobs else ""),
    )


def _roots(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--data-root",
        dest="data_roots",
        action="append",
        default=[],
        metavar="DIR",
        help="also allow jobs to read and write in DIR (repeatable; "
        "the archives ingested from the command line are always allowed)",
    )


def add_parsers(sub, db, stage_names: list[str]) -> None:
    """The sub-commands of this module (`db(parser)` adds the --db option)."""
    p = sub.add_parser(
        "real-pairs",
        help="write the real-photograph pairs file that "
        "`python -m trainer evaluate --real FILE` scores (scikit-image's "
        "bundled photographs, relit and warped, and a real stereo pair)",
    )
    p.add_argument("out", help="the patch file to write (e.g. demo/real_pairs.pt)")
    p.add_argument("--seed", type=int, default=0)

    _serve_parser(sub, db)
    _other_parsers(sub, db, stage_names)


def _serve_parser(sub, db) -> None:
    p = sub.add_parser("serve", help="the review web app on the store")
    db(p)
    p.add_argument(
        "--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)"
    )
    p.add_argument("--port", type=int, default=7860)
    p.add_argument(
        "--auth",
        default=None,
        metavar="USER:PASSWORD",
        help="require a login (or give a file holding USER:PASSWORD with @FILE)",
    )
    p.add_argument("--export", default=None, help="export folder the app may also serve")
    p.add_argument(
        "--no-worker",
        action="store_true",
        help="do not start a job worker beside the app (run `worker` yourself)",
    )
    executor_option(p, jobs=True)
    p.add_argument(
        "--allowed-host",
        dest="allowed_hosts",
        action="append",
        default=[],
        metavar="NAME",
        help="a host name the app answers to besides the bound "
        "address and localhost (e.g. the public name behind a reverse proxy)",
    )
    p.add_argument(
        "--lease",
        type=_lease_seconds,
        default=0.0,
        metavar="SECONDS",
        help="hand each reviewer views no other reviewer holds, for this long "
        "(e.g. 120; 0: off, everyone walks the same queue)",
    )
    p.add_argument(
        "--read-only",
        action="store_true",
        help="open the store read-only: browse and inspect, decide nothing",
    )
    p.add_argument(
        "--truth",
        default=None,
        metavar="TRUTH_JSON",
        help="a synthetic archive's truth.json: the Overview shows the "
        "per-condition funnel (night, dusk, fog ...) as `report --truth` does",
    )
    _roots(p)


def _other_parsers(sub, db, stage_names: list[str]) -> None:
    p = sub.add_parser(
        "train",
        help="train a descriptor on an export, as a job of the store "
        "(mirrored into the app: curves, evaluations, loss heatmaps)",
    )
    db(p)
    p.add_argument(
        "--config",
        default="demo-cpu",
        help="trainer preset (" + ", ".join(presets()) + ") or JSON file",
    )
    p.add_argument(
        "--data", default=None, help="train_patches.pt to use (default: the newest export's)"
    )
    p.add_argument("--out", default=None, help="run directory (default <store dir>/runs/job-N)")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a training setting",
    )
    p.add_argument(
        "--again", action="store_true", help="train even if a finished run has exactly this config"
    )
    p.add_argument(
        "--queue",
        action="store_true",
        help="only queue the job (a worker runs it: `serve` starts one) and return",
    )

    p = sub.add_parser("worker", help="run queued jobs (stages, exports, training)")
    db(p)
    p.add_argument("--once", action="store_true", help="exit when the queue is empty")
    p.add_argument(
        "--stale",
        type=float,
        default=30.0,
        help="seconds without a heartbeat after which a running job is orphaned",
    )
    executor_option(p, jobs=True)
    _roots(p)

    p = sub.add_parser("config", help="print the settings of a stage with their defaults")
    p.add_argument("stage", nargs="?", choices=sorted(["synth", *stage_names]), default=None)
    p.add_argument("--json", action="store_true")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="NAME=VALUE")

    p = sub.add_parser(
        "report",
        help="what the store holds (funnel, reasons, registration "
        "quality, review, exports, runs); with --truth, accuracy too",
    )
    p.add_argument(
        "--truth",
        default=None,
        help="truth.json of a synthetic archive: adds "
        "camera selection, view purity and registration error against it",
    )
    p.add_argument("--json", action="store_true")
    p.add_argument(
        "--html",
        default=None,
        metavar="FILE",
        help="also write the report with its distributions as one HTML page",
    )
    p.add_argument(
        "--sheet",
        default=None,
        metavar="PNG",
        help="also draw every camera with its verdict into this PNG",
    )
    db(p)


def cmd_synth(a) -> int:
    extra = tuple(k.strip() for k in a.extra_kinds.split(",") if k.strip())
    cfg = SynthConfig(
        cameras=a.cameras, images_per_camera=a.images_per_camera, seed=a.seed, extra_kinds=extra
    )
    camera_specs(cfg)  # unknown kinds, a partner without a static camera: before any file
    t0, stats = time.perf_counter(), {}
    with make_executor(a.workers) as ex:
        truth = generate_archive(
            a.out,
            cfg,
            ex.map,
            lambda it: tqdm(
                it, total=cfg.cameras + len(extra), desc="synth", unit="camera", file=sys.stderr
            ),
            stats,
        )
    n = sum(len(c["images"]) for c in truth["cameras"].values())
    print(
        f"synth: {len(truth['cameras'])} cameras, {n} images in {a.out} "
        f"({time.perf_counter() - t0:.1f} s; rendering "
        f"{1000 * stats['render_s'] / max(stats['frames'], 1):.1f} ms per frame); "
        f"ground truth in {os.path.join(a.out, 'truth.json')}"
    )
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


def load_truth(path: str) -> dict:
    """A truth.json, or a clear error (the operator's own file, named on the command line)."""
    # a truth.json holds every image of the archive: 1 GB is a billion-image archive's
    truth = read_json(path, 1 << 30, "truth file", " (not a synthetic archive's truth.json)")
    if not isinstance(truth.get("cameras"), dict):
        raise ConfigError(f"{path} is not a synthetic archive's truth.json (no 'cameras')")
    return truth


def cmd_real_pairs(a) -> int:
    from pipeline.real_pairs import write_real_pairs

    t0 = time.perf_counter()
    pairs = write_real_pairs(a.out, a.seed)
    print(
        f"real-pairs: {len(pairs)} pairs, {sum(len(p.sets) for p in pairs)} patch sets -> "
        f"{a.out} ({time.perf_counter() - t0:.1f} s)"
    )
    return 0


def cmd_serve(a) -> int:
    from curator.app import serve  # gradio only when serving
    from curator.app.services import open_services

    auth = parse_auth(a.auth)
    parse_executor(a.executor)  # the worker's: refused here, not in a dead subprocess
    if a.host not in ("127.0.0.1", "localhost", "::1") and not auth:
        print("warning: serving on a network address without --auth", file=sys.stderr)
    read_only = (
        a.read_only
        or not os.access(a.db, os.W_OK)
        or not os.access(os.path.dirname(os.path.abspath(a.db)), os.W_OK)
    )
    open_store(a.db, read_only=read_only)
    # SIGTERM and SIGHUP (a service manager, a closed terminal) stop it as Ctrl-C does, so
    # the worker beside it is stopped too instead of left running
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _interrupt)
    worker = None
    try:
        if not a.no_worker and not read_only:  # its own process: jobs never run in the server
            roots = [arg for d in a.data_roots for arg in ("--data-root", d)]
            on = ["--executor", a.executor] if a.executor else []
            worker = subprocess.Popen(
                [sys.executable, "-m", "curator", "worker", "--db", a.db, *roots, *on]
            )
        sv = open_services(a.db, a.export, a.data_roots, read_only)
        sv.lease_s = a.lease
        sv.truth = load_truth(a.truth) if a.truth else None
        _, url = serve(sv, a.host, a.port, auth, block=False, allowed_hosts=a.allowed_hosts)
        print(
            f"AMOS Curator is running at {url}"
            + (" (read-only)" if read_only else "")
            + " (Ctrl-C to stop)",
            flush=True,
        )
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        return 0
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):  # a second one waits
            signal.signal(sig, signal.SIG_IGN)
        if worker is not None:
            worker.terminate()  # the worker requeues or fails its running job (orphan rule)
            try:
                worker.wait(timeout=30)
            except subprocess.TimeoutExpired:
                worker.kill()


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def cmd_train(a) -> int:
    from curator.cli.train import cmd_train as train  # torch only when training

    return train(a, open_store(a.db))


def cmd_worker(a) -> int:
    from curator.jobs import run_worker

    parse_executor(a.executor)  # a bad spec is refused before the store is touched
    os.nice(5)  # stage jobs run here: below the web server, so its pages stay quick
    open_store(a.db)  # migrate before the first claim
    n = run_worker(
        a.db, once=a.once, stale_s=a.stale, data_roots=tuple(a.data_roots), executor=a.executor
    )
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
    truth = load_truth(a.truth) if a.truth else None
    store = open_store(a.db, read_only=True)
    out = {"summary": summary(store)}
    if a.html:
        write_html(store, out["summary"], a.html)
    if truth:
        out["accuracy"] = accuracy(store, truth)
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        print(format_summary(out["summary"]))
        if truth:
            print("\naccuracy against " + a.truth)
            print(format_accuracy(out["accuracy"]))
    if a.html:
        print(f"html report: {a.html}", file=sys.stderr if a.json else sys.stdout)
    if a.sheet:
        print(
            f"contact sheet: {selection_sheet(store, a.sheet, truth)}",
            file=sys.stderr if a.json else sys.stdout,
        )
    return 0


HANDLERS = {
    "synth": cmd_synth,
    "real-pairs": cmd_real_pairs,
    "serve": cmd_serve,
    "train": cmd_train,
    "worker": cmd_worker,
    "config": cmd_config,
    "report": cmd_report,
}
