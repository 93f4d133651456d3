"""The AMOS Patches file formats: the single source of truth, written by the exporter and
read by the trainer.

2020 dict (default), saved with `torch.save`, loadable with `torch.load(weights_only=True)`:
  patch_sets    uint8 (N, n_imgs, C, 96, 96): C = 1 grey (the release's), 3 RGB (this tool's
                `modality rgb` export, channels in R, G, B order; thesis "Data Modality")
  LAFs          float32 (N, 2, 3), reference pixels, [[s, 0, x], [0, s, y]]
  cam_idxs      int64 (N,), index into view_names
  view_names    list[str], sorted view folder names
  patches_mask  bool (N, n_imgs): False where a view has fewer images than n_imgs (padding)
  collisions    optional list[list[int]]: per set, colliding sets of the same view
  format        "amos-patches/2020"
The 2019 release was a tuple (patch_sets, LAFs, cam_idxs); `load_patches` reads it too,
and the patch folder (`pipeline.patchsets.folder`: the same arrays as `.npy` files, for sets larger
than memory). `to_folder` and `to_file` convert between a file and a folder.
Brown / PhotoTour: a tuple (patches uint8 (N, 64, 64), labels int64 (N,), matches int64
(M, 3) rows (i, j, is_same)), as torchvision's PhotoTour keeps it.

torch is imported inside the functions: the rest of `pipeline` does not need it.
"""

from __future__ import annotations

import os

import numpy as np

from pipeline.patchsets.folder import (
    PatchFileError,
    PatchFolderWriter,
    is_patch_folder,
    load_folder,
)

FORMAT = "amos-patches/2020"
REQUIRED = ("patch_sets", "LAFs", "cam_idxs", "view_names", "patches_mask")
CHANNELS = (1, 3)  # grey, RGB
# R, G, B weights of the grey an RGB patch stands for where grey is wanted (ITU-R BT.601,
# what OpenCV's and libjpeg's colour -> grey conversions use)
LUMA = (0.299, 0.587, 0.114)


def luminance(patches: np.ndarray) -> np.ndarray:
    """uint8 (..., 3, S, S) RGB patches -> uint8 (..., S, S) grey (`LUMA`, rounded); the
    temporaries are grey-sized, not three float copies of the patches."""
    r, g, b = (patches[..., k, :, :] for k in range(3))
    grey = LUMA[0] * r.astype(np.float32)
    grey += LUMA[1] * g
    grey += LUMA[2] * b
    return np.clip(np.rint(grey, out=grey), 0, 255).astype(np.uint8)


def grey_sets(patch_sets: np.ndarray) -> np.ndarray:
    """uint8 (N, n_imgs, S, S) grey sets of (N, n_imgs, C, S, S) ones, C = 1 or 3."""
    return patch_sets[:, :, 0] if patch_sets.shape[2] == 1 else luminance(patch_sets)


def _atomic_save(obj, path: str) -> None:
    """torch.save streamed into a temporary name, then one rename.

    Saving to a path names the zip's inner folder after that file, so saving to a temporary
    *path* would make equal data give different bytes; an open file object always uses
    "archive", and torch streams into it record by record, so peak memory stays the data
    itself (a BytesIO in between doubled it). A reader that has the old file mapped keeps
    its pages: the rename replaces the name, never the bytes under it.
    """
    import torch

    tmp = f"{path}.tmp-{os.getpid()}"
    try:
        with open(tmp, "wb") as f:
            torch.save(obj, f)
        os.replace(tmp, path)
    except BaseException as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        # torch reports a failed write of its writer as a RuntimeError ("unexpected pos");
        # the OSError (a full disk) is in the chain: raise that, so callers can say so
        cause = exc
        while cause is not None and not isinstance(cause, OSError):
            cause = cause.__cause__ or cause.__context__
        if cause is not None and cause is not exc:
            raise cause from None
        raise


def save_patches(
    path: str,
    patch_sets: np.ndarray,
    lafs: np.ndarray,
    cam_idxs: np.ndarray,
    view_names: list[str],
    patches_mask: np.ndarray,
    collisions: list[list[int]] | None = None,
) -> None:
    """Validate and write a 2020 AMOS Patches file atomically."""
    import torch

    data = {
        "format": FORMAT,
        "patch_sets": torch.from_numpy(np.ascontiguousarray(patch_sets)),
        "LAFs": torch.from_numpy(np.ascontiguousarray(lafs, np.float32)),
        "cam_idxs": torch.from_numpy(np.ascontiguousarray(cam_idxs, np.int64)),
        "view_names": list(view_names),
        "patches_mask": torch.from_numpy(np.ascontiguousarray(patches_mask, bool)),
    }
    if collisions is not None:
        data["collisions"] = [list(map(int, c)) for c in collisions]
    validate(data)
    _atomic_save(data, path)


def validate(data: dict) -> dict:
    """Check shapes, dtypes and consistency of a 2020 dict; returns it."""
    import torch

    missing = [k for k in REQUIRED if k not in data]
    if missing:
        raise PatchFileError(f"not an AMOS Patches file: missing {', '.join(missing)}")
    ps, lafs, cams, mask = (data[k] for k in ("patch_sets", "LAFs", "cam_idxs", "patches_mask"))
    if ps.dtype != torch.uint8 or ps.ndim != 5 or ps.shape[2] not in CHANNELS:
        raise PatchFileError(
            "patch_sets must be uint8 (N, n_imgs, C, H, W), C 1 (grey) or 3 (RGB), got "
            f"{ps.dtype} {tuple(ps.shape)}"
        )
    n, m = ps.shape[:2]
    if tuple(lafs.shape) != (n, 2, 3) or not lafs.is_floating_point():
        raise PatchFileError(f"LAFs must be float (N, 2, 3), got {lafs.dtype} {tuple(lafs.shape)}")
    if tuple(cams.shape) != (n,) or cams.dtype != torch.int64:
        raise PatchFileError(f"cam_idxs must be int64 (N,), got {cams.dtype} {tuple(cams.shape)}")
    if tuple(mask.shape) != (n, m) or mask.dtype != torch.bool:
        raise PatchFileError(
            f"patches_mask must be bool (N, n_imgs), got {mask.dtype} {tuple(mask.shape)}"
        )
    if n and (int(cams.min()) < 0 or int(cams.max()) >= len(data["view_names"])):
        raise PatchFileError("cam_idxs point outside view_names")
    return data


def load_mapped(path: str):
    """`torch.load(path, weights_only=True)` with the tensors memory-mapped; files in the
    pre-zip format (torch < 1.6) cannot be mapped and are read whole. PatchFileError for
    anything torch cannot read.

    torch maps copy-on-write, which the kernel charges against its commit limit: a file
    larger than memory is refused (ENOMEM) and is then mapped shared instead. Nothing writes
    into patch tensors (a batch is a copy); a shared mapping would carry such a write into
    the file, which is why it is only the fallback — patch folders map read-only."""
    import mmap

    import torch

    try:
        try:
            return torch.load(path, weights_only=True, mmap=True)
        except RuntimeError as exc:
            if "zipfile" in str(exc):
                return torch.load(path, weights_only=True)
            if "Cannot allocate memory" not in str(exc):
                raise
            with torch.serialization.set_default_mmap_options(mmap.MAP_SHARED):
                return torch.load(path, weights_only=True, mmap=True)
    except Exception as exc:  # torch raises several kinds for non-torch files
        raise PatchFileError(f"cannot read {path}: {exc}") from None


def load_patches(path: str) -> dict:
    """Read a 2020 dict or a 2019 tuple (upgraded to the 2020 keys, mask all True).

    The tensors are memory-mapped, not read: a file larger than memory opens at once, and
    only the pages a reader touches (the sets a batch gathers) come from disk."""
    import torch

    if is_patch_folder(path):
        return validate(load_folder(path))
    obj = load_mapped(path)
    if isinstance(obj, (tuple, list)) and len(obj) == 3:  # the 2019 release
        ps, lafs, cams = obj
        n_views = int(cams.max()) + 1 if len(cams) else 0
        obj = {
            "format": "amos-patches/2019",
            "patch_sets": ps,
            "LAFs": lafs,
            "cam_idxs": cams.long(),
            "view_names": [str(i) for i in range(n_views)],
            "patches_mask": torch.ones(ps.shape[:2], dtype=torch.bool),
        }
    if not isinstance(obj, dict):
        raise PatchFileError(f"{path}: not an AMOS Patches file ({type(obj).__name__})")
    if obj.get("format", FORMAT) not in (FORMAT, "amos-patches/2019"):
        raise PatchFileError(f"{path}: unsupported version {obj.get('format')!r}")
    return validate(obj)


class PatchSink:
    """The sets of one file, added block by block: held and saved as one `.pt` file while
    they fit `budget` bytes, written into a patch folder once they do not (or always, with
    `mode="folder"`; never, with `mode="file"`). `close` returns the path written."""

    def __init__(
        self,
        file: str,
        folder: str,
        n_imgs: int,
        patch: int,
        view_names: list[str],
        mode: str = "auto",
        budget: int = 4 << 30,
        channels: int = 1,
    ):
        if mode not in ("auto", "file", "folder"):
            raise ValueError(f"mode must be auto, file or folder, not {mode!r}")
        self.file, self.folder, self.mode, self.budget = file, folder, mode, budget
        self.shape, self.view_names = (n_imgs, patch, channels), list(view_names)
        self.blocks: list[tuple] = []
        self.held = 0  # bytes of patches held
        self.writer: PatchFolderWriter | None = None

    def _spill(self) -> None:
        n_imgs, patch, channels = self.shape
        self.writer = PatchFolderWriter(
            self.folder, n_imgs, patch, self.view_names, channels=channels
        )
        for block in self.blocks:
            self.writer.add(*block)
        self.blocks, self.held = [], 0

    def add(self, patch_sets, lafs, cam_idxs, patches_mask) -> None:
        """Append a block of sets."""
        if self.writer is not None:
            self.writer.add(patch_sets, lafs, cam_idxs, patches_mask)
            return
        self.blocks.append((patch_sets, lafs, cam_idxs, patches_mask))
        self.held += patch_sets.nbytes
        if self.mode == "folder" or (self.mode == "auto" and self.held > self.budget):
            self._spill()

    def close(self, collisions: list[list[int]] | None = None) -> str:
        if self.writer is None and self.mode == "folder":
            self._spill()  # no block at all
        if self.writer is not None:
            return self.writer.close(collisions)
        n_imgs, patch, channels = self.shape
        parts = list(zip(*self.blocks)) or [
            [np.zeros((0, n_imgs, channels, patch, patch), np.uint8)],
            [np.zeros((0, 2, 3), np.float32)],
            [np.zeros(0, np.int64)],
            [np.zeros((0, n_imgs), bool)],
        ]
        ps, lafs, cams, mask = (np.concatenate(p) for p in parts)
        self.blocks = []
        save_patches(self.file, ps, lafs, cams, self.view_names, mask, collisions)
        return self.file

    def abort(self) -> None:
        if self.writer is not None:
            self.writer.abort()
        self.blocks = []


def to_folder(src: str, dst: str, chunk: int = 1024) -> str:
    """Convert an AMOS Patches file (or folder) into a patch folder, `chunk` sets at a
    time: memory stays one chunk whatever the file's size."""
    data = load_patches(src)
    ps = data["patch_sets"]
    with PatchFolderWriter(
        dst, ps.shape[1], ps.shape[-1], data["view_names"], channels=ps.shape[2]
    ) as w:
        for start in range(0, len(ps), chunk):
            part = slice(start, start + chunk)
            w.add(
                *(data[k][part].numpy() for k in ("patch_sets", "LAFs", "cam_idxs", "patches_mask"))
            )
        return w.close(data.get("collisions"))


def to_file(src: str, dst: str) -> str:
    """Convert a patch folder (or file) into a 2020 AMOS Patches file. The arrays are
    streamed from the mapped folder into the file: memory stays small, and the file is the
    one `save_patches` writes for the same data, byte for byte."""
    data = load_patches(src)
    save_patches(
        dst,
        data["patch_sets"].numpy(),
        data["LAFs"].numpy(),
        data["cam_idxs"].numpy(),
        data["view_names"],
        data["patches_mask"].numpy(),
        data.get("collisions"),
    )
    return dst


def save_brown(
    path: str,
    patches: np.ndarray,
    labels: np.ndarray,
    matches: np.ndarray,
    images: np.ndarray | None = None,
) -> None:
    """Write a Brown/PhotoTour-style tuple (64x64 patches, labels, matches) atomically, the
    three elements torchvision's PhotoTour and the public HardNet code unpack; with `images`
    (the source image id of each patch: UBC's interest.txt, a COLMAP image id, an AMOS view's
    image), those go beside it as `brown_images_path(path)` (int64 .npy), which the trainer
    reads for the "images" sampler."""
    import torch

    if patches.dtype != np.uint8 or patches.ndim != 3:
        raise PatchFileError("Brown patches must be uint8 (N, 64, 64)")
    if images is not None and len(images) != len(patches):
        raise PatchFileError(f"{len(images)} image ids for {len(patches)} patches")
    parts = (
        torch.from_numpy(patches),
        torch.from_numpy(labels.astype(np.int64)),
        torch.from_numpy(matches.astype(np.int64)),
    )
    side = brown_images_path(path)
    if images is not None:
        tmp = f"{side}.tmp-{os.getpid()}.npy"
        np.save(tmp, np.asarray(images, np.int64))
        os.replace(tmp, side)
    elif os.path.exists(side):
        os.remove(side)  # ids of the file this one replaces
    _atomic_save(parts, path)


def is_brown_file(path: str) -> bool:
    """Whether `path` is a Brown/PhotoTour tuple file (patches (N, S, S), labels, matches),
    not an AMOS Patches file (whose 2019 tuple holds 5-D patch sets)."""
    if not os.path.isfile(path):
        return False
    try:
        obj = load_mapped(path)
    except PatchFileError:
        return False
    return isinstance(obj, (tuple, list)) and len(obj) == 3 and getattr(obj[0], "ndim", 0) == 3


def group_by_label(labels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Brown patches by label: (order, the labels increasing, patches per label), where
    `order` lists the patch indices label by label, each label's in file order (stable)."""
    labels = np.asarray(labels, np.int64)
    order = np.argsort(labels, kind="stable")
    uniq, counts = np.unique(labels[order], return_counts=True)
    return order, uniq, counts


def brown_images_path(path: str) -> str:
    """Where a Brown file's source image ids live: `train_brown.pt` ->
    `train_brown.images.npy`."""
    return os.path.splitext(path)[0] + ".images.npy"


def brown_images(mask: np.ndarray, cams: np.ndarray) -> np.ndarray:
    """The source image id of each patch `to_brown` writes (same order): view x images per
    set + column, so the patches of one AMOS image share an id."""
    sets, cols = np.nonzero(mask)
    return np.asarray(cams, np.int64)[sets] * mask.shape[1] + cols


def to_brown(
    patch_sets: np.ndarray, mask: np.ndarray, n_pairs: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Brown-style data from patch sets ((N, n, S, S), or (N, n, C, S, S) as a file holds
    them: RGB as its luminance, a set at a time): 64x64 patches, label = set index, and
    `n_pairs` test pairs, half of them positive (same set, two images) and half negative."""
    import cv2

    rows, labels = [], []
    for k, (ps, mk) in enumerate(zip(patch_sets, mask)):
        ps = ps[mk]
        if ps.ndim == 4:
            ps = ps[:, 0] if ps.shape[1] == 1 else luminance(ps)
        for p in ps:
            rows.append(cv2.resize(p.reshape(p.shape[-2:]), (64, 64), interpolation=cv2.INTER_AREA))
            labels.append(k)
    patches, labels = np.array(rows, np.uint8).reshape(-1, 64, 64), np.array(labels, np.int64)
    by_label: dict[int, list[int]] = {}
    for i, lab in enumerate(labels):
        by_label.setdefault(int(lab), []).append(i)
    multi = [v for v in by_label.values() if len(v) > 1]
    pairs = []
    for t in range(n_pairs):
        if t % 2 == 0 and multi:
            grp = multi[int(rng.integers(len(multi)))]
            i, j = rng.choice(grp, 2, replace=False)
            pairs.append((i, j, 1))
        else:
            i, j = rng.integers(len(labels), size=2)
            while labels[i] == labels[j]:
                j = int(rng.integers(len(labels)))
            pairs.append((i, j, 0))
    return patches, labels, np.array(pairs, np.int64).reshape(-1, 3)


# The files of an export folder (the curator writes them, the trainer reads them):
EXPORT_FILES = {
    "train": "train_patches.pt",
    "test": "test_patches.pt",
    # the same sets as a patch folder (`pipeline.patchsets.folder`), when they exceed the budget
    "train_folder": "train_patches",
    "test_folder": "test_patches",
    "brown": "train_brown.pt",
    "manifest": "manifest.json",
}  # here and nowhere else
