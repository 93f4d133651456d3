"""Training data as one shape for every source: patch sets behind an index.

An AMOS Patches file (read through `pipeline.patchsets.file`, the format's single source of
truth) becomes flat uint8 patches plus a dense table (N_sets, n_imgs) of indices into them
(-1 where the set has no patch: padding, `DenseIndex`); a Brown/PhotoTour tuple or a track
folder (`pipeline.patchsets.tracks`) becomes the patches plus an offsets index, one set per
label (3-D point) with any number of patches (`TrackIndex`: 8 bytes per set, where a table
of labels x longest track would cost 8 bytes per cell). Samplers draw sets and, per set,
columns: its first, second ... patch.

The patches are never read whole nor moved whole to the device: the file is memory-mapped
(`pipeline.patchsets.file.load_mapped`), each batch's patches are gathered on the host — only
their pages come from disk — into a reused buffer (pinned when the device is CUDA) and copied
to the device asynchronously. A patch file larger than memory trains as one that fits.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import mmap
import os
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from pipeline.patchsets.file import (
    PatchFileError,
    brown_images_path,
    group_by_label,
    load_mapped,
    load_patches,
)
from pipeline.patchsets.folder import mapped_tensor
from pipeline.patchsets.tracks import is_track_folder, load_tracks
from trainer.architectures import INPUT

# pages of the mapped file a process keeps in its page tables before it lets them go again
# (`PatchData.gather`): they stay in the page cache, so this bounds the process's RSS only
RESIDENT_BUDGET = 512 << 20
MADV_DONTNEED = 4  # Linux and macOS
FAULT_AROUND = 64 << 10  # Linux's default fault_around_bytes


def file_backed(tensor: torch.Tensor) -> bool:
    """Whether a tensor's bytes lie in a mapping of a file (Linux: /proc/self/maps); False
    where that cannot be told. Only such memory may be unmapped and read again: dropping
    anonymous memory would zero it."""
    ptr = tensor.untyped_storage().data_ptr()
    try:
        with open("/proc/self/maps") as f:
            for line in f:
                fields = line.split()
                lo, hi = (int(x, 16) for x in fields[0].split("-"))
                if lo <= ptr < hi:
                    return len(fields) > 5 and fields[5].startswith("/")
    except OSError:
        pass
    return False


@functools.cache
def _libc():
    """The C library (for madvise), looked up once: `find_library` runs ldconfig."""
    try:
        return ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
    except OSError:
        return None


def _unmap(tensor: torch.Tensor) -> None:
    """Drop a file-mapped tensor's pages from this process's page tables (MADV_DONTNEED):
    the next touch reads them again, from the page cache when they are still there."""
    libc = _libc()
    if libc is None:
        return
    storage = tensor.untyped_storage()
    start = storage.data_ptr() - storage.data_ptr() % mmap.PAGESIZE
    length = storage.data_ptr() + storage.nbytes() - start
    libc.madvise(ctypes.c_void_p(start), ctypes.c_size_t(length), MADV_DONTNEED)


class DenseIndex:
    """Sets as rows of a table (N, m) of patch indices, -1 where a set has no patch (AMOS:
    a view with fewer images than the file's longest)."""

    def __init__(self, table: np.ndarray):
        self.table = table
        self.counts = (table >= 0).sum(1)

    def rows(self, sets: np.ndarray) -> np.ndarray:
        """int64 (B, w): the patch indices of `sets`, -1 where absent."""
        return self.table[sets]

    def valid(self, sets: np.ndarray) -> np.ndarray:
        """bool (B, w): where `sets` have a patch (`rows(sets) >= 0`)."""
        return self.table[sets] >= 0

    def at(self, sets: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """int64 (B, n): the patches of `sets` (B,) in columns `cols` (B, n), -1 where absent."""
        return self.table[sets[:, None], cols]

    def common(self, sets: np.ndarray) -> np.ndarray:
        """The columns every one of `sets` has."""
        return np.nonzero((self.table[sets] >= 0).all(0))[0]

    def entries(self, sets: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every patch of `sets`: (its set, its column, its index), flat."""
        rows, cols = np.nonzero(self.table[sets] >= 0)
        return sets[rows], cols, self.table[sets[rows], cols]


class TrackIndex:
    """Sets as runs of positions: set t is positions offsets[t] : offsets[t + 1], column c of
    it position offsets[t] + c, whose patch is `order[position]` (`order` None: the patches
    are stored track by track, as a track folder keeps them)."""

    def __init__(self, offsets: np.ndarray, order: np.ndarray | None = None):
        self.offsets, self.order = np.asarray(offsets, np.int64), order
        self.counts = np.diff(self.offsets)
        # rows are as wide as the longest track, as a table's would be: the samplers' random
        # draws depend on the width, so a file and its track folder train alike
        self.width = int(self.counts.max()) if len(self.counts) else 0

    def _patch(self, position: np.ndarray) -> np.ndarray:
        return position if self.order is None else self.order[position]

    def rows(self, sets: np.ndarray) -> np.ndarray:
        cols = np.arange(self.width)
        return self.at(sets, np.broadcast_to(cols, (len(sets), len(cols))))

    def valid(self, sets: np.ndarray) -> np.ndarray:
        return np.arange(self.width) < self.counts[sets][:, None]

    def at(self, sets: np.ndarray, cols: np.ndarray) -> np.ndarray:
        inside = (cols >= 0) & (cols < self.counts[sets][:, None])
        position = np.where(inside, self.offsets[sets][:, None] + cols, 0)
        return np.where(inside, self._patch(position), -1)

    def common(self, sets: np.ndarray) -> np.ndarray:
        return np.arange(int(self.counts[sets].min()) if len(sets) else 0)

    def entries(self, sets: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        counts = self.counts[sets]
        rep = np.repeat(sets, counts)
        cols = np.arange(len(rep)) - np.repeat(np.cumsum(counts) - counts, counts)
        return rep, cols, self._patch(self.offsets[rep] + cols)


@dataclass
class PatchData:
    name: str  # the file it came from
    kind: str  # "amos" (96 x 96 patch sets of views) or "brown" (64 x 64)
    patches: torch.Tensor  # uint8 (P, C, S, S) on the host, memory-mapped from the file
    index: DenseIndex | TrackIndex  # each set's patches
    groups: np.ndarray  # int64 (N_sets,): source view of each set (Brown: all 0)
    view_names: list[str]
    collisions: list[list[int]] | None = None
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))
    images: np.ndarray | None = None  # int64 (P,): source image of each patch, where known
    _buffer: torch.Tensor | None = field(default=None, repr=False)
    _copied: object = field(default=None, repr=False)  # CUDA event: last copy out of _buffer
    # file-backed patches: their touched pages are let go every RESIDENT_BUDGET bytes read,
    # so that training on a set larger than memory keeps a bounded RSS
    _mapped: bool | None = field(default=None, repr=False)
    _touched: int = field(default=0, repr=False)

    def _read(self, n: int) -> None:
        if self._mapped is None:
            self._mapped = file_backed(self.patches)
        if not self._mapped:
            return
        # a fault maps its neighbours too when they are cached ("fault-around", 64 KB by
        # default on Linux), so a 9 KB patch can cost 64 KB of RSS: count that
        per = max(FAULT_AROUND, (self.patches[0].nbytes // mmap.PAGESIZE + 2) * mmap.PAGESIZE)
        self._touched += n * per
        if self._touched > RESIDENT_BUDGET:
            _unmap(self.patches)
            self._touched = 0

    @property
    def n_sets(self) -> int:
        return len(self.index.counts)

    @property
    def channels(self) -> int:
        """Channels of a patch: 1 grey, 3 RGB."""
        return int(self.patches.shape[1])

    def usable(self, positives: int) -> np.ndarray:
        """Indices of the sets that have at least `positives` patches."""
        return np.nonzero(self.index.counts >= positives)[0]

    def gather(self, sets: np.ndarray, cols: np.ndarray) -> torch.Tensor:
        """uint8 (B, n, C, S, S) patches of `sets` (B,) in columns `cols` (B, n), on the
        device."""
        idx = self.index.at(sets, cols)
        if (idx < 0).any():
            raise IndexError("a sampler chose a column where a set has no patch")
        flat = torch.from_numpy(np.ascontiguousarray(idx.reshape(-1)))
        shape = (len(flat), *self.patches.shape[1:])
        self._read(len(flat))
        if self.device.type == "cpu":
            return self.patches[flat].reshape(*idx.shape, *shape[1:])
        cuda = self.device.type == "cuda"
        if self._copied is not None:
            self._copied.synchronize()  # the last batch's copy has left the buffer
        buf = self._buffer
        if buf is None or buf.shape[0] < shape[0]:
            # pinned, so that the copy below is asynchronous
            buf = torch.empty(shape, dtype=torch.uint8, pin_memory=cuda)
            self._buffer = buf
        out = buf[: shape[0]]
        torch.index_select(self.patches, 0, flat, out=out)
        moved = out.to(self.device, non_blocking=cuda)
        if cuda:
            self._copied = torch.cuda.Event()
            self._copied.record(torch.cuda.current_stream(self.device))  # where the copy runs
        return moved.reshape(*idx.shape, *shape[1:])


def load_amos(
    path: str, device: torch.device | str = "cpu", views: Sequence[str] = ()
) -> PatchData:
    """An AMOS Patches file (2020 dict or 2019 tuple) as PatchData; with `views` (names in
    its view_names), the other views' sets keep their place but no patch, so no sampler
    draws them and per-set figures still line up with the file."""
    data = load_patches(path)
    ps = data["patch_sets"]
    n, m = ps.shape[:2]
    if n == 0:
        raise PatchFileError(f"{path} holds no patch sets")
    if ps.shape[-1] != ps.shape[-2] or ps.shape[-1] < INPUT:
        raise PatchFileError(
            f"{path}: patches must be square and at least {INPUT} px, got {tuple(ps.shape[-2:])}"
        )
    mask = data["patches_mask"].numpy()
    table = np.where(mask, np.arange(n * m).reshape(n, m), -1)
    cams = data["cam_idxs"].numpy().astype(np.int64)
    if views:
        names = list(data["view_names"])
        unknown = sorted(set(views) - set(names))
        if unknown:
            raise PatchFileError(
                f"{path} has no view {', '.join(unknown[:5])} (its {len(names)} views: "
                f"{', '.join(names[:5])}{', ...' if len(names) > 5 else ''})"
            )
        table[~np.isin(cams, [names.index(v) for v in views])] = -1
    return PatchData(
        path,
        "amos",
        ps.reshape(n * m, *ps.shape[-3:]),  # a view of the mapped file: nothing read yet
        DenseIndex(table),
        cams,
        list(data["view_names"]),
        data.get("collisions"),
        torch.device(device),
    )


MAX_ID_FILE = 1 << 30  # bytes: UBC's largest interest.txt is ~20 MB


def read_image_ids(path: str, n: int) -> np.ndarray:
    """int64 (n,): an `.npy` of integers (what `save_brown` writes beside a file), or the
    first column of a text file of one line per patch (UBC's interest.txt: image id, x, y,
    orientation, scale)."""
    if not os.path.isfile(path):
        raise PatchFileError(f"{path}: no such file (the source image ids)")
    if os.path.getsize(path) > MAX_ID_FILE:
        raise PatchFileError(f"{path}: over {MAX_ID_FILE >> 20} MB, not an id list")
    try:
        if path.endswith(".npy"):
            ids = np.load(path, allow_pickle=False)
            if ids.ndim != 1 or not np.issubdtype(ids.dtype, np.integer):
                raise ValueError(f"{ids.dtype} {ids.shape}, not integers (N,)")
            ids = ids.astype(np.int64)
        else:
            ids = np.loadtxt(path, usecols=0, dtype=np.int64, ndmin=1)
    except ValueError as exc:
        raise PatchFileError(f"{path}: not one integer image id per line ({exc})") from None
    if len(ids) != n:
        raise PatchFileError(f"{path}: {len(ids)} image ids for {n} patches")
    return ids


def load_brown(path: str, device: torch.device | str = "cpu", images: str = "") -> PatchData:
    """A Brown/PhotoTour tuple (patches uint8 (N, 64, 64), labels (N,), matches) or a track
    folder (`pipeline.patchsets.tracks`) as PatchData: one set per label. Source image ids
    (for the images sampler) come from `images` (`read_image_ids`), else from the folder's
    `images.npy` or the `.images.npy` beside the file where there is one
    (`pipeline.patchsets.file.brown_images_path`)."""
    if is_track_folder(path):
        t = load_tracks(path)
        patches, index = mapped_tensor(t["patches"]), TrackIndex(t["offsets"])
        ids = None if images else t["images"]
    else:
        obj = load_mapped(path)
        if not isinstance(obj, (tuple, list)) or len(obj) < 2:
            raise PatchFileError(f"{path}: not a Brown tuple (patches, labels[, matches])")
        patches, labels = obj[0], obj[1]
        if patches.dtype != torch.uint8 or patches.ndim != 3 or len(labels) != len(patches):
            raise PatchFileError(
                f"{path}: Brown patches must be uint8 (N, H, W) with one label "
                f"each, got {patches.dtype} {tuple(patches.shape)}"
            )
        order, _, counts = group_by_label(labels.numpy())
        index = TrackIndex(np.concatenate([[0], np.cumsum(counts)]), order)
        beside = brown_images_path(path)
        ids = None
        if not images and os.path.exists(beside):
            ids = read_image_ids(beside, len(patches))
    if len(patches) == 0:
        raise PatchFileError(f"{path} holds no patches")
    if images:
        ids = read_image_ids(images, len(patches))
    return PatchData(
        path,
        "brown",
        patches[:, None],  # (P, 1, S, S): a view, nothing read
        index,
        np.zeros(len(index.counts), np.int64),
        ["brown"],
        device=torch.device(device),
        images=None if ids is None else np.asarray(ids),
    )


def load_dataset(
    path: str,
    kind: str,
    device: torch.device | str = "cpu",
    images: str = "",
    views: Sequence[str] = (),
) -> PatchData:
    """Load one training dataset of the given kind ("amos" or "brown"; `images`: a Brown
    set's source image ids, `read_image_ids`; `views`: the AMOS views to train on)."""
    if kind == "amos":
        return load_amos(path, device, views)
    return load_brown(path, device, images)
