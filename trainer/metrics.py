"""Evaluation measures (thesis: "Evaluation"): HPatches-protocol matching AP / mAP, the AMOS
Patches test mAP, and FPR at 95 % recall for Brown-format pairs. numpy only."""
from __future__ import annotations

import numpy as np


def _distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d2 = (a * a).sum(1)[:, None] + (b * b).sum(1)[None] - 2 * a @ b.T
    return np.sqrt(np.maximum(d2, 0))


def matching_ap(query: np.ndarray, database: np.ndarray) -> float:
    """HPatches matching AP: query i's nearest neighbour in `database` is correct when it is
    database[i]; queries ranked by that distance (nearest first, ties in query order), all N
    queries count as positives, AP = trapezoidal area under precision-recall from (0, 1)."""
    n = len(query)
    if n == 0 or query.shape != database.shape:
        raise ValueError(f"need two (N > 0, d) arrays of equal shape, got {query.shape} and "
                         f"{database.shape}")
    D = _distances(query.astype(np.float64), database.astype(np.float64))
    nn = D.argmin(axis=1)
    order = np.argsort(D[np.arange(n), nn], kind="stable")
    correct = (nn == np.arange(n))[order]
    tp = np.cumsum(correct)
    fp = np.cumsum(~correct)
    precision = np.r_[1.0, tp / (tp + fp)]
    recall = np.r_[0.0, tp / n]
    return float(np.trapezoid(precision, recall))


def amos_test_map(descriptors: np.ndarray, cam_idxs: np.ndarray, n_images: int = 10) -> float:
    """AMOS Patches test mAP: per view, all ordered pairs (a, b) of its first `n_images`
    images; queries = the view's sets in image a, database = the same sets in image b.
    `descriptors`: (N_sets, n_imgs, d). The mean over (view, pair)."""
    aps = []
    for v in np.unique(cam_idxs):
        desc = descriptors[cam_idxs == v][:, :n_images]
        m = desc.shape[1]
        aps += [matching_ap(desc[:, a], desc[:, b]) for a in range(m) for b in range(m)
                if a != b]
    return float(np.mean(aps)) if aps else float("nan")


def fpr95(distances: np.ndarray, is_same: np.ndarray) -> float:
    """False-positive rate at the distance where 95 % of the positive pairs are accepted."""
    is_same = is_same.astype(bool)
    if not is_same.any() or is_same.all():
        raise ValueError("FPR95 needs both positive and negative pairs")
    threshold = np.quantile(distances[is_same], 0.95, method="higher")
    accepted = distances <= threshold
    fp = np.sum(accepted & ~is_same)
    return float(fp / np.sum(~is_same))
