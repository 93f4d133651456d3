"""The AMOS Patches folder: the 2020 dict's arrays as `.npy` files, for patch sets larger
than memory. `pipeline.patchsets.file` reads it as it reads a `.pt` file (`load_patches` takes
either), so every reader accepts both.

    <name>/manifest.json     format, counts, view names, and per array file its shape,
                             dtype, size and SHA-256
    <name>/patch_sets.npy    uint8 (N, n_imgs, C, S, S), set by set: a set is contiguous
                             (C: 1 grey, 3 RGB, as in the file)
    <name>/LAFs.npy          float32 (N, 2, 3)
    <name>/cam_idxs.npy      int64 (N,)
    <name>/patches_mask.npy  bool (N, n_imgs)
    <name>/collisions.json   optional: per set, its colliding sets

`PatchFolderWriter` appends blocks of sets to the files as they are cut (nothing is held:
the counts are known only at the end, so each `.npy` header is written last, into room kept
for it), into `<name>.tmp-<pid>/`, made final by a rename (an existing folder is first renamed
aside, then removed: a folder cannot be swapped in one step); a reader never sees half a
folder, and one that has the old folder mapped keeps its pages (files are replaced, never
rewritten).
The arrays are memory-mapped when read: only the pages a reader touches come from disk.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import stat
import warnings

import numpy as np

FOLDER_FORMAT = "amos-patches-folder/1"
MANIFEST = "manifest.json"
COLLISIONS = "collisions.json"
# array name -> its dtype
ARRAYS = {
    "patch_sets": np.dtype(np.uint8),
    "LAFs": np.dtype(np.float32),
    "cam_idxs": np.dtype(np.int64),
    "patches_mask": np.dtype(np.bool_),
}
_HEADER = 256  # bytes kept for each .npy header (magic, version, length, dict): ample
_MAX_MANIFEST = 64 << 20  # a manifest larger than this is not one


class PatchFileError(ValueError):
    """A patch file or folder of the wrong shape, dtype or version, or incomplete
    (`pipeline.patchsets.file` raises it too)."""


def is_patch_folder(path: str) -> bool:
    """Whether `path` is a folder with a patch-folder manifest."""
    return os.path.isdir(path) and os.path.isfile(os.path.join(path, MANIFEST))


def _npy_header(dtype: np.dtype, shape: tuple[int, ...]) -> bytes:
    """A version-1.0 .npy header of exactly `_HEADER` bytes (the format pads with spaces)."""
    text = repr({"descr": dtype.str, "fortran_order": False, "shape": tuple(shape)})
    room = _HEADER - 10  # magic (6) + version (2) + header length (2)
    body = text.encode("latin1").ljust(room - 1) + b"\n"
    if len(body) != room:
        raise PatchFileError(f"an array of shape {shape} does not fit a .npy header")
    return b"\x93NUMPY\x01\x00" + (room).to_bytes(2, "little") + body


def sha256_file(path: str) -> str:
    """SHA-256 of a file's bytes (hex), read 4 MB at a time."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 22), b""):
            h.update(chunk)
    return h.hexdigest()


def file_entry(file: str, shape: tuple[int, ...], dtype: np.dtype) -> dict:
    """A finished array file's manifest entry: shape, dtype, size and SHA-256."""
    return {
        "shape": list(shape),
        "dtype": np.dtype(dtype).str,
        "bytes": os.path.getsize(file),
        "sha256": sha256_file(file),
    }


def mapped_tensor(arr: np.ndarray):
    """A read-only mapped array as a torch tensor sharing its pages (torch warns that it is
    not writable: by design, see `map_array`)."""
    import torch

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return torch.from_numpy(arr)


class PatchFolderWriter:
    """Write a patch folder block by block: `add` appends sets, `close` makes it final.

    Used as a context manager, an exception removes the half-written temporary folder."""

    def __init__(
        self, path: str, n_imgs: int, patch: int, view_names: list[str], channels: int = 1
    ):
        self.path = os.path.abspath(path)
        self.tmp = f"{self.path}.tmp-{os.getpid()}"
        if os.path.exists(self.tmp):
            shutil.rmtree(self.tmp)
        os.makedirs(self.tmp)
        self.n_imgs, self.patch, self.view_names = int(n_imgs), int(patch), list(view_names)
        self.channels = int(channels)
        self.n = 0
        self._files = {}
        for name in ARRAYS:
            # open across `add` calls; closed by `close` or `abort`
            f = open(os.path.join(self.tmp, f"{name}.npy"), "wb")  # noqa: SIM115
            f.write(b"\0" * _HEADER)  # the header goes here once N is known
            self._files[name] = f

    def _row_shape(self, name: str) -> tuple[int, ...]:
        return {
            "patch_sets": (self.n_imgs, self.channels, self.patch, self.patch),
            "LAFs": (2, 3),
            "cam_idxs": (),
            "patches_mask": (self.n_imgs,),
        }[name]

    def add(self, patch_sets, lafs, cam_idxs, patches_mask) -> None:
        """Append a block of sets (the 2020 dict's arrays for those sets)."""
        block = dict(zip(ARRAYS, map(np.asarray, (patch_sets, lafs, cam_idxs, patches_mask))))
        k = len(patch_sets)
        for name, arr in block.items():  # every array checked before any is written
            want = (k, *self._row_shape(name))
            if arr.shape != want:
                raise PatchFileError(f"{name}: block of shape {arr.shape}, expected {want}")
        cams = block["cam_idxs"]
        if k and (cams.min() < 0 or cams.max() >= len(self.view_names)):
            raise PatchFileError("cam_idxs point outside view_names")
        for name, arr in block.items():
            self._files[name].write(np.ascontiguousarray(arr, ARRAYS[name]).tobytes())
        self.n += k

    def close(self, collisions: list[list[int]] | None = None) -> str:
        """Write the headers and the manifest, then rename into place; returns the path."""
        files = {}
        for name, f in self._files.items():
            shape = (self.n, *self._row_shape(name))
            f.seek(0)
            f.write(_npy_header(ARRAYS[name], shape))
            f.close()
            files[f"{name}.npy"] = file_entry(
                os.path.join(self.tmp, f"{name}.npy"), shape, ARRAYS[name]
            )
        self._files = {}
        if collisions is not None:
            if len(collisions) != self.n:
                raise PatchFileError(f"{len(collisions)} collision lists for {self.n} sets")
            with open(os.path.join(self.tmp, COLLISIONS), "w") as f:
                json.dump([list(map(int, c)) for c in collisions], f)
            file = os.path.join(self.tmp, COLLISIONS)
            files[COLLISIONS] = {"bytes": os.path.getsize(file), "sha256": sha256_file(file)}
        manifest = {
            "format": FOLDER_FORMAT,
            "n_sets": self.n,
            "n_imgs": self.n_imgs,
            "patch": self.patch,
            "view_names": self.view_names,
            "files": files,
        }
        return publish(self.tmp, self.path, manifest)

    def abort(self) -> None:
        """Drop what was written."""
        for f in self._files.values():
            f.close()
        self._files = {}
        shutil.rmtree(self.tmp, ignore_errors=True)

    def __enter__(self) -> PatchFolderWriter:
        return self

    def __exit__(self, kind, exc, tb) -> None:
        if kind is not None:
            self.abort()
        elif self._files:
            self.close()


def publish(tmp: str, path: str, manifest: dict) -> str:
    """Write `manifest` into the finished folder `tmp` and make it the folder `path`: an
    existing one is renamed aside, then removed (a folder cannot be replaced by one rename);
    returns `path`."""
    with open(os.path.join(tmp, MANIFEST), "w") as f:
        json.dump(manifest, f, indent=1)
    old = f"{path}.old-{os.getpid()}"
    if os.path.exists(path):
        os.replace(path, old)
    os.replace(tmp, path)
    if os.path.exists(old):
        shutil.rmtree(old) if os.path.isdir(old) else os.unlink(old)
    return path


def read_json(file: str, limit: int = _MAX_MANIFEST):
    """A JSON file of at most `limit` bytes, refused (PatchFileError) when it is not a regular
    file, larger, not UTF-8 or not JSON."""
    try:
        if not stat.S_ISREG(os.stat(file).st_mode) or os.path.getsize(file) > limit:
            raise PatchFileError(f"{file}: not a regular file of at most {limit >> 20} MB")
        with open(file, "rb") as f:
            return json.loads(f.read(limit + 1).decode("utf-8"))
    except (OSError, ValueError, RecursionError) as exc:
        if isinstance(exc, PatchFileError):
            raise
        raise PatchFileError(f"cannot read {file}: {exc}") from None


def read_manifest(path: str) -> dict:
    """The checked manifest of a patch folder (PatchFileError when it is not one)."""
    manifest = read_json(os.path.join(path, MANIFEST))
    if not isinstance(manifest, dict) or manifest.get("format") != FOLDER_FORMAT:
        raise PatchFileError(f"{path}: not an AMOS Patches folder ({FOLDER_FORMAT})")
    files = manifest.get("files")
    if not isinstance(files, dict) or not all(f"{n}.npy" in files for n in ARRAYS):
        raise PatchFileError(f"{path}: the manifest does not list every array")
    if not all(isinstance(m, dict) and isinstance(m.get("bytes"), int) for m in files.values()):
        raise PatchFileError(f"{path}: every file of the manifest needs its size in bytes")
    names = manifest.get("view_names")
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise PatchFileError(f"{path}: view_names must be a list of names")
    return manifest


def check_regular(file: str, meta: dict) -> None:
    """A regular file of the size the manifest records (never a FIFO, a device or a link
    to one: those would hang a read or never end)."""
    try:
        st = os.stat(file)
    except OSError as exc:
        raise PatchFileError(f"cannot read {file}: {exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise PatchFileError(f"{file}: not a regular file")
    if st.st_size != meta["bytes"]:
        raise PatchFileError(
            f"{file}: {st.st_size} bytes, but the manifest says {meta['bytes']} (cut short?)"
        )


def map_array(file: str, meta: dict, dtype: np.dtype):
    """One array file, memory-mapped read-only, checked against its manifest entry `meta`
    (size, shape) and `dtype`. Read-only and shared, not copy-on-write: a private writable
    mapping is charged against the kernel's commit limit, so one larger than memory is
    refused (ENOMEM) — the very case the folders are for. Nothing writes into patch arrays (a
    batch is a copy); a write would fault, never change the file."""
    check_regular(file, meta)
    try:
        arr = np.load(file, mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise PatchFileError(f"cannot read {file}: {exc}") from None
    if not arr.flags.c_contiguous:  # a Fortran-order file would be copied whole on reshape
        raise PatchFileError(f"{file}: arrays must be in C order")
    if list(arr.shape) != meta.get("shape") or arr.dtype != dtype:
        raise PatchFileError(
            f"{file}: {arr.dtype} {arr.shape}, but the manifest says "
            f"{meta.get('dtype')} {meta.get('shape')}"
        )
    return arr


def load_folder(path: str) -> dict:
    """A patch folder as the 2020 dict (`pipeline.patchsets.file`), tensors memory-mapped.

    The files' sizes, shapes and dtypes are checked against the manifest (and the collision
    lists' contents); their SHA-256 only by `verify_folder` (it reads every byte)."""
    manifest = read_manifest(path)
    data = {"format": "amos-patches/2020", "view_names": manifest["view_names"]}
    for name in ARRAYS:
        meta = manifest["files"][f"{name}.npy"]
        data[name] = mapped_tensor(map_array(os.path.join(path, f"{name}.npy"), meta, ARRAYS[name]))
    if COLLISIONS in manifest["files"]:
        data["collisions"] = _collisions(path, manifest["files"][COLLISIONS], len(data["LAFs"]))
    return data


def _collisions(path: str, meta: dict, n: int) -> list[list[int]]:
    """The checked collision lists: one per set, of set indices."""
    file = os.path.join(path, COLLISIONS)
    check_regular(file, meta)
    if meta["bytes"] > _MAX_MANIFEST:
        raise PatchFileError(f"{file}: larger than 64 MB")
    try:
        with open(file, "rb") as f:
            coll = json.loads(f.read().decode("utf-8"))
    except (OSError, ValueError, RecursionError) as exc:
        raise PatchFileError(f"cannot read {file}: {exc}") from None
    ok = isinstance(coll, list) and len(coll) == n
    ok = ok and all(
        isinstance(c, list) and all(isinstance(j, int) and 0 <= j < n for j in c) for c in coll
    )
    if not ok:
        raise PatchFileError(f"{file}: must hold one list of set indices (< {n}) per set")
    return coll


def verify_files(path: str, files: dict) -> None:
    """Check every file a folder's manifest lists (`files`: name -> entry) against the
    SHA-256 it records."""
    for file, meta in files.items():
        full = os.path.join(path, os.path.basename(file))
        check_regular(full, meta)
        if sha256_file(full) != meta.get("sha256"):
            raise PatchFileError(f"{path}/{file}: SHA-256 differs from the manifest")


def verify_folder(path: str) -> None:
    """Check every file of a patch folder against the SHA-256 its manifest records."""
    verify_files(path, read_manifest(path)["files"])
