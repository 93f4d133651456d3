"""Thumbnails, made once per distinct file (keyed by its content hash) into the cache and
served as static files by the app."""
from __future__ import annotations

import hashlib
import os
import threading

import cv2
import numpy as np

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
    tmp = f"{out}.{os.getpid()}-{threading.get_ident()}.tmp.jpg"
    cv2.imwrite(tmp, img, [cv2.IMWRITE_JPEG_QUALITY, 85])
    os.replace(tmp, out)
    return out


def missing(ws: Workspace, size: int = SIZE) -> str:
    """A grey stand-in for an image that cannot be read (so a gallery keeps its places)."""
    out = ws.thumb_file("missing", size)
    if not os.path.exists(out):
        img = np.full((size * 3 // 4, size, 3), 200, np.uint8)
        cv2.putText(img, "unreadable", (size // 8, size * 3 // 8), cv2.FONT_HERSHEY_SIMPLEX,
                    size / 400, (90, 90, 90), 1, cv2.LINE_AA)
        tmp = f"{out}.{os.getpid()}-{threading.get_ident()}.tmp.jpg"
        cv2.imwrite(tmp, img)
        os.replace(tmp, out)
    return out
