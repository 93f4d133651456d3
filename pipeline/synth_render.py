"""Rendering frames of a synthetic webcam: illumination over the day, seasons, weather,
moving content and camera defects, applied to a scene seen from one viewpoint.

Light is physically motivated so corresponding patches change in more than gain and offset:
a sun whose direction follows the solar geometry of the hour and the month (latitude 45° N,
the camera facing a per-camera azimuth) shades the relief of every surface (N·L) and casts
shadows — small ones from sills, reveals, mortar and gravel (a short march over the height
map toward the sun), long ones of buildings and trees on the ground when the sun is behind
them — under a sky ambient reduced in recesses; at night street lamps light their
surroundings from their own positions and colour; rain wets the ground into a blurred mirror
of what stands above it; snow settles on horizontal surfaces and ledges; clear mornings and
evenings are hazy.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.synth_scene import (
    FACADE,
    GROUND,
    ROAD,
    ROOF,
    SKY,
    VEGETATION,
    WATER,
    WINDOW,
    Scene,
    value_noise,
)

# Vegetation colour per month (Jan..Dec), northern hemisphere.
_VEG = np.float32([[.33, .29, .22], [.33, .30, .22], [.34, .45, .20], [.30, .55, .18],
                   [.24, .50, .15], [.22, .46, .14], [.24, .44, .14], [.28, .43, .14],
                   [.36, .42, .14], [.55, .40, .12], [.45, .32, .16], [.34, .29, .22]])


@dataclass(frozen=True)
class Conditions:
    """What a frame was taken under."""

    hour: float    # local time of day, 0..24
    month: int     # 1..12
    weather: str   # clear / overcast / fog / rain / snow


@dataclass(frozen=True)
class CameraStyle:
    """Properties of the camera rather than the world."""

    gain: float = 1.0          # < 1: an underexposed ("mostly dark") camera
    facing_deg: float = 0.0    # azimuth the camera looks toward (0 north: facades face south)
    lamp_bgr: tuple[float, float, float] = (0.25, 0.62, 1.0)  # street lamps (sodium)
    blur_sigma: float = 0.0    # > 0: out of focus, in output pixels
    noise_sigma: float = 2.0   # sensor noise, gray levels
    traffic: int = 0           # cars on the road per frame
    water: bool = False        # waves on the water band


def daylight(hour: float) -> float:
    """How much daylight the renderer gives at `hour` (0 night .. 1 full day)."""
    elev = float(np.sin(np.pi * (hour - 6.0) / 12.0))
    return float(np.clip((elev + 0.15) / 0.5, 0, 1))


LATITUDE = np.deg2rad(45.0)
FORESHORTEN = 3.0  # ground: scene pixels of depth per image row below the horizon


def sun_direction(hour: float, month: int, facing_deg: float) -> np.ndarray:
    """Unit vector toward the sun in the camera's frame (x right, y up, z toward the camera,
    i.e. out of facades that face it), from the solar declination of mid-`month` and the
    hour angle; below the horizon when y < 0."""
    day = 30.4 * (month - 0.5)
    decl = np.deg2rad(23.44) * np.sin(2 * np.pi * (day - 81) / 365)
    ha = np.deg2rad(15.0 * (hour - 12.0))
    # east-north-up components of the sun vector
    up = np.sin(LATITUDE) * np.sin(decl) + np.cos(LATITUDE) * np.cos(decl) * np.cos(ha)
    east = -np.cos(decl) * np.sin(ha)
    north = np.cos(LATITUDE) * np.sin(decl) - np.sin(LATITUDE) * np.cos(decl) * np.cos(ha)
    f = np.deg2rad(facing_deg)  # the camera looks along (east, north) = (sin f, cos f)
    right = east * np.cos(f) - north * np.sin(f)
    toward = -(east * np.sin(f) + north * np.cos(f))
    v = np.array([right, up, toward], np.float64)
    return v / np.linalg.norm(v)


def relief_light(height: np.ndarray, ux: float, uy: float, rise: float, steps: int = 10,
                 stride: int = 1, soft: float = 0.5) -> np.ndarray:
    """1 where a point of the height map sees the light, 0 in the shadow of relief that
    stands higher toward it: (ux, uy) is the image direction toward the light, `rise` the
    height the ray gains per pixel; `steps` samples `stride` px apart; a soft edge of `soft`
    px of height."""
    h, w = height.shape
    p = steps * stride + 1
    padded = np.pad(height, p, mode="edge")  # shifted copies are slices of it
    occ = np.full(height.shape, -np.inf, np.float32)
    for t in range(stride, steps * stride + 1, stride):
        dx, dy = int(round(ux * t)), int(round(uy * t))
        np.maximum(occ, padded[p + dy:p + dy + h, p + dx:p + dx + w] - np.float32(t * rise),
                   out=occ)
    return np.clip(1.0 - (occ - height) / soft, 0.0, 1.0)


class ViewRenderer:
    """Scene layers warped into one viewpoint (output frame), ready to light per frame."""

    def __init__(self, scene: Scene, view_to_canvas: np.ndarray, size: tuple[int, int],
                 rng: np.random.Generator):
        w, h = size
        self.size = size
        warp = lambda a, interp: cv2.warpPerspective(  # noqa: E731
            a, view_to_canvas, (w, h), flags=interp | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_REPLICATE)
        self.albedo = warp(scene.albedo, cv2.INTER_LINEAR)
        self.veg = warp(scene.veg_texture, cv2.INTER_LINEAR)
        self.height = warp(scene.height, cv2.INTER_LINEAR)
        self.ledge = warp(scene.ledge, cv2.INTER_LINEAR)
        gx = cv2.Sobel(self.height, cv2.CV_32F, 1, 0, ksize=3) / 8
        gy = cv2.Sobel(self.height, cv2.CV_32F, 0, 1, ksize=3) / 8
        # ambient occlusion: recesses see less sky
        self.ao = np.clip(1.0 - 0.15 * (cv2.GaussianBlur(self.height, (0, 0), 4) - self.height),
                          0.45, 1.0)
        material = warp(scene.material, cv2.INTER_NEAREST)
        self.phase = warp(scene.window_phase, cv2.INTER_NEAREST)
        ori = warp(scene.orientation, cv2.INTER_NEAREST)
        self.sky = material == SKY
        self.sky_f = self.sky.astype(np.float32)
        self.window = material == WINDOW
        self.water = material == WATER
        self.road = (material == ROAD).astype(np.float32)
        horiz = np.isin(material, (ROOF, GROUND, VEGETATION, ROAD, WATER)).astype(np.float32)
        vert = np.isin(material, (FACADE, WINDOW)).astype(np.float32)
        self.horiz, self.vert_ori, self.vert = horiz, vert * ori, vert
        rows = np.arange(h, dtype=np.float32)[:, None]
        horizon = self._row_of_ground(material)
        self.horizon = horizon
        # Surface normals in the camera frame (x right, y up, z toward the camera): facades
        # face the camera (or 45° left/right), horizontal surfaces face up; relief tilts them.
        # (A facade pixel's world position is (x, -y, 0); a ground pixel's (x, -horizon,
        # FORESHORTEN * (y - horizon)).)
        rot = np.deg2rad(45.0) * ori
        nfx, nfy, nfz = -gx, gy, np.ones_like(gx)
        nfx, nfz = nfx * np.cos(rot) + nfz * np.sin(rot), -nfx * np.sin(rot) + nfz * np.cos(rot)
        ngx, ngy, ngz = -gx, np.ones_like(gx), gy / FORESHORTEN
        n = np.where(horiz[..., None] > 0, np.stack([ngx, ngy, ngz], -1),
                     np.stack([nfx, nfy, nfz], -1))
        self.normal = (n / np.linalg.norm(n, axis=-1, keepdims=True)).astype(np.float32)
        self.sky_vis = self.ao * (0.6 + 0.4 * self.normal[..., 1])  # how much sky it sees
        ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
        below = ys >= horizon
        self.world = np.stack([xs, np.where(below, -float(horizon), -ys),
                               np.where(below, FORESHORTEN * (ys - horizon), 0.0)], -1)
        to_view = np.linalg.inv(view_to_canvas)
        self.lamps, self._lamp_light = [], None
        for lx, head, foot in scene.lamps:
            hx, hy, hw = to_view @ np.array([lx, head, 1.0])
            _, fy, fw = to_view @ np.array([lx, foot, 1.0])
            self.lamps.append((hx / hw, hy / hw, fy / fw))
        cols = (view_to_canvas @ np.stack([np.arange(w), np.full(w, horizon), np.ones(w)]))
        cx = np.clip(np.round(cols[0] / cols[2]).astype(int), 0, len(scene.skyline) - 1)
        self.skyline = scene.skyline[cx].astype(np.float32)
        self.opposite_x = (cols[0] / cols[2]).astype(np.float32)  # canvas x of each column
        self.opposite, self.street = scene.opposite, scene.street
        # height above the ground line (facades) and distance to the row across the street
        self.up = np.where(below, 0.0, horizon - ys).astype(np.float32)
        self.across = np.where(below, scene.street - FORESHORTEN * (ys - horizon),
                               scene.street).astype(np.float32)
        self.sky_grad = np.clip(rows / max(horizon, 1), 0, 1) * np.ones((1, w), np.float32)
        self.fog_depth = np.clip(1.0 - (rows - horizon) / max(h - horizon, 1), 0.35, 1.0) \
            * np.ones((1, w), np.float32)
        self.sky_rows = int(np.nonzero(self.sky.any(axis=1))[0].max() + 1) if self.sky.any() \
            else 0
        # Textures that move from frame to frame are cut from larger precomputed ones.
        self.clouds = value_noise(rng, (h, 2 * w), 120, 5)
        # the shadows of passing clouds on a fair day: large soft blobs over the whole frame
        self.cloud_shade = value_noise(rng, (h, 2 * w), 160, 3)
        self.depth = warp(scene.depth, cv2.INTER_LINEAR)
        self.waves = value_noise(rng, (2 * h, w), 12, 3)  # ripples, still seen at low resolution
        self.noise = rng.normal(0, 1, (2 * h, w)).astype(np.float32)
        streaks = np.zeros((2 * h, w), np.float32)
        for _ in range(w):
            x, y = int(rng.integers(0, w)), int(rng.integers(0, 2 * h))
            cv2.line(streaks, (x, y), (x + 3, y + 14), 1.0, 1)
        self.streaks = streaks
        flakes = (rng.random((2 * h, w)) > 0.9985).astype(np.float32)
        self.flakes = cv2.dilate(flakes, np.ones((2, 2), np.uint8))

    @staticmethod
    def _row_of_ground(material):
        ground = np.nonzero((material == GROUND).any(axis=1))[0]
        return int(ground.min()) if len(ground) else material.shape[0]

    def render(self, cond: Conditions, style: CameraStyle, rng: np.random.Generator) -> np.ndarray:
        """One frame (H, W, 3) BGR uint8 in the view's canonical frame."""
        w, h = self.size
        # Python floats keep the float32 arrays float32 (a numpy float64 scalar would upcast).
        sun = sun_direction(cond.hour, cond.month, style.facing_deg)
        elev = float(sun[1])  # sine of the sun's elevation, < 0 at night
        day = daylight(cond.hour)
        # clear sky: the sun gives ~3x the sky's light, so shadows are deep (overcast: all sky)
        direct = 1.2 * max(elev, 0.0) ** 0.5 * {"clear": 1.0, "overcast": 0.07, "fog": 0.03,
                                                  "rain": 0.04, "snow": 0.1}[cond.weather]
        ambient = 0.04 + 0.4 * day
        gain = float(np.clip(0.85 / (ambient + 0.6 * direct), 0.8, 2.2)) * style.gain
        warm = float(np.clip(1.0 - 2.0 * max(elev, 0.0), 0, 1)) * day
        sun_col = np.float32([1.0, 0.97 - 0.35 * warm, 0.92 - 0.6 * warm])[::-1]  # BGR
        amb_col = np.float32([0.92 + 0.1 * (1 - day), 0.95, 0.9 - 0.2 * (1 - day)])[::-1]

        albedo = self.albedo + self.veg[..., None] * _VEG[cond.month - 1][::-1]
        wet = cond.weather == "rain"
        if wet:
            albedo = albedo * (1.0 - 0.35 * self.horiz)[..., None]  # wet ground darkens
        if cond.weather == "snow":
            cover = np.clip(0.7 * self.horiz + 0.9 * self.ledge, 0, 1)
            albedo = albedo + (0.92 - albedo) * cover[..., None]
        light = amb_col * (ambient * self.sky_vis)[..., None]
        if direct > 0.01 and elev > 0:
            sunlit = self._sun(sun)
            if cond.weather == "clear" and rng.random() < 0.4:  # fair-weather clouds
                cover = float(rng.uniform(0.45, 0.7))
                sunlit = sunlit * (1.0 - 0.85 * np.clip(
                    (self._cut(self.cloud_shade, rng) - cover) / 0.12, 0, 1))
            light = light + sun_col * (direct * 1.1 * sunlit)[..., None]
        if day < 0.7:  # street lamps light their surroundings from where they stand
            light = light + np.float32(style.lamp_bgr) * \
                (self._lamps() * (0.7 - day) / 0.7)[..., None] / max(gain, 1e-3)
        img = albedo * (light * gain)
        if cond.weather == "rain":
            img *= (1.0 - 0.3 * self.road)[..., None]  # wet asphalt

        if self.sky_rows:
            # Sky albedo is zero, so the sky is added rather than blended in.
            img[: self.sky_rows] += self._sky(cond, day, warm, gain, rng)
        if day < 0.6:  # lit windows at dusk and night
            p_lit = 0.55 * (1.0 - day)
            lit = (self.phase < p_lit) & self.window
            img[lit] += np.float32([0.35, 0.75, 0.95]) * style.gain
        if day < 0.7:
            for lx, ly, _ in self.lamps:  # the lamp heads glow
                cv2.circle(img, (int(lx), int(ly)), 4, tuple(
                    float(c) * 1.5 * style.gain for c in style.lamp_bgr), -1)
        if wet:  # the wet ground mirrors what stands above it, blurred
            img = self._reflect(img)
        if cond.weather == "clear" and day > 0 and abs(cond.hour - 13) > 3.5:
            haze = (0.12 + 0.1 * float(rng.random())) * self.fog_depth  # morning / evening
            img = img * (1 - haze[..., None]) + \
                np.float32([0.80, 0.78, 0.74]) * min(1.0, gain * ambient * 1.2) * haze[..., None]
        if style.water:
            img = self._waves(img, rng, gain * (ambient + direct))
        for _ in range(style.traffic):
            self._car(img, rng, gain * (ambient + direct))
        if cond.weather == "fog":
            density = float(rng.uniform(0.75, 0.92)) * self.fog_depth
            fog = np.float32([0.78, 0.78, 0.76]) * np.clip(gain * (ambient + 0.3 * direct), 0, 1)
            img = img * (1 - density[..., None]) + fog * density[..., None]
        elif cond.weather == "rain":
            img = img * 0.85 + 0.12 * self._cut(self.streaks, rng)[..., None]
            img = cv2.GaussianBlur(img, (3, 3), 0)
        elif cond.weather == "snow":
            img = np.maximum(img, 0.95 * self._cut(self.flakes, rng)[..., None])
        if style.blur_sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), style.blur_sigma)
        img *= 255.0
        img += (style.noise_sigma * self._cut(self.noise, rng))[..., None]
        return np.clip(img, 0, 255, out=img).astype(np.uint8)

    def _sun(self, sun: np.ndarray) -> np.ndarray:
        """Direct-sun factor per pixel: N·L times the relief's own shadows, and on the
        ground the long shadows of buildings and trees when the sun is behind them."""
        ndotl = np.clip(self.normal @ sun.astype(np.float32), 0, None)
        h, w = ndotl.shape
        hz = min(max(self.horizon, 0), h)
        lit = np.ones((h, w), np.float32)
        sx, sy, sz = (float(v) for v in sun)
        flat = np.hypot(sx, sy)  # facades: toward the sun is (sx, -sy) in the image
        if hz > 0 and flat > 1e-3:
            lit[:hz] = relief_light(self.height[:hz], sx / flat, -sy / flat,
                                    max(sz, 0.0) / flat + 1e-3)
        if hz > 0 and sz > 0.05 and flat > 1e-3:
            # the sun in front: what stands forward (a building set forward, tree crowns)
            # shades what stands back, the ray rising sz / flat per image px toward the sun
            lit[:hz] *= relief_light(self.depth[:hz], sx / flat, -sy / flat, sz / flat,
                                     steps=24, stride=6, soft=3.0)
        flat = np.hypot(sx, sz)  # ground: toward the sun is (sx, sz) in the image
        if hz < h and flat > 1e-3:
            lit[hz:] = relief_light(self.height[hz:], sx / flat, sz / flat, sy / flat)
            if sz < -0.02:  # behind what stands on the ground line: its shadow comes forward
                d = FORESHORTEN * (np.arange(hz, h, dtype=np.float32) - self.horizon)[:, None]
                xs = np.arange(w, dtype=np.float32)[None, :] + d * sx / -sz
                top = self.skyline[np.clip(xs.astype(int), 0, w - 1)]
                lit[hz:] *= np.clip((d * sy / -sz - top) / 6.0 + 1.0, 0, 1)
        if sz > 0.05:  # the sun in front: the row across the street shades what it faces
            lit *= self._opposite_shadow(sx, sy, sz)
        return ndotl * lit

    def _opposite_shadow(self, sx, sy, sz):
        """1 where the ray toward the sun clears the buildings across the street (behind the
        camera), soft over 4 px of height."""
        t = np.maximum(self.across, 0.0) / sz  # ray length to the row across
        w = self.opposite_x.shape[0]
        x = self.opposite_x[None, :] + t * sx + w  # canvas x there (the row spans -W .. 2W)
        top = self.opposite[np.clip(x.astype(np.int32), 0, len(self.opposite) - 1)]
        return np.clip((self.up + t * sy - top) / 4.0 + 1.0, 0.0, 1.0)

    def _lamps(self) -> np.ndarray:
        """Irradiance from the street lamps (relative units, peak ~1 below a lamp); the
        lamps do not move, so it is computed once per view."""
        if self._lamp_light is not None:
            return self._lamp_light
        out = np.zeros(self.normal.shape[:2], np.float32)
        for lx, head, foot in self.lamps:
            lamp = np.array([lx, -self.horizon + (foot - head),
                             FORESHORTEN * (foot - self.horizon)], np.float32)
            v = lamp - self.world
            r2 = (v * v).sum(-1) + 1.0
            cos = np.clip((self.normal * v).sum(-1) / np.sqrt(r2), 0, None)
            out += 1.6 * cos / (1.0 + r2 / 90.0 ** 2)
        self._lamp_light = out
        return out

    def _reflect(self, img: np.ndarray) -> np.ndarray:
        """Wet ground: a blurred mirror image (about the ground line) of the rows above."""
        h = img.shape[0]
        hz = self.horizon
        if not 0 < hz < h:
            return img
        src = np.clip(2 * hz - np.arange(hz, h), 0, h - 1)
        mirror = cv2.GaussianBlur(img[src], (0, 0), 2.5)
        k = (0.35 * self.horiz[hz:])[..., None]
        img[hz:] = img[hz:] * (1 - k) + mirror * k
        return img

    def _cut(self, tex, rng):
        """A random window of the output size from a texture twice as tall or wide."""
        w, h = self.size
        y = int(rng.integers(0, tex.shape[0] - h + 1))
        x = int(rng.integers(0, tex.shape[1] - w + 1))
        return tex[y:y + h, x:x + w]

    def _sky(self, cond, day, warm, gain, rng):
        """Sky pixels (zero elsewhere) of the top `sky_rows` rows: gradient plus clouds."""
        rows = self.sky_rows
        g = self.sky_grad[:rows, :1, None]  # (rows, 1, 1): the gradient depends on the row only
        zenith = np.float32([0.95, 0.72, 0.50]) * day + np.float32([0.10, 0.04, 0.02]) * (1 - day)
        horizon = np.float32([0.98, 0.90, 0.82]) * day + np.float32([0.12, 0.07, 0.05]) * (1 - day)
        horizon = horizon + np.float32([-0.4, 0.0, 0.25]) * warm  # orange at dusk (BGR)
        if cond.weather in ("overcast", "rain", "snow", "fog"):
            zenith = horizon = np.float32([0.80, 0.79, 0.77]) * (0.1 + 0.9 * day)
        base = (zenith * (1 - g) + horizon * g) * min(gain, 1.2)      # (rows, 1, 3)
        cloud = np.float32([0.93, 0.93, 0.93]) * (0.08 + 0.92 * day) * min(gain, 1.2)
        coverage = {"clear": 0.35, "overcast": 0.9}.get(cond.weather, 0.6)
        c = self._cut(self.clouds, rng)[:rows]
        alpha = np.clip((c - (1 - coverage)) / 0.3, 0, 1) * self.sky_f[:rows]
        return base * self.sky_f[:rows, :, None] + (cloud - base) * alpha[..., None]

    def _waves(self, img, rng, level):
        """Water: a swell, ripples on it, and glints of the sky on the ripples' crests."""
        if not hasattr(self, "ripples"):  # made on first use: only water cameras need it
            self.ripples = value_noise(rng, self.waves.shape, 8, 2)
        tex = self._cut(self.waves, rng)
        ripple = self._cut(self.ripples, rng)
        glint = np.clip((ripple - 0.7) / 0.15, 0, 1) * 0.5
        water = (np.float32([0.24, 0.20, 0.10]) + 0.55 * (tex[..., None] - 0.3)
                 + 0.3 * (ripple[..., None] - 0.5) + glint[..., None]) * level
        img[self.water] = np.clip(water[self.water], 0, 1)
        return img

    def _car(self, img, rng, level):
        """A car on the road: a shaded body (lit roof, darker skirt), windows split by
        pillars, lights, wheels with rims, and its shadow on the asphalt."""
        rows = np.nonzero(self.road.max(axis=1) > 0)[0]
        if not len(rows):
            return
        w, _ = self.size
        cw, ch = int(rng.integers(60, 110)), int(rng.integers(28, 45))
        x = int(rng.integers(-cw // 2, w))
        y = int(rng.integers(rows.min(), max(rows.min() + 1, rows.max() - ch)))
        paint = rng.random(3) * 0.9
        cv2.ellipse(img, (x + cw // 2, y + ch + 2), (cw // 2 + 4, 5), 0, 0, 360,
                    tuple(0.02 * level for _ in range(3)), -1)  # the shadow under it
        for k, shade in enumerate((1.25, 1.0, 0.8, 0.55)):  # roof lit, sides, skirt
            y0, y1 = y + k * ch // 4, y + (k + 1) * ch // 4
            cv2.rectangle(img, (x, y0), (x + cw, y1), tuple(float(v) * level * shade
                                                            for v in paint), -1)
        glass = tuple(0.12 * level for _ in range(3))
        for a, b in ((cw // 6, cw // 2 - 2), (cw // 2 + 2, cw * 5 // 6)):  # two windows
            cv2.rectangle(img, (x + a, y + 3), (x + b, y + ch // 2 - 2), glass, -1)
        lamp = (0.3, 0.3, 0.9) if rng.random() < 0.5 else (0.8, 0.9, 0.95)
        cv2.rectangle(img, (x + 1, y + ch // 2), (x + 6, y + ch // 2 + 4),
                      tuple(v * max(level, 0.5) for v in lamp), -1)
        for cx in (x + cw // 5, x + cw * 4 // 5):
            cv2.circle(img, (cx, y + ch), ch // 4, (0.05, 0.05, 0.05), -1)
            cv2.circle(img, (cx, y + ch), ch // 9, tuple(0.5 * level for _ in range(3)), -1)
