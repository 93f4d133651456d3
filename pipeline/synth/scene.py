"""Procedural outdoor scenes for the synthetic archive: the static layers of one camera.

A scene is a set of per-pixel layers on a canvas a little larger than the camera frame (so
that several viewpoints of a switching camera see different parts of it): albedo, material,
facade orientation (for the sun direction), windows (for night lighting), vegetation, and
relief: a height map in pixels (brick courses and mortar, window recesses, sills, cornices,
paving, foliage clumps) from which the renderer shades surfaces and casts small shadows as
the sun moves, so corresponding patches change in more than gain and offset. Photographic
textures come only from scikit-image's bundled `brick`, `grass` and `gravel` images.
Frames are lit and weathered from these layers by `pipeline.synth.render`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache

import cv2
import numpy as np

# Material ids of the `material` layer.
SKY, FACADE, WINDOW, ROOF, ROAD, VEGETATION, GROUND, WATER = range(8)
# Vegetation colour per month (Jan..Dec), northern hemisphere.
VEG_BY_MONTH = np.float32(
    [
        [0.33, 0.29, 0.22],
        [0.33, 0.30, 0.22],
        [0.34, 0.45, 0.20],
        [0.30, 0.55, 0.18],
        [0.24, 0.50, 0.15],
        [0.22, 0.46, 0.14],
        [0.24, 0.44, 0.14],
        [0.28, 0.43, 0.14],
        [0.36, 0.42, 0.14],
        [0.55, 0.40, 0.12],
        [0.45, 0.32, 0.16],
        [0.34, 0.29, 0.22],
    ]
)
TREE_DEPTH = 60.0  # px tree crowns stand in front of the street's back plane


@dataclass
class Scene:
    """Static layers of one camera's world, all (H, W) or (H, W, 3) float32 on the canvas."""

    albedo: np.ndarray  # (H, W, 3) in [0, 1], vegetation excluded (it changes with season)
    material: np.ndarray  # (H, W) uint8 material id
    orientation: np.ndarray  # (H, W) -1 facade faces left (east), +1 right (west), 0 frontal
    window_phase: np.ndarray  # (H, W) per-window random number in [0, 1), 2 outside windows
    veg_texture: np.ndarray  # (H, W) luminance texture of vegetation (0 outside)
    horizon: int  # canvas row of the ground line
    road: tuple[int, int]  # canvas rows (top, bottom) of the road band
    height: np.ndarray = None  # (H, W) relief in pixels (+ out of the surface)
    ledge: np.ndarray = None  # (H, W) 1 on upward-facing ledges (sills, cornices): snow
    skyline: np.ndarray = None  # (W,) height in px above the ground line of what stands
    #                              there (buildings, tree crowns): cast shadows on the ground
    lamps: list = field(default_factory=list)  # (x, head row, foot row) of street lamps
    opposite: np.ndarray = None  # (3W,) heights in px of the buildings across the street,
    #                              behind the camera (canvas x - W .. 2W): unseen, but their
    #                              shadows sweep the street and the facades
    street: float = 300.0  # px from the facades to the buildings across the street
    depth: np.ndarray = None  # (H, W) px a surface stands in front of the street's back
    #                            plane (facade setbacks, tree crowns): their cast shadows


@cache
def texture(name: str) -> np.ndarray:
    """A bundled scikit-image texture (`brick`, `grass`, `gravel`) as float32 in [0, 1],
    high-passed to remove its uneven lighting and rescaled to its 1st-99th percentiles."""
    import skimage.data  # the textures ship with the package: no download

    img = getattr(skimage.data, name)().astype(np.float32)
    img = img - cv2.GaussianBlur(img, (0, 0), 24) + img.mean()
    lo, hi = np.percentile(img, (1, 99))
    return np.clip((img - lo) / max(hi - lo, 1e-6), 0, 1)


def tiled(name: str, rng: np.random.Generator, shape: tuple[int, int], scale: float) -> np.ndarray:
    """`shape` cut from texture `name` resized by `scale`, tiled with mirroring, random
    offset."""
    tex = texture(name)
    th, tw = max(8, int(tex.shape[0] * scale)), max(8, int(tex.shape[1] * scale))
    tex = cv2.resize(tex, (tw, th), interpolation=cv2.INTER_AREA)
    reps = (shape[0] // th + 2, shape[1] // tw + 2)
    big = np.tile(
        np.block([[tex, tex[:, ::-1]], [tex[::-1], tex[::-1, ::-1]]]),
        (reps[0] // 2 + 1, reps[1] // 2 + 1),
    )
    y, x = int(rng.integers(0, th)), int(rng.integers(0, tw))
    return np.ascontiguousarray(big[y : y + shape[0], x : x + shape[1]])


def value_noise(
    rng: np.random.Generator, shape: tuple[int, int], cell: float, octaves: int = 4
) -> np.ndarray:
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
    """(albedo texture in ~[0.7, 1.1], relief in px) of a facade: photographed brick (the
    mortar is a groove ~1.5 px deep) or plaster (a fine, shallow relief)."""
    if rng.random() < 0.6:  # brick
        b = tiled("brick", rng, (h, w), rng.uniform(0.25, 0.45))
        return 0.7 + 0.4 * b, 3.0 * (cv2.GaussianBlur(b, (0, 0), 0.8) - 0.6)
    n = value_noise(rng, (h, w), 6, 3)
    return 0.85 + 0.25 * n, 0.6 * (value_noise(rng, (h, w), 3, 2) - 0.5)


def _add_building(rng, sc, x0, x1, top, base, white=False):
    """Paint one building (facade, windows, roof edge) into the scene layers; `white`: a
    white plaster facade (bright and smooth: what a sky detector confuses with sky)."""
    h, w = base - top, x1 - x0
    colour = np.array(
        rng.choice(
            [
                [0.62, 0.45, 0.36],
                [0.72, 0.68, 0.60],
                [0.55, 0.55, 0.58],
                [0.80, 0.74, 0.62],
                [0.45, 0.36, 0.30],
                [0.66, 0.60, 0.52],
            ]
        ),
        np.float32,
    ) * rng.uniform(0.85, 1.1)
    tex, relief = _facade_texture(rng, h, w)
    if white:
        colour = np.float32([0.9, 0.9, 0.88])
        tex = 0.97 + 0.03 * value_noise(rng, (h, w), 6, 2)
        relief = 0.3 * (value_noise(rng, (h, w), 3, 2) - 0.5)
    sc.albedo[top:base, x0:x1] = np.clip(tex[..., None] * colour, 0, 1)
    sc.height[top:base, x0:x1] = relief
    sc.depth[top:base, x0:x1] = rng.uniform(0, 35)  # set back or forward of its neighbours
    sc.material[top:base, x0:x1] = FACADE
    sc.orientation[top:base, x0:x1] = rng.choice([-1.0, 0.0, 1.0])
    # Windows: a grid with frames, some with blinds (different albedo).
    ww, wh = int(rng.integers(14, 26)), int(rng.integers(18, 30))
    depth = float(rng.uniform(3, 6))
    gx, gy = ww + int(rng.integers(8, 18)), wh + int(rng.integers(10, 18))
    glass = np.array([0.16, 0.19, 0.23], np.float32)
    for y in range(top + 12, base - wh - 8, gy):
        for x in range(x0 + 8, x1 - ww - 6, gx):
            pane = glass * rng.uniform(0.6, 1.6)
            sc.albedo[y : y + wh, x : x + ww] = pane
            sc.albedo[y + wh // 2, x : x + ww] = colour * 0.9  # transom
            sc.albedo[y : y + wh, x + ww // 2] = colour * 0.9  # mullion
            if rng.random() < 0.25:
                sc.albedo[y : y + wh // 2, x : x + ww] = np.float32([0.78, 0.74, 0.62])
            sc.material[y : y + wh, x : x + ww] = WINDOW
            sc.window_phase[y : y + wh, x : x + ww] = rng.random()
            sc.height[y : y + wh, x : x + ww] = -depth  # the recess: its reveals cast shadows
            sill = slice(max(x - 3, x0), min(x + ww + 3, x1))
            sc.height[y + wh : y + wh + 3, sill] = 3.0  # the sill sticks out
            sc.albedo[y + wh : y + wh + 3, sill] = colour * 1.1
            sc.ledge[y + wh, sill] = 1.0
            sc.height[y - 2 : y, x : x + ww] = 1.0  # lintel
    sc.albedo[top : top + 4, x0:x1] = colour * 0.5  # roof edge
    sc.material[top : top + 4, x0:x1] = ROOF
    sc.height[top + 4 : top + 9, x0:x1] = 4.0  # cornice under the roof edge
    sc.ledge[top + 4, x0:x1] = 1.0
    sc.skyline[x0:x1] = np.maximum(sc.skyline[x0:x1], base - top)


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
        clumps = value_noise(rng, (h, w), 9, 3)[blob > 0]
        sc.height[blob > 0] = 6.0 * (clumps - 0.3)
        # the crown stands in front of the facades; its gaps let the sun through
        sc.depth[blob > 0] = TREE_DEPTH * (clumps > 0.3)
        span = slice(max(0, cx - r), min(w, cx + r))
        sc.skyline[span] = np.maximum(sc.skyline[span], ground - (cy - int(r * 1.2)))


LAYOUTS = ("street", "plaza", "white", "snowfield")


def build_scene(
    rng: np.random.Generator,
    height: int,
    width: int,
    *,
    horizon_frac: float,
    building_frac: float = 0.85,
    water: bool = False,
    trees: int = 6,
    layout: str = "street",
) -> Scene:
    """Build a street scene: sky above `horizon_frac` of the height, buildings, trees, road.

    `horizon_frac` is the share of the canvas above the ground line; buildings rise up to
    `building_frac` of that height, so the sky share is somewhat smaller than `horizon_frac`
    (above 1: some reach the top border). `layout` (what fools a sky detector that looks
    for bright, smooth areas): "street"; "plaza", the ground a bright, smooth paved square
    (with `horizon_frac` ~0, an overhead view with no sky at all); "white", white plaster
    facades; "snowfield", the ground under deep snow all year.
    """
    h, w = height, width
    sc = Scene(
        albedo=np.zeros((h, w, 3), np.float32),
        material=np.zeros((h, w), np.uint8),
        orientation=np.zeros((h, w), np.float32),
        window_phase=np.full((h, w), 2.0, np.float32),
        veg_texture=np.zeros((h, w), np.float32),
        horizon=int(h * horizon_frac),
        road=(0, 0),
        height=np.zeros((h, w), np.float32),
        ledge=np.zeros((h, w), np.float32),
        skyline=np.zeros(w, np.float32),
        depth=np.zeros((h, w), np.float32),
    )
    ground = sc.horizon
    # Buildings stand on the ground line with varied heights and widths.
    x = int(-rng.integers(0, 60))
    max_height = max(40, int(ground * building_frac))
    while x < w:
        bw = int(rng.integers(w // 9, w // 4))
        bh = int(rng.integers(max(30, max_height // 3), max_height))
        x0, x1 = max(0, x), min(w, x + bw)
        if x1 - x0 >= 20 and ground > 0:  # the first building may start left of the canvas
            _add_building(rng, sc, x0, x1, max(0, ground - bh), ground, layout == "white")
        x += bw + int(rng.integers(0, 25))
    _add_trees(rng, sc, trees, ground)
    _add_opposite_row(rng, sc, w, ground)
    # Ground: sidewalk, then road (or water), then foreground grass.
    road_top = ground + int((h - ground) * 0.18)
    road_bot = ground + int((h - ground) * 0.72)
    sc.road = (road_top, road_bot)
    _add_sidewalk(rng, sc, w, ground, road_top)
    _add_road(rng, sc, w, road_top, road_bot, water)
    sc.material[road_bot:] = VEGETATION
    veg = sc.material == VEGETATION
    grass = tiled("grass", rng, (h, w), rng.uniform(0.3, 0.6))
    sc.veg_texture[veg] = (0.45 + 0.45 * grass + 0.25 * value_noise(rng, (h, w), 5, 4))[veg]
    lawn = np.zeros((h, w), bool)
    lawn[road_bot:] = True
    sc.height[lawn] = 2.5 * (grass[lawn] - 0.5)
    sc.albedo[veg] = 0.0
    if layout in ("plaza", "snowfield"):
        _pave_over(rng, sc, ground, road_bot if layout == "plaza" else h, layout)
    return sc


def _pave_over(rng, sc: Scene, top: int, bottom: int, layout: str) -> None:
    """Rows `top`..`bottom` as a bright surface with little large-scale structure: light
    concrete slabs (a plaza) or deep snow (a snow field).

    The slabs carry what real concrete shows at the pixel scale (aggregate, from the bundled
    `gravel` photograph at low contrast, and a grid of joints), but no edges a coarse detector
    would see: at the sky detector's 100 px they are as smooth and bright as an overcast sky.
    Snow is smooth at every scale (wind-blown drifts only)."""
    h, w = bottom - top, sc.albedo.shape[1]
    if h <= 0:
        return
    if layout == "plaza":
        grain = tiled("gravel", rng, (h, w), rng.uniform(0.25, 0.4))
        slabs = 0.80 + 0.04 * value_noise(rng, (h, w), 8, 2) + 0.14 * (grain - 0.5)
        sc.albedo[top:bottom] = slabs[..., None] * np.float32([0.97, 0.96, 0.93])
        step = int(rng.integers(60, 90))
        for k in range(0, max(h, w), step):  # joints every few metres, both ways
            sc.albedo[top + k : top + k + 1] *= 0.93
            sc.albedo[top:bottom, k : k + 1] *= 0.93
        sc.height[top:bottom] = 0.8 * (cv2.GaussianBlur(grain, (0, 0), 1.0) - 0.5)
    else:
        drift = 0.93 + 0.03 * value_noise(rng, (h, w), 20, 2)
        sc.albedo[top:bottom] = drift[..., None] * np.float32([0.98, 0.98, 1.0])
        sc.height[top:bottom] = 1.5 * (value_noise(rng, (h, w), 12, 2) - 0.5)
    sc.material[top:bottom] = GROUND
    sc.veg_texture[top:bottom] = 0.0
    sc.road = (top, top)


def _add_opposite_row(rng, sc: Scene, w: int, ground: int) -> None:
    """The row of buildings across the street (behind the camera, with gaps): their
    heights over 3 canvas widths and the street's width, for the shadows they cast."""
    opposite, x = np.zeros(3 * w, np.float32), 0
    while x < 3 * w:  # the row across the street, with gaps
        bw = int(rng.integers(w // 8, w // 3))
        if rng.random() < 0.8:
            opposite[x : x + bw] = rng.uniform(0.3, 1.1) * ground
        x += bw
    sc.opposite, sc.street = opposite, float(rng.uniform(220, 420))


def _add_sidewalk(rng, sc: Scene, w: int, ground: int, road_top: int) -> None:
    """Gravel paving with joints between the ground line and the road, and street lamps
    along it: posts by day, pools of light by night."""
    gravel = tiled("gravel", rng, (road_top - ground, w), rng.uniform(0.3, 0.5))
    walk = 0.45 + 0.35 * gravel
    sc.albedo[ground:road_top] = walk[..., None] * np.float32([0.85, 0.82, 0.78])
    sc.height[ground:road_top] = 3.5 * (cv2.GaussianBlur(gravel, (0, 0), 1.0) - 0.5)
    for xx in range(0, w, int(rng.integers(30, 50))):  # paving joints
        sc.albedo[ground:road_top, xx] *= 0.6
        sc.height[ground:road_top, xx] -= 1.5
    sc.material[ground:road_top] = GROUND
    for xx in range(int(rng.integers(20, 120)), w, int(rng.integers(160, 260))):
        post = int(min(ground * 0.45, 120))
        foot = ground + (road_top - ground) // 2
        cv2.line(sc.albedo, (xx, foot), (xx, foot - post), (0.12, 0.12, 0.13), 3)
        cv2.rectangle(
            sc.albedo, (xx - 7, foot - post - 4), (xx + 7, foot - post + 2), (0.2, 0.2, 0.22), -1
        )
        sc.lamps.append((xx, foot - post, foot))


def _add_road(rng, sc: Scene, w: int, road_top: int, road_bot: int, water: bool) -> None:
    """The band between sidewalk and lawn: a river, or asphalt with lane markings."""
    band = road_bot - road_top
    if water:
        sc.albedo[road_top:road_bot] = np.float32([0.10, 0.20, 0.24])
        sc.material[road_top:road_bot] = WATER
    else:
        asphalt = 0.30 + 0.12 * value_noise(rng, (band, w), 3, 3)
        sc.albedo[road_top:road_bot] = asphalt[..., None]
        mid = road_top + band // 2
        dash, gap = int(rng.integers(30, 50)), int(rng.integers(30, 60))
        for xx in range(-int(rng.integers(0, dash + gap)), w, dash + gap):  # lane markings
            sc.albedo[mid - 2 : mid + 2, max(xx, 0) : max(xx + dash, 0)] = 0.9
        sc.material[road_top:road_bot] = ROAD
        sc.height[road_top:road_bot] = 0.8 * (value_noise(rng, (band, w), 2, 2) - 0.5)
