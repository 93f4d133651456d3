"""What every stage is made of: its declaration (`Stage`), what it runs with
(`StageContext`: store workspace, executor, progress, cancel, inputs), what it returns
(`StageResult`), and the per-unit loop most stages share (`run_units`).

The CLI, `run-all`, the job queue and the app's Jobs tab all read the declarations in the
registry (`curator.stages.STAGES`); none of them knows a stage by name.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from curator.executors.base import Executor
from curator.executors.local import SerialExecutor
from curator.store import Store, now
from curator.workspace import Workspace
from pipeline.config import ConfigError, fingerprint, presets_in, to_dict

Progress = Callable[[Iterable, int], Iterable]
PRESETS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "presets")


class Cancelled(Exception):
    """Raised inside a stage (between units) once cancelling was requested."""


@dataclass(frozen=True)
class Input:
    """A value a stage needs beside its config (a folder, a flag)."""

    name: str
    kind: str  # "dir" (an existing folder), "path" (a folder to write), "flag"
    about: str
    required: bool = False
    positional: bool = False  # on the command line: `ingest ARCHIVE`, not `--archive`

    def check(self, value: Any) -> Any:
        """The value as the stage gets it, or a ConfigError naming the input."""
        if self.kind == "flag":
            if not isinstance(value, bool):
                raise ConfigError(f"{self.name} must be true or false, got {value!r}")
            return value
        if not isinstance(value, str) or not value.strip():
            raise ConfigError(f"{self.name} must be a folder path, got {value!r}")
        if self.kind == "dir" and not os.path.isdir(value):
            raise ConfigError(f"{self.name} folder not found: {value}")
        return value


@dataclass(frozen=True)
class StageResult:
    """What one run of a stage did."""

    n_units: int  # cameras, views or files considered
    n_computed: int  # of those, (re)computed now
    summary: dict  # stage-specific counts, as stored with the run
    line: str = ""  # the one-line report the CLI prints

    def record(self) -> dict:
        """The result as a job stores it."""
        return {"units": self.n_units, "computed": self.n_computed, **self.summary}


@dataclass
class StageContext:
    """What a stage runs with."""

    workspace: Workspace
    executor: Executor = field(default_factory=SerialExecutor)
    progress: Progress = lambda it, n: it
    inputs: dict = field(default_factory=dict)
    cancelled: Callable[[], bool] = lambda: False
    report: Callable[[float, str | None], None] = lambda fraction, message: None  # progress
    #   of work that is not a loop over units (a training run)

    def check_cancel(self) -> None:
        """Raise `Cancelled` when the stage was asked to stop."""
        if self.cancelled():
            raise Cancelled()


@dataclass(frozen=True)
class Stage:
    """One stage, declared once: the CLI verb, the job kind and the Jobs-tab form."""

    name: str  # the CLI verb and the job kind
    config: type  # a frozen dataclass of the `pipeline.config` dialect
    run: Callable[[Store, Any, StageContext], StageResult]
    about: str
    unit: str = "camera"
    inputs: tuple[Input, ...] = ()
    in_run_all: bool = True  # part of `run-all` (export and training are not)
    parallel: bool = True  # maps its units over an executor (`--workers`)
    cli: bool = True  # a CLI verb of its own (training has `amos-curator train`)
    reads: Callable[[Any], list[tuple[str, str]]] = lambda cfg: []  # (setting, file) pairs
    #   its config makes it read, checked against the allowed folders for jobs
    creates_store: bool = False  # may run on a store that does not exist yet

    def presets(self) -> dict[str, str]:
        """Named configs of this stage: `curator/stages/presets/<stage>-<name>.json`."""
        prefix = f"{self.name}-"
        return {
            name[len(prefix) :]: path
            for name, path in presets_in(PRESETS).items()
            if name.startswith(prefix)
        }

    def check_inputs(self, inputs: dict) -> dict:
        """The inputs checked against the declaration: unknown, missing or bad ones are a
        ConfigError naming them."""
        known = {i.name: i for i in self.inputs}
        unknown = sorted(set(inputs) - set(known))
        if unknown:
            raise ConfigError(
                f"{self.name} takes no input(s) {', '.join(unknown)}"
                + (f"; it takes {', '.join(known)}" if known else "")
            )
        missing = [i.name for i in self.inputs if i.required and i.name not in inputs]
        if missing:
            raise ConfigError(f"{self.name} needs {', '.join(missing)}")
        return {k: known[k].check(v) for k, v in inputs.items()}


def run_units(
    store: Store,
    stage: Stage,
    code_version: int,
    cfg: Any,
    units: list[tuple[str, str, tuple]],
    task: Callable,
    save: Callable[[str, Any, str], None],
    ctx: StageContext,
    summarize: Callable[[], dict],
) -> StageResult:
    """`units`: (key, input tag, task arguments); a unit is redone unless it was done with
    the same settings and the same input tag (e.g. its image count). `task(*args)` runs in a
    worker and returns a result that `save(key, result, version)` writes in one transaction.
    `code_version` is bumped when a stage's code changes its results."""
    started, base = now(), f"v{code_version}-{fingerprint(cfg)}"
    todo = [
        (key, f"{base}/{tag}", args)
        for key, tag, args in units
        if store.stage_version(stage.name, key) != f"{base}/{tag}"
    ]
    results = ctx.executor.map(_call, [(task, args) for _, _, args in todo])
    for (key, version, _), result in zip(todo, ctx.progress(results, len(todo))):
        save(key, result, version)
        ctx.check_cancel()
    summary = summarize()
    store.record_stage_run(
        stage.name, to_dict(cfg), started, {"units": len(units), "computed": len(todo), **summary}
    )
    details = ", ".join(f"{k} {v}" for k, v in summary.items())
    return StageResult(
        len(units),
        len(todo),
        summary,
        f"{len(units)} {stage.unit}s, {len(todo)} computed now; {details}",
    )


def _call(job):
    task, args = job
    return task(*args)
