"""Dataset reduction (thesis: "Dataset Reduction"): run a trained model over sampled batches
without updating it, collect the per-set mean edge e_i = mean(d_pos - min(d_neg1, d_neg2)),
and keep sets in one order up to a patch budget:
  low     easiest first (e_i ascending)
  medium  closest to the mean edge first (|e_i - mean| ascending)
  high    hardest first (e_i descending)
Sets never drawn are left out. The reduced file keeps the source's format and view names.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from pipeline.config import ConfigError
from pipeline.patchsets.file import load_patches, save_patches
from trainer.config import DatasetSpec, TrainConfig
from trainer.session import Session

ORDERS = ("low", "medium", "high")


def set_edges(
    cfg: TrainConfig, state_dict: dict, data_path: str, n_batches: int = 100
) -> tuple[np.ndarray, np.ndarray]:
    """(mean edge per set, times drawn) of the AMOS file `data_path` under the model, with
    batches drawn as `cfg`'s sampler draws them (no augmentation or de-registration, no
    update: lr 0)."""
    cfg = dataclasses.replace(
        cfg,
        datasets=(DatasetSpec(data_path),),
        augment=False,
        deregister=0.0,
        pairs_per_epoch=n_batches * cfg.batch_size,
        epochs=1,
    )
    session = Session(cfg)
    session.model.load_state_dict(state_dict, strict=False)  # a PCA head is not needed here
    session.model.eval()
    n = session.datas[0].n_sets
    total, count = np.zeros(n), np.zeros(n)
    rng = session.rng(0)
    session.mixture.start_epoch(rng)
    with torch.no_grad():
        for k in range(n_batches):
            batch = session.batch(rng, k, k)
            _, edge = session.loss(batch.x)
            sets = batch.parts[0][1]
            np.add.at(total, sets, edge.cpu().numpy())
            np.add.at(count, sets, 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return total / count, count


def choose_sets(
    mean_edge: np.ndarray,
    count: np.ndarray,
    patches_per_set: np.ndarray,
    order: str,
    max_patches: int,
) -> np.ndarray:
    """Indices of the sets kept (sorted), in `order`, until `max_patches` are used."""
    if order not in ORDERS:
        raise ConfigError(f"order must be one of {', '.join(ORDERS)}, got {order!r}")
    seen = np.nonzero(count > 0)[0]
    e = mean_edge[seen]
    key = {"low": e, "high": -e, "medium": np.abs(e - e.mean())}[order]
    ranked = seen[np.argsort(key, kind="stable")]
    used = np.cumsum(patches_per_set[ranked])
    return np.sort(ranked[used <= max_patches])


def write_reduced(src: str, kept: np.ndarray, out: str) -> dict:
    """Write the sets `kept` of AMOS file `src` to `out` (collision lists remapped)."""
    data = load_patches(src)
    if not len(kept):
        raise ConfigError("the reduction keeps no sets: raise the patch budget")
    idx = torch.from_numpy(kept)
    collisions = None
    if data.get("collisions") is not None:
        new = {int(old): i for i, old in enumerate(kept)}
        collisions = [[new[c] for c in data["collisions"][int(k)] if c in new] for k in kept]
    save_patches(
        out,
        data["patch_sets"][idx].numpy(),
        data["LAFs"][idx].numpy(),
        data["cam_idxs"][idx].numpy(),
        data["view_names"],
        data["patches_mask"][idx].numpy(),
        collisions,
    )
    mask = data["patches_mask"][idx]
    return {"sets": len(kept), "patches": int(mask.sum()), "of_sets": len(data["cam_idxs"])}
