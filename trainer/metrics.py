"""Evaluation measures (thesis: "Evaluation"): HPatches-protocol matching AP / mAP, the AMOS
Patches test mAP, and FPR at 95 % recall for Brown-format pairs. numpy only."""

from __future__ import annotations

import numpy as np


def nearest(
    query: np.ndarray, database: np.ndarray, block: int = 1024
) -> tuple[np.ndarray, np.ndarray]:
    """Per query row, the index of its nearest database row (the first on ties) and the
    Euclidean distance to it, computed exactly as sqrt(sum((q - d)^2)) like
    hpatches-benchmark's cdist: the a² + b² - 2ab shortcut turns exact zeros (duplicated
    descriptors) into ~1e-8 noise that re-orders tied queries. In row blocks, so memory stays
    block x N."""
    from scipy.spatial.distance import cdist  # scikit-learn's dependency

    nn = np.empty(len(query), np.int64)
    dist = np.empty(len(query), np.float64)
    for s in range(0, len(query), block):
        D = cdist(query[s : s + block], database, "euclidean")
        nn[s : s + block] = D.argmin(axis=1)
        dist[s : s + block] = D[np.arange(len(D)), nn[s : s + block]]
    return nn, dist


def matching_ap(query: np.ndarray, database: np.ndarray) -> float:
    """HPatches matching AP: query i's nearest neighbour in `database` is correct when it is
    database[i]; queries ranked by that distance (nearest first, ties in query order), all N
    queries count as positives, AP = trapezoidal area under precision-recall from (0, 1)."""
    n = len(query)
    if n == 0 or query.shape != database.shape:
        raise ValueError(
            f"need two (N > 0, d) arrays of equal shape, got {query.shape} and {database.shape}"
        )
    nn, dist = nearest(query.astype(np.float64), database.astype(np.float64))
    order = np.argsort(dist, kind="stable")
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
        aps += [matching_ap(desc[:, a], desc[:, b]) for a in range(m) for b in range(m) if a != b]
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
