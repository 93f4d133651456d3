"""Training data as one shape for every source: patch sets with an index table.

An AMOS Patches file (read through `pipeline.patchfile`, the format's single source of truth)
becomes flat uint8 patches plus a table (N_sets, n_imgs) of indices into them (-1 where the
set has no patch: padding); a Brown/PhotoTour tuple becomes the same with one row per 3D
point (label). Samplers draw rows and columns of the table; the patches stay on the training
device and are gathered there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from pipeline.patchfile import PatchFileError, load_patches
from trainer.architectures import INPUT


@dataclass
class PatchData:
    name: str  # the file it came from
    kind: str  # "amos" (96 x 96 patch sets of views) or "brown" (64 x 64)
    patches: torch.Tensor  # uint8 (P, S, S), on the training device
    table: np.ndarray  # int64 (N_sets, m): index into `patches`, -1 where absent
    groups: np.ndarray  # int64 (N_sets,): source view of each set (Brown: all 0)
    view_names: list[str]
    collisions: list[list[int]] | None = None

    @property
    def n_sets(self) -> int:
        return len(self.table)

    @property
    def valid(self) -> np.ndarray:
        """bool (N_sets, m): where a set has a patch."""
        return self.table >= 0

    def usable(self, positives: int) -> np.ndarray:
        """Indices of the sets that have at least `positives` patches."""
        return np.nonzero(self.valid.sum(1) >= positives)[0]

    def gather(self, sets: np.ndarray, cols: np.ndarray) -> torch.Tensor:
        """uint8 (B, n, S, S) patches of `sets` (B,) in columns `cols` (B, n)."""
        idx = self.table[sets[:, None], cols]
        if (idx < 0).any():
            raise IndexError("a sampler chose a column where a set has no patch")
        flat = torch.from_numpy(idx.reshape(-1)).to(self.patches.device)
        return self.patches[flat].reshape(*idx.shape, *self.patches.shape[1:])


def load_amos(path: str, device: torch.device | str = "cpu") -> PatchData:
    """An AMOS Patches file (2020 dict or 2019 tuple) as PatchData."""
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
    return PatchData(
        path,
        "amos",
        ps.reshape(n * m, *ps.shape[-2:]).to(device),
        table,
        data["cam_idxs"].numpy().astype(np.int64),
        list(data["view_names"]),
        data.get("collisions"),
    )


def load_brown(path: str, device: torch.device | str = "cpu") -> PatchData:
    """A Brown/PhotoTour tuple (patches uint8 (N, 64, 64), labels (N,), matches) as
    PatchData: one set per label."""
    try:
        obj = torch.load(path, weights_only=True)
    except Exception as exc:
        raise PatchFileError(f"cannot read {path}: {exc}") from None
    if not isinstance(obj, (tuple, list)) or len(obj) < 2:
        raise PatchFileError(f"{path}: not a Brown tuple (patches, labels[, matches])")
    patches, labels = obj[0], obj[1]
    if patches.dtype != torch.uint8 or patches.ndim != 3 or len(labels) != len(patches):
        raise PatchFileError(
            f"{path}: Brown patches must be uint8 (N, H, W) with one label "
            f"each, got {patches.dtype} {tuple(patches.shape)}"
        )
    if len(patches) == 0:
        raise PatchFileError(f"{path} holds no patches")
    labels = labels.numpy().astype(np.int64)
    order = np.argsort(labels, kind="stable")
    uniq, start, count = np.unique(labels[order], return_index=True, return_counts=True)
    table = np.full((len(uniq), int(count.max())), -1, np.int64)
    col = np.arange(len(order)) - np.repeat(start, count)
    table[np.repeat(np.arange(len(uniq)), count), col] = order
    return PatchData(
        path, "brown", patches.to(device), table, np.zeros(len(uniq), np.int64), ["brown"]
    )


def load_dataset(path: str, kind: str, device: torch.device | str = "cpu") -> PatchData:
    """Load one training dataset of the given kind ("amos" or "brown")."""
    return load_amos(path, device) if kind == "amos" else load_brown(path, device)
