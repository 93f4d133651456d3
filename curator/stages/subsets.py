"""The `subsets` job kind: "which views should I train on?" asked of an export. The recipe
is trained on nested subsets of the export's train views, once per seed, each run in a
child process mirrored into the store as a `train` job's is (its curves and matching table
in the Train tab), then scored together: `study.md`, `study.json` and `study.png` in the
job's folder (`trainer.subsets` says how the views are chosen). Not part of `run-all`;
`amos-curator subsets --db DB --preset trainer/presets/demo-cpu.json --set export=DIR` runs
it here, `python -m trainer subsets` without a store."""

from __future__ import annotations

import os
import sys
import time

from curator.runs import train_in_child
from curator.stages.base import Input, Stage, StageContext, StageResult
from curator.store import Store
from trainer.rundir import RunDir
from trainer.subsets import StudyConfig, plan, run_study


def run_subsets(store: Store, cfg: StudyConfig, ctx: StageContext) -> StageResult:
    """The study job: every run of the plan in turn, then the study beside them."""
    job_id = ctx.inputs.get("job_id")
    out = ctx.inputs.get("run_dir") or (
        ctx.workspace.run_dir(job_id)
        if job_id is not None
        else os.path.join(ctx.workspace.runs, time.strftime("study-%Y%m%d-%H%M%S"))
    )
    plan(cfg)  # a wrong export or rule fails now, before any training

    def train_one(run_cfg, run, k, n):
        ctx.check_cancel()
        label = f"run {k + 1} of {n} ({run.rsplit('/', 1)[-1]}): "
        train_in_child(store, RunDir(run), run_cfg, ctx, job_id, (k / n, (k + 1) / n), label)

    def say(line):  # which run starts: the CLI's terminal, or the worker's log
        print(f"subsets: {line}", file=sys.stderr, flush=True)

    study = run_study(cfg, out, train_one, say=say)
    runs = sum(len(s["runs"]) for s in study["subsets"])
    summary = {"study_dir": out, "subsets": len(study["subsets"]), "runs": runs}
    return StageResult(runs, runs, summary, f"{len(study['subsets'])} subsets in {out}")


STAGE = Stage(
    "subsets",
    StudyConfig,
    run_subsets,
    "which views to train on: nested subsets of an export, scored on image matching",
    unit="run",
    in_run_all=False,
    parallel=False,
    inputs=(
        Input(
            "run_dir",
            "path",
            "the study's folder (default: runs/job-N beside the store, runs/study-TIME from "
            "the CLI)",
        ),
    ),
    reads=lambda cfg: [
        ("export", cfg.export),
        *((f"test[{i}]", t) for i, t in enumerate(cfg.test)),
        *((f"matching[{i}]", m) for i, m in enumerate(cfg.matching) if m != "real"),
    ],
)
