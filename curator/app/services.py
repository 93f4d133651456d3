"""What the app's handlers need: the store, the cache, and the folders it may serve."""
from __future__ import annotations

import os
from dataclasses import dataclass, field

from curator.cache import cache_root
from curator.runs import runs_root
from curator.store import Store


@dataclass
class Services:
    """Shared by every handler; built once per server."""

    store: Store
    cache: str
    allowed: list[str] = field(default_factory=list)  # the only folders files come from


def open_services(db_path: str, export_dir: str | None = None) -> Services:
    """Services for the store at `db_path`: archive roots, cache and export folders allowed."""
    if not os.path.exists(db_path):
        raise FileNotFoundError(f"store not found: {db_path} (run the pipeline first)")
    store = Store(db_path)
    cache = cache_root(db_path)
    os.makedirs(cache, exist_ok=True)
    roots = sorted({os.path.dirname(c["root"]) for c in store.cameras()})
    runs = runs_root(db_path)  # run directories of jobs: curves, heatmaps, model files
    os.makedirs(runs, exist_ok=True)
    exports = {os.path.abspath(e["path"]) for e in store.rows("SELECT path FROM exports")}
    if export_dir:
        exports.add(os.path.abspath(export_dir))
    allowed = [*roots, cache, runs, *sorted(exports)]
    return Services(store, cache, allowed)


def is_allowed(sv: Services, path: str) -> bool:
    """True if `path` lies inside one of the allowed folders (after resolving links)."""
    real = os.path.realpath(path)
    return any(real == a or real.startswith(os.path.realpath(a) + os.sep) for a in sv.allowed)
