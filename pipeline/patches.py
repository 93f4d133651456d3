"""Cutting patch sets: one point seen in every image of a registered view (thesis:
"Extracting AMOS Patches").

A set is a point (x, y) with scale s in the reference frame and one random angle shared by
all its images. In image i the patch is the local affine approximation of H_i at the point:
96 x 96 pixels covering 1.333 s reference pixels, rotated by the angle, cut with
`cv2.warpAffine` from the pyramid level that matches its size (no aliasing, little work).
"""
from __future__ import annotations

import cv2
import numpy as np

PATCH = 96     # output patch side, pixels
COVER = 1.333  # the patch spans COVER * s reference pixels


def _apply(H: np.ndarray, x: float, y: float) -> tuple[np.ndarray, np.ndarray]:
    """(H(x, y), 2x2 Jacobian of H at (x, y))."""
    p = H @ np.array([x, y, 1.0])
    u, v, w = p
    J = (H[:2, :2] * w - np.outer([u, v], H[2, :2])) / (w * w)
    return np.array([u / w, v / w]), J


def inside(Hs: list[np.ndarray], sizes: list[tuple[int, int]], x: float, y: float,
           s: float) -> bool:
    """True if the unrotated square of side COVER * s around (x, y) is inside every image."""
    half = COVER * s / 2
    corners = np.float32([[x - half, y - half], [x + half, y - half], [x + half, y + half],
                          [x - half, y + half]]).reshape(-1, 1, 2)
    for H, (w, h) in zip(Hs, sizes):
        c = cv2.perspectiveTransform(corners, H).reshape(-1, 2)
        if c.min() < 0 or (c[:, 0] > w - 1).any() or (c[:, 1] > h - 1).any():
            return False
    return True


def pyramid(gray: np.ndarray, levels: int = 6) -> list[np.ndarray]:
    """Gaussian pyramid (level l is 2^-l of the image; x_l = x / 2^l)."""
    out = [gray]
    while len(out) < levels and min(out[-1].shape) > 32:
        out.append(cv2.pyrDown(out[-1]))
    return out


def patch_affine(H: np.ndarray, x: float, y: float, s: float, angle_deg: float,
                 patch: int = PATCH) -> np.ndarray:
    """2x3 matrix mapping patch pixel coordinates to full-resolution image coordinates."""
    centre, J = _apply(H, x, y)
    a = np.deg2rad(angle_deg)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    A = J @ R * (COVER * s / patch)
    c = (patch - 1) / 2
    return np.hstack([A, (centre - A @ np.array([c, c]))[:, None]])


def cut_view(grays: list[np.ndarray], Hs: list[np.ndarray], points: np.ndarray,
             angles: np.ndarray, patch: int = PATCH) -> tuple[np.ndarray, np.ndarray]:
    """Patch sets of one view: (uint8 (n_kept, n_images, patch, patch), kept point indices).

    `grays`: the view's full-resolution grayscale images (reference first, H = I);
    `Hs`: reference -> image homographies; `points`: (n, 3) x, y, s; `angles`: degrees.
    Sets whose square leaves any image are dropped.
    """
    sizes = [(g.shape[1], g.shape[0]) for g in grays]
    pyrs = [pyramid(g) for g in grays]
    kept = [k for k, (x, y, s) in enumerate(points) if inside(Hs, sizes, x, y, s)]
    out = np.zeros((len(kept), len(grays), patch, patch), np.uint8)
    for j, k in enumerate(kept):
        x, y, s = points[k]
        for i, (H, pyr) in enumerate(zip(Hs, pyrs)):
            M = patch_affine(H, x, y, s, float(angles[k]), patch)
            step = np.sqrt(abs(np.linalg.det(M[:, :2])))  # image pixels per patch pixel
            level = min(len(pyr) - 1, max(0, int(np.floor(np.log2(max(step, 1.0))))))
            out[j, i] = cv2.warpAffine(pyr[level], M / 2 ** level, (patch, patch),
                                       flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                       borderMode=cv2.BORDER_REFLECT)
    return out, np.array(kept, int)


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
    figure of AMOS Patches. uint8 grayscale."""
    sets = sets[:max_sets, :max_images]
    if not len(sets):
        return np.zeros((PATCH, PATCH), np.uint8)
    n, m, p, _ = sets.shape
    sheet = np.full((n * (p + 4), m * (p + 4)), 255, np.uint8)
    for r in range(n):
        for c in range(m):
            sheet[r * (p + 4) + 2:r * (p + 4) + 2 + p, c * (p + 4) + 2:c * (p + 4) + 2 + p] = \
                sets[r, c]
    return sheet


def draw_points(ref: np.ndarray, points: np.ndarray, colour=(0, 200, 255)) -> np.ndarray:
    """The reference (BGR) with each set's square drawn at its scale."""
    img = cv2.cvtColor(ref, cv2.COLOR_GRAY2BGR) if ref.ndim == 2 else ref.copy()
    for x, y, s in points:
        h = COVER * s / 2
        cv2.rectangle(img, (int(x - h), int(y - h)), (int(x + h), int(y + h)), colour, 1,
                      cv2.LINE_AA)
        cv2.circle(img, (int(x), int(y)), 2, colour, -1)
    return img
