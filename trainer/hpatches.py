"""HPatches' verification and retrieval tasks on the patch release, with the protocol of the
benchmark's own code (hpatches-benchmark, `python/utils/tasks.py`, `results.py`) and its
quirks kept, so that figures compare with published ones. The matching task is
`trainer.evaluate.hpatches`.

The task files are the benchmark's (`tasks/` of hpatches-benchmark; not shipped here):
- `verif_pos_split-X.csv`, `verif_neg_intra_split-X.csv`, `verif_neg_inter_split-X.csv`:
  rows `s1,t1,idx1,s2,t2,idx2`, a pair of patches: sequence, image 0-5 (0 the reference, k
  the k-th image of the level), patch index. Each pair is scored at every level (easy, hard,
  tough): image k of level L is `Lk.png`, image 0 is `ref.png` at all levels.
- `retr_queries_split-X.csv`, `retr_distractors_split-X.csv`: rows `s,idx`, patches of the
  reference image.

Verification (L2 distance): per level and kind of negatives (intra: same sequence, inter:
another), the negatives then the positives are stacked with labels 0 for the first
n_positives rows and 1 for the rest — the benchmark assumes as many negatives as positives
(refused here otherwise). Balanced: ROC AUC over all rows. Imbalanced: AP over the first
1.2 n_positives rows (every negative, the first fifth of the positives). The figure quoted as
"verification mAP" is the mean of the six imbalanced APs.

Retrieval: per query and level, its 5 positives are the same patch in the level's 5 images,
the distractors the pool's patches of other sequences, in file order; the list is the 5
positives then the distractors, and for each pool size k (100 … 20 000) the AP of its first k
entries — the pool is truncated in file order, not to the k nearest. mAP per level: the mean
over pool sizes of the mean over queries; the figure quoted is the mean over the levels.

APs and AUCs are trapezoids under the curve from (recall 0, precision 1), ties in input order
(a stable sort), as the benchmark's `metrics.py` computes them.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Callable

import cv2
import numpy as np
import torch

from pipeline.patchsets.file import PatchFileError

LEVELS = ("e", "h", "t")
POOL_SIZES = (100, 500, 1000, 5000, 10000, 15000, 20000)
IMBALANCE = 0.2  # positives kept in the imbalanced verification, as a share of the negatives
MAX_ROWS = 10_000_000  # a task file longer than this is not one

Describe = Callable[[torch.Tensor, str], np.ndarray]  # (uint8 (N, S, S), kind) -> (N, d)


def read_stack(path: str) -> torch.Tensor:
    """The patches of one HPatches image file (square patches stacked vertically), resized
    to 64 px so they run the Brown input path."""
    img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    if img is None or img.shape[0] % img.shape[1]:
        raise PatchFileError(f"{path}: not a stack of square patches")
    n, side = img.shape[0] // img.shape[1], img.shape[1]
    pats = img.reshape(n, side, side)
    return torch.from_numpy(np.stack([cv2.resize(p, (64, 64)) for p in pats]))


def image_name(level: str, k: int) -> str:
    """The file of image `k` (0-5) of a level: 0 is the reference."""
    if not 0 <= k <= 5:
        raise PatchFileError(f"image {k} is not one of HPatches' 0-5")
    return "ref" if k == 0 else f"{level}{k}"


def read_rows(path: str, columns: tuple[str, ...]) -> list[tuple]:
    """A task file's rows (sequence names as text, the rest integers), its header checked."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: no such task file (hpatches-benchmark's tasks/)")
    rows = []
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        header = tuple(c.strip() for c in next(reader, ()))
        if header != columns:
            raise PatchFileError(f"{path}: header {header}, expected {','.join(columns)}")
        for n, row in enumerate(reader, start=2):
            if len(rows) >= MAX_ROWS:
                raise PatchFileError(f"{path}: more than {MAX_ROWS} rows")
            if len(row) != len(columns):
                raise PatchFileError(f"{path}:{n}: {len(row)} fields, expected {len(columns)}")
            try:
                rows.append(
                    tuple(v.strip() if c.startswith("s") else int(v) for c, v in zip(columns, row))
                )
            except ValueError:
                raise PatchFileError(f"{path}:{n}: not {','.join(columns)}") from None
    return rows


class Sequences:
    """Descriptors of the release's images, computed on first use and kept."""

    def __init__(self, root: str, describe: Describe):
        self.root, self.describe, self._got = root, describe, {}

    def __call__(self, seq: str, name: str) -> np.ndarray:
        key = (seq, name)
        if key not in self._got:
            if os.sep in seq or seq in ("", ".", ".."):
                raise PatchFileError(f"{seq!r} is not a sequence name")
            path = os.path.join(self.root, seq, f"{name}.png")
            if not os.path.isfile(path):
                raise FileNotFoundError(f"{path}: the task names a patch the release lacks")
            # float32 kept (the whole release is ~1.2 GB of them), distances in float64
            self._got[key] = np.asarray(self.describe(read_stack(path), "brown"), np.float32)
        return self._got[key]

    def patch(self, seq: str, name: str, idx: int) -> np.ndarray:
        d = self(seq, name)
        if not 0 <= idx < len(d):
            raise PatchFileError(f"{seq}/{name}.png has {len(d)} patches, no patch {idx}")
        return d[idx].astype(np.float64)


def _curve(scores: np.ndarray, labels: np.ndarray):
    """(true positives, false positives, positives, negatives) as the threshold passes each
    score, highest first, ties in input order."""
    order = np.argsort(-scores, kind="mergesort")
    labels = labels[order]
    tp = np.r_[0, np.cumsum(labels == 1)]
    fp = np.r_[0, np.cumsum(labels == 0)]
    return tp, fp, int(labels.sum()), int(len(labels) - labels.sum())


def average_precision(scores: np.ndarray, labels: np.ndarray) -> float:
    """Area under precision-recall (trapezoids, from recall 0 at precision 1)."""
    tp, fp, p, _ = _curve(scores, labels)
    small = 1e-10
    recall = tp / max(p, small)
    precision = np.maximum(tp, small) / np.maximum(tp + fp, small)
    return float(np.trapezoid(precision, recall))


def roc_auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """Area under the ROC curve (trapezoids)."""
    tp, fp, p, n = _curve(scores, labels)
    small = 1e-10
    return float(np.trapezoid(tp / max(p, small), fp / max(n, small)))


def _pair_distances(seqs: Sequences, rows: list[tuple], level: str) -> np.ndarray:
    return np.array(
        [
            np.linalg.norm(
                seqs.patch(s1, image_name(level, t1), i1)
                - seqs.patch(s2, image_name(level, t2), i2)
            )
            for s1, t1, i1, s2, t2, i2 in rows
        ]
    )


def verification(root: str, tasks: str, describe: Describe, split: str = "a") -> dict:
    """HPatches verification on `split`: {"verif_<intra|inter>_<balanced|imbalanced>_<level>"
    (AUC or AP), "verif_balanced", "verif_imbalanced" (the means)}."""
    columns = ("s1", "t1", "idx1", "s2", "t2", "idx2")
    files = {
        k: read_rows(os.path.join(tasks, f"verif_{k}_split-{split}.csv"), columns)
        for k in ("pos", "neg_intra", "neg_inter")
    }
    n = len(files["pos"])
    if not n or any(len(files[k]) != n for k in ("neg_intra", "neg_inter")):
        raise PatchFileError(
            f"{tasks}: the protocol needs as many negatives of each kind as positives (> 0), "
            f"got {n}, {len(files['neg_intra'])}, {len(files['neg_inter'])}"
        )
    seqs = Sequences(root, describe)
    labels = np.r_[np.zeros(n), np.ones(n)].astype(np.int64)
    keep = n + int(n * IMBALANCE)
    out: dict[str, float] = {}
    for level in LEVELS:
        pos = _pair_distances(seqs, files["pos"], level)
        for kind in ("intra", "inter"):
            scores = -np.r_[_pair_distances(seqs, files[f"neg_{kind}"], level), pos]
            out[f"verif_{kind}_balanced_{level}"] = roc_auc(scores, labels)
            out[f"verif_{kind}_imbalanced_{level}"] = average_precision(
                scores[:keep], labels[:keep]
            )
    for balance in ("balanced", "imbalanced"):
        vals = [v for k, v in out.items() if f"_{balance}_" in k]
        out[f"verif_{balance}"] = float(np.mean(vals))
    return out


def retrieval(root: str, tasks: str, describe: Describe, split: str = "a") -> dict:
    """HPatches retrieval on `split`: {"retr_<level>", "retr_<level>@<k>", "retr"}."""
    queries = read_rows(os.path.join(tasks, f"retr_queries_split-{split}.csv"), ("s", "idx"))
    pool = read_rows(os.path.join(tasks, f"retr_distractors_split-{split}.csv"), ("s", "idx"))
    if not queries or not pool:
        raise PatchFileError(f"{tasks}: no retrieval queries or no distractors for split {split}")
    seqs = Sequences(root, describe)
    pool_seq = np.array([s for s, _ in pool])
    pool_desc = np.stack([seqs.patch(s, "ref", i) for s, i in pool])
    aps = {(level, k): [] for level in LEVELS for k in POOL_SIZES}
    for seq, idx in queries:
        q = seqs.patch(seq, "ref", idx)
        distractors = np.linalg.norm(pool_desc[pool_seq != seq] - q, axis=1)
        for level in LEVELS:
            positives = [
                np.linalg.norm(seqs.patch(seq, f"{level}{k}", idx) - q) for k in range(1, 6)
            ]
            scores = -np.r_[positives, distractors]
            labels = np.r_[np.ones(5), np.zeros(len(distractors))].astype(np.int64)
            for k in POOL_SIZES:
                aps[level, k].append(average_precision(scores[:k], labels[:k]))
    out: dict[str, float] = {}
    for level in LEVELS:
        for k in POOL_SIZES:
            out[f"retr_{level}@{k}"] = float(np.mean(aps[level, k]))
        out[f"retr_{level}"] = float(np.mean([out[f"retr_{level}@{k}"] for k in POOL_SIZES]))
    out["retr"] = float(np.mean([out[f"retr_{level}"] for level in LEVELS]))
    return out
