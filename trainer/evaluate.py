"""Evaluation (thesis: "Evaluation"): AMOS Patches test mAP, HPatches matching mAP for a
standard HPatches folder, FPR95 on Brown-format pairs — each for the model and for an OpenCV
SIFT descriptor computed on the same patches (the baseline row of the thesis' final table).
"""

from __future__ import annotations

import glob
import os

import cv2
import numpy as np
import torch

from pipeline.patchsets.file import PatchFileError, load_mapped, load_patches, luminance
from pipeline.patchsets.folder import mapped_tensor
from pipeline.patchsets.tracks import is_track_folder, load_tracks
from trainer.augment import CROP, to_input
from trainer.hpatches import Describe, read_stack, retrieval, verification
from trainer.metrics import amos_test_map, fpr95, matching_ap
from trainer.models import HardNetFamily

HPATCHES_LEVELS = ("e", "h", "t")  # easy, hard, tough
HPATCHES_SPLITS = {"illum": "i_", "view": "v_", "full": ""}


def model_describer(
    model: torch.nn.Module, device: torch.device | str = "cpu", batch: int = 1024
) -> Describe:
    """Descriptors of uint8 patches ((N, S, S) grey or (N, C, S, S)) from `model` in eval
    mode, `batch` patches at a time, given the channels the model takes
    (`trainer.augment.to_channels`)."""

    def describe(patches: torch.Tensor, kind: str) -> np.ndarray:
        model.eval()
        out = []
        with torch.no_grad():
            for i in range(0, len(patches), batch):
                x = to_input(
                    patches[i : i + batch].to(device),
                    kind,
                    model.input_size,
                    getattr(model, "in_channels", 1),
                )
                out.append(model(x).float().cpu().numpy())
        return (
            np.concatenate(out)
            if out
            else np.zeros((0, int(getattr(model, "dim", 128))), np.float32)
        )

    return describe


def sift_describe(patches: torch.Tensor, kind: str) -> np.ndarray:
    """OpenCV SIFT descriptors (L2-normalised) of the window the network sees:
    one keypoint at the patch centre, orientation 0, its 4x4 cells spanning the window (RGB
    patches: of their luminance)."""
    sift = cv2.SIFT_create()
    arr = _grey(patches)
    side = arr.shape[-1]
    window = CROP if kind == "amos" else side
    c = (side - 1) / 2
    kp = [cv2.KeyPoint(c, c, window / 6.0, 0)]  # SIFT's grid spans 4 cells of 3 * size/2
    out = np.zeros((len(arr), 128), np.float32)
    for i, p in enumerate(arr):
        _, d = sift.compute(np.ascontiguousarray(p), kp)
        out[i] = d[0]
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-8)


def pixels_describe(patches: torch.Tensor, kind: str) -> np.ndarray:
    """Raw pixels as a descriptor: the network's input (32 x 32, normalised per patch to zero
    mean and unit std), flattened and L2-normalised — the floor a learned descriptor must
    clear (normalised cross-correlation in L2 form); RGB patches: their luminance."""
    x = HardNetFamily.normalise_input(to_input(patches, kind, channels=1)).flatten(1)
    return torch.nn.functional.normalize(x, dim=1).numpy()


def _grey(patches: torch.Tensor) -> np.ndarray:
    """uint8 (N, S, S) grey of (N, S, S), (N, 1, S, S) or (N, 3, S, S) RGB patches."""
    arr = patches.cpu().numpy()
    if arr.ndim == 4 and arr.shape[1] == 3:
        return luminance(arr)
    return arr.reshape(len(arr), *arr.shape[-2:])


def amos_test(path: str, describe: Describe, max_sets: int = 0, n_images: int = 10) -> float:
    """AMOS Patches test mAP of a test file (all ordered pairs of the first `n_images`
    images per view); `max_sets` > 0 keeps the first sets of each view only (faster).
    Grey and RGB files alike: the describer gets the patches with their channels."""
    data = load_patches(path)
    ps, cams, mask = data["patch_sets"], data["cam_idxs"].numpy(), data["patches_mask"].numpy()
    m = min(n_images, ps.shape[1])
    if not mask[:, :m].all():
        raise PatchFileError(f"{path}: test views need {m} images in every set")
    keep = np.ones(len(ps), bool)
    if max_sets:
        for v in np.unique(cams):
            idx = np.nonzero(cams == v)[0]
            keep[idx[max_sets:]] = False
    sel = torch.from_numpy(np.nonzero(keep)[0])
    patches = ps[sel, :m]
    desc = describe(patches.reshape(-1, *patches.shape[-3:]), "amos")
    return amos_test_map(desc.reshape(len(sel), m, -1), cams[keep], m)


def hpatches(root: str, describe: Describe) -> dict[str, float]:
    """HPatches matching mAP per split (illum / view / full) and level (e / h / t) for a
    standard HPatches release folder (`<seq>/ref.png, e1..e5.png, h1..h5, t1..t5`, 65-px
    patches stacked vertically). Sequences x 5 images per level, then the mean over levels."""
    seqs = sorted(
        d
        for d in glob.glob(os.path.join(root, "*"))
        if os.path.isdir(d) and os.path.exists(os.path.join(d, "ref.png"))
    )
    if not seqs:
        raise FileNotFoundError(f"no HPatches sequences (folders with ref.png) under {root}")

    aps: dict[tuple[str, str], list[float]] = {}
    for seq in seqs:
        ref = describe(read_stack(os.path.join(seq, "ref.png")), "brown")
        for level in HPATCHES_LEVELS:
            for k in range(1, 6):
                other = describe(read_stack(os.path.join(seq, f"{level}{k}.png")), "brown")
                aps.setdefault((os.path.basename(seq), level), []).append(matching_ap(ref, other))
    out = {}
    for split, prefix in HPATCHES_SPLITS.items():
        per_level = []
        for level in HPATCHES_LEVELS:
            vals = [
                v for (s, lv), ap in aps.items() if lv == level and s.startswith(prefix) for v in ap
            ]
            if vals:
                out[f"hpatches_{split}_{level}"] = float(np.mean(vals))
                per_level.append(float(np.mean(vals)))
        if per_level:
            out[f"hpatches_{split}"] = float(np.mean(per_level))
    return out


def brown_fpr95(path: str, describe: Describe) -> float:
    """FPR at 95 % recall over the (i, j, is_same) pairs of a Brown-format file or a track
    folder (`pipeline.patchsets.tracks`); only the patches the pairs name are read."""
    if is_track_folder(path):
        t = load_tracks(path)
        patches, m = mapped_tensor(t["patches"]), t["matches"]
    else:
        obj = load_mapped(path)
        # a fourth element: the image ids files of an earlier version carried inside
        if not isinstance(obj, (tuple, list)) or len(obj) not in (3, 4):
            raise PatchFileError(f"{path}: not a Brown tuple (patches, labels, matches)")
        patches, m = obj[0], obj[2].numpy()
        if patches.dtype != torch.uint8 or patches.ndim != 3:
            raise PatchFileError(f"{path}: Brown patches must be uint8 (N, S, S)")
    if m.ndim != 2 or m.shape[1] != 3 or not len(m):
        raise PatchFileError(f"{path}: matches must be (M, 3) rows (i, j, is_same)")
    if m[:, :2].min() < 0 or m[:, :2].max() >= len(patches):
        raise PatchFileError(f"{path}: test pairs point outside the {len(patches)} patches")
    used = np.unique(m[:, :2])
    d = describe(patches[torch.from_numpy(used)], "brown")
    a, b = np.searchsorted(used, m[:, 0]), np.searchsorted(used, m[:, 1])
    return fpr95(np.linalg.norm(d[a] - d[b], axis=1), m[:, 2])


def evaluate_all(
    describe: Describe,
    amos: list[str] = (),
    hpatches_dir: str | None = None,
    brown: list[str] = (),
    max_sets: int = 0,
    hpatches_tasks: str | None = None,
    hpatches_split: str = "a",
) -> dict[str, float]:
    """Every benchmark given, as {name: value}: `amos_map/<file>`, `hpatches_*` (matching),
    with `hpatches_tasks` (hpatches-benchmark's tasks/ folder) also `verif_*` and `retr_*`
    on `hpatches_split` (`trainer.hpatches`), and `fpr95/<file>`."""
    out: dict[str, float] = {}
    for path in amos:
        out[f"amos_map/{os.path.basename(path)}"] = amos_test(path, describe, max_sets)
    if hpatches_dir:
        out.update(hpatches(hpatches_dir, describe))
        if hpatches_tasks:
            out.update(verification(hpatches_dir, hpatches_tasks, describe, hpatches_split))
            out.update(retrieval(hpatches_dir, hpatches_tasks, describe, hpatches_split))
    for path in brown:
        out[f"fpr95/{os.path.basename(path)}"] = brown_fpr95(path, describe)
    return out


def format_table(rows: dict[str, dict[str, float]]) -> str:
    """Rows (descriptor name -> results) as an aligned text table, mAP in percent."""
    keys = sorted({k for r in rows.values() for k in r})
    width = max([10] + [len(k) for k in keys])
    first = max([14] + [len(n) + 2 for n in rows])
    lines = ["descriptor".ljust(first) + "".join(k.rjust(width + 2) for k in keys)]
    for name, res in rows.items():
        cells = "".join((f"{100 * res[k]:.2f}" if k in res else "-").rjust(width + 2) for k in keys)
        lines.append(name.ljust(first) + cells)
    return "\n".join(lines)
