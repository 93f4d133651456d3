"""What the app's handlers need: the store, its workspace, and the folders it may serve."""
from __future__ import annotations

import os
from dataclasses import dataclass, field

from curator.store import Store
from curator.workspace import Workspace


@dataclass
class Services:
    """Shared by every handler; built once per server."""

    store: Store
    workspace: Workspace
    allowed: list[str] = field(default_factory=list)  # the only folders files come from


def open_services(db_path: str, export_dir: str | None = None) -> Services:
    """Services for the store at `db_path`: archive roots, cache, runs and export folders
    allowed."""
    if not os.path.exists(db_path):
        raise FileNotFoundError(f"store not found: {db_path} (run the pipeline first)")
    store, ws = Store(db_path), Workspace(db_path)
    roots = sorted({os.path.dirname(c["root"]) for c in store.cameras()})
    exports = {os.path.abspath(e["path"]) for e in store.exports()}
    if export_dir:
        exports.add(os.path.abspath(export_dir))
    return Services(store, ws, [*roots, *ws.served_roots(), *sorted(exports)])


def is_allowed(sv: Services, path: str) -> bool:
    """True if `path` lies inside one of the allowed folders (after resolving links)."""
    real = os.path.realpath(path)
    return any(real == a or real.startswith(os.path.realpath(a) + os.sep) for a in sv.allowed)
