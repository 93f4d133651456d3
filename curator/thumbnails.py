"""Thumbnails, made once per distinct file (keyed by its content hash) into the cache and
served as static files by the app."""
from __future__ import annotations

import hashlib
import os

import cv2

from curator.workspace import Workspace
from pipeline.imageio import ImageError, read_gray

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
    tmp = out + ".tmp.jpg"
    cv2.imwrite(tmp, img, [cv2.IMWRITE_JPEG_QUALITY, 85])
    os.replace(tmp, out)
    return out
