"""Rendering frames of a synthetic webcam from a scene seen from one viewpoint: the light of
the hour, month and weather (`pipeline.synth.light`: sun and sky ambient, relief shading and
cast shadows of relief, setbacks, trees and the row across the street, street lamps at
night), window glass mirroring the sky by day, seasonal foliage, rain that wets the ground
into a blurred mirror of what stands above it, snow settling on horizontal surfaces and
ledges, haze and fog, moving content (`pipeline.synth.moving`) and camera defects (blur,
sensor noise), so corresponding patches change in more than gain and offset."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.synth.light import (
    FORESHORTEN,
    Conditions,
    FrameLight,
    frame_light,
    glass_reflectance,
    lamp_irradiance,
    relief_light,
    sky_colours,
    sky_light,
)
from pipeline.synth.moving import draw_car, draw_water
from pipeline.synth.scene import (
    FACADE,
    GROUND,
    ROAD,
    ROOF,
    SKY,
    VEG_BY_MONTH,
    VEGETATION,
    WATER,
    WINDOW,
    Scene,
    value_noise,
)


@dataclass(frozen=True)
class CameraStyle:
    """Properties of the camera rather than the world."""

    gain: float = 1.0  # < 1: an underexposed ("mostly dark") camera
    facing_deg: float = 0.0  # azimuth the camera looks toward (0 north: facades face south)
    lamp_bgr: tuple[float, float, float] = (0.25, 0.62, 1.0)  # street lamps (sodium)
    blur_sigma: float = 0.0  # > 0: out of focus, in output pixels
    noise_sigma: float = 2.0  # sensor noise, gray levels
    traffic: int = 0  # cars on the road per frame
    water: bool = False  # waves on the water band


class ViewRenderer:
    """Scene layers warped into one viewpoint (output frame), ready to light per frame."""

    def __init__(
        self,
        scene: Scene,
        view_to_canvas: np.ndarray,
        size: tuple[int, int],
        rng: np.random.Generator,
    ):
        w, h = size
        self.size = size
        warp = lambda a, interp: cv2.warpPerspective(  # noqa: E731
            a,
            view_to_canvas,
            (w, h),
            flags=interp | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_REPLICATE,
        )
        self.albedo = warp(scene.albedo, cv2.INTER_LINEAR)
        self.veg = warp(scene.veg_texture, cv2.INTER_LINEAR)
        self.height = warp(scene.height, cv2.INTER_LINEAR)
        self.ledge = warp(scene.ledge, cv2.INTER_LINEAR)
        gx = cv2.Sobel(self.height, cv2.CV_32F, 1, 0, ksize=3) / 8
        gy = cv2.Sobel(self.height, cv2.CV_32F, 0, 1, ksize=3) / 8
        # ambient occlusion: recesses see less sky
        self.ao = np.clip(
            1.0 - 0.15 * (cv2.GaussianBlur(self.height, (0, 0), 4) - self.height), 0.45, 1.0
        )
        self.depth = warp(scene.depth, cv2.INTER_LINEAR)
        self._geometry(scene, view_to_canvas, warp, gx, gy)
        self._textures(rng)

    def _geometry(self, scene: Scene, view_to_canvas: np.ndarray, warp, gx, gy):
        """Materials, surface normals and world positions of the view's pixels, and where
        the lamps, the skyline and the row across the street fall in it."""
        w, h = self.size
        material = warp(scene.material, cv2.INTER_NEAREST)
        self.phase = warp(scene.window_phase, cv2.INTER_NEAREST)
        ori = warp(scene.orientation, cv2.INTER_NEAREST)
        self.sky = material == SKY
        self.sky_f = self.sky.astype(np.float32)
        self.window = material == WINDOW
        self.glass = glass_reflectance(self.window, self.phase)
        self.water = material == WATER
        self.road = (material == ROAD).astype(np.float32)
        horiz = np.isin(material, (ROOF, GROUND, VEGETATION, ROAD, WATER)).astype(np.float32)
        vert = np.isin(material, (FACADE, WINDOW)).astype(np.float32)
        self.horiz, self.vert_ori, self.vert = horiz, vert * ori, vert
        rows = np.arange(h, dtype=np.float32)[:, None]
        ground = np.nonzero((material == GROUND).any(axis=1))[0]  # the first row of ground
        horizon = int(ground.min()) if len(ground) else h
        self.horizon = horizon
        # Surface normals in the camera frame (x right, y up, z toward the camera): facades
        # face the camera (or 45° left/right), horizontal surfaces face up; relief tilts them.
        # (A facade pixel's world position is (x, -y, 0); a ground pixel's (x, -horizon,
        # FORESHORTEN * (y - horizon)).)
        rot = np.deg2rad(45.0) * ori
        nfx, nfy, nfz = -gx, gy, np.ones_like(gx)
        nfx, nfz = nfx * np.cos(rot) + nfz * np.sin(rot), -nfx * np.sin(rot) + nfz * np.cos(rot)
        ngx, ngy, ngz = -gx, np.ones_like(gx), gy / FORESHORTEN
        n = np.where(
            horiz[..., None] > 0, np.stack([ngx, ngy, ngz], -1), np.stack([nfx, nfy, nfz], -1)
        )
        self.normal = (n / np.linalg.norm(n, axis=-1, keepdims=True)).astype(np.float32)
        self.sky_vis = self.ao * (0.6 + 0.4 * self.normal[..., 1])  # how much sky it sees
        ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
        below = ys >= horizon
        self.world = np.stack(
            [
                xs,
                np.where(below, -float(horizon), -ys),
                np.where(below, FORESHORTEN * (ys - horizon), 0.0),
            ],
            -1,
        )
        to_view = np.linalg.inv(view_to_canvas)
        self.lamps, self._lamp_light = [], None
        for lx, head, foot in scene.lamps:
            hx, hy, hw = to_view @ np.array([lx, head, 1.0])
            _, fy, fw = to_view @ np.array([lx, foot, 1.0])
            self.lamps.append((hx / hw, hy / hw, fy / fw))
        cols = view_to_canvas @ np.stack([np.arange(w), np.full(w, horizon), np.ones(w)])
        cx = np.clip(np.round(cols[0] / cols[2]).astype(int), 0, len(scene.skyline) - 1)
        self.skyline = scene.skyline[cx].astype(np.float32)
        self.opposite_x = (cols[0] / cols[2]).astype(np.float32)  # canvas x of each column
        self.opposite, self.street = scene.opposite, scene.street
        # height above the ground line (facades) and distance to the row across the street
        self.up = np.where(below, 0.0, horizon - ys).astype(np.float32)
        self.across = np.where(
            below, scene.street - FORESHORTEN * (ys - horizon), scene.street
        ).astype(np.float32)
        self.sky_grad = np.clip(rows / max(horizon, 1), 0, 1) * np.ones((1, w), np.float32)
        self.fog_depth = np.clip(1.0 - (rows - horizon) / max(h - horizon, 1), 0.35, 1.0) * np.ones(
            (1, w), np.float32
        )
        self.sky_rows = int(np.nonzero(self.sky.any(axis=1))[0].max() + 1) if self.sky.any() else 0

    def _textures(self, rng: np.random.Generator):
        """Textures that move from frame to frame, cut from larger precomputed ones."""
        w, h = self.size
        self.clouds = value_noise(rng, (h, 2 * w), 120, 5)
        # the shadows of passing clouds on a fair day: large soft blobs over the whole frame
        self.cloud_shade = value_noise(rng, (h, 2 * w), 160, 3)
        self.waves = value_noise(rng, (2 * h, w), 12, 3)  # ripples, still seen at low resolution
        self.noise = rng.normal(0, 1, (2 * h, w)).astype(np.float32)
        streaks = np.zeros((2 * h, w), np.float32)
        for _ in range(w):
            x, y = int(rng.integers(0, w)), int(rng.integers(0, 2 * h))
            cv2.line(streaks, (x, y), (x + 3, y + 14), 1.0, 1)
        self.streaks = streaks
        flakes = (rng.random((2 * h, w)) > 0.9985).astype(np.float32)
        self.flakes = cv2.dilate(flakes, np.ones((2, 2), np.uint8))

    def render(self, cond: Conditions, style: CameraStyle, rng: np.random.Generator) -> np.ndarray:
        """One frame (H, W, 3) BGR uint8 in the view's canonical frame."""
        L = frame_light(cond, style.facing_deg, style.gain)
        img = self._lit(cond, style, L, rng)
        if L.day > 0:  # glass mirrors the sky: dark beside a sunlit wall, bright under cloud
            _, horizon = sky_colours(cond.weather, L)
            img[self.window] += self.glass[self.window, None] * horizon * min(L.gain, 1.2)
        if self.sky_rows:
            # Sky albedo is zero, so the sky is added rather than blended in.
            rows = self.sky_rows
            img[:rows] += sky_light(
                cond.weather,
                L,
                self.sky_grad[:rows, :1, None],
                self.sky_f[:rows],
                self._cut(self.clouds, rng)[:rows],
            )
        if L.day < 0.6:  # lit windows at dusk and night
            p_lit = 0.55 * (1.0 - L.day)
            lit = (self.phase < p_lit) & self.window
            img[lit] += np.float32([0.35, 0.75, 0.95]) * style.gain
        if L.day < 0.7:
            for lx, ly, _ in self.lamps:  # the lamp heads glow
                cv2.circle(
                    img,
                    (int(lx), int(ly)),
                    4,
                    tuple(float(c) * 1.5 * style.gain for c in style.lamp_bgr),
                    -1,
                )
        if cond.weather == "rain":  # the wet ground mirrors what stands above it, blurred
            img = self._reflect(img)
        if cond.weather == "clear" and L.day > 0 and abs(cond.hour - 13) > 3.5:
            haze = (0.12 + 0.1 * float(rng.random())) * self.fog_depth  # morning / evening
            img = (
                img * (1 - haze[..., None])
                + np.float32([0.80, 0.78, 0.74])
                * min(1.0, L.gain * L.ambient * 1.2)
                * haze[..., None]
            )
        level = L.gain * (L.ambient + L.direct)
        if style.water:
            img = self._waves(img, rng, level)
        for _ in range(style.traffic):
            draw_car(img, self.road, rng, level)
        img = self._weather(img, cond, L, rng)
        if style.blur_sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), style.blur_sigma)
        img *= 255.0
        img += (style.noise_sigma * self._cut(self.noise, rng))[..., None]
        return np.clip(img, 0, 255, out=img).astype(np.uint8)

    def _lit(
        self, cond: Conditions, style: CameraStyle, L: FrameLight, rng: np.random.Generator
    ) -> np.ndarray:
        """The scene's surfaces (float BGR) under the season, the sky, the sun (with cloud
        shadows on a fair day) and the street lamps, exposed with the frame's gain."""
        albedo = self.albedo + self.veg[..., None] * VEG_BY_MONTH[cond.month - 1][::-1]
        if cond.weather == "rain":
            albedo = albedo * (1.0 - 0.35 * self.horiz)[..., None]  # wet ground darkens
        if cond.weather == "snow":
            cover = np.clip(0.7 * self.horiz + 0.9 * self.ledge, 0, 1)
            albedo = albedo + (0.92 - albedo) * cover[..., None]
        light = L.amb_col * (L.ambient * self.sky_vis)[..., None]
        if L.direct > 0.01 and L.elev > 0:
            sunlit = self._sun(L.sun)
            if cond.weather == "clear" and rng.random() < 0.4:  # fair-weather clouds
                cover = float(rng.uniform(0.45, 0.7))
                sunlit = sunlit * (
                    1.0 - 0.85 * np.clip((self._cut(self.cloud_shade, rng) - cover) / 0.12, 0, 1)
                )
            light = light + L.sun_col * (L.direct * 1.1 * sunlit)[..., None]
        if L.day < 0.7:  # street lamps light their surroundings from where they stand
            light = light + np.float32(style.lamp_bgr) * (self._lamps() * (0.7 - L.day) / 0.7)[
                ..., None
            ] / max(L.gain, 1e-3)
        img = albedo * (light * L.gain)
        if cond.weather == "rain":
            img *= (1.0 - 0.3 * self.road)[..., None]  # wet asphalt
        return img

    def _weather(
        self, img: np.ndarray, cond: Conditions, L: FrameLight, rng: np.random.Generator
    ) -> np.ndarray:
        """What the air adds in front of the scene: fog with depth, rain streaks, flakes."""
        if cond.weather == "fog":
            density = float(rng.uniform(0.75, 0.92)) * self.fog_depth
            fog = np.float32([0.78, 0.78, 0.76]) * np.clip(
                L.gain * (L.ambient + 0.3 * L.direct), 0, 1
            )
            img = img * (1 - density[..., None]) + fog * density[..., None]
        elif cond.weather == "rain":
            img = img * 0.85 + 0.12 * self._cut(self.streaks, rng)[..., None]
            img = cv2.GaussianBlur(img, (3, 3), 0)
        elif cond.weather == "snow":
            img = np.maximum(img, 0.95 * self._cut(self.flakes, rng)[..., None])
        return img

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
            lit[:hz] = relief_light(
                self.height[:hz], sx / flat, -sy / flat, max(sz, 0.0) / flat + 1e-3
            )
        if hz > 0 and sz > 0.05 and flat > 1e-3:
            # the sun in front: what stands forward (a building set forward, tree crowns)
            # shades what stands back, the ray rising sz / flat per image px toward the sun
            lit[:hz] *= relief_light(
                self.depth[:hz], sx / flat, -sy / flat, sz / flat, steps=24, stride=6, soft=3.0
            )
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
        """The street lamps' irradiance, computed once per view (the lamps do not move)."""
        if self._lamp_light is None:
            self._lamp_light = lamp_irradiance(self.lamps, self.horizon, self.world, self.normal)
        return self._lamp_light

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
        return tex[y : y + h, x : x + w]

    def _waves(self, img, rng, level):
        """Water with a swell and ripples cut from this view's textures."""
        if not hasattr(self, "ripples"):  # made on first use: only water cameras need it
            self.ripples = value_noise(rng, self.waves.shape, 8, 2)
        return draw_water(
            img, self.water, self._cut(self.waves, rng), self._cut(self.ripples, rng), level
        )
