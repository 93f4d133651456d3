"""Procedural outdoor scenes for the synthetic archive: the static layers of one camera.

A scene is a set of per-pixel layers on a canvas a little larger than the camera frame (so
that several viewpoints of a switching camera see different parts of it): albedo, material,
facade orientation (for the sun direction), windows (for night lighting) and vegetation.
Frames are lit and weathered from these layers by `pipeline.synth_render`.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

# Material ids of the `material` layer.
SKY, FACADE, WINDOW, ROOF, ROAD, VEGETATION, GROUND, WATER = range(8)


@dataclass
class Scene:
    """Static layers of one camera's world, all (H, W) or (H, W, 3) float32 on the canvas."""

    albedo: np.ndarray        # (H, W, 3) in [0, 1], vegetation excluded (it changes with season)
    material: np.ndarray      # (H, W) uint8 material id
    orientation: np.ndarray   # (H, W) -1 facade faces left (east), +1 right (west), 0 frontal
    window_phase: np.ndarray  # (H, W) per-window random number in [0, 1), 2 outside windows
    veg_texture: np.ndarray   # (H, W) luminance texture of vegetation (0 outside)
    horizon: int              # canvas row of the ground line
    road: tuple[int, int]     # canvas rows (top, bottom) of the road band


def value_noise(rng: np.random.Generator, shape: tuple[int, int], cell: float,
                octaves: int = 4) -> np.ndarray:
    """Smooth multi-octave noise in [0, 1] (resized random grids, cheap and seedable)."""
    h, w = shape
    out = np.zeros(shape, np.float32)
    amp, total = 1.0, 0.0
    for _ in range(octaves):
        gh, gw = max(2, int(h / cell) + 2), max(2, int(w / cell) + 2)
        grid = rng.random((gh, gw), dtype=np.float32)
        out += amp * cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= 0.5
        cell = max(1.0, cell / 2)
    out /= total
    lo, hi = out.min(), out.max()
    return (out - lo) / max(hi - lo, 1e-6)


def _facade_texture(rng, h, w):
    """Brick/plaster pattern: fine noise plus mortar lines, in [0.75, 1.1]."""
    tex = 0.85 + 0.25 * value_noise(rng, (h, w), 6, 3)
    if rng.random() < 0.6:  # brick courses
        row_h = int(rng.integers(5, 9))
        tex[::row_h, :] *= 0.72
        brick_w = row_h * 2
        for r in range(0, h, row_h):
            off = (r // row_h) % 2 * brick_w // 2
            tex[r:r + row_h, off::brick_w] *= 0.8
    return tex


def _add_building(rng, sc, x0, x1, top, base):
    """Paint one building (facade, windows, roof edge) into the scene layers."""
    h, w = base - top, x1 - x0
    colour = np.array(rng.choice([[0.62, 0.45, 0.36], [0.72, 0.68, 0.60], [0.55, 0.55, 0.58],
                                  [0.80, 0.74, 0.62], [0.45, 0.36, 0.30], [0.66, 0.60, 0.52]]),
                      np.float32) * rng.uniform(0.85, 1.1)
    tex = _facade_texture(rng, h, w)
    sc.albedo[top:base, x0:x1] = np.clip(tex[..., None] * colour, 0, 1)
    sc.material[top:base, x0:x1] = FACADE
    sc.orientation[top:base, x0:x1] = rng.choice([-1.0, 0.0, 1.0])
    # Windows: a grid with frames, some with blinds (different albedo).
    ww, wh = int(rng.integers(14, 26)), int(rng.integers(18, 30))
    gx, gy = ww + int(rng.integers(8, 18)), wh + int(rng.integers(10, 18))
    glass = np.array([0.16, 0.19, 0.23], np.float32)
    for y in range(top + 12, base - wh - 8, gy):
        for x in range(x0 + 8, x1 - ww - 6, gx):
            pane = glass * rng.uniform(0.6, 1.6)
            sc.albedo[y:y + wh, x:x + ww] = pane
            sc.albedo[y + wh // 2, x:x + ww] = colour * 0.9  # transom
            sc.albedo[y:y + wh, x + ww // 2] = colour * 0.9  # mullion
            if rng.random() < 0.25:
                sc.albedo[y:y + wh // 2, x:x + ww] = np.float32([0.78, 0.74, 0.62])
            sc.material[y:y + wh, x:x + ww] = WINDOW
            sc.window_phase[y:y + wh, x:x + ww] = rng.random()
    sc.albedo[top:top + 4, x0:x1] = colour * 0.5  # roof edge
    sc.material[top:top + 4, x0:x1] = ROOF


def _add_trees(rng, sc, n, ground):
    """Tree crowns (vegetation blobs with trunks) standing on the ground line."""
    h, w = sc.material.shape
    for _ in range(n):
        cx = int(rng.integers(0, w))
        r = int(rng.integers(25, 70))
        cy = ground - r - int(rng.integers(0, 30))
        cv2.rectangle(sc.albedo, (cx - 4, cy), (cx + 4, ground), (0.25, 0.18, 0.12), -1)
        blob = np.zeros((h, w), np.uint8)
        cv2.ellipse(blob, (cx, cy), (r, int(r * 1.2)), 0, 0, 360, 1, -1)
        sc.material[blob > 0] = VEGETATION


def build_scene(rng: np.random.Generator, height: int, width: int, *, horizon_frac: float,
                building_frac: float = 0.85, water: bool = False, trees: int = 6) -> Scene:
    """Build a street scene: sky above `horizon_frac` of the height, buildings, trees, road.

    `horizon_frac` is the share of the canvas above the ground line; buildings rise up to
    `building_frac` of that height, so the sky share is somewhat smaller than `horizon_frac`.
    """
    h, w = height, width
    sc = Scene(albedo=np.zeros((h, w, 3), np.float32), material=np.zeros((h, w), np.uint8),
               orientation=np.zeros((h, w), np.float32),
               window_phase=np.full((h, w), 2.0, np.float32),
               veg_texture=np.zeros((h, w), np.float32),
               horizon=int(h * horizon_frac), road=(0, 0))
    ground = sc.horizon
    # Buildings stand on the ground line with varied heights and widths.
    x = int(-rng.integers(0, 60))
    max_height = max(40, int(ground * building_frac))
    while x < w:
        bw = int(rng.integers(w // 9, w // 4))
        bh = int(rng.integers(max(30, max_height // 3), max_height))
        x0, x1 = max(0, x), min(w, x + bw)
        if x1 - x0 >= 20:  # the first building may start left of the canvas
            _add_building(rng, sc, x0, x1, max(0, ground - bh), ground)
        x += bw + int(rng.integers(0, 25))
    _add_trees(rng, sc, trees, ground)
    # Ground: sidewalk, then road (or water), then foreground grass.
    road_top = ground + int((h - ground) * 0.18)
    road_bot = ground + int((h - ground) * 0.72)
    sc.road = (road_top, road_bot)
    walk = 0.55 + 0.2 * value_noise(rng, (road_top - ground, w), 4, 3)
    sc.albedo[ground:road_top] = walk[..., None] * np.float32([0.85, 0.82, 0.78])
    for xx in range(0, w, int(rng.integers(30, 50))):  # paving joints
        sc.albedo[ground:road_top, xx] *= 0.6
    sc.material[ground:road_top] = GROUND
    band = road_bot - road_top
    if water:
        sc.albedo[road_top:road_bot] = np.float32([0.10, 0.20, 0.24])
        sc.material[road_top:road_bot] = WATER
    else:
        asphalt = 0.30 + 0.12 * value_noise(rng, (band, w), 3, 3)
        sc.albedo[road_top:road_bot] = asphalt[..., None]
        mid = road_top + band // 2
        for xx in range(0, w, 80):  # lane markings
            sc.albedo[mid - 2:mid + 2, xx:xx + 40] = 0.9
        sc.material[road_top:road_bot] = ROAD
    sc.material[road_bot:] = VEGETATION
    veg = sc.material == VEGETATION
    sc.veg_texture[veg] = (0.55 + 0.6 * value_noise(rng, (h, w), 5, 4))[veg]
    sc.albedo[veg] = 0.0
    return sc
