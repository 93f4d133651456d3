"""Contact sheets: a grid of labelled thumbnails, e.g. one per camera with its verdict."""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.imageio import ImageError, read_gray

COLOURS = {
    "good": (60, 170, 60),
    "bad": (50, 50, 210),
    "warn": (0, 190, 240),
    None: (150, 150, 150),
}  # BGR


@dataclass(frozen=True)
class Tile:
    """One cell: an image file (or None), two lines of text and a border colour key."""

    path: str | None
    title: str
    subtitle: str = ""
    status: str | None = None  # good / bad / warn / None


def _thumbnail(path: str | None, size: tuple[int, int]) -> np.ndarray:
    w, h = size
    try:  # loose or in a zip; decoded at about the tile's size
        img = read_gray(path, max(w, h), color=True) if path else None
    except ImageError:
        img = None
    if img is None:
        tile = np.full((h, w, 3), 60, np.uint8)
        cv2.putText(
            tile,
            "no readable image",
            (8, h // 2),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.45,
            (220, 220, 220),
            1,
            cv2.LINE_AA,
        )
        return tile
    scale = min(w / img.shape[1], h / img.shape[0])
    img = cv2.resize(
        img,
        (max(1, int(img.shape[1] * scale)), max(1, int(img.shape[0] * scale))),
        interpolation=cv2.INTER_AREA,
    )
    tile = np.full((h, w, 3), 30, np.uint8)
    y, x = (h - img.shape[0]) // 2, (w - img.shape[1]) // 2
    tile[y : y + img.shape[0], x : x + img.shape[1]] = img
    return tile


def contact_sheet(
    tiles: list[Tile], columns: int = 8, size: tuple[int, int] = (220, 165), title: str = ""
) -> np.ndarray:
    """Render `tiles` into one BGR image: thumbnail, coloured border, text below."""
    w, h = size
    text_h, pad, head = 38, 6, 34 if title else 0
    rows = max(1, -(-len(tiles) // columns))
    cell_w, cell_h = w + 2 * pad, h + text_h + 2 * pad
    sheet = np.full((head + rows * cell_h, columns * cell_w, 3), 250, np.uint8)
    if title:
        cv2.putText(
            sheet, title, (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (20, 20, 20), 2, cv2.LINE_AA
        )
    for i, t in enumerate(tiles):
        x0, y0 = (i % columns) * cell_w + pad, head + (i // columns) * cell_h + pad
        sheet[y0 : y0 + h, x0 : x0 + w] = _thumbnail(t.path, size)
        cv2.rectangle(sheet, (x0 - 3, y0 - 3), (x0 + w + 2, y0 + h + 2), COLOURS[t.status], 3)
        for j, (line, scale) in enumerate(((t.title, 0.48), (t.subtitle, 0.4))):
            cv2.putText(
                sheet,
                line[:40],
                (x0, y0 + h + 16 + 15 * j),
                cv2.FONT_HERSHEY_SIMPLEX,
                scale,
                (20, 20, 20),
                1,
                cv2.LINE_AA,
            )
    return sheet


def write_png(path: str, img: np.ndarray) -> None:
    """Write a PNG atomically (temporary name, then rename)."""
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise OSError(f"cannot encode {path}")
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f"{path}.{os.getpid()}-{threading.get_ident()}.tmp"  # writers may share a folder
    with open(tmp, "wb") as f:
        f.write(buf.tobytes())
    os.replace(tmp, path)
