"""Two-view registration: RootSIFT + MAGSAC homographies (the MODS step of the thesis) and ECC
refinement (replacing GDB-ICP), with the checks that make "converged" mean "correct".

Homographies map reference pixel coordinates to image pixel coordinates, at full resolution:
`x_img ~ H @ x_ref`.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.config import setting
from pipeline.imageio import shrink


@dataclass(frozen=True)
class FeatureConfig:
    """SIFT features, computed once per image and cached."""

    long_side: int = setting(
        400, lo=32, about="features are detected on a copy with this long side"
    )
    n_features: int = setting(2000, lo=4, about="SIFT keypoints per image at most")
    clahe_below: float = setting(70.0, about="dark frames (mean below this) get CLAHE first")
    root_sift: bool = setting(True, about="Hellinger-normalised descriptors (RootSIFT)")


@dataclass(frozen=True)
class MatchConfig:
    """Matching and homography estimation of one pair."""

    ratio: float = setting(0.8, lo=0, hi=1, about="Lowe's ratio test")
    flann_checks: int = setting(
        32,
        about=(
            "approximate NN (KD-trees): 2x faster than brute force here "
            "at ~1 % fewer matches; 0 = exact brute force"
        ),
    )
    ransac_px: float = setting(3.0, about="MAGSAC threshold, full-resolution pixels")
    max_iters: int = setting(10000, about="MAGSAC iterations at most")
    confidence: float = setting(0.999, lo=0, hi=1, about="MAGSAC confidence")


@dataclass(frozen=True)
class EccConfig:
    """Precise registration and its acceptance tests."""

    scales: tuple[float, ...] = setting(
        (0.25, 1.0), about="pyramid, coarse to fine (full resolution last)"
    )
    iterations: int = setting(30, lo=1, about="ECC iterations per level at most")
    eps: float = setting(1e-4, about="ECC stopping increment of the correlation")
    contrast_sigma: float = setting(
        2.0,
        about=(
            "local contrast normalisation first (0: raw intensities); "
            "finer than the shadows: 6 left sunlit pairs 0.57 px off, 2 "
            "0.44"
        ),
    )
    min_rho: float = setting(
        0.7,
        lo=-1,
        hi=1,
        about=("accept only with correlation (of the normalised images) at least this"),
    )
    max_shift_px: float = setting(
        4.0, lo=0, about="and corners moving at most this far from the feature warp"
    )
    det_range: tuple[float, float] = setting((0.8, 1.25), about="and a sane scale change")
    min_overlap: float = setting(
        0.8, lo=0, hi=1, about="and the reference covering this share of the image"
    )


@dataclass
class Features:
    """Keypoints (n, 2) in full-resolution pixels and (n, 128) descriptors."""

    xy: np.ndarray
    desc: np.ndarray
    size: tuple[int, int]  # (width, height) of the full-resolution image


@dataclass(frozen=True)
class PairMatch:
    """The outcome of matching a reference to an image."""

    H: np.ndarray | None  # reference -> image, full resolution
    inliers: int
    matches: int
    sad: float | None  # SAD(H/H[2,2], I) in normalised coordinates (resolution-free)
    corner_px: float | None  # mean displacement of the image corners, full-res pixels


@dataclass(frozen=True)
class Refinement:
    """The outcome of ECC refinement of one pair."""

    ok: bool
    H: np.ndarray | None
    rho: float | None
    shift_px: float | None  # mean corner movement from the feature homography
    reason: str  # why it failed ("" when ok)


EXCLUDE_MARGIN = 8  # px at the detection size: a keypoint's descriptor support (~6 sigma)


def sift_features(
    gray: np.ndarray, cfg: FeatureConfig = FeatureConfig(), exclude: np.ndarray | None = None
) -> Features:
    """Detect SIFT (RootSIFT) on a `long_side` copy of a full-resolution grayscale image;
    no keypoint on or within a descriptor's reach of `exclude` (non-zero: a burnt-in
    overlay, full resolution)."""
    h, w = gray.shape
    scale = min(1.0, cfg.long_side / max(h, w))
    small = shrink(gray, cfg.long_side)
    if small.mean() < cfg.clahe_below:  # night frames yield almost no keypoints otherwise
        small = cv2.createCLAHE(clipLimit=3.0, tileGridSize=(8, 8)).apply(small)
    allowed = None
    if exclude is not None and exclude.any():
        near = cv2.resize(
            exclude.astype(np.uint8),
            (small.shape[1], small.shape[0]),
            interpolation=cv2.INTER_NEAREST,
        )
        near = cv2.dilate(near, np.ones((2 * EXCLUDE_MARGIN + 1,) * 2, np.uint8))
        allowed = np.where(near > 0, 0, 255).astype(np.uint8)
    kps, desc = cv2.SIFT_create(nfeatures=cfg.n_features).detectAndCompute(small, allowed)
    if desc is None:
        return Features(np.zeros((0, 2), np.float32), np.zeros((0, 128), np.float32), (w, h))
    if cfg.root_sift:
        desc = np.sqrt(desc / (desc.sum(axis=1, keepdims=True) + 1e-7))
    xy = np.float32([k.pt for k in kps]) / scale
    return Features(xy, desc.astype(np.float32), (w, h))


def normalise(size: tuple[int, int]) -> np.ndarray:
    """The matrix taking [-1, 1]^2 normalised coordinates to pixels of an image of `size`."""
    w, h = size
    return np.array([[w / 2, 0, w / 2], [0, h / 2, h / 2], [0, 0, 1]], float)


def sad_to_identity(H: np.ndarray, size: tuple[int, int]) -> float:
    """SAD(H/H[2,2], I) with H expressed in normalised coordinates (same value at any
    resolution; 0.15 is about a 50-px shift of a 700-px image)."""
    N = normalise(size)
    Hn = np.linalg.inv(N) @ H @ N
    return float(np.abs(Hn / Hn[2, 2] - np.eye(3)).sum())


def corner_displacement(A: np.ndarray, B: np.ndarray, size: tuple[int, int]) -> float:
    """Mean distance between the image corners mapped by A and by B (pixels)."""
    w, h = size
    c = np.float32([[0, 0], [w, 0], [w, h], [0, h]]).reshape(-1, 1, 2)
    return float(
        np.linalg.norm(
            cv2.perspectiveTransform(c, A) - cv2.perspectiveTransform(c, B), axis=2
        ).mean()
    )


def match_pair(ref: Features, img: Features, cfg: MatchConfig = MatchConfig()) -> PairMatch:
    """Ratio-test matches and a USAC_MAGSAC homography from `ref` to `img`."""
    if len(ref.desc) < 8 or len(img.desc) < 8:
        return PairMatch(None, 0, 0, None, None)
    if cfg.flann_checks:
        # FLANN draws its KD-trees from OpenCV's RNG: seed it so results never depend on
        # what ran before in this process.
        cv2.setRNGSeed(0)
        matcher = cv2.FlannBasedMatcher({"algorithm": 1, "trees": 4}, {"checks": cfg.flann_checks})
    else:
        matcher = cv2.BFMatcher(cv2.NORM_L2)
    knn = matcher.knnMatch(ref.desc, img.desc, k=2)
    good = [m[0] for m in knn if len(m) == 2 and m[0].distance < cfg.ratio * m[1].distance]
    if len(good) < 8:
        return PairMatch(None, 0, len(good), None, None)
    src = ref.xy[[m.queryIdx for m in good]]
    dst = img.xy[[m.trainIdx for m in good]]
    H, mask = cv2.findHomography(
        src, dst, cv2.USAC_MAGSAC, cfg.ransac_px, maxIters=cfg.max_iters, confidence=cfg.confidence
    )
    if H is None:
        return PairMatch(None, 0, len(good), None, None)
    return PairMatch(
        H,
        int(mask.sum()),
        len(good),
        sad_to_identity(H, ref.size),
        corner_displacement(H, np.eye(3), ref.size),
    )


def scale_homography(H: np.ndarray, s: float) -> np.ndarray:
    """The homography `H` of full-resolution pixels expressed in pixels scaled by `s`."""
    S = np.diag([s, s, 1.0])
    return S @ H @ np.linalg.inv(S)


def overlap(H: np.ndarray, ref_size: tuple[int, int], img_size: tuple[int, int]) -> float:
    """Share of the reference frame whose mapped pixels fall inside the image."""
    w, h = ref_size
    ys, xs = np.mgrid[0:h:16, 0:w:16]
    pts = np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float32).reshape(-1, 1, 2)
    m = cv2.perspectiveTransform(pts, H).reshape(-1, 2)
    iw, ih = img_size
    return float(((m[:, 0] >= 0) & (m[:, 0] < iw) & (m[:, 1] >= 0) & (m[:, 1] < ih)).mean())


def local_contrast(gray: np.ndarray, sigma: float) -> np.ndarray:
    """(I - local mean) / local std: removes shading and exposure changes, keeps structure.

    Without it ECC aligns the changing light (sun direction, clouds) as well as the scene and
    ends up 0.2-1 px off on synthetic pairs whose features were 0.1 px right. A stack blur of
    width ~6 sigma stands in for the Gaussian (half the cost, same result for this purpose).
    """
    k = int(6 * sigma) | 1
    f = gray.astype(np.float32)
    d = f - cv2.stackBlur(f, (k, k))
    var = np.maximum(cv2.stackBlur(d * d, (k, k)), 0)  # float rounding can dip below 0
    return d / (np.sqrt(var) + 4.0)


@dataclass
class EccTarget:
    """A reference prepared once for all the pairs of a view: per pyramid scale, the
    normalised image and the mask."""

    size: tuple[int, int]
    levels: list[tuple[float, np.ndarray, np.ndarray | None]]


def resize_by(img, s, interp=cv2.INTER_AREA):
    """`img` scaled by `s` (itself when s = 1)."""
    if s == 1.0:
        return img
    return cv2.resize(img, (round(img.shape[1] * s), round(img.shape[0] * s)), interpolation=interp)


def prepare_reference(
    ref: np.ndarray, mask: np.ndarray | None = None, cfg: EccConfig = EccConfig()
) -> EccTarget:
    """Normalise and downscale the reference (and its mask) for `refine_pair`."""
    f = (
        local_contrast(ref, cfg.contrast_sigma)
        if cfg.contrast_sigma > 0
        else ref.astype(np.float32)
    )
    levels = [
        (s, resize_by(f, s), None if mask is None else resize_by(mask, s, cv2.INTER_NEAREST))
        for s in cfg.scales
    ]
    return EccTarget((ref.shape[1], ref.shape[0]), levels)


def refine_pair(
    ref: np.ndarray | EccTarget,
    img: np.ndarray,
    H0: np.ndarray,
    mask: np.ndarray | None = None,
    cfg: EccConfig = EccConfig(),
) -> Refinement:
    """ECC (MOTION_HOMOGRAPHY) from coarse to fine, started at the feature homography H0.

    `ref`: full-resolution grayscale (or an `EccTarget` shared by a view's pairs); `img`:
    full-resolution grayscale; `mask`: uint8 pixels of `ref` to use (e.g. not sky). The result
    is accepted only if the correlation, the corner movement from H0, the scale change and the
    overlap are all sane: unrelated pairs also "converge".
    """
    target = ref if isinstance(ref, EccTarget) else prepare_reference(ref, mask, cfg)
    H = H0 / H0[2, 2]
    rho = None
    f = (
        local_contrast(img, cfg.contrast_sigma)
        if cfg.contrast_sigma > 0
        else img.astype(np.float32)
    )
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, cfg.iterations, cfg.eps)
    try:
        for s, r, m in target.levels:
            W = scale_homography(H, s).astype(np.float32)
            rho, W = cv2.findTransformECC(r, resize_by(f, s), W, cv2.MOTION_HOMOGRAPHY, crit, m, 5)
            H = scale_homography(W.astype(float), 1 / s)
            H /= H[2, 2]
    except cv2.error as exc:
        msg = "did not converge" if "converge" in str(exc) else str(exc).strip().splitlines()[-1]
        return Refinement(False, None, None, None, f"ECC failed: {msg}")
    return judge(
        H,
        float(rho),
        H0 / H0[2, 2],
        target.size,
        img.shape,
        min_rho=cfg.min_rho,
        max_move=cfg.max_shift_px,
        det_range=cfg.det_range,
        min_overlap=cfg.min_overlap,
        what="correlation",
        start="the feature warp",
    )


def judge(
    H: np.ndarray,
    rho: float,
    H0: np.ndarray,
    ref_size: tuple[int, int],
    img_shape,
    *,
    min_rho: float,
    max_move: float,
    det_range: tuple[float, float],
    min_overlap: float,
    what: str,
    start: str,
) -> Refinement:
    """The acceptance tests of a converged alignment (converging is not success: unrelated
    pairs converge too): correlation, corner movement from the start `H0`, a sane scale
    change and overlap with the image (`img_shape`: its array shape)."""
    move = corner_displacement(H, H0, ref_size)
    N = normalise(ref_size)
    Hn = np.linalg.inv(N) @ H @ N
    det = float(np.linalg.det(Hn[:2, :2] / Hn[2, 2]))
    checks = [
        (rho >= min_rho, f"{what} {rho:.3f} < {min_rho}"),
        (move <= max_move, f"moved {move:.1f} px from {start}"),
        (det_range[0] <= det <= det_range[1], f"scale change {det:.2f}"),
        (overlap(H, ref_size, (img_shape[1], img_shape[0])) >= min_overlap, "too little overlap"),
    ]
    failed = [why for ok, why in checks if not ok]
    return Refinement(not failed, H, rho, move, "; ".join(failed))
