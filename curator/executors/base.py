"""The executor interface and the executor spec.

An executor maps a function over units and yields the results lazily, in input order, so
the caller (the only writer of the store) writes them as they arrive and row order does not
depend on scheduling. Which one a command uses is an executor spec (`--executor`, a job's
`executor` input): `local[:N]` (the process pool, default one process per core),
`dask://HOST:PORT` (an existing Dask scheduler) or `dask-local:N` (a Dask `LocalCluster` of
N one-thread worker processes, started and stopped by the command).
"""

from __future__ import annotations

import re
import sys
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Protocol

from pipeline.config import ConfigError

MAX_WORKERS = 256  # the most processes a spec may ask for (`local:N`, `dask-local:N`)
_HOST = re.compile(r"[A-Za-z0-9]([A-Za-z0-9.-]{0,251}[A-Za-z0-9])?|\[[0-9A-Fa-f:]+\]")
_NUMBER = re.compile(r"[0-9]{1,5}")


class ClusterLost(RuntimeError):
    """A cluster went away mid-stage (rerun the stage: it resumes)."""


class Executor(Protocol):
    """What stage runners need from a parallel backend."""

    workers: int
    dashboard: str | None  # where to watch the workers (a Dask dashboard), if anywhere

    def map(self, fn: Callable, items: Iterable) -> Iterator: ...

    def close(self) -> None: ...

    def check_sees(self, cache: str, reads: list[str]) -> None:
        """Raise ConfigError unless every worker can write `cache` and read `reads` (a
        no-op for local workers: they share this machine's files)."""


class Closing:
    """`with make_executor(n) as ex:` closes the pool on the way out."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def check_sees(self, cache: str, reads: list[str]) -> None:
        """Local workers see this machine's files."""

    dashboard: str | None = None  # where to watch the workers (a Dask dashboard)


def one_thread() -> None:
    """Parallelism comes from processes; OpenCV's and torch's own threads would only
    oversubscribe the cores."""
    import cv2

    cv2.setNumThreads(1)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)


@dataclass(frozen=True)
class ExecutorSpec:
    """A parsed `--executor`: kind `local`, `dask` (an existing scheduler) or `dask-local`."""

    kind: str
    workers: int | None = None  # local / dask-local: processes (None: one per core)
    address: str | None = None  # dask: tcp://HOST:PORT

    def __str__(self) -> str:
        if self.kind == "dask":
            return "dask://" + self.address.removeprefix("tcp://")
        return self.kind + (f":{self.workers}" if self.workers else "")


def parse_executor(spec: str | None, workers: int | None = None) -> ExecutorSpec:
    """`local[:N]`, `dask://HOST:PORT` or `dask-local:N` checked (ConfigError otherwise);
    None or "" is `local` with `workers` processes (the older `--workers N`)."""
    if workers is not None and (
        isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= MAX_WORKERS
    ):
        raise ConfigError(
            f"workers must be a whole number from 1 to {MAX_WORKERS}, got {workers!r}"
        )
    if spec is not None and not isinstance(spec, str):
        raise ConfigError(f"executor must be a string, got {spec!r}")
    text = (spec or "").strip()
    if not text:
        return ExecutorSpec("local", workers)
    if len(text) > 300:
        raise ConfigError("executor must be local[:N], dask://HOST:PORT or dask-local:N")
    if text.startswith("dask://"):
        host, sep, port = text[len("dask://") :].rpartition(":")
        if (
            not sep
            or not _HOST.fullmatch(host)
            or not _NUMBER.fullmatch(port)
            or not 1 <= int(port) <= 65535
        ):
            raise ConfigError(f"executor {text!r}: a Dask scheduler is dask://HOST:PORT")
        return ExecutorSpec("dask", address=f"tcp://{host}:{int(port)}")
    kind, sep, n = text.partition(":")
    if (
        kind not in ("local", "dask-local")
        or (sep and not _NUMBER.fullmatch(n))
        or (kind == "dask-local" and not sep)
    ):
        raise ConfigError(f"executor {text!r}: use local[:N], dask://HOST:PORT or dask-local:N")
    count = int(n) if sep else workers
    if count is not None and not 1 <= count <= MAX_WORKERS:
        raise ConfigError(f"executor {text!r}: from 1 to {MAX_WORKERS} workers")
    return ExecutorSpec(kind, count)
