"""Thumbnails, made once per distinct file (keyed by its content hash) into the cache and
served as static files by the app."""

from __future__ import annotations

import hashlib
import os
import threading

import cv2
import numpy as np

from curator.workspace import Workspace
from pipeline.imageio import ImageError, read_file, read_gray

SIZE = 256  # long side, pixels


def thumbnail(ws: Workspace, src: str, sha1: str | None, size: int = SIZE) -> str | None:
    """Path of the thumbnail of image file `src` (made if missing); None if unreadable."""
    key = sha1 or "p" + hashlib.sha1(os.path.abspath(src).encode()).hexdigest()
    out = ws.thumb_file(key, size)
    if os.path.exists(out):
        return out
    try:
        img = read_gray(src, size, color=True)
    except ImageError:
        return None
    tmp = f"{out}.{os.getpid()}-{threading.get_ident()}.tmp.jpg"
    cv2.imwrite(tmp, img, [cv2.IMWRITE_JPEG_QUALITY, 85])
    os.replace(tmp, out)
    return out


def original(ws: Workspace, src: str, sha1: str | None) -> str | None:
    """A path the app can serve holding image `src` at full size: `src` itself when it is
    a file, else (a member of a zip) its bytes copied once into the cache; None if
    unreadable."""
    if os.path.isfile(src):
        return src
    key = sha1 or "p" + hashlib.sha1(os.path.abspath(src).encode()).hexdigest()
    out = ws.thumb_file(key, 0)
    if os.path.exists(out):
        return out
    try:
        data = read_file(src)
    except ImageError:
        return None
    tmp = f"{out}.{os.getpid()}-{threading.get_ident()}.tmp"
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, out)
    return out


def missing(ws: Workspace, size: int = SIZE) -> str:
    """A grey stand-in for an image that cannot be read (so a gallery keeps its places)."""
    out = ws.thumb_file("missing", size)
    if not os.path.exists(out):
        img = np.full((size * 3 // 4, size, 3), 200, np.uint8)
        cv2.putText(
            img,
            "unreadable",
            (size // 8, size * 3 // 8),
            cv2.FONT_HERSHEY_SIMPLEX,
            size / 400,
            (90, 90, 90),
            1,
            cv2.LINE_AA,
        )
        tmp = f"{out}.{os.getpid()}-{threading.get_ident()}.tmp.jpg"
        cv2.imwrite(tmp, img)
        os.replace(tmp, out)
    return out


STRIP_COLUMNS = 10  # members per row of a view's strip sheet
_BAR = 18  # px of the status bar under each strip cell
_STATUS_BGR = {
    "ok": (60, 170, 60),
    "ref": (200, 120, 30),
    "failed": (50, 50, 210),
    "dropped": (50, 50, 210),
    "excluded": (0, 170, 240),
    "structure": (150, 60, 130),
}  # registered on edges: night, dusk, fog
_CURRENT_BGR = (255, 255, 0)  # cyan: the image on screen; no status or light uses it
_LIGHT_BGR = {"night": (90, 30, 20), "dim": (0, 110, 200), "fog": (140, 140, 140)}  # no
#                                      badge for day: the mix shows at a glance


def strip_sheet(
    ws: Workspace,
    view_id: int,
    cells: list[tuple[str, str | None, str, str, str | None]],
    size: int = 120,
    current: int | None = None,
) -> str:
    """One JPEG holding every member of a view in a grid of `STRIP_COLUMNS` columns: per
    cell (file, sha1, status, label, light) the thumbnail with a badge for its light
    (night, dim, fog; none for day), a bar coloured by status and the label; the cell of
    member `current` (the image on screen) framed in cyan.
    One file per view and content, so the review page fetches one image, not one per member
    (50 requests per key press made the server the bottleneck)."""
    key = hashlib.sha1(repr((size, cells)).encode()).hexdigest()[:16]
    out = ws.preview_file(view_id, f"strip-{key}.jpg")
    cw, cell_h = strip_cell(size)
    ch = cell_h - _BAR  # the thumbnail's part of a cell
    if not os.path.exists(out):
        cols = min(STRIP_COLUMNS, max(1, len(cells)))
        rows = max(1, -(-len(cells) // cols))
        sheet = np.full((rows * cell_h, cols * cw, 3), 245, np.uint8)
        for i, (src, sha1, status, label, light) in enumerate(cells):
            x, y = (i % cols) * cw, (i // cols) * cell_h
            img = cv2.imread(thumbnail(ws, src, sha1, size) or missing(ws, size))
            if img is not None:
                s = min(cw / img.shape[1], ch / img.shape[0])
                wh = (max(1, int(img.shape[1] * s)), max(1, int(img.shape[0] * s)))
                img = cv2.resize(img, wh, interpolation=cv2.INTER_AREA)
                oy, ox = (ch - img.shape[0]) // 2, (cw - img.shape[1]) // 2
                sheet[y + oy : y + oy + img.shape[0], x + ox : x + ox + img.shape[1]] = img
            if light in _LIGHT_BGR:
                cv2.rectangle(
                    sheet, (x + 2, y + 2), (x + 8 + 8 * len(light), y + 17), _LIGHT_BGR[light], -1
                )
                cv2.putText(
                    sheet,
                    light,
                    (x + 5, y + 14),
                    cv2.FONT_HERSHEY_SIMPLEX,
                    0.4,
                    (255, 255, 255),
                    1,
                    cv2.LINE_AA,
                )
            cv2.rectangle(
                sheet,
                (x, y + ch),
                (x + cw - 2, y + cell_h - 2),
                _STATUS_BGR.get(status, (150, 150, 150)),
                -1,
            )
            cv2.putText(
                sheet,
                label[:18],
                (x + 4, y + ch + 13),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.4,
                (255, 255, 255),
                1,
                cv2.LINE_AA,
            )
        tmp = f"{out}.{os.getpid()}-{threading.get_ident()}.tmp.jpg"
        cv2.imwrite(tmp, sheet, [cv2.IMWRITE_JPEG_QUALITY, 85])
        os.replace(tmp, out)
    if current is not None and 0 <= current < len(cells):
        return _framed(out, current, len(cells), size)
    return out


def _framed(plain: str, current: int, n: int, size: int) -> str:
    """The sheet `plain` with a frame around cell `current` of `n`, drawn on a copy (one
    read and one write per image stepped to, not a new sheet)."""
    out = plain[: -len(".jpg")] + f"-at{current}.jpg"
    if not os.path.exists(out):
        sheet = cv2.imread(plain)
        cw, cell_h = strip_cell(size)
        cols = min(STRIP_COLUMNS, max(1, n))
        x, y = (current % cols) * cw, (current // cols) * cell_h
        # the cell's outer 3 px: the thumbnail, the light badge and the bar's label stay
        # readable inside it
        cv2.rectangle(sheet, (x + 1, y + 1), (x + cw - 3, y + cell_h - 3), _CURRENT_BGR, 3)
        tmp = f"{out}.{os.getpid()}-{threading.get_ident()}.tmp.jpg"
        cv2.imwrite(tmp, sheet, [cv2.IMWRITE_JPEG_QUALITY, 85])
        os.replace(tmp, out)
    return out


def strip_cell(size: int) -> tuple[int, int]:
    """(width, height) of one cell of a strip sheet with thumbnails of long side `size`."""
    return size, size * 3 // 4 + _BAR


def strip_index(click_xy: tuple[int, int], size: int, n: int) -> int:
    """Which member a click at pixel (x, y) of a strip sheet falls on (clamped to 0..n-1)."""
    cell = strip_cell(size)
    cols = min(STRIP_COLUMNS, max(1, n))
    col = min(cols - 1, max(0, int(click_xy[0]) // cell[0]))
    row = max(0, int(click_xy[1]) // cell[1])
    return max(0, min(n - 1, row * cols + col))
