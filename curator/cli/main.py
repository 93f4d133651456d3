"""`amos-curator`: one sub-command per stage of the registry, plus `run-all` and the tools
(`synth`, `serve`, `train`, `worker`, `config`, `report`). A thin layer over the stage
functions: it parses arguments, builds typed configs, shows progress and prints results.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from curator.cli import commands
from curator.cli.commands import open_store, progress_bar
from curator.executors.base import ClusterLost, parse_executor
from curator.executors.local import make_executor
from curator.stages.base import Stage, StageContext
from curator.stages.registry import STAGES, resolve_config, run_all
from curator.store import StoreError
from curator.workspace import Workspace
from pipeline.config import ConfigError
from pipeline.synth.archive import REAL_WORLD_KINDS, SynthConfig


def _db(p: argparse.ArgumentParser, create: bool = False) -> None:
    p.add_argument(
        "--db",
        required=True,
        help="the SQLite store" + (" (created if missing)" if create else " (must exist)"),
    )


def _workers(p: argparse.ArgumentParser, executor: bool = True) -> None:
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="parallel processes, one unit per task (default: one per core)",
    )
    if executor:
        commands.executor_option(p)


def _settings(p: argparse.ArgumentParser, stage: Stage | None = None) -> None:
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="override a setting, e.g. thresholds.min_lap_var=150 (see `amos-curator config`)",
    )
    if stage is not None and stage.presets():
        p.add_argument(
            "--preset",
            default=None,
            help="named settings: " + ", ".join(stage.presets()) + " (or a JSON file)",
        )
    elif stage is not None:
        p.add_argument("--preset", default=None, help="settings from a JSON file")


def _stage_parser(sub, st: Stage) -> None:
    p = sub.add_parser(st.name, help=st.about)
    for i in st.inputs:
        if i.kind == "flag":
            p.add_argument(f"--{i.name}", action="store_true", help=i.about)
        elif i.positional:
            p.add_argument(i.name, help=i.about)
        else:
            p.add_argument(f"--{i.name}", default=None, help=i.about)
    _db(p, st.creates_store)
    if st.parallel:
        _workers(p)
    _settings(p, st)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser: stages from the registry, then the other commands."""
    ap = argparse.ArgumentParser(prog="amos-curator", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    p = sub.add_parser("synth", help="write a synthetic AMOS-like archive with truth.json")
    p.add_argument("out")
    p.add_argument("--cameras", type=int, default=SynthConfig.cameras)
    p.add_argument("--images-per-camera", type=int, default=SynthConfig.images_per_camera)
    p.add_argument("--seed", type=int, default=SynthConfig.seed)
    p.add_argument(
        "--extra-kinds",
        default=",".join(REAL_WORLD_KINDS),
        help="comma-separated camera kinds appended after --cameras (default: "
        "overlays, one place on two cameras, what looks like sky; '' for none)",
    )
    _workers(p, executor=False)
    for st in STAGES.values():
        if st.cli:  # training has its own command (it watches the job it submits)
            _stage_parser(sub, st)
    p = sub.add_parser(
        "run-all",
        help="every pipeline stage in order ("
        + ", ".join(s.name for s in STAGES.values() if s.in_run_all)
        + "), then (with --truth/--sheet) "
        "the report",
    )
    p.add_argument("archive")
    p.add_argument("--truth", default=None)
    p.add_argument("--sheet", default=None, metavar="PNG")
    _db(p, create=True), _workers(p), _settings(p)
    commands.add_parsers(sub, _db, list(STAGES))
    return ap


def cmd_stage(a) -> int:
    """Any stage of the registry, from its parsed arguments."""
    st = STAGES[a.command]
    cfg = resolve_config(st, a.preset, a.overrides)
    given = {i.name: getattr(a, i.name) for i in st.inputs}
    inputs = st.check_inputs({k: v for k, v in given.items() if v not in (None, False)})
    spec = parse_executor(getattr(a, "executor", None), getattr(a, "workers", 1))
    store = open_store(a.db, create=st.creates_store)
    ws = Workspace(a.db)
    with make_executor(spec=spec) as ex:
        ex.check_sees(ws.cache, store.archive_roots(inputs.get("archive")))
        r = st.run(store, cfg, StageContext(ws, ex, progress_bar(st.name, st.unit), inputs))
    print(f"{st.name}: {r.line}")
    return 0


def cmd_run_all(a) -> int:
    """ingest ... register on one archive; `--set` goes to the stage that has the setting."""
    if not os.path.isdir(a.archive):
        raise ConfigError(f"no archive folder {a.archive}")
    spec = parse_executor(a.executor, a.workers)
    if a.truth:
        commands.load_truth(a.truth)  # a bad one is refused before hours of stages
    store = open_store(a.db, create=True)
    with make_executor(spec=spec) as ex:
        ex.check_sees(Workspace(a.db).cache, store.archive_roots(a.archive))
        run_all(
            store,
            a.archive,
            ex,
            lambda st: progress_bar(st.name, st.unit),
            a.overrides,
            lambda st, r: print(f"{st.name}: {r.line}", flush=True),
        )
    if a.truth or a.sheet:
        commands.cmd_report(
            argparse.Namespace(db=a.db, truth=a.truth, json=False, sheet=a.sheet, html=None)
        )
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of `amos-curator` / `python -m curator`; returns the exit status."""
    a = build_parser().parse_args(argv)
    handler = (
        cmd_stage
        if a.command in STAGES and STAGES[a.command].cli
        else cmd_run_all
        if a.command == "run-all"
        else commands.HANDLERS[a.command]
    )
    try:
        return handler(a)
    except (
        FileNotFoundError,
        FileExistsError,
        ConfigError,
        StoreError,
        json.JSONDecodeError,
    ) as exc:
        print(f"amos-curator {a.command}: error: {exc}", file=sys.stderr)
        return 2
    except ClusterLost as exc:  # what arrived is stored; the rerun resumes
        print(f"amos-curator {a.command}: stopped: {exc}", file=sys.stderr)
        return 1
