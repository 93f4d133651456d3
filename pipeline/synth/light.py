"""Light of the synthetic world: daylight over the day, the sun's direction from the solar
geometry of the hour and the month (latitude 45° N, the camera facing a per-camera azimuth),
shadows cast by relief (a march over a height map toward the light), the sky, street lamps,
and the exposure a webcam's auto-gain picks for a frame. Used by `pipeline.synth.render`."""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Conditions:
    """What a frame was taken under."""

    hour: float  # local time of day, 0..24
    month: int  # 1..12
    weather: str  # clear / overcast / fog / rain / snow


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


def relief_light(
    height: np.ndarray,
    ux: float,
    uy: float,
    rise: float,
    steps: int = 10,
    stride: int = 1,
    soft: float = 0.5,
) -> np.ndarray:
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
        np.maximum(
            occ, padded[p + dy : p + dy + h, p + dx : p + dx + w] - np.float32(t * rise), out=occ
        )
    return np.clip(1.0 - (occ - height) / soft, 0.0, 1.0)


# Direct sun per unit of sqrt(elevation) under each weather: clear sky gives ~3x the sky's
# light, so shadows are deep; under cloud the sun is all but gone (overcast: all sky).
DIRECT = {"clear": 1.0, "overcast": 0.07, "fog": 0.03, "rain": 0.04, "snow": 0.1}


@dataclass(frozen=True)
class FrameLight:
    """The light of one frame: the sun (unit vector, camera frame), daylight 0..1, direct
    and ambient levels, the auto-exposure gain, the warmth of a low sun and the colours
    (BGR) of the sun and the sky."""

    sun: np.ndarray
    day: float
    direct: float
    ambient: float
    gain: float
    warm: float
    sun_col: np.ndarray
    amb_col: np.ndarray

    @property
    def elev(self) -> float:
        """Sine of the sun's elevation, < 0 at night."""
        return float(self.sun[1])


def frame_light(cond: Conditions, facing_deg: float, camera_gain: float) -> FrameLight:
    """The light of a frame taken under `cond` by a camera facing `facing_deg` whose
    exposure is scaled by `camera_gain` (< 1: underexposed)."""
    hour, month, weather = cond.hour, cond.month, cond.weather
    # Python floats keep the float32 arrays float32 (a numpy float64 scalar would upcast).
    sun = sun_direction(hour, month, facing_deg)
    elev = float(sun[1])
    day = daylight(hour)
    direct = 1.2 * max(elev, 0.0) ** 0.5 * DIRECT[weather]
    ambient = 0.04 + 0.4 * day
    gain = float(np.clip(0.85 / (ambient + 0.6 * direct), 0.8, 2.2)) * camera_gain
    warm = float(np.clip(1.0 - 2.0 * max(elev, 0.0), 0, 1)) * day
    sun_col = np.float32([1.0, 0.97 - 0.35 * warm, 0.92 - 0.6 * warm])[::-1]  # BGR
    amb_col = np.float32([0.92 + 0.1 * (1 - day), 0.95, 0.9 - 0.2 * (1 - day)])[::-1]
    return FrameLight(sun, day, direct, ambient, gain, warm, sun_col, amb_col)


# Share of the sky a window pane mirrors: glass reflects ~5 % face-on and far more at the
# oblique angles a street camera sees upper floors from; panes differ by their tilt.
GLASS_MIN, GLASS_SPAN = 0.15, 0.45


def glass_reflectance(window: np.ndarray, phase: np.ndarray) -> np.ndarray:
    """Per pixel, the share of the sky its window pane mirrors (0 off the `window` mask):
    one draw per window, from its random `phase`."""
    return np.where(window, GLASS_MIN + GLASS_SPAN * ((phase * 97.13) % 1.0), 0.0).astype(
        np.float32
    )


def lamp_irradiance(lamps, horizon: int, world: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Irradiance (relative units, peak ~1 below a lamp) of street lamps `(x, head row, foot
    row)` on surfaces at `world` positions (H, W, 3) with unit `normal`s, for a view whose
    ground line is row `horizon`: N·L over a softened inverse square."""
    out = np.zeros(normal.shape[:2], np.float32)
    for lx, head, foot in lamps:
        lamp = np.array([lx, -horizon + (foot - head), FORESHORTEN * (foot - horizon)], np.float32)
        v = lamp - world
        r2 = (v * v).sum(-1) + 1.0
        cos = np.clip((normal * v).sum(-1) / np.sqrt(r2), 0, None)
        out += 1.6 * cos / (1.0 + r2 / 90.0**2)
    return out


def sky_colours(weather: str, light: FrameLight) -> tuple[np.ndarray, np.ndarray]:
    """(zenith, horizon) radiance of the sky (BGR, before the exposure): blue by day, orange
    near the horizon at dusk, grey and bright under cloud."""
    day = light.day
    zenith = np.float32([0.95, 0.72, 0.50]) * day + np.float32([0.10, 0.04, 0.02]) * (1 - day)
    horizon = np.float32([0.98, 0.90, 0.82]) * day + np.float32([0.12, 0.07, 0.05]) * (1 - day)
    horizon = horizon + np.float32([-0.4, 0.0, 0.25]) * light.warm  # orange at dusk (BGR)
    if weather in ("overcast", "rain", "snow", "fog"):
        zenith = horizon = np.float32([0.80, 0.79, 0.77]) * (0.1 + 0.9 * day)
    return zenith, horizon


def sky_light(
    weather: str, light: FrameLight, grad: np.ndarray, sky: np.ndarray, clouds: np.ndarray
) -> np.ndarray:
    """Sky pixels (zero elsewhere) of the top rows: a zenith-to-horizon gradient (`grad`,
    (rows, 1, 1), 0 at the top), orange near the horizon at dusk, grey under cloud, and
    clouds where the noise `clouds` (rows, W) exceeds the weather's coverage; `sky` (rows,
    W) is 1 on sky pixels."""
    day, gain = light.day, light.gain
    zenith, horizon = sky_colours(weather, light)
    base = (zenith * (1 - grad) + horizon * grad) * min(gain, 1.2)  # (rows, 1, 3)
    cloud = np.float32([0.93, 0.93, 0.93]) * (0.08 + 0.92 * day) * min(gain, 1.2)
    coverage = {"clear": 0.35, "overcast": 0.9}.get(weather, 0.6)
    alpha = np.clip((clouds - (1 - coverage)) / 0.3, 0, 1) * sky
    return base * sky[:, :, None] + (cloud - base) * alpha[..., None]


YEARS = 3  # how long each synthetic camera films


def frame_times(rng, n, start):
    """`n` frame times over `YEARS` from `start`: 92 % by day, the rest at night."""
    days = np.sort(rng.uniform(0, YEARS * 365, n))  # AMOS cameras film for years
    daytime = rng.random(n) < 0.92
    hours = np.where(daytime, rng.uniform(7.0, 17.5, n), rng.uniform(17.5, 31.0, n) % 24)
    stamps, seen = [], set()
    for d, hr in zip(days, hours):
        t = start + dt.timedelta(days=float(np.floor(d)), hours=float(hr))
        t = t.replace(second=0, microsecond=0)
        while t in seen:  # two frames cannot share a file name
            t += dt.timedelta(minutes=10)
        seen.add(t)
        stamps.append(t)
    return stamps


def draw_weather(rng, month):
    """A frame's weather: clear, overcast, fog, and snow in winter or else rain."""
    r = rng.random()
    if r < 0.66:
        return "clear"
    if r < 0.89:
        return "overcast"
    if r < 0.93:
        return "fog"
    return "snow" if month in (12, 1, 2) else "rain"


def frame_flags(cond: Conditions, kind: str) -> list[str]:
    """The truth's flags of a frame: its weather (unless clear), night or dusk, and the
    camera's defect."""
    flags = [cond.weather] if cond.weather != "clear" else []
    if not 6.5 <= cond.hour <= 19.0:
        flags.append("night")
    elif daylight(cond.hour) < 0.9:
        flags.append("dusk")  # dawn or dusk: low sun, warm light, first lit windows
    if kind in ("blurry", "dark"):
        flags.append({"blurry": "blurred", "dark": "underexposed"}[kind])
    return flags
