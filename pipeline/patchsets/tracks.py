"""Patch tracks: patches grouped by label (a 3-D point's observations, a Brown/PhotoTour
label), any number per track, behind a compact offsets index, for sets larger than memory.

    <name>/manifest.json  format, counts, patch side, and per array file its shape, dtype,
                          size and SHA-256
    <name>/patches.npy    uint8 (P, S, S), track by track: a track is contiguous
    <name>/offsets.npy    int64 (T + 1,): track t is patches[offsets[t] : offsets[t + 1]]
    <name>/labels.npy     int64 (T,): each track's label (point id, Brown label), increasing
    <name>/images.npy     optional int64 (P,): each patch's source image id
    <name>/matches.npy    optional int64 (M, 3): test pairs (i, j, is_same) over patches, in
                          the folder's order

The index costs 8 bytes per track, where a table of labels x longest track costs 8 bytes
per cell: a COLMAP scene whose longest track has 2 000 observations would need 16 kB per
point. A Brown file (`pipeline.patchsets.file`, a tuple whose patches may lie in any order)
converts both ways (`brown_to_tracks`, `tracks_to_brown`); the COLMAP cutter writes a folder
directly. Like the AMOS Patches folder (`pipeline.patchsets.folder`) it is written into
`<name>.tmp-<pid>/` and made final by a rename, and its arrays are mapped read-only.
"""

from __future__ import annotations

import os
import shutil

import numpy as np

from pipeline.patchsets.folder import (
    MANIFEST,
    PatchFileError,
    file_entry,
    map_array,
    publish,
    read_json,
    verify_files,
)

TRACKS_FORMAT = "patch-tracks/1"
# array name -> (dtype, whether every folder has it)
ARRAYS = {
    "patches": (np.dtype(np.uint8), True),
    "offsets": (np.dtype(np.int64), True),
    "labels": (np.dtype(np.int64), True),
    "images": (np.dtype(np.int64), False),
    "matches": (np.dtype(np.int64), False),
}


def is_track_folder(path: str) -> bool:
    """Whether `path` is a folder whose manifest says it holds patch tracks."""
    if not (os.path.isdir(path) and os.path.isfile(os.path.join(path, MANIFEST))):
        return False
    try:
        manifest = read_json(os.path.join(path, MANIFEST))
    except PatchFileError:
        return False
    return isinstance(manifest, dict) and manifest.get("format") == TRACKS_FORMAT


class TrackFolderWriter:
    """A track folder of known layout: `patches` (and `images`, when asked for) are writable
    arrays the caller fills in any order, `close` makes the folder final.

    `labels` (T,) increasing, `lengths` (T,) patches per track (each ≥ 1). Used as a context
    manager, an exception removes the half-written temporary folder."""

    def __init__(self, path: str, labels, lengths, side: int, images: bool = False):
        labels, lengths = np.asarray(labels, np.int64), np.asarray(lengths, np.int64)
        if labels.ndim != 1 or labels.shape != lengths.shape:
            raise PatchFileError("one length per label, both (T,)")
        if len(labels) and ((np.diff(labels) <= 0).any() or lengths.min() < 1):
            raise PatchFileError("labels must increase and every track hold a patch")
        if not 8 <= side <= 512:
            raise PatchFileError(f"patch side must be 8..512 px, got {side}")
        self.path = os.path.abspath(path)
        self.tmp = f"{self.path}.tmp-{os.getpid()}"
        if os.path.exists(self.tmp):
            shutil.rmtree(self.tmp)
        os.makedirs(self.tmp)
        self.side = int(side)
        offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
        self.n = int(offsets[-1])
        np.save(os.path.join(self.tmp, "offsets.npy"), offsets)
        np.save(os.path.join(self.tmp, "labels.npy"), labels)
        self.patches = np.lib.format.open_memmap(
            os.path.join(self.tmp, "patches.npy"), "w+", np.uint8, (self.n, side, side)
        )
        self.images = None
        if images:
            self.images = np.lib.format.open_memmap(
                os.path.join(self.tmp, "images.npy"), "w+", np.int64, (self.n,)
            )

    def close(self, matches: np.ndarray | None = None) -> str:
        """Flush, write the test pairs and the manifest, rename into place; returns the path."""
        for arr in (self.patches, self.images):
            if arr is not None:
                arr.flush()
        self.patches = self.images = None  # unmapped before the rename
        if matches is not None:
            matches = np.asarray(matches, np.int64).reshape(-1, 3)
            if len(matches) and (matches[:, :2].min() < 0 or matches[:, :2].max() >= self.n):
                raise PatchFileError(f"test pairs point outside the {self.n} patches")
            np.save(os.path.join(self.tmp, "matches.npy"), matches)
        files = {}
        for name, (dtype, _) in ARRAYS.items():
            file = os.path.join(self.tmp, f"{name}.npy")
            if os.path.exists(file):
                shape = np.load(file, mmap_mode="r").shape
                files[f"{name}.npy"] = file_entry(file, shape, dtype)
        manifest = {
            "format": TRACKS_FORMAT,
            "n_tracks": files["labels.npy"]["shape"][0],
            "n_patches": self.n,
            "patch": self.side,
            "files": files,
        }
        return publish(self.tmp, self.path, manifest)

    def abort(self) -> None:
        """Drop what was written."""
        self.patches = self.images = None
        shutil.rmtree(self.tmp, ignore_errors=True)

    def __enter__(self) -> TrackFolderWriter:
        return self

    def __exit__(self, kind, exc, tb) -> None:
        if kind is not None:
            self.abort()
        elif os.path.isdir(self.tmp):
            self.close()


def read_tracks_manifest(path: str) -> dict:
    """The checked manifest of a track folder (PatchFileError when it is not one)."""
    manifest = read_json(os.path.join(path, MANIFEST))
    if not isinstance(manifest, dict) or manifest.get("format") != TRACKS_FORMAT:
        raise PatchFileError(f"{path}: not a patch-tracks folder ({TRACKS_FORMAT})")
    files = manifest.get("files")
    needed = [f"{n}.npy" for n, (_, always) in ARRAYS.items() if always]
    if not isinstance(files, dict) or not all(f in files for f in needed):
        raise PatchFileError(f"{path}: the manifest does not list patches, offsets and labels")
    if not set(files) <= {f"{n}.npy" for n in ARRAYS}:
        raise PatchFileError(f"{path}: the manifest lists files of another format")
    if not all(isinstance(m, dict) and isinstance(m.get("bytes"), int) for m in files.values()):
        raise PatchFileError(f"{path}: every file of the manifest needs its size in bytes")
    return manifest


def load_tracks(path: str) -> dict:
    """A track folder's arrays, memory-mapped read-only and checked: sizes, shapes and dtypes
    against the manifest, the offsets (0 first, increasing, the patch count last), one image
    id per patch, test pairs inside the patches; SHA-256 only by `verify_tracks`.

    Returns {"patches": uint8 (P, S, S), "offsets", "labels", "images" or None, "matches"
    (M, 3), zero rows where absent} as numpy arrays."""
    manifest = read_tracks_manifest(path)
    arrays = {}
    for name, (dtype, _) in ARRAYS.items():
        meta = manifest["files"].get(f"{name}.npy")
        if meta is not None:
            arrays[name] = map_array(os.path.join(path, f"{name}.npy"), meta, dtype)
    patches, offsets, labels = arrays["patches"], arrays["offsets"], arrays["labels"]
    if patches.ndim != 3 or patches.shape[1] != patches.shape[2]:
        raise PatchFileError(f"{path}: patches must be square (P, S, S), got {patches.shape}")
    offsets, labels = np.asarray(offsets), np.asarray(labels)  # the index: read whole
    # compared, not subtracted: a difference of int64s can wrap round and pass
    if (
        labels.ndim != 1
        or offsets.shape != (len(labels) + 1,)
        or offsets[0] != 0
        or offsets[-1] != len(patches)
        or (offsets[1:] <= offsets[:-1]).any()
    ):
        raise PatchFileError(
            f"{path}: offsets must run from 0 to {len(patches)} in steps of at least 1, one "
            f"more than the {len(labels)} labels"
        )
    if (labels[1:] <= labels[:-1]).any():
        raise PatchFileError(f"{path}: labels must increase")
    images = arrays.get("images")
    if images is not None and images.shape != (len(patches),):
        raise PatchFileError(f"{path}: {len(images)} image ids for {len(patches)} patches")
    matches = arrays.get("matches", np.zeros((0, 3), np.int64))
    if matches.ndim != 2 or matches.shape[1] != 3:
        raise PatchFileError(f"{path}: test pairs must be (M, 3) rows (i, j, is_same)")
    if len(matches) and (matches[:, :2].min() < 0 or matches[:, :2].max() >= len(patches)):
        raise PatchFileError(f"{path}: test pairs point outside the {len(patches)} patches")
    return {
        "patches": patches,
        "offsets": offsets,
        "labels": labels,
        "images": images,
        "matches": np.asarray(matches),
    }


def verify_tracks(path: str) -> None:
    """Check every file of a track folder against the SHA-256 its manifest records."""
    verify_files(path, read_tracks_manifest(path)["files"])


def brown_to_tracks(src: str, dst: str, chunk: int = 4096) -> str:
    """A Brown/PhotoTour tuple file (and its `.images.npy`, where there is one) as a track
    folder: patches regrouped by label (stable: a track keeps its patches' order), test
    pairs renumbered to the new order. Patches are copied a chunk at a time; the index (a
    few integers per patch) is held whole."""
    from pipeline.patchsets.file import brown_images_path, group_by_label, load_mapped

    obj = load_mapped(src)
    if not isinstance(obj, (tuple, list)) or len(obj) != 3:
        raise PatchFileError(f"{src}: not a Brown tuple (patches, labels, matches)")
    patches, labels, matches = (t.numpy() for t in obj)
    if (
        patches.dtype != np.uint8
        or patches.ndim != 3
        or patches.shape[1] != patches.shape[2]
        or len(labels) != len(patches)
    ):
        raise PatchFileError(f"{src}: Brown patches must be uint8 (N, S, S), one label each")
    if matches.size and (
        matches.ndim != 2
        or matches.shape[1] != 3
        or matches[:, :2].min() < 0
        or matches[:, :2].max() >= len(patches)
    ):
        raise PatchFileError(f"{src}: matches must be (M, 3) rows (i, j, is_same) of patches")
    order, uniq, lengths = group_by_label(labels)
    side = brown_images_path(src)
    ids = None
    if os.path.exists(side):
        ids = np.load(side, mmap_mode="r", allow_pickle=False)
        if ids.shape != (len(patches),) or not np.issubdtype(ids.dtype, np.integer):
            raise PatchFileError(f"{side}: not one integer image id for each of {len(patches)}")
    with TrackFolderWriter(dst, uniq, lengths, patches.shape[-1], ids is not None) as w:
        for start in range(0, len(order), chunk):
            part = order[start : start + chunk]
            w.patches[start : start + len(part)] = patches[part]
            if ids is not None:
                w.images[start : start + len(part)] = ids[part]
        where = np.empty(len(order), np.int64)
        where[order] = np.arange(len(order))  # old index -> new index
        matches = np.asarray(matches, np.int64).reshape(-1, 3)
        renumbered = np.stack([where[matches[:, 0]], where[matches[:, 1]], matches[:, 2]], 1)
        return w.close(renumbered)


def tracks_to_brown(src: str, dst: str) -> str:
    """A track folder as a Brown tuple file (patches in the folder's order, a label per
    patch, the test pairs; the image ids beside it where the folder has them)."""
    from pipeline.patchsets.file import save_brown

    t = load_tracks(src)
    labels = np.repeat(t["labels"], np.diff(t["offsets"]))
    save_brown(dst, t["patches"], labels, t["matches"], t["images"])
    return dst
