"""The `train` job kind: a descriptor trained on an export, in a child process, mirrored
into the store (curves, evaluations, loss heatmaps). Not part of `run-all`; the CLI's
`amos-curator train` submits it and watches (`curator.cli.train`)."""

from __future__ import annotations

from curator.runs import run_training
from curator.stages.base import Input, Stage
from trainer.config import TrainConfig

STAGE = Stage(
    "train",
    TrainConfig,
    run_training,
    "train a descriptor on an export",
    unit="run",
    in_run_all=False,
    parallel=False,
    cli=False,
    inputs=(Input("run_dir", "path", "run directory (default: runs/job-N beside the store)"),),
    reads=lambda cfg: [
        *((f"datasets[{i}].path", d.path) for i, d in enumerate(cfg.datasets)),
        *((f"datasets[{i}].images", d.images) for i, d in enumerate(cfg.datasets) if d.images),
        *((f"test[{i}]", t) for i, t in enumerate(cfg.test)),
        *((f"matching[{i}]", m) for i, m in enumerate(cfg.matching) if m != "real"),
    ],
)
