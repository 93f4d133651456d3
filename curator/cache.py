"""Files derived from images, kept beside the store (`<store>.cache/`): SIFT features, view
masks, previews. Everything here can be deleted and is recomputed on demand."""
from __future__ import annotations

import os

import numpy as np

from pipeline.register import Features


def cache_root(db_path: str) -> str:
    """`demo/store.db` -> `demo/store.cache`."""
    return os.path.splitext(os.path.abspath(db_path))[0] + ".cache"


def cache_path(root: str, *parts: str) -> str:
    """A path under the cache root; its folder is created."""
    path = os.path.join(root, *parts)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    return path


def _atomic_npz(path: str, **arrays) -> None:
    tmp = f"{path}.tmp.npz"
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


def load_features(path: str) -> Features | None:
    """Cached features, or None when absent or unreadable (a killed write)."""
    try:
        with np.load(path) as z:
            return Features(z["xy"], z["desc"].astype(np.float32),
                            tuple(int(v) for v in z["size"]))
    except (OSError, ValueError, KeyError):
        return None


def save_features(path: str, f: Features) -> None:
    """Write features atomically (temporary name, then rename)."""
    _atomic_npz(path, xy=f.xy, desc=f.desc.astype(np.float16), size=np.array(f.size))
