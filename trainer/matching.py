"""Image-level matching evaluation: keypoints found in both images independently, described,
matched by mutual nearest neighbours, a homography estimated by RANSAC, scored against the
true homography (`python -m trainer evaluate --matching SOURCE...`).

One convention throughout (docs/matching.md):
- Pixel coordinates: x right, y down, pixel centres at integers (OpenCV's); `H` maps image A
  pixels to image B pixels, `x_B ~ H @ [x_A, y_A, 1]`.
- **MMA@t** (D2-Net's mean matching accuracy): per pair, the fraction of the matches whose
  A keypoint, mapped by the true H, lands within t pixels of its B keypoint (0 for a pair with
  no match), averaged over pairs; reported at t = 1..10 with the mean number of matches
  beside it, since a matcher that keeps 3 sure matches would otherwise win.
- **Corner error** (glue-factory's homography evaluation): the mean distance between image
  A's four corners (0, 0), (W, 0), (W, H), (0, H) — W the width, H the height, at the original
  resolution — mapped by the estimated and by the true homography. A failure (fewer than 4
  matches, RANSAC found nothing, a degenerate estimate) is an infinite error.
- **AUC@t**: the area under the cumulative corner-error curve up to t pixels, divided by t
  (glue-factory's `AUC`); failures count as errors above every threshold.
- RANSAC: OpenCV's `findHomography` (RANSAC, 3 px reprojection threshold, 10 000 iterations,
  confidence 0.9999), which draws from its own fixed-seed generator: a run repeats exactly.
"""

from __future__ import annotations

import hashlib
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import cv2
import numpy as np

from trainer.describe import MAX_KEYPOINTS, Keypoints, detect

THRESHOLDS = tuple(range(1, 11))  # MMA thresholds, pixels
AUC_THRESHOLDS = (1, 3, 5)  # corner-error AUC thresholds, pixels
RANSAC_PX = 3.0
RANSAC_ITERS = 10_000
RANSAC_CONFIDENCE = 0.9999


def mutual_nn(d1: np.ndarray, d2: np.ndarray, ratio: float = 0.0) -> np.ndarray:
    """(m, 2) index pairs (i in d1, j in d2) that are each other's nearest neighbour in L2;
    `ratio` > 0 also asks the nearest to be closer than `ratio` times the second nearest
    (Lowe's test, in both directions' first image)."""
    if not len(d1) or not len(d2):
        return np.zeros((0, 2), np.int64)
    a, b = d1.astype(np.float32), d2.astype(np.float32)
    sq = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * a @ b.T
    dist = np.sqrt(np.maximum(sq, 0.0))
    j = dist.argmin(1)
    i = dist.argmin(0)
    keep = i[j] == np.arange(len(a))
    if ratio > 0 and dist.shape[1] > 1:
        two = np.partition(dist, 1, axis=1)[:, :2]
        keep &= two[:, 0] < ratio * two[:, 1]
    idx = np.nonzero(keep)[0]
    return np.stack([idx, j[idx]], 1).astype(np.int64)


def project(H: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(n, 2) points mapped by the homography H (points at infinity become inf)."""
    p = np.concatenate([xy.astype(np.float64), np.ones((len(xy), 1))], 1) @ np.asarray(H).T
    with np.errstate(divide="ignore", invalid="ignore"):
        out = p[:, :2] / p[:, 2:3]
    return np.where(np.isfinite(out), out, np.inf)


def match_errors(xy1: np.ndarray, xy2: np.ndarray, matches: np.ndarray, H: np.ndarray):
    """Per match, the distance in B between H(A keypoint) and the B keypoint."""
    if not len(matches):
        return np.zeros(0)
    return np.linalg.norm(project(H, xy1[matches[:, 0]]) - xy2[matches[:, 1]], axis=1)


def corner_error(H_est: np.ndarray | None, H_true: np.ndarray, width: int, height: int) -> float:
    """Mean distance of image A's corners mapped by H_est and by H_true (inf for no H_est)."""
    if H_est is None or not np.isfinite(H_est).all():
        return float("inf")
    corners = np.array([[0, 0], [width, 0], [width, height], [0, height]], np.float64)
    err = np.linalg.norm(project(H_est, corners) - project(H_true, corners), axis=1)
    return float(err.mean()) if np.isfinite(err).all() else float("inf")


def error_auc(errors: Iterable[float], thresholds=AUC_THRESHOLDS) -> dict[int, float]:
    """Area under the cumulative error curve up to each threshold, normalised (glue-factory);
    inf errors are failures: they never count as recalled."""
    e = np.sort(np.asarray(list(errors), np.float64))
    if not len(e):
        return {t: 0.0 for t in thresholds}
    recall = np.arange(1, len(e) + 1) / len(e)
    e, recall = np.r_[0.0, e], np.r_[0.0, recall]
    out = {}
    for t in thresholds:
        last = int(np.searchsorted(e, t))
        r = np.r_[recall[:last], recall[last - 1]]
        x = np.r_[e[:last], t]
        out[t] = float(np.trapezoid(r, x) / t)
    return out


def estimate_homography(xy1: np.ndarray, xy2: np.ndarray, matches: np.ndarray) -> np.ndarray | None:
    """A -> B homography by RANSAC over the matches (the module's settings), None when there
    are fewer than 4 matches or no model was found."""
    if len(matches) < 4:
        return None
    H, _ = cv2.findHomography(
        xy1[matches[:, 0]].astype(np.float64),
        xy2[matches[:, 1]].astype(np.float64),
        cv2.RANSAC,
        RANSAC_PX,
        maxIters=RANSAC_ITERS,
        confidence=RANSAC_CONFIDENCE,
    )
    return None if H is None or abs(np.linalg.det(H)) < 1e-12 else H


@dataclass(frozen=True)
class Pair:
    """Two grayscale uint8 images and the true homography A -> B; `group` is what the pair
    tests (e.g. "day-night"), `name` where it came from."""

    name: str
    group: str
    a: np.ndarray
    b: np.ndarray
    H: np.ndarray


@dataclass(frozen=True)
class PairResult:
    """One descriptor on one pair."""

    keypoints: tuple[int, int]
    matches: int
    mma: tuple[float, ...]  # at THRESHOLDS
    corner_error: float


def score_pair(xy1, d1, xy2, d2, pair: Pair, ratio: float = 0.0) -> PairResult:
    """Match two images' features and score the matches and the homography against
    `pair.H` (the module's convention)."""
    m = mutual_nn(d1, d2, ratio)
    err = match_errors(xy1, xy2, m, pair.H)
    mma = tuple(float((err <= t).mean()) if len(err) else 0.0 for t in THRESHOLDS)
    h, w = pair.a.shape[:2]
    H = estimate_homography(xy1, xy2, m)
    return PairResult((len(xy1), len(xy2)), len(m), mma, corner_error(H, pair.H, w, h))


@dataclass
class Summary:
    """Results of one descriptor over a group of pairs."""

    pairs: int = 0
    keypoints: float = 0.0
    matches: float = 0.0
    mma: list[float] = field(default_factory=lambda: [0.0] * len(THRESHOLDS))
    auc: dict[int, float] = field(default_factory=dict)

    def as_dict(self) -> dict:
        out = {"pairs": self.pairs, "keypoints": self.keypoints, "matches": self.matches}
        out.update({f"mma@{t}": v for t, v in zip(THRESHOLDS, self.mma)})
        out.update({f"auc@{t}": v for t, v in self.auc.items()})
        return out


def summarise(results: list[PairResult]) -> Summary:
    """Means over pairs (MMA, matches, keypoints) and the corner-error AUCs."""
    if not results:
        return Summary(auc={t: 0.0 for t in AUC_THRESHOLDS})
    return Summary(
        pairs=len(results),
        keypoints=float(np.mean([np.mean(r.keypoints) for r in results])),
        matches=float(np.mean([r.matches for r in results])),
        mma=[float(v) for v in np.mean([r.mma for r in results], axis=0)],
        auc=error_auc(r.corner_error for r in results),
    )


# A descriptor at given keypoints: (grey image, keypoints) -> (n, d) descriptors.
DescribeAt = Callable[[np.ndarray, Keypoints], np.ndarray]


def _digest(image: np.ndarray) -> bytes:
    """What identifies an image's content (a reference shared by several pairs)."""
    h = hashlib.blake2b(repr((image.shape, image.dtype.str)).encode(), digest_size=16)
    h.update(np.ascontiguousarray(image).data)
    return h.digest()


def evaluate_pairs(
    describers: dict[str, DescribeAt],
    pairs: Iterable[Pair],
    max_keypoints: int = MAX_KEYPOINTS,
    ratio: float = 0.0,
    progress: Callable[[Iterable], Iterable] = lambda it: it,
) -> dict[str, dict[str, dict]]:
    """{group: {descriptor: Summary.as_dict()}} over `pairs`, then "all" (of several). Each
    image's keypoints are detected once (`trainer.describe.detect`) and every descriptor is
    computed at the same keypoints, so the rows differ by the descriptor only. An image in
    several pairs (one reference against each condition) is detected and described once, and
    its features are kept only until its last pair."""
    pairs = list(pairs)
    keys = [(_digest(p.a), _digest(p.b)) for p in pairs]
    uses = Counter(k for ab in keys for k in ab)
    kept: dict[bytes, tuple[Keypoints, dict[str, np.ndarray]]] = {}

    def features(image: np.ndarray, key: bytes) -> tuple[Keypoints, dict[str, np.ndarray]]:
        if key not in kept:
            kps = detect(image, max_keypoints)
            kept[key] = kps, {name: describe(image, kps) for name, describe in describers.items()}
        got = kept[key]
        uses[key] -= 1
        if not uses[key]:
            del kept[key]
        return got

    per: dict[str, dict[str, list[PairResult]]] = {}
    for pair, (key_a, key_b) in zip(progress(pairs), keys):
        (ka, da), (kb, db) = features(pair.a, key_a), features(pair.b, key_b)
        for name in describers:
            r = score_pair(ka.xy, da[name], kb.xy, db[name], pair, ratio)
            per.setdefault(pair.group, {}).setdefault(name, []).append(r)
    if len(per) > 1:
        per["all"] = {n: [r for d in per.values() for r in d[n]] for n in describers}
    return {g: {n: summarise(rs).as_dict() for n, rs in d.items()} for g, d in per.items()}


def format_matching(results: dict[str, dict[str, dict]]) -> str:
    """One block per group: a row per descriptor with MMA@1/3/5 (%), matches and AUC@1/3/5."""
    cols = ["mma@1", "mma@3", "mma@5", "matches", "auc@1", "auc@3", "auc@5"]
    lines = []
    for group, rows in results.items():
        n = next(iter(rows.values()))["pairs"] if rows else 0
        lines.append(f"{group} ({n} pairs)")
        first = max([14] + [len(k) + 2 for k in rows])
        lines.append("  " + "descriptor".ljust(first) + "".join(c.rjust(9) for c in cols))
        for name, r in rows.items():
            cells = [f"{r[c]:.1f}" if c == "matches" else f"{100 * r[c]:.1f}" for c in cols]
            lines.append("  " + name.ljust(first) + "".join(c.rjust(9) for c in cells))
    return "\n".join(lines)
