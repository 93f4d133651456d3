"""Real-photograph pairs (HPatches protocol) for checking a model trained on synthetic or
curated webcam data: does it transfer to real images under strong relighting and viewpoint
change? Written as an AMOS Patches file (one view per pair, two images: reference, target),
which `python -m trainer evaluate --real FILE` scores pair by pair.

The photographs are scikit-image's bundled ones (no download): `astronaut`, `camera`,
`chelsea`, `coffee`, `coins`, `rocket`, and the Middlebury stereo pair `motorcycle_left` /
`motorcycle_right` with its ground-truth disparity. The texture images `brick`, `grass` and
`gravel` are left out: the synthetic renderer may use them, so a model may have seen them.
Nothing here is ever trained on.

For each photograph a seeded generator makes three targets, like HPatches' two splits and
their combination:
- `illum`: the same pixels relit — a colour cast applied before the grey conversion, gain,
  gamma, a multiplicative shading ramp, soft-edged cast shadows and sensor noise;
- `view`: a homography (perspective corners, rotation, scale) with mild relighting;
- `both`: a homography and strong relighting.
The stereo pair is a real viewpoint change between two exposures: a left keypoint maps to the
right image through a plane fitted to the true disparity over its window (windows across a
depth edge or an occlusion are left out).

Keypoints are SIFT keypoints of the reference and patches are cut exactly as the AMOS Patches
test set is cut (`pipeline.detect.sift_points`, `pipeline.patches.cut_view`: 96-px patches
covering 1.333 × the keypoint scale, SIFT's orientation). As in HPatches, the target's
keypoint carries affine jitter (a detector never finds exactly the same point): rotation
±8°, scale ×2^±0.15, shift ±5 % of the window — without it a homography target is undone
exactly by the patch geometry and every descriptor scores 100. A pair's score is HPatches
matching AP of reference patches against target patches (`trainer.real`).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.detect import sift_points
from pipeline.patches import COVER, cut_view, laf
from pipeline.patchsets.file import save_patches

PHOTOS = ("astronaut", "camera", "chelsea", "coffee", "coins", "rocket")
NOT_USED = ("brick", "grass", "gravel")  # the renderer's textures: never evaluated on
TARGETS = ("illum", "view", "both")
MAX_POINTS = 1000  # SIFT keypoints per reference (HPatches sequences hold ~1000 patches)


@dataclass
class RealPair:
    """One reference / target pair: its name, the patch sets (n, 2, 96, 96) uint8 and the
    reference keypoints (n, 3) x, y, s."""

    name: str
    sets: np.ndarray
    points: np.ndarray


def _photo(name: str) -> np.ndarray:
    import skimage.data  # only this check needs scikit-image

    img = getattr(skimage.data, name)()
    return img if img.ndim == 3 else np.repeat(img[:, :, None], 3, axis=2)


def _gray(rgb: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(np.clip(rgb, 0, 255).astype(np.uint8), cv2.COLOR_RGB2GRAY)


def relight(rgb: np.ndarray, rng: np.random.Generator, strong: bool) -> np.ndarray:
    """`rgb` (uint8) as a camera would see it under other light, as grey uint8: a colour
    cast before the grey conversion (it changes the relative brightness of differently
    coloured surfaces, which no per-patch gain undoes), gain with saturation, gamma, a
    shading ramp, soft-edged cast shadows whose edges cross patches, sensor noise and JPEG
    compression. `strong` picks the wide ranges."""
    h, w = rgb.shape[:2]
    x = rgb.astype(np.float32) / 255
    cast = rng.uniform(0.4, 1.6, 3) if strong else rng.uniform(0.85, 1.15, 3)
    x = x * cast / cast.mean()
    gain = rng.uniform(0.4, 1.7) if strong else rng.uniform(0.8, 1.2)
    gamma = np.exp(rng.uniform(-0.9, 0.9)) if strong else np.exp(rng.uniform(-0.2, 0.2))
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    a = rng.uniform(0, 2 * np.pi)
    t = ((xx - w / 2) * np.cos(a) + (yy - h / 2) * np.sin(a)) / max(h, w) + 0.5  # 0..1
    lo = rng.uniform(0.25, 0.6) if strong else rng.uniform(0.8, 0.95)
    shade = lo + (1 - lo) * np.clip(t, 0, 1)
    corners = np.linspace(0, 2 * np.pi, 7)[:-1]
    for _ in range(rng.integers(3, 9) if strong else 0):
        c = rng.uniform([0, 0], [w, h])
        r = rng.uniform(0.05, 0.25) * max(h, w) * rng.uniform(0.5, 1.2, (6, 1))
        poly = c + np.stack([np.cos(corners), np.sin(corners)], 1) * r
        m = np.zeros((h, w), np.float32)
        cv2.fillPoly(m, [poly.astype(np.int32)], 1.0)
        m = cv2.GaussianBlur(m, (0, 0), rng.uniform(0.8, 4))  # penumbra
        shade *= 1 - rng.uniform(0.45, 0.75) * m
    y = gain * np.power(np.clip(x, 0, 1), gamma) * shade[:, :, None]
    y = _gray(y * 255 + rng.normal(0, 3.0 if strong else 1.5, y.shape))
    q = int(rng.integers(60, 86))
    return cv2.imdecode(
        cv2.imencode(".jpg", y, [cv2.IMWRITE_JPEG_QUALITY, q])[1], cv2.IMREAD_GRAYSCALE
    )


def random_homography(w: int, h: int, rng: np.random.Generator) -> np.ndarray:
    """A viewpoint change about the image centre: rotation ±20°, scale 0.75–1.25 and each
    corner moved by up to 12 % of the image side (perspective)."""
    src = np.float32([[0, 0], [w, 0], [w, h], [0, h]])
    c = np.float32([w / 2, h / 2])
    a, s = np.deg2rad(rng.uniform(-20, 20)), rng.uniform(0.75, 1.25)
    R = np.float32([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]) * s
    dst = (src - c) @ R.T + c + rng.uniform(-0.12, 0.12, (4, 2)).astype(np.float32) * [w, h]
    return cv2.getPerspectiveTransform(src, dst.astype(np.float32)).astype(np.float64)


def jitter(
    points: np.ndarray, angles: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """The target keypoints: (x, y, s) and angles with HPatches-like affine jitter."""
    n = len(points)
    p = points.astype(np.float64).copy()
    p[:, :2] += rng.uniform(-0.05, 0.05, (n, 2)) * COVER * p[:, 2:3]
    p[:, 2] *= 2.0 ** rng.uniform(-0.15, 0.15, n)
    return p.astype(np.float32), (angles + rng.uniform(-8, 8, n)).astype(np.float32)


def _cut_pair(
    ref: np.ndarray,
    img: np.ndarray,
    H: np.ndarray,
    points: np.ndarray,
    angles: np.ndarray,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """((n, 2, 96, 96), (n, 3)): reference patches at the keypoints, target patches at the
    jittered keypoints mapped through H, and the keypoints kept (those whose patch leaves
    either image are dropped)."""
    pj, aj = jitter(points, angles, rng)
    a, ka = cut_view([ref], [np.eye(3)], points, angles)
    b, kb = cut_view([img], [H], pj, aj)
    common = np.intersect1d(ka, kb)
    return np.concatenate(
        [a[np.searchsorted(ka, common)], b[np.searchsorted(kb, common)]], 1
    ), points[common]


def _warp(gray: np.ndarray, H: np.ndarray) -> np.ndarray:
    return cv2.warpPerspective(
        gray, H, gray.shape[::-1], flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT
    )


@dataclass
class PhotoTarget:
    """One photograph and one of its targets: the grey reference, the target image, the
    true homography reference -> target and the pair's generator (its later draws jitter
    the target's keypoints)."""

    name: str
    target: str
    ref: np.ndarray
    img: np.ndarray
    H: np.ndarray
    rng: np.random.Generator


def photo_targets(seed: int = 0) -> Iterator[PhotoTarget]:
    """The three targets of every photograph (see the module docstring), in order."""
    for k, name in enumerate(PHOTOS):
        rgb = _photo(name)
        ref = _gray(rgb)
        h, w = ref.shape
        for j, target in enumerate(TARGETS):
            rng = np.random.default_rng([seed, k, j])
            H = np.eye(3) if target == "illum" else random_homography(w, h, rng)
            img = _warp(relight(rgb, rng, strong=target != "view"), H)
            yield PhotoTarget(name, target, ref, img, H, rng)


def photo_pairs(seed: int = 0) -> list[RealPair]:
    """The patch sets of every photograph's targets, cut at the reference's SIFT keypoints."""
    out, points = [], {}
    for t in photo_targets(seed):
        if t.name not in points:
            points[t.name] = sift_points(t.ref, max_points=MAX_POINTS)
        pts, angles = points[t.name]
        out.append(
            RealPair(f"{t.name}/{t.target}", *_cut_pair(t.ref, t.img, t.H, pts, angles, t.rng))
        )
    return out


def stereo_pairs(seed: int = 0, max_residual_px: float = 0.5) -> list[RealPair]:
    """The motorcycle pair as it is (`stereo`) and with the right image strongly relit
    (`stereo+illum`): each left keypoint's window is mapped to the right image by the plane
    fitted to the true disparity over it (x_right = x_left - d(x, y))."""
    import skimage.data

    left, right, disp = skimage.data.stereo_motorcycle()
    gl = _gray(left)
    rights = {
        "stereo": _gray(right),
        "stereo+illum": relight(right, np.random.default_rng([seed, 99]), strong=True),
    }
    pts, angles = sift_points(gl, max_points=3 * MAX_POINTS)  # most windows cross an edge
    h, w = disp.shape
    blocks = {k: [] for k in rights}
    for (x, y, s), ang in zip(pts, angles):
        r = int(np.ceil(COVER * s / 2))
        x0, x1, y0, y1 = int(x) - r, int(x) + r + 1, int(y) - r, int(y) + r + 1
        if x0 < 0 or y0 < 0 or x1 > w or y1 > h:
            continue
        d = disp[y0:y1, x0:x1].astype(np.float64)
        ok = np.isfinite(d)  # the ground truth has small unknown specks everywhere
        if ok.mean() < 0.8:
            continue  # occluded or unknown
        yy, xx = np.mgrid[y0:y1, x0:x1]
        A = np.stack([xx[ok], yy[ok], np.ones(ok.sum())], 1)
        coef, *_ = np.linalg.lstsq(A, d[ok], rcond=None)
        if np.sqrt(np.mean((A @ coef - d[ok]) ** 2)) > max_residual_px:
            continue  # not one plane: a depth edge
        H = np.array([[1 - coef[0], -coef[1], -coef[2]], [0, 1, 0], [0, 0, 1]])
        for k, img in rights.items():
            rng = np.random.default_rng([seed, 98, len(blocks[k]), int(x), int(y)])
            blocks[k].append(
                _cut_pair(
                    gl, img, H, np.array([[x, y, s]], np.float32), np.array([ang], np.float32), rng
                )
            )
    return [
        RealPair(
            f"motorcycle/{k}",
            np.concatenate([b[0] for b in bs]),
            np.concatenate([b[1] for b in bs]),
        )
        for k, bs in blocks.items()
        if bs
    ]


def real_pairs(seed: int = 0) -> list[RealPair]:
    """Every pair of the check: three per photograph, then the stereo pairs."""
    return photo_pairs(seed) + stereo_pairs(seed)


def write_real_pairs(path: str, seed: int = 0) -> list[RealPair]:
    """Build every pair and write them as one AMOS Patches file: view k = pair k (its name
    the pair's), two images per set (reference, target)."""
    pairs = real_pairs(seed)
    for p in pairs:
        if len(p.sets) < 2:
            raise ValueError(f"{p.name}: fewer than 2 patch sets")
    sets = np.concatenate([p.sets for p in pairs])[:, :, None]
    save_patches(
        path,
        sets,
        np.concatenate([laf(p.points) for p in pairs]),
        np.concatenate([np.full(len(p.sets), k) for k, p in enumerate(pairs)]),
        [p.name for p in pairs],
        np.ones(sets.shape[:2], bool),
    )
    return pairs
