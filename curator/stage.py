"""The loop every per-unit stage shares: skip units already done with the same settings,
map the pure task over the rest on the executor, save each result as it arrives, and leave
a `stage_runs` record."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Iterable

from curator.config import fingerprint, to_dict
from curator.executor import Executor, SerialExecutor
from curator.store import Store, now

Progress = Callable[[Iterable, int], Iterable]


@dataclass(frozen=True)
class StageResult:
    """What one run of a stage did."""

    n_units: int     # cameras or views considered
    n_computed: int  # of those, (re)computed now
    summary: dict


def run_units(store: Store, stage: str, code_version: int, cfg: Any,
              units: list[tuple[str, str, tuple]], task: Callable,
              save: Callable[[str, Any, str], None], executor: Executor | None,
              progress: Progress, summarize: Callable[[], dict]) -> StageResult:
    """`units`: (key, input tag, task arguments); a unit is redone unless it was done with
    the same settings and the same input tag (e.g. its image count). `task(*args)` runs in a
    worker and returns a result that `save(key, result, version)` writes in one transaction.
    `code_version` is bumped when a stage's code changes its results."""
    started, base = now(), f"v{code_version}-{fingerprint(cfg)}"
    todo = [(key, f"{base}/{tag}", args) for key, tag, args in units
            if store.stage_version(stage, key) != f"{base}/{tag}"]
    results = (executor or SerialExecutor()).map(_call, [(task, args) for _, _, args in todo])
    for (key, version, _), result in zip(todo, progress(results, len(todo))):
        save(key, result, version)
    summary = summarize()
    store.record_stage_run(stage, to_dict(cfg), started,
                           {"units": len(units), "computed": len(todo), **summary})
    return StageResult(len(units), len(todo), summary)


def _call(job):
    task, args = job
    return task(*args)
