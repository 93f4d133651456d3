"""The files a store owns beside it. For `demo/store.db`:

  demo/store.cache/features/<settings>/<camera>/<image>.npz   SIFT features (views stage)
  demo/store.cache/masks/<view>.png                          usable-pixel masks (register)
  demo/store.cache/previews/<view>/...                       registration previews (app)
  demo/store.cache/thumbs/<ab>/<sha1>_<size>.jpg             thumbnails (app)
  demo/runs/job-<id>/                                        training run directories
  demo/export/                                               the default export folder

Everything under the cache can be deleted and is recomputed on demand. No other module
builds these paths: they all ask a `Workspace`.

Modules:
- `previews`: Registration previews for review (warped, difference, checkerboard, blend, mask
  overlay), rendered once per (view, image, homography) and cached.
- `thumbnails`: Thumbnails, made once per distinct file (keyed by its content hash) into the
  cache and served as static files by the app.
"""

from __future__ import annotations

import os
import tempfile
import threading

import numpy as np

from pipeline.register import Features


class Workspace:
    """The derived-file layout of one store file."""

    def __init__(self, db_path: str):
        self.db_path = os.path.abspath(str(db_path))
        self.folder = os.path.dirname(self.db_path)
        self.cache = os.path.splitext(self.db_path)[0] + ".cache"
        self.runs = os.path.join(self.folder, "runs")
        # where files made on demand for the app (thumbnails, previews) go when the cache
        # cannot be written (a store on a read-only disk): `use_scratch`
        self.scratch: str | None = None

    def use_scratch(self, folder: str) -> None:
        """Make thumbnails and previews that the cache lacks in `folder` instead."""
        self.scratch = folder

    def _on_demand(self, *parts: str) -> str:
        made = os.path.join(self.cache, *parts)
        if self.scratch is None or os.path.exists(made):
            return made
        return os.path.join(self.scratch, *parts)

    @staticmethod
    def ensure(path: str) -> str:
        """`path` with its parent folder created."""
        os.makedirs(os.path.dirname(path), exist_ok=True)
        return path

    def feature_dir(self, settings: str, camera_id: str) -> str:
        """Where one camera's cached features for one feature-settings fingerprint live."""
        return os.path.join(self.cache, "features", settings, camera_id)

    def mask_file(self, view_id: int) -> str:
        """Where the register stage writes a view's mask (absolute)."""
        return os.path.join(self.cache, "masks", f"{view_id}.png")

    def relative(self, path: str) -> str:
        """A cache path as the store keeps it: relative, so a store moves with its cache."""
        return os.path.relpath(path, self.cache)

    def resolve(self, stored: str | None) -> str | None:
        """A path the store keeps relative to the cache, made absolute."""
        return os.path.join(self.cache, stored) if stored else None

    def preview_file(self, view_id: int, name: str) -> str:
        """A rendered preview of a view (folder created)."""
        return self.ensure(self._on_demand("previews", str(view_id), name))

    def thumb_file(self, key: str, size: int) -> str:
        """The thumbnail of a file with content key `key` at `size` px (folder created)."""
        return self.ensure(self._on_demand("thumbs", key[:2], f"{key}_{size}.jpg"))

    def run_dir(self, job_id: int) -> str:
        """The run directory of a training job."""
        return os.path.join(self.runs, f"job-{job_id}")

    def default_export(self) -> str:
        """Where an export goes unless told otherwise."""
        return os.path.join(self.folder, "export")

    def cache_writable(self) -> bool:
        """Whether files can be made in the cache (tried: a read-only disk refuses root too)."""
        try:
            os.makedirs(self.cache, exist_ok=True)
            fd, probe = tempfile.mkstemp(dir=self.cache, prefix=".probe-")
        except OSError:
            return False
        os.close(fd)
        os.remove(probe)
        return True

    def create_folders(self) -> None:
        """Create the cache and runs folders (the app serves files from them)."""
        for d in (self.cache, self.runs):
            os.makedirs(d, exist_ok=True)


def _atomic_npz(path: str, **arrays) -> None:
    tmp = f"{path}.{os.getpid()}-{threading.get_ident()}.tmp.npz"  # writers may share a cache
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


def load_features(path: str) -> Features | None:
    """Cached features, or None when absent or unreadable (a killed write)."""
    try:
        with np.load(path) as z:
            return Features(z["xy"], z["desc"].astype(np.float32), tuple(int(v) for v in z["size"]))
    except (OSError, ValueError, KeyError):
        return None


def save_features(path: str, f: Features) -> Features:
    """Write features atomically (temporary name, then rename; folder created) and return
    them as every later run reads them back (descriptors rounded to float16): the run that
    computes them must match the same way as a rerun from the cache (matching at float32
    once and at float16 after a killed worker's rerun gave different views)."""
    half = f.desc.astype(np.float16)
    _atomic_npz(Workspace.ensure(path), xy=f.xy, desc=half, size=np.array(f.size))
    return Features(f.xy, half.astype(np.float32), f.size)
