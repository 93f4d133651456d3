"""Rendering frames of a synthetic webcam: illumination over the day, seasons, weather,
moving content and camera defects, applied to a scene seen from one viewpoint.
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
    blur_sigma: float = 0.0    # > 0: out of focus, in output pixels
    noise_sigma: float = 2.0   # sensor noise, gray levels
    traffic: int = 0           # cars on the road per frame
    water: bool = False        # waves on the water band


def daylight(hour: float) -> float:
    """How much daylight the renderer gives at `hour` (0 night .. 1 full day)."""
    elev = float(np.sin(np.pi * (hour - 6.0) / 12.0))
    return float(np.clip((elev + 0.15) / 0.5, 0, 1))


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
        self.sky_grad = np.clip(rows / max(horizon, 1), 0, 1) * np.ones((1, w), np.float32)
        self.fog_depth = np.clip(1.0 - (rows - horizon) / max(h - horizon, 1), 0.35, 1.0) \
            * np.ones((1, w), np.float32)
        self.sky_rows = int(np.nonzero(self.sky.any(axis=1))[0].max() + 1) if self.sky.any() \
            else 0
        # Textures that move from frame to frame are cut from larger precomputed ones.
        self.clouds = value_noise(rng, (h, 2 * w), 120, 5)
        self.waves = value_noise(rng, (2 * h, w), 24, 3)  # swell, visible at low resolution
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
        elev = float(np.sin(np.pi * (cond.hour - 6.0) / 12.0))  # sun elevation proxy, <0 at night
        sun_x = float(np.cos(np.pi * (cond.hour - 6.0) / 12.0))  # +1 east (morning), -1 west
        day = daylight(cond.hour)
        direct = 0.6 * max(elev, 0.0) ** 0.5 * {"clear": 1.0, "overcast": 0.15, "fog": 0.05,
                                                  "rain": 0.08, "snow": 0.2}[cond.weather]
        ambient = 0.04 + 0.5 * day
        gain = float(np.clip(0.85 / (ambient + 0.6 * direct), 0.8, 2.2)) * style.gain
        warm = float(np.clip(1.0 - 2.0 * max(elev, 0.0), 0, 1)) * day
        sun_col = np.float32([1.0, 0.97 - 0.35 * warm, 0.92 - 0.6 * warm])[::-1]  # BGR
        amb_col = np.float32([0.92 + 0.1 * (1 - day), 0.95, 0.9 - 0.2 * (1 - day)])[::-1]

        albedo = self.albedo + self.veg[..., None] * _VEG[cond.month - 1][::-1]
        if cond.weather == "snow":
            albedo = albedo + (0.92 - albedo) * (0.7 * self.horiz)[..., None]
        facing = self.vert * 0.55 - 0.45 * sun_x * self.vert_ori + \
            self.horiz * (0.15 + 0.85 * max(elev, 0.0))
        light = amb_col * ambient + sun_col * direct * facing[..., None]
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
        tex = self._cut(self.waves, rng)
        water = (np.float32([0.24, 0.20, 0.10]) + 0.55 * (tex[..., None] - 0.3)) * level
        img[self.water] = np.clip(water[self.water], 0, 1)
        return img

    def _car(self, img, rng, level):
        rows = np.nonzero(self.road.max(axis=1) > 0)[0]
        if not len(rows):
            return
        w, _ = self.size
        cw, ch = int(rng.integers(60, 110)), int(rng.integers(28, 45))
        x = int(rng.integers(-cw // 2, w))
        y = int(rng.integers(rows.min(), max(rows.min() + 1, rows.max() - ch)))
        colour = tuple(float(v) * level for v in rng.random(3) * 0.9)
        cv2.rectangle(img, (x, y), (x + cw, y + ch), colour, -1)
        glass = tuple(0.15 * level for _ in range(3))
        cv2.rectangle(img, (x + cw // 5, y + 3), (x + cw * 4 // 5, y + ch // 2), glass, -1)
        cv2.circle(img, (x + cw // 5, y + ch), ch // 4, (0.05, 0.05, 0.05), -1)
        cv2.circle(img, (x + cw * 4 // 5, y + ch), ch // 4, (0.05, 0.05, 0.05), -1)
