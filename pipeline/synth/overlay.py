"""Burnt-in overlays of the synthetic archive: what real webcams stamp into their frames.

A station logo (a plate with the station's name, the same pixels in every frame) and a
clock (date and time of the frame on a black bar: a fixed box whose digits change). Both
are drawn after the camera's optics and noise, as the camera's firmware does, so they do
not follow the scene's light, its jitter or its viewpoint. The truth records each overlay's
box in image pixels (`[x0, y0, x1, y1]`, end exclusive).
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass

import cv2
import numpy as np

FONT = cv2.FONT_HERSHEY_SIMPLEX


@dataclass(frozen=True)
class Overlay:
    """One overlay of a camera: `logo` (fixed text on a plate) or `clock` (the frame's
    time on a bar), its top-left corner and scale."""

    kind: str
    x: int
    y: int
    scale: float
    text: str = ""
    plate_bgr: tuple[int, int, int] = (0, 0, 0)

    def _text(self, t: dt.datetime) -> str:
        return f"{t:%Y-%m-%d %H:%M:%S}" if self.kind == "clock" else self.text

    def box(self) -> list[int]:
        """The overlay's box in image pixels: the widest text it ever shows, padded."""
        sample = "2088-08-28 28:58:58" if self.kind == "clock" else self.text
        (tw, th), base = cv2.getTextSize(sample, FONT, self.scale, 1 + (self.scale > 0.6))
        pad = max(3, int(4 * self.scale))
        return [self.x, self.y, self.x + tw + 2 * pad, self.y + th + base + 2 * pad]

    def draw(self, img: np.ndarray, t: dt.datetime) -> None:
        """Stamp the overlay for a frame taken at `t` into `img` (BGR, in place)."""
        x0, y0, x1, y1 = self.box()
        cv2.rectangle(img, (x0, y0), (x1 - 1, y1 - 1), self.plate_bgr, -1)
        pad = max(3, int(4 * self.scale))
        (_, th), _ = cv2.getTextSize("0", FONT, self.scale, 1)
        cv2.putText(
            img,
            self._text(t),
            (x0 + pad, y0 + pad + th),
            FONT,
            self.scale,
            (235, 235, 235),
            1 + (self.scale > 0.6),
            cv2.LINE_AA,
        )


def camera_overlays(
    rng: np.random.Generator, kinds: tuple[str, ...], w: int, h: int, station: str
) -> list[Overlay]:
    """The overlays of a camera of size `w` x `h`: a clock at the top left and / or a logo
    naming `station` at the bottom right, sized to the frame."""
    scale = float(np.clip(w / 1100, 0.35, 0.9)) * rng.uniform(0.9, 1.15)
    out = []
    if "clock" in kinds:
        out.append(Overlay("clock", int(rng.integers(4, 16)), int(rng.integers(4, 14)), scale))
    if "logo" in kinds:
        text = f"{station} TV"
        logo = Overlay(
            "logo", 0, 0, scale * 1.1, text, tuple(int(c) for c in rng.integers(20, 140, 3))
        )
        x0, y0, x1, y1 = logo.box()
        out.append(
            Overlay(
                "logo",
                w - (x1 - x0) - int(rng.integers(6, 20)),
                h - (y1 - y0) - int(rng.integers(6, 20)),
                logo.scale,
                text,
                logo.plate_bgr,
            )
        )
    return out
