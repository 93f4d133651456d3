"""Cutting patch sets: one point seen in every image of a registered view (thesis:
"Extracting AMOS Patches").

A set is a point (x, y) with scale s in the reference frame and one random angle shared by
all its images. In image i the patch is the local affine approximation of H_i at the point:
96 x 96 pixels covering 1.333 s reference pixels, rotated by the angle, cut with
`cv2.warpAffine` from the pyramid level that matches its size (no aliasing, little work).
Grey images give grey patches; colour images (H, W, 3) give colour patches, channels first,
cut with the same geometry (thesis "Data Modality").
"""

from __future__ import annotations

import cv2
import numpy as np

from pipeline.patchsets.file import grey_sets

PATCH = 96  # output patch side, pixels
COVER = 1.333  # the patch spans COVER * s reference pixels


def inside(Hs: list[np.ndarray], sizes: list[tuple[int, int]], points: np.ndarray) -> np.ndarray:
    """Per point, True if its unrotated square (side COVER * s) lies inside every image."""
    if not len(points):
        return np.zeros(0, bool)
    x, y, half = points[:, 0], points[:, 1], COVER * points[:, 2] / 2
    corners = (
        np.stack(
            [
                np.stack([x - half, y - half], 1),
                np.stack([x + half, y - half], 1),
                np.stack([x + half, y + half], 1),
                np.stack([x - half, y + half], 1),
            ],
            1,
        )
        .astype(np.float32)
        .reshape(-1, 1, 2)
    )
    ok = np.ones(len(points), bool)
    for H, (w, h) in zip(Hs, sizes):
        c = cv2.perspectiveTransform(corners, H).reshape(len(points), 4, 2)
        ok &= (
            (c.min(axis=(1, 2)) >= 0) & (c[:, :, 0].max(1) <= w - 1) & (c[:, :, 1].max(1) <= h - 1)
        )
    return ok


def pyramid(gray: np.ndarray, levels: int = 6) -> list[np.ndarray]:
    """Gaussian pyramid of a grey or colour image, `levels` levels at most (level l is 2^-l
    of the image; x_l = x / 2^l); it stops when the image gets smaller than 32 px."""
    out = [gray]
    while len(out) < levels and min(out[-1].shape[:2]) > 32:
        out.append(cv2.pyrDown(out[-1]))
    return out


MAX_LEVEL = 5  # patches larger than 96 * 2^5 image pixels are cut from the smallest level


def patch_affines(
    H: np.ndarray, points: np.ndarray, angles_deg: np.ndarray, patch: int = PATCH
) -> np.ndarray:
    """(n, 2, 3) matrices mapping patch pixel coordinates to full-resolution image
    coordinates: the local affine approximation (Jacobian) of H at each point, rotated."""
    x, y, s = points[:, 0], points[:, 1], points[:, 2]
    u, v, w = H @ np.stack([x, y, np.ones_like(x)])
    uv = np.stack([u, v], 1)
    J = (H[None, :2, :2] * w[:, None, None] - uv[:, :, None] * H[None, None, 2, :2]) / (w * w)[
        :, None, None
    ]
    a = np.deg2rad(angles_deg)
    R = np.stack([np.stack([np.cos(a), -np.sin(a)], 1), np.stack([np.sin(a), np.cos(a)], 1)], 1)
    A = J @ R * (COVER * s / patch)[:, None, None]
    c = (patch - 1) / 2
    t = uv / w[:, None] - A @ np.array([c, c])
    return np.concatenate([A, t[:, :, None]], axis=2)


def cut_view(
    images: list[np.ndarray],
    Hs: list[np.ndarray],
    points: np.ndarray,
    angles: np.ndarray,
    patch: int = PATCH,
) -> tuple[np.ndarray, np.ndarray]:
    """Patch sets of one view: (uint8 (n_kept, n_images, patch, patch), kept point indices),
    (n_kept, n_images, 3, patch, patch) for colour images.

    `images`: the view's full-resolution images (reference first, H = I), all grey (H, W)
    or all colour (H, W, 3), channels kept in their order;
    `Hs`: reference -> image homographies; `points`: (n, 3) x, y, s; `angles`: degrees.
    Sets whose square leaves any image are dropped. The geometry of all sets is computed at
    once per image; the loop only calls warpAffine.
    """
    sizes = [(g.shape[1], g.shape[0]) for g in images]
    kept = np.nonzero(inside(Hs, sizes, points))[0]
    colour = images[0].shape[2:]  # () for grey, (3,) for colour
    out = np.zeros((len(kept), len(images), patch, patch, *colour), np.uint8)
    if not len(kept):
        return np.moveaxis(out, -1, 2) if colour else out, kept
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    for i, (H, gray) in enumerate(zip(Hs, images)):
        M = patch_affines(H, points[kept].astype(float), angles[kept].astype(float), patch)
        step = np.sqrt(np.abs(np.linalg.det(M[:, :, :2])))  # image pixels per patch pixel
        levels = np.clip(np.floor(np.log2(np.maximum(step, 1.0))), 0, MAX_LEVEL).astype(int)
        pyr = pyramid(gray, int(levels.max()) + 1)  # only the levels some patch needs
        levels = np.minimum(levels, len(pyr) - 1)
        M /= (2.0**levels)[:, None, None]
        for j, (lvl, m) in enumerate(zip(levels.tolist(), M)):  # straight into place
            cv2.warpAffine(
                pyr[lvl],
                m,
                (patch, patch),
                dst=out[j, i],
                flags=flags,
                borderMode=cv2.BORDER_REPLICATE,
            )
    # warpAffine writes channels last; the patch files keep them first, as torch does
    return (np.ascontiguousarray(np.moveaxis(out, -1, 2)) if colour else out), kept


def collisions(points: np.ndarray) -> list[list[int]]:
    """Per set, the other sets of the same view whose squares intersect its square."""
    half = COVER * points[:, 2] / 2
    dx = np.abs(points[:, None, 0] - points[None, :, 0])
    dy = np.abs(points[:, None, 1] - points[None, :, 1])
    lim = half[:, None] + half[None, :]
    hit = (dx < lim) & (dy < lim)
    np.fill_diagonal(hit, False)
    return [np.nonzero(row)[0].tolist() for row in hit]


def laf(points: np.ndarray) -> np.ndarray:
    """Local affine frames in reference pixels, [[s, 0, x], [0, s, y]] per set (N, 2, 3)."""
    n = len(points)
    out = np.zeros((n, 2, 3), np.float32)
    out[:, 0, 0] = out[:, 1, 1] = points[:, 2]
    out[:, 0, 2], out[:, 1, 2] = points[:, 0], points[:, 1]
    return out


def patch_sheet(sets: np.ndarray, max_sets: int = 8, max_images: int = 12) -> np.ndarray:
    """Rows of corresponding patches (a set per row, an image per column), like the thesis'
    figure of AMOS Patches. uint8 grey, or (H, W, 3) for colour sets (n, m, 3, p, p), in
    the sets' channel order."""
    sets = sets[:max_sets, :max_images]
    if sets.ndim == 5:
        sets = np.moveaxis(sets, 2, -1)
    if not len(sets):
        return np.zeros((PATCH, PATCH, *sets.shape[4:]), np.uint8)
    n, m, p = sets.shape[:3]
    sheet = np.full((n * (p + 4), m * (p + 4), *sets.shape[4:]), 255, np.uint8)
    for r in range(n):
        for c in range(m):
            sheet[r * (p + 4) + 2 : r * (p + 4) + 2 + p, c * (p + 4) + 2 : c * (p + 4) + 2 + p] = (
                sets[r, c]
            )
    return sheet


def draw_points(ref: np.ndarray, points: np.ndarray, colour=(0, 200, 255)) -> np.ndarray:
    """The reference (BGR) with each set's square drawn at its scale."""
    img = cv2.cvtColor(ref, cv2.COLOR_GRAY2BGR) if ref.ndim == 2 else ref.copy()
    for x, y, s in points:
        h = COVER * s / 2
        cv2.rectangle(
            img, (int(x - h), int(y - h)), (int(x + h), int(y + h)), colour, 1, cv2.LINE_AA
        )
        cv2.circle(img, (int(x), int(y)), 2, colour, -1)
    return img


def median_ncc(
    sets: np.ndarray, mask: np.ndarray, crop: int = 64, images: int = 10, chunk: int = 1000
) -> float | None:
    """Median normalised cross-correlation between corresponding patches: per set, every
    pair of its first `images` images (the pairs the AMOS Patches test scores), on the
    central `crop` x `crop` window (what a descriptor sees), over every set of the file
    (`chunk` sets at a time, so memory stays bounded). Close to 1 when corresponding patches
    differ by little more than a gain and an offset — which per-patch normalisation undoes,
    so raw pixels match them as well as any descriptor. All pairs, not the first image
    against the others: the first image is the view's reference, chosen as its most typical
    frame, so it is more like each other image than they are to each other. `sets`: (N, m,
    S, S) grey, or (N, m, C, S, S) as a patch file holds them (RGB judged on its grey)."""
    sets, mask = sets[:, :images], mask[:, :images]
    if sets.shape[1] < 2 or not len(sets):
        return None
    o = (sets.shape[-1] - crop) // 2
    a, b = np.triu_indices(sets.shape[1], 1)
    values = []
    for start in range(0, len(sets), chunk):
        part, ok = (
            sets[start : start + chunk, :, ..., o : o + crop, o : o + crop],
            mask[start : start + chunk],
        )
        part = grey_sets(part) if part.ndim == 5 else part
        x = part.reshape(len(part), sets.shape[1], -1).astype(np.float32)
        x -= x.mean(axis=2, keepdims=True)
        x /= np.linalg.norm(x, axis=2, keepdims=True) + 1e-6
        ncc = (x @ x.transpose(0, 2, 1))[:, a, b]  # (n, pairs), from each set's Gram matrix
        values.append(ncc[ok[:, a] & ok[:, b]])
    values = np.concatenate(values)
    return float(np.median(values)) if len(values) else None
