"""What the app's handlers need: the store, its workspace, the allowed folders, and the folders
it may serve files from (fixed when the server starts: rows a job writes never widen them)."""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field

from curator.roots import DataRoots, real
from curator.store import Store
from curator.workspace import Workspace


@dataclass
class Services:
    """Shared by every handler; built once per server."""

    store: Store
    workspace: Workspace
    roots: DataRoots
    allowed: list[str] = field(default_factory=list)  # the only folders files come from
    lease_s: float = 0.0  # `serve --lease`: seconds a view handed to a reviewer is theirs
    truth: dict | None = None  # `serve --truth`: a synthetic archive's truth.json, for the
    #                            Overview's per-condition funnel

    @property
    def read_only(self) -> bool:
        return self.store.read_only


def open_services(
    db_path: str,
    export_dir: str | None = None,
    data_roots: list[str] | tuple[str, ...] = (),
    read_only: bool = False,
) -> Services:
    """Services for the store at `db_path`: its data folders (recorded, plus `data_roots`),
    cache, runs, the exports that lie in allowed places, and `export_dir`."""
    if not os.path.exists(db_path):
        raise FileNotFoundError(f"store not found: {db_path} (run the pipeline first)")
    store, ws = Store(db_path, read_only=read_only), Workspace(db_path)
    if not read_only:
        ws.create_folders()
    elif not ws.cache_writable():  # a store on a read-only disk: thumbnails go elsewhere
        ws.use_scratch(tempfile.mkdtemp(prefix="amos-curator-scratch-"))
    roots = DataRoots.of(store, data_roots)
    allowed = roots.served(e.path for e in store.exports())
    if ws.scratch:
        allowed.append(real(ws.scratch))
    if export_dir:
        allowed.append(real(export_dir))
    return Services(store, ws, roots, sorted(set(allowed)))


def is_allowed(sv: Services, path: str) -> bool:
    """True if `path` lies inside one of the allowed folders (after resolving links)."""
    p = real(path)
    return any(p == a or p.startswith(a.rstrip(os.sep) + os.sep) for a in sv.allowed)
