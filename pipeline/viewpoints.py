"""Viewpoint clustering (thesis: "Viewpoint clustering with MODS"), greedy.

Take a reference, register it with every remaining image, the view is the set of images with
more than `min_inliers` inliers and SAD(H, I) below `max_sad`; remove them and repeat until no
image is left. Images that match nothing (fog, rain, night) end as singletons and are dropped.
The largest view is kept if it is big enough and reduced to `view_size` images by a seeded
random choice (the reference always stays).

One deviation from the thesis, which took the first image as reference: the reference is the
most typical remaining image (highest `priority`, e.g. nearest to the camera's mean global
descriptor), so a night, foggy, rainy or snowy frame does not anchor a view; ECC against an
unusual reference fails for the whole view.
"""
from __future__ import annotations

import zlib
from dataclasses import dataclass, field

import numpy as np

from pipeline.config import setting
from pipeline.register import Features, MatchConfig, PairMatch, match_pair


@dataclass(frozen=True)
class ViewpointConfig:
    """Settings of the greedy viewpoint clustering."""

    min_inliers: int = setting(50, lo=0)  # a view member has more inliers than this (thesis: 50)
    max_sad: float = 0.15        # and SAD(H, I) below this in normalised units (~50 px at 700)
    min_view_frac: float = setting(0.42, lo=0, hi=1)  # keep the largest view if it has more
    #                              than this share of the
    #                              camera's images (thesis: 50 of K = 120; scales with K)
    view_size_frac: float = setting(0.42, lo=0, hi=1)  # and reduce it to this share
    #                              (thesis: 50 of 120)
    seed: int = 0                # seed of the random reduction
    match: MatchConfig = field(default_factory=MatchConfig)

    def sizes(self, n_images: int) -> tuple[int, int]:
        """(minimum view size, reduced view size) for a camera with `n_images` images."""
        return max(2, round(self.min_view_frac * n_images)), \
            max(2, round(self.view_size_frac * n_images))


@dataclass
class ViewCluster:
    """One viewpoint: the reference index and per member its match to the reference."""

    reference: int
    members: dict[int, PairMatch]  # index -> match (the reference maps to itself)


def greedy_viewpoints(features: list[Features], priority: np.ndarray | None = None,
                      cfg: ViewpointConfig = ViewpointConfig()) -> list[ViewCluster]:
    """All viewpoint clusters of one camera's images, largest first.

    `priority`: per image, how suitable it is as a reference (default: keypoint count).
    """
    if priority is None:
        priority = np.array([len(f.xy) for f in features], float)
    left = set(range(len(features)))
    views = []
    while left:
        ref = max(sorted(left), key=lambda i: priority[i])
        left.discard(ref)
        members = {ref: PairMatch(np.eye(3), len(features[ref].xy), len(features[ref].xy), 0.0,
                                  0.0)}
        for i in sorted(left):
            m = match_pair(features[ref], features[i], cfg.match)
            if m.H is not None and m.inliers > cfg.min_inliers and m.sad < cfg.max_sad:
                members[i] = m
        left -= set(members)
        views.append(ViewCluster(ref, members))
    return sorted(views, key=lambda v: -len(v.members))


def typicality(descriptors: np.ndarray) -> np.ndarray:
    """Minus the distance of each global descriptor to their mean (higher: more typical)."""
    return -np.linalg.norm(descriptors - descriptors.mean(axis=0), axis=1)


def reduce_view(view: ViewCluster, size: int, camera_id: str, seed: int) -> list[int]:
    """Member indices kept when reducing `view` to `size` images (reference included)."""
    others = sorted(i for i in view.members if i != view.reference)
    if len(others) + 1 <= size:
        return sorted(view.members)
    rng = np.random.default_rng([seed, zlib.crc32(camera_id.encode())])
    keep = rng.choice(len(others), size=size - 1, replace=False)
    return sorted([view.reference] + [others[k] for k in keep])
