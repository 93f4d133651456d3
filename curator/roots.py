"""Which folders a job may read and write, and which the app may serve.

A person decides the data folders: `amos-curator ingest/run-all ARCHIVE` records its archive
(the CLI is the operator's own hand), `serve --data-root DIR` and `worker --data-root DIR`
add folders for that process. Rows that jobs write never widen them. From that:

- a job reads only inside a data folder or the store's folder (an ingest archive, a training
  file from an export, a model);
- a job writes only inside the store's folder or a data folder, and never onto, above or
  into what must survive: the store's folder itself, its cache, an archive or a camera
  folder (`forbidden_target`, which every export also checks, CLI included);
- the app serves only the data folders, the store's cache and runs, and exports that lie
  where a job may write.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass

from curator.store import Store
from curator.workspace import Workspace
from pipeline.config import ConfigError


def real(path: str) -> str:
    """`path` made absolute with every existing link resolved."""
    return os.path.realpath(os.path.abspath(path))


def inside(path: str, folder: str) -> bool:
    """True if `path` is `folder` or lies below it (both already `real`)."""
    return path == folder or path.startswith(folder.rstrip(os.sep) + os.sep)


@dataclass(frozen=True)
class DataRoots:
    """The allowed folders of one store, as seen by one process."""

    store_folder: str
    cache: str
    runs: str
    data: tuple[str, ...]  # folders a person allowed
    archives: tuple[str, ...]  # folders the store's cameras sit in
    cameras: tuple[str, ...]  # the camera folders themselves

    @classmethod
    def of(cls, store: Store, extra: Iterable[str] = ()) -> DataRoots:
        """The roots of `store`: its recorded data folders plus `extra` (this process's
        `--data-root`s)."""
        ws = Workspace(store.path)
        cams = sorted({real(c.root) for c in store.cameras()})
        return cls(
            real(ws.folder),
            real(ws.cache),
            real(ws.runs),
            tuple(sorted({real(p) for p in (*store.data_roots(), *extra)})),
            tuple(sorted({os.path.dirname(c) for c in cams})),
            tuple(cams),
        )

    def check_read(self, name: str, path: str) -> str:
        """`path` if it lies in a data folder or the store's folder (exports, runs), else a
        ConfigError naming the input."""
        p = real(path)
        if not any(inside(p, d) for d in (self.store_folder, *self.data)):
            raise ConfigError(
                f"{name} {path} is outside the allowed data folders "
                f"({', '.join(self.data) or 'none'}); start the server or "
                "worker with --data-root to allow another"
            )
        return path

    def check_write(self, name: str, path: str) -> str:
        """`path` if a job may write there, else a ConfigError naming the input."""
        p = real(path)
        places = (self.store_folder, *self.data)
        if not any(inside(p, d) and p != d for d in places):
            raise ConfigError(
                f"{name} {path} must lie inside the store's folder "
                f"({self.store_folder}) or an allowed data folder"
            )
        why = self.forbidden(p)
        if why:
            raise ConfigError(f"{name} {path} is refused: {why}")
        return path

    def forbidden(self, p: str) -> str | None:
        """Why a folder must never be written as a whole (replaced or deleted), or None."""
        keep = {
            "the store's folder": (self.store_folder,),
            "the store's cache": (self.cache,),
            "the runs folder": (self.runs,),
            "a data folder": self.data,
            "an archive": self.archives,
            "a camera folder": self.cameras,
        }
        for what, folders in keep.items():
            for f in folders:
                if inside(f, p):
                    return f"it is {what} or holds one ({f})"
        for what, folders in (("the store's cache", (self.cache,)), ("an archive", self.archives)):
            for f in folders:
                if inside(p, f):
                    return f"it lies inside {what} ({f})"
        return None

    def served(self, exports: Iterable[str] = ()) -> list[str]:
        """The folders the app may serve files from."""
        places = (self.store_folder, *self.data)
        ok = [
            real(e)
            for e in exports
            if any(inside(real(e), d) for d in places) and not self.forbidden(real(e))
        ]
        return sorted({*self.data, self.cache, self.runs, *ok})


def forbidden_target(store: Store, path: str) -> str | None:
    """Why `path` may not be replaced by an export (any caller, CLI included), or None."""
    return DataRoots.of(store).forbidden(real(path))
