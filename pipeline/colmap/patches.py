"""COLMAP sparse models as patch sets (thesis: IMW Phototourism patches; its public
`extract_patches`): one axis-aligned grey crop per observation of a 3-D point, written as a
Brown-kind file whose labels are point ids and whose image ids are COLMAP's.

The cutter follows the thesis: a `side` x `side` crop (64) centred on each 2-D observation,
at the image's own resolution (IMW gives no scale or orientation); crops that would leave the
image are skipped, then points with fewer than `min_track` (2) crops left. COLMAP puts the
centre of the top-left pixel at (0.5, 0.5), so an observation at (x, y) is array position
(x - 0.5, y - 0.5), and its crop starts at column floor(x - side / 2 + 0.5): for an even side
the crop's centre falls on the pixel corner nearest to the point, no resampling. Images are
decoded as stored, EXIF orientation ignored, as COLMAP reads them.

A scene's patches can exceed memory (Colosseum Exterior 32.6 GB, Trevi 65.4 GB): they are cut
one image decoded at a time into a memory-mapped array — the patches of a track folder
(`pipeline.patchsets.tracks`, the disk holds them once), or a `.npy` beside a `.pt` output
that is then streamed into the file (the disk holds both until the end: twice the patches'
size) and removed. The room needed is checked before anything is written.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from pipeline.colmap.model import ColmapError, Model
from pipeline.imageio import FULL, ImageError, read_gray


@dataclass(frozen=True)
class Crops:
    """Where the patches come from, in output order (by point id, then image id)."""

    image_ids: np.ndarray  # int64 (N,)
    point_ids: np.ndarray  # int64 (N,): the labels
    x0: np.ndarray  # int64 (N,): the crop's first column and row
    y0: np.ndarray
    skipped_border: int  # observations whose crop would leave the image
    skipped_track: int  # crops of points left with fewer than min_track


def plan_crops(model: Model, side: int = 64, min_track: int = 2) -> Crops:
    """The crops the thesis cuts from `model` (module docstring), without reading images."""
    known = np.sort(model.points.ids)
    rows = []
    border = 0
    for im in model.images.values():
        cam = model.cameras[im.camera_id]
        at = np.minimum(np.searchsorted(known, im.point3d_ids), max(len(known) - 1, 0))
        seen = (im.point3d_ids >= 0) & (known[at] == im.point3d_ids if len(known) else False)
        x0 = np.floor(im.xys[:, 0] - side / 2 + 0.5).astype(np.int64)
        y0 = np.floor(im.xys[:, 1] - side / 2 + 0.5).astype(np.int64)
        inside = (x0 >= 0) & (y0 >= 0) & (x0 + side <= cam.width) & (y0 + side <= cam.height)
        border += int((seen & ~inside).sum())
        keep = seen & inside
        n = int(keep.sum())
        rows.append(np.stack([np.full(n, im.id), im.point3d_ids[keep], x0[keep], y0[keep]], 1))
    table = np.concatenate(rows) if rows else np.zeros((0, 4), np.int64)
    pts, counts = np.unique(table[:, 1], return_counts=True)
    enough = np.isin(table[:, 1], pts[counts >= min_track])
    kept = table[enough]
    kept = kept[np.lexsort((kept[:, 0], kept[:, 1]))]
    return Crops(kept[:, 0], kept[:, 1], kept[:, 2], kept[:, 3], border, int((~enough).sum()))


def _image_path(root: str, name: str) -> str:
    """`name` under `root`, refusing one that leaves it (absolute, `..`, a link out)."""
    base = os.path.realpath(root)
    path = os.path.realpath(os.path.join(base, name))
    if os.path.isabs(name) or os.path.commonpath([base, path]) != base:
        raise ColmapError(f"image name {name!r} leaves the images folder {root}")
    return path


def cut_patches(
    model: Model, image_dir: str, out: str, side: int = 64, min_track: int = 2, progress=None
) -> dict:
    """Cut `plan_crops`' patches from the images in `image_dir` into `out`: a Brown-kind
    file when it ends in `.pt` (patches uint8 (N, side, side), labels = point ids, no test
    pairs, image ids beside it), else a track folder (`pipeline.patchsets.tracks`: one track
    per point, the image ids inside). Returns counts. `progress(done, total)` is called per
    image that has crops."""
    import shutil

    from pipeline.patchsets.file import save_brown
    from pipeline.patchsets.tracks import TrackFolderWriter

    if not 8 <= side <= 512 or min_track < 2:
        raise ColmapError(f"side must be 8..512 px and min_track >= 2, got {side}, {min_track}")
    if not os.path.isdir(image_dir):
        raise ColmapError(f"{image_dir}: no such folder (the model's images)")
    crops = plan_crops(model, side, min_track)
    if not len(crops.point_ids):
        raise ColmapError(f"no point has {min_track} crops inside its images: nothing to cut")
    as_file = out.endswith(".pt")
    copies = 2 if as_file else 1  # the file is streamed from a cut .npy: both on disk at once
    # the patches, and 8 bytes of image id per patch (beside the file, or in the folder)
    need = len(crops.point_ids) * (copies * side * side + 8) + (64 << 20)
    free = shutil.disk_usage(os.path.dirname(os.path.abspath(out))).free
    if free < need:
        raise ColmapError(
            f"{len(crops.point_ids)} patches need {need / 1e9:.1f} GB free beside {out} "
            f"({'the cut file and the output' if as_file else 'the track folder'}), "
            f"{free / 1e9:.1f} GB are"
        )
    shape = (len(crops.point_ids), side, side)
    points, lengths = np.unique(crops.point_ids, return_counts=True)  # crops are by point
    if as_file:
        tmp = f"{out}.cutting-{os.getpid()}.npy"
        try:
            patches = np.lib.format.open_memmap(tmp, "w+", np.uint8, shape)
            n_images = _cut(model, image_dir, crops, patches, progress)
            save_brown(out, patches, crops.point_ids, np.zeros((0, 3), np.int64), crops.image_ids)
            del patches
        finally:
            if os.path.exists(tmp):
                os.remove(tmp)
    else:
        with TrackFolderWriter(out, points, lengths, side, images=True) as w:
            n_images = _cut(model, image_dir, crops, w.patches, progress)
            w.images[:] = crops.image_ids
            w.close()
    return {
        "patches": len(crops.point_ids),
        "points": len(points),
        "images": n_images,
        "skipped_border": crops.skipped_border,
        "skipped_track": crops.skipped_track,
    }


def _cut(model: Model, image_dir: str, crops: Crops, patches: np.ndarray, progress) -> int:
    """Fill `patches` (a mapped array in crop order) one decoded image at a time; returns
    the number of images read."""
    order = np.argsort(crops.image_ids, kind="stable")
    ids, starts = np.unique(crops.image_ids[order], return_index=True)
    side = patches.shape[-1]
    for k, (image_id, rows) in enumerate(zip(ids.tolist(), np.split(order, starts[1:]))):
        im, cam = model.images[image_id], model.cameras[model.images[image_id].camera_id]
        try:
            gray = read_gray(_image_path(image_dir, im.name), FULL, orientation=False)
        except ImageError as exc:
            raise ColmapError(f"{im.name}: {exc}") from None
        if gray.shape != (cam.height, cam.width):
            raise ColmapError(
                f"{im.name} is {gray.shape[1]}x{gray.shape[0]}, its camera "
                f"{cam.id} says {cam.width}x{cam.height}"
            )
        for r in rows.tolist():
            y, x = crops.y0[r], crops.x0[r]
            patches[r] = gray[y : y + side, x : x + side]
        if progress:
            progress(k + 1, len(ids))
    if hasattr(patches, "flush"):
        patches.flush()
    return len(ids)
