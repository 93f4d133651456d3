"""Viewpoint clustering (thesis: "Viewpoint clustering with MODS"), greedy.

Take a reference, register it with every remaining image, the view is the set of images with
more than `min_inliers` inliers and SAD(H, I) below `max_sad`; remove them and repeat until no
image is left. Frames that match nothing (night, fog) are then tried against the largest
view's reference from a static-camera prior (`join_by_prior`). The largest view is kept if it
is big enough and reduced to `view_size` images by a seeded choice stratified by appearance
(the reference always stays).

One deviation from the thesis, which took the first image as reference: the reference is the
most typical remaining image (highest `priority`, e.g. nearest to the camera's mean global
descriptor), so a night, foggy, rainy or snowy frame does not anchor a view; ECC against an
unusual reference fails for the whole view.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pipeline.config import section, setting
from pipeline.register import (
    Features,
    MatchConfig,
    PairMatch,
    corner_displacement,
    match_pair,
    resize_by,
    sad_to_identity,
)
from pipeline.register_robust import (
    Bridge,
    RobustConfig,
    register_by_bridges,
    register_by_prior,
    structure_image,
)
from pipeline.warp import warp_to_reference


@dataclass(frozen=True)
class ViewpointConfig:
    """Settings of the greedy viewpoint clustering."""

    min_inliers: int = setting(
        50, lo=0, about="a view member has more inliers than this (thesis: 50)"
    )
    max_sad: float = setting(
        0.15, about="and SAD(H, I) below this in normalised units (~50 px at 700)"
    )
    min_view_frac: float = setting(
        0.42,
        lo=0,
        hi=1,
        about=(
            "keep the largest view if it has more than this share of the "
            "camera's images (thesis: 50 of K = 120; scales with K)"
        ),
    )
    view_size_frac: float = setting(
        0.42, lo=0, hi=1, about="and reduce it to this share (thesis: 50 of 120)"
    )
    medoid_reference: bool = setting(
        True,
        about=(
            "the kept view's reference becomes the member whose edges are "
            "most typical of the view (`structure_medoid`); False: the "
            "clustering's seed stays the reference"
        ),
    )
    seed: int = setting(0, about="seed of the random reduction")
    match: MatchConfig = section(MatchConfig)

    def sizes(self, n_images: int) -> tuple[int, int]:
        """(minimum view size, reduced view size) for a camera with `n_images` images."""
        return max(2, round(self.min_view_frac * n_images)), max(
            2, round(self.view_size_frac * n_images)
        )


@dataclass
class ViewCluster:
    """One viewpoint: the reference index and per member its match to the reference."""

    reference: int
    members: dict[int, PairMatch]  # index -> match (the reference maps to itself)


def greedy_viewpoints(
    features: list[Features],
    priority: np.ndarray | None = None,
    cfg: ViewpointConfig = ViewpointConfig(),
) -> list[ViewCluster]:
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
        members = {ref: _itself(features[ref])}
        for i in sorted(left):
            m = match_pair(features[ref], features[i], cfg.match)
            if _is_member(m, cfg):
                members[i] = m
        left -= set(members)
        views.append(ViewCluster(ref, members))
    return sorted(views, key=lambda v: -len(v.members))


def _itself(f: Features) -> PairMatch:
    """A reference's match to itself: identity, every keypoint an inlier."""
    return PairMatch(np.eye(3), len(f.xy), len(f.xy), 0.0, 0.0)


def _is_member(m: PairMatch, cfg: ViewpointConfig) -> bool:
    """The thesis' membership test: enough inliers, and a homography near the identity."""
    return m.H is not None and m.inliers > cfg.min_inliers and m.sad < cfg.max_sad


def typicality(descriptors: np.ndarray) -> np.ndarray:
    """Minus the distance of each global descriptor to their mean (higher: more typical)."""
    return -np.linalg.norm(descriptors - descriptors.mean(axis=0), axis=1)


# The join decides membership; the register stage then aligns every member at full
# resolution from the join's homography. Half resolution is enough to decide (the acceptance
# allows 8 px of movement from the prior) and makes the structure ECC ~4x cheaper.
JOIN_FINEST = 0.5


def join_by_prior(
    views: list[ViewCluster],
    load_gray: Callable[[int], np.ndarray | None],
    cfg: RobustConfig = RobustConfig(),
    exclude: np.ndarray | None = None,
) -> tuple[list[ViewCluster], int]:
    """Move frames that feature matching left out (night, dusk, fog) into the largest view
    when they register to it on structure images: first through the members lit most like
    them (`register_by_bridges`, from the homography of the time-nearest member), else to
    its reference from a static-camera prior (`register_by_prior`: identity, or the
    homographies of the two time-nearest members; indices are in time order). A cluster that
    loses its reference falls apart into singletons. Returns the clusters (largest first) and
    how many frames joined. `exclude`: the camera's burnt-in overlays (never compared)."""
    if not cfg.enabled or len(views) < 2:
        return views, 0
    main = views[0]
    ref = load_gray(main.reference)
    if ref is None:
        return views, 0
    ref_s = structure_image(ref, cfg, exclude)
    size = (ref.shape[1], ref.shape[0])
    kept = sorted(i for i in main.members if i != main.reference)
    bridges = [Bridge(ref_s, np.eye(3), "the reference")]
    for j in kept:
        gray = load_gray(j)
        if gray is not None:
            bridges.append(Bridge(structure_image(gray, cfg, exclude), main.members[j].H, str(j)))
    joined = 0
    rest = []
    for view in views[1:]:
        for i in sorted(view.members):
            gray = load_gray(i)
            if gray is None:
                continue
            near = sorted(kept, key=lambda j: (abs(j - i), j))[:2]
            priors = [np.eye(3)] + [main.members[j].H for j in near]
            gray_s = structure_image(gray, cfg, exclude)
            r, _ = register_by_bridges(
                gray,
                priors[1] if near else priors[0],
                bridges,
                size,
                cfg,
                img_s=gray_s,
                finest=JOIN_FINEST,
            )
            if not r.ok:
                r = register_by_prior(ref_s, gray, priors, cfg, img_s=gray_s, finest=JOIN_FINEST)
            if r.ok:
                main.members[i] = PairMatch(
                    r.H, 0, 0, sad_to_identity(r.H, size), corner_displacement(r.H, np.eye(3), size)
                )
                joined += 1
        left = {i: m for i, m in view.members.items() if i not in main.members}
        if view.reference in left:
            rest.append(ViewCluster(view.reference, left))
        else:  # its reference joined: the others' homographies point at nothing
            rest += [ViewCluster(i, {i: m}) for i, m in left.items()]
    return sorted([main] + rest, key=lambda v: -len(v.members)), joined


def reduce_view(
    view: ViewCluster,
    size: int,
    camera_id: str,
    seed: int,
    descriptors: np.ndarray | None = None,
    brightness: np.ndarray | None = None,
    strata: int = 4,
) -> list[int]:
    """Member indices kept when reducing `view` to `size` images (reference included).

    Without `descriptors`: a seeded uniform draw (the thesis). With them (per image index,
    global appearance), the choice keeps appearance diversity, which is what the view is for:
    the members are grouped into `strata` groups and the groups take turns; each turn takes
    the group's member farthest (in descriptor space) from everything chosen so far. The
    groups are illumination levels (1-D K-means on log mean grey) when `brightness` (mean grey
    per image index) is given, appearance clusters (K-means on the descriptors) otherwise.
    A uniform draw of 24 of 60 drops ~55 % of every rare condition. Share of each truth
    condition's members the reduction keeps, on the kept views of the demo archive and of the
    same archive drawn with seed 1 (day / night / dusk / fog): 0.34 / 0.97 / 0.69 / 0.85 and
    0.36 / 0.92 / 0.64 / 0.84. The dusk frames it drops (truth daylight 0.7-0.9) are, to every
    truth-free measure tried, daylight: mean grey 0.83 of the view's daylight level (dropped
    day frames 0.84), the same detail, warmth (R - B) / (R + G + B) +0.016 against day's
    -0.010. Strata on brightness x warmth keep 0.69 / 0.71 of dusk but lose fog (0.78 /
    0.81); 6 or 8 brightness strata, brightness quantiles, brightness x detail, the light
    classes of `pipeline.conditions`, or time from the camera's solar noon none do better on
    both archives (one low-sun rule reached 0.83 on the demo and 0.69 on seed 1: tuned, not
    found)."""
    others = sorted(i for i in view.members if i != view.reference)
    if len(others) + 1 <= size:
        return sorted(view.members)
    if descriptors is None:
        rng = np.random.default_rng([seed, zlib.crc32(camera_id.encode())])
        keep = rng.choice(len(others), size=size - 1, replace=False)
        return sorted([view.reference] + [others[k] for k in keep])
    from sklearn.cluster import KMeans  # only the stratified path needs it

    d = np.asarray(descriptors, np.float64)
    by = (
        d[others]
        if brightness is None
        else np.log2(1.0 + np.asarray(brightness, np.float64)[others])[:, None]
    )
    labels = KMeans(
        n_clusters=min(strata, len(set(map(tuple, by)))), random_state=seed, n_init=3
    ).fit_predict(by)
    groups = [[o for o, lab in zip(others, labels) if lab == g] for g in range(labels.max() + 1)]
    # distance of every member to the nearest chosen one (the reference first)
    near = dict(zip(others, np.linalg.norm(d[others] - d[view.reference], axis=1)))
    chosen = [view.reference]
    while len(chosen) < size:
        for group in groups:
            if group and len(chosen) < size:
                pick = max(group, key=lambda o: (near[o], -o))
                group.remove(pick)
                chosen.append(pick)
                for o, dist in zip(others, np.linalg.norm(d[others] - d[pick], axis=1)):
                    near[o] = min(near[o], dist)
    return sorted(chosen)


MEDOID_SCALE = 0.25  # edges compared on a quarter-size copy: the feature warps are within
#                     a pixel or two, which a quarter of that blurs away


def structure_medoid(
    view: ViewCluster,
    chosen: list[int],
    load_gray: Callable[[int], np.ndarray | None],
    size: tuple[int, int],
    cfg: RobustConfig = RobustConfig(),
    exclude: np.ndarray | None = None,
) -> int:
    """The member of `chosen` (feature-matched members only: the frames ECC aligns best)
    whose structure image, seen through its homography in the reference's frame (`size`),
    correlates best on average with those of all `chosen` members.

    Why: relief lit from one side moves intensity edges by a fraction of a pixel with the
    sun, so every frame registered to one reference inherits that frame's light. The frame
    whose edges look most like everyone's makes the smallest errors: on the demo's kept
    views the median error against the truth went from 0.556 px (the clustering's seed,
    chosen by global appearance) to 0.29 px (an oracle choosing with the truth: 0.28)."""
    mats, idx = [], []
    for i in chosen:
        gray = load_gray(i)
        if gray is None or view.members[i].H is None:
            continue
        warped, _ = warp_to_reference(gray, view.members[i].H, size)
        s = resize_by(structure_image(warped, cfg, exclude), MEDOID_SCALE)
        s = s - s.mean()
        mats.append((s / (np.linalg.norm(s) or 1.0)).ravel())
        idx.append(i)
    candidates = [
        k for k, i in enumerate(idx) if i == view.reference or view.members[i].inliers > 0
    ]  # 0: joined
    if len(idx) < 3 or not candidates:
        return view.reference
    F = np.stack(mats)
    mean_sim = (F @ F.T).mean(axis=1)
    return idx[max(candidates, key=lambda k: (mean_sim[k], -idx[k]))]


def reanchor(
    view: ViewCluster,
    chosen: list[int],
    anchor: int,
    features: list[Features],
    cfg: ViewpointConfig,
) -> ViewCluster:
    """The `chosen` members of `view` with `anchor` (one of them) as their reference:
    feature-matched members matched again to it
    (their inliers and SAD are then about the new reference), the others (joined on
    structure, or a re-match that fails the membership test) by composing their homography
    with the anchor's inverse."""
    if anchor == view.reference:
        return ViewCluster(anchor, {i: view.members[i] for i in chosen})
    A_inv = np.linalg.inv(view.members[anchor].H)
    size = features[anchor].size
    members = {anchor: _itself(features[anchor])}
    for i in chosen:
        old = view.members[i]
        if i == anchor:
            continue
        if old.inliers > 0:
            m = match_pair(features[anchor], features[i], cfg.match)
            if _is_member(m, cfg):
                members[i] = m
                continue
        H = old.H @ A_inv
        H = H / H[2, 2]
        members[i] = PairMatch(
            H,
            old.inliers,
            old.matches,
            sad_to_identity(H, size),
            corner_displacement(H, np.eye(3), size),
        )
    return ViewCluster(anchor, members)
