"""The stage registry: the stages in pipeline order, listed once. The CLI, `run-all`, the
job kinds and the Jobs tab read `STAGES`; adding a stage is writing its module (one
`STAGE = Stage(...)`) and naming it in `ORDER` here.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from curator.executors.base import Executor
from curator.executors.local import SerialExecutor
from curator.stages import (
    cluster,
    embed,
    export,
    filter,
    ingest,
    places,
    register,
    subsets,
    train,
    views,
)
from curator.stages.base import Stage, StageContext, StageResult
from curator.store import Store
from curator.workspace import Workspace
from pipeline.config import ConfigError, load, override

# pipeline order: each stage reads what the ones before it wrote
ORDER: tuple[Stage, ...] = (
    ingest.STAGE,
    filter.STAGE,
    cluster.STAGE,
    embed.STAGE,
    views.STAGE,
    register.STAGE,
    places.STAGE,
    export.STAGE,
    train.STAGE,
    subsets.STAGE,
)
STAGES: dict[str, Stage] = {s.name: s for s in ORDER}


def stage(name: str) -> Stage:
    """The stage called `name`, or a ConfigError listing the stages."""
    if name not in STAGES:
        raise ConfigError(f"unknown stage {name!r}; one of {', '.join(STAGES)}")
    return STAGES[name]


def resolve_config(st: Stage, preset: str | None = None, overrides: Sequence[str] = ()):
    """A stage's config: its defaults, or a preset / JSON file, then `--set` overrides."""
    return load(st.config, preset, st.presets(), overrides)


def split_overrides(stages: Sequence[Stage], overrides: Sequence[str]) -> dict[str, list[str]]:
    """`run-all`'s `--set name=value`: each goes to every stage whose config has the setting's
    first name (filter, views, ...); one that no stage has is a ConfigError."""
    own = {
        s.name: [
            o
            for o in overrides
            if o.split("=", 1)[0].split(".")[0] in s.config.__dataclass_fields__
        ]
        for s in stages
    }
    stray = [o for o in overrides if not any(o in v for v in own.values())]
    if stray:
        raise ConfigError(
            f"no stage has the setting(s) {', '.join(stray)}; see `amos-curator config`"
        )
    return own


def run_all(
    store: Store,
    archive: str,
    executor: Executor,
    progress_for: Callable[[Stage], Callable],
    overrides: Sequence[str] = (),
    on_result: Callable[[Stage, StageResult], None] = lambda s, r: None,
) -> list[StageResult]:
    """Every `in_run_all` stage in order on `archive` (ingest ... register)."""
    stages = [s for s in STAGES.values() if s.in_run_all]
    own = split_overrides(stages, overrides)
    configs = {s.name: override(s.config(), own[s.name]) for s in stages}  # all checked first
    ws, results = Workspace(store.path), []
    for s in stages:
        inputs = s.check_inputs(
            {"archive": archive} if any(i.name == "archive" for i in s.inputs) else {}
        )
        ctx = StageContext(ws, executor, progress_for(s), inputs)
        results.append(s.run(store, configs[s.name], ctx))
        on_result(s, results[-1])
    return results


def run_stage(
    store: Store,
    name: str,
    config=None,
    executor: Executor | None = None,
    progress: Callable | None = None,
    **inputs,
) -> StageResult:
    """Run one stage as a library call: `run_stage(store, "ingest", archive="arch/")`.
    `config` is the stage's config (default: its defaults); inputs are checked as for a job."""
    st = stage(name)
    ctx = StageContext(
        Workspace(store.path),
        executor or SerialExecutor(),
        progress or (lambda it, n: it),
        st.check_inputs(inputs),
    )
    return st.run(store, config if config is not None else st.config(), ctx)
