"""Registration previews for review (warped, difference, checkerboard, blend, mask overlay),
rendered once per (view, image, homography) and cached on disk as files the app can serve."""

from __future__ import annotations

import os
import threading

import cv2
import numpy as np
from PIL import Image

from curator.store import Store
from curator.store.types import Place, ViewMember
from curator.workspace import Workspace
from pipeline.config import fingerprint
from pipeline.imageio import FULL, ImageError, read_gray, shrink
from pipeline.warp import blend, checkerboard, difference, mask_overlay, warp_to_reference

KINDS = ("warped", "difference", "checkerboard", "blend", "mask", "flicker")
ANIMATED = {"flicker"}  # written as GIF


def _h_key(H: np.ndarray) -> str:
    return fingerprint([round(float(v), 10) for v in H.ravel()])[:8]


OVERLAY_BGR = (255, 0, 255)  # magenta: burnt-in overlays (clocks, logos), masked out


def preview(
    store: Store,
    ws: Workspace,
    view_id: int,
    image_id: int,
    kind: str,
    members: list[ViewMember] | None = None,
) -> str:
    """Path of the cached preview `kind` of one view member (rendered on first request;
    `members`: the view's, when the caller has them)."""
    if kind not in KINDS:
        raise ValueError(f"unknown preview {kind!r}; one of {', '.join(KINDS)}")
    members = {m.image_id: m for m in (store.view_members(view_id) if members is None else members)}
    if image_id not in members:
        raise KeyError(f"image {image_id} is not in view {view_id}")
    ref, m = next(iter(members.values())), members[image_id]
    ext = "gif" if kind in ANIMATED else "jpg"
    boxes = store.overlay(store.view(view_id).camera_id) if kind == "mask" else []
    key = _h_key(m.H) + (f"-{len(boxes)}-{sum(map(sum, boxes))}" if boxes else "")
    out = ws.preview_file(view_id, f"{image_id}_{kind}_{key}.{ext}")
    if os.path.exists(out):
        return out
    ref_img = read_gray(ref.file, FULL, color=True)
    if kind == "mask":
        view = store.view(view_id)
        mask = (
            cv2.imread(ws.resolve(view.mask_path), cv2.IMREAD_GRAYSCALE) if view.mask_path else None
        )
        img = mask_overlay(
            ref_img, mask if mask is not None else np.full(ref_img.shape[:2], 255, np.uint8)
        )
        for x0, y0, x1, y1 in boxes:  # its own layer: the reviewer checks what was found
            cv2.rectangle(img, (x0, y0), (x1 - 1, y1 - 1), OVERLAY_BGR, 2)
            cv2.putText(
                img,
                "burnt-in overlay",
                (x0, min(y1 + 16, img.shape[0] - 4)),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.5,
                OVERLAY_BGR,
                1,
                cv2.LINE_AA,
            )
    else:
        src = read_gray(m.file, FULL, color=True)
        warped, _ = warp_to_reference(src, m.H, (ref_img.shape[1], ref_img.shape[0]))
        if kind == "flicker":  # reference and warped image alternating twice a second
            _write_gif(out, [ref_img, warped], 500)
            return out
        img = {
            "warped": lambda: warped,
            "difference": lambda: difference(ref_img, warped),
            "checkerboard": lambda: checkerboard(ref_img, warped),
            "blend": lambda: blend(ref_img, warped),
        }[kind]()
    tmp = f"{out}.{os.getpid()}-{threading.get_ident()}.tmp.jpg"
    cv2.imwrite(tmp, img, [cv2.IMWRITE_JPEG_QUALITY, 90])
    os.replace(tmp, out)
    return out


def place_pair(store: Store, ws: Workspace, link: Place, long_side: int = 360) -> str | None:
    """Path of a side-by-side of the two frames a `places` link matched (for a duplicate
    stream: the two views' references), each captioned with its camera; None if
    unreadable."""
    out = ws.preview_file(
        link.view_a or 0,
        f"place-{link.camera_a}-{link.camera_b}-{link.image_a}-{link.image_b}.jpg",
    )
    if os.path.exists(out):
        return out
    tiles = []
    for side in ("a", "b"):
        view = store.view(link.view(side)) if link.view(side) else None
        image_id = link.image(side) or (view.reference_image_id if view else None)
        member = (
            next((m for m in store.view_members(view.id) if m.image_id == image_id), None)
            if view
            else None
        )
        if member is None:
            return None
        try:
            img = shrink(read_gray(member.file, FULL, color=True), long_side)
        except ImageError:
            return None
        cv2.putText(
            img,
            f"camera {link.camera(side)}",
            (8, 22),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.6,
            (255, 255, 255),
            2,
            cv2.LINE_AA,
        )
        tiles.append(img)
    h = max(t.shape[0] for t in tiles)
    tiles = [cv2.copyMakeBorder(t, 0, h - t.shape[0], 0, 4, cv2.BORDER_CONSTANT) for t in tiles]
    tmp = f"{out}.{os.getpid()}-{threading.get_ident()}.tmp.jpg"
    cv2.imwrite(tmp, np.hstack(tiles), [cv2.IMWRITE_JPEG_QUALITY, 88])
    os.replace(tmp, out)
    return out


def timelapse(store: Store, ws: Workspace, view_id: int, long_side: int = 480) -> str:
    """An animated GIF of all the view's usable images warped into the reference frame."""
    members = [m for m in store.view_members(view_id) if m.status in ("ok", "pending")]
    key = fingerprint([(m.image_id, _h_key(m.H)) for m in members])
    out = ws.preview_file(view_id, f"timelapse_{key}.gif")
    if os.path.exists(out):
        return out
    ref = members[0]
    frames = []
    for m in members:
        img = read_gray(m.file, FULL, color=True)
        warped, _ = warp_to_reference(img, m.H, ref.size)
        s = long_side / max(warped.shape[:2])
        frames.append(cv2.resize(warped, None, fx=s, fy=s, interpolation=cv2.INTER_AREA))
    _write_gif(out, frames, 400)
    return out


def _write_gif(out: str, frames: list[np.ndarray], ms: int) -> None:
    """Atomically write BGR frames as a looping GIF."""
    pil = [Image.fromarray(cv2.cvtColor(f, cv2.COLOR_BGR2RGB)) for f in frames]
    tmp = f"{out}.{os.getpid()}-{threading.get_ident()}.tmp.gif"
    pil[0].save(tmp, save_all=True, append_images=pil[1:], duration=ms, loop=0)
    os.replace(tmp, out)
