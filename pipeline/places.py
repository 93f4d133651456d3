"""One place on two cameras: AMOS holds duplicate streams and neighbouring cameras filming the
same scene, which the thesis rejected by hand ("same place"). A test view whose place is
also in training leaks.

Candidates are the views nearest in global-descriptor space (the appearance descriptors of
their members); a candidate pair is verified by RootSIFT + MAGSAC between the two members
that look most alike (same light), burnt-in overlays excluded: enough inliers under one
homography is the same place. A duplicate stream is simpler: most of its frames are
byte-identical to another camera's (same content hash).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.config import section, setting
from pipeline.register import FeatureConfig, MatchConfig, match_pair, sift_features


@dataclass(frozen=True)
class PlacesConfig:
    """Settings of the same-place search."""

    neighbours: int = setting(
        3,
        lo=1,
        about=(
            "per view, verify the views of this many nearest other cameras (global descriptors)"
        ),
    )
    frame_pairs: int = setting(
        4,
        lo=1,
        about=(
            "per view pair, match this many pairs of members (the most "
            "alike first); the best one decides"
        ),
    )
    min_inliers: int = setting(60, lo=8, about='MAGSAC inliers for "same place"')
    min_inlier_share: float = setting(0.25, lo=0, hi=1, about="of the ratio-test matches")
    duplicate_share: float = setting(
        0.5,
        lo=0,
        hi=1,
        about=(
            "identical frames (of the smaller camera's readable ones) that make a duplicate stream"
        ),
    )
    features: FeatureConfig = section(FeatureConfig)
    match: MatchConfig = section(MatchConfig)


def candidate_pairs(
    view_ids: list[int], cameras: list[str], descriptors: list[np.ndarray], k: int
) -> list[tuple[int, int]]:
    """(view a, view b) pairs, a < b, of views of different cameras where b is among a's
    `k` nearest (or a among b's) by the distance of their mean global descriptors."""
    if len(view_ids) < 2:
        return []
    d = np.stack([x / (np.linalg.norm(x) + 1e-12) for x in descriptors])
    dist = np.linalg.norm(d[:, None] - d[None], axis=2)
    same = np.array(cameras)[:, None] == np.array(cameras)[None]
    dist[same] = np.inf
    pairs = set()
    for i in range(len(view_ids)):
        for j in np.argsort(dist[i])[:k]:
            if np.isfinite(dist[i, j]):
                a, b = sorted((view_ids[i], view_ids[int(j)]))
                pairs.add((a, b))
    return sorted(pairs)


def most_alike(desc_a, desc_b, n: int) -> list[tuple[int, int]]:
    """The `n` pairs of indices (into a's and b's members) whose global descriptors are
    closest, each member used once: the same light on both cameras, so that matching tests
    the place, not the hour (one pair is not enough: the nearest in descriptor space can
    still differ in shadows, snow or season)."""
    a, b = np.asarray(desc_a, np.float32), np.asarray(desc_b, np.float32)
    a = a / (np.linalg.norm(a, axis=1, keepdims=True) + 1e-12)
    b = b / (np.linalg.norm(b, axis=1, keepdims=True) + 1e-12)
    dist = np.linalg.norm(a[:, None] - b[None], axis=2)
    out = []
    for flat in np.argsort(dist, axis=None):
        i, j = np.unravel_index(flat, dist.shape)
        if all(i != x and j != y for x, y in out):
            out.append((int(i), int(j)))
            if len(out) == n:
                break
    return out


def verify(
    gray_a: np.ndarray,
    gray_b: np.ndarray,
    cfg: PlacesConfig = PlacesConfig(),
    exclude_a: np.ndarray | None = None,
    exclude_b: np.ndarray | None = None,
) -> dict:
    """RootSIFT + MAGSAC between two frames of two cameras: {same, inliers, matches, sad}
    (`sad`: how far the homography is from the identity; 0 for a duplicate frame)."""
    fa = sift_features(gray_a, cfg.features, exclude_a)
    fb = sift_features(gray_b, cfg.features, exclude_b)
    m = match_pair(fa, fb, cfg.match)
    same = (
        m.H is not None
        and m.inliers >= cfg.min_inliers
        and m.inliers >= cfg.min_inlier_share * max(m.matches, 1)
    )
    return {
        "same": bool(same),
        "inliers": int(m.inliers),
        "matches": int(m.matches),
        "sad": None if m.sad is None else float(m.sad),
    }
