"""COLMAP sparse models, read and written: `cameras`, `images`, `points3D` as `.txt` or
`.bin` (https://colmap.github.io/format.html), checked as they are read (a FIFO, a device, a
file cut short or a number that is none is a `ColmapError`, never a hang or a traceback).
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass

import numpy as np

from pipeline.imageio import ImageError, refuse_irregular

# COLMAP's camera models: id -> (name, number of parameters)
CAMERA_MODELS = {
    0: ("SIMPLE_PINHOLE", 3),
    1: ("PINHOLE", 4),
    2: ("SIMPLE_RADIAL", 4),
    3: ("RADIAL", 5),
    4: ("OPENCV", 8),
    5: ("OPENCV_FISHEYE", 8),
    6: ("FULL_OPENCV", 12),
    7: ("FOV", 5),
    8: ("SIMPLE_RADIAL_FISHEYE", 4),
    9: ("RADIAL_FISHEYE", 5),
    10: ("THIN_PRISM_FISHEYE", 12),
}
MODEL_IDS = {name: k for k, (name, _) in CAMERA_MODELS.items()}
MAX_MODEL_BYTES = 8 << 30  # a model file larger than this is not a sparse model


class ColmapError(ValueError):
    """A COLMAP model or its images cannot be read as one."""


@dataclass(frozen=True)
class Camera:
    id: int
    model: str
    width: int
    height: int
    params: tuple[float, ...]


@dataclass(frozen=True)
class Image:
    id: int
    qvec: tuple[float, float, float, float]  # world-to-camera rotation (w, x, y, z)
    tvec: tuple[float, float, float]
    camera_id: int
    name: str  # relative to the images folder
    xys: np.ndarray  # float64 (n, 2): the 2-D observations, COLMAP pixel coordinates
    point3d_ids: np.ndarray  # int64 (n,): the point each observes, -1 for none


@dataclass(frozen=True)
class Points:
    """The 3-D points as arrays: ids (P,), xyz (P, 3), rgb uint8 (P, 3), error (P,), and the
    tracks flat: `track` int64 (T, 2) rows (image id, 2-D point index), point k's rows at
    `offsets[k]:offsets[k + 1]`."""

    ids: np.ndarray
    xyz: np.ndarray
    rgb: np.ndarray
    error: np.ndarray
    track: np.ndarray
    offsets: np.ndarray

    def track_lengths(self) -> np.ndarray:
        return np.diff(self.offsets)


@dataclass(frozen=True)
class Model:
    cameras: dict[int, Camera]
    images: dict[int, Image]
    points: Points


# -- reading ---------------------------------------------------------------------------------


def _read(path: str) -> bytes:
    """A regular model file's bytes (a FIFO or a device is refused, never read)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        raise ColmapError(f"{path}: {exc.strerror or exc}") from None
    with os.fdopen(fd, "rb") as f:
        st = os.fstat(f.fileno())
        try:
            refuse_irregular(st, "COLMAP model")
        except ImageError as exc:
            raise ColmapError(f"{path}: {exc}") from None
        if st.st_size > MAX_MODEL_BYTES:
            raise ColmapError(f"{path}: {st.st_size} bytes, over {MAX_MODEL_BYTES >> 30} GB")
        return f.read()


def _lines(data: bytes, path: str) -> list[str]:
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise ColmapError(f"{path}: not UTF-8 text") from None
    return [line for line in text.split("\n") if not line.startswith("#")]


def _cameras_txt(data: bytes, path: str) -> dict[int, Camera]:
    cams = {}
    for line in _lines(data, path):
        f = line.split()
        if not f:
            continue
        if len(f) < 4 or f[1] not in MODEL_IDS or len(f) != 4 + CAMERA_MODELS[MODEL_IDS[f[1]]][1]:
            raise ColmapError(f"{path}: not a camera line: {line[:80]!r}")
        cams[int(f[0])] = Camera(int(f[0]), f[1], int(f[2]), int(f[3]), tuple(map(float, f[4:])))
    return cams


def _images_txt(data: bytes, path: str) -> dict[int, Image]:
    lines = _lines(data, path)
    while lines and not lines[-1].strip():
        lines.pop()  # the file's final newline; an image without points keeps its empty line
    images = {}
    for k in range(0, len(lines), 2):
        head = lines[k].split()
        if len(head) < 10:
            raise ColmapError(f"{path}: not an image line: {lines[k][:80]!r}")
        pts = lines[k + 1].split() if k + 1 < len(lines) else []
        if len(pts) % 3:
            raise ColmapError(f"{path}: image {head[0]}: 2-D points are not (x, y, id) triples")
        arr = np.array(pts, np.float64).reshape(-1, 3)
        images[int(head[0])] = Image(
            int(head[0]),
            tuple(map(float, head[1:5])),
            tuple(map(float, head[5:8])),
            int(head[8]),
            " ".join(head[9:]),
            arr[:, :2],
            arr[:, 2].astype(np.int64),
        )
    return images


def _points_txt(data: bytes, path: str) -> Points:
    ids, xyz, rgb, err, tracks, lengths = [], [], [], [], [], []
    for line in _lines(data, path):
        f = line.split()
        if not f:
            continue
        if len(f) < 8 or (len(f) - 8) % 2:
            raise ColmapError(f"{path}: not a 3-D point line: {line[:80]!r}")
        ids.append(int(f[0]))
        xyz.append(tuple(map(float, f[1:4])))
        rgb.append(tuple(map(int, f[4:7])))
        err.append(float(f[7]))
        tracks.append(np.array(f[8:], np.int64))
        lengths.append((len(f) - 8) // 2)
    return _points(ids, xyz, rgb, err, tracks, lengths)


def _points(ids, xyz, rgb, err, tracks, lengths) -> Points:
    return Points(
        np.array(ids, np.int64),
        np.array(xyz, np.float64).reshape(-1, 3),
        np.array(rgb, np.uint8).reshape(-1, 3),
        np.array(err, np.float64),
        np.concatenate(tracks).reshape(-1, 2) if tracks else np.zeros((0, 2), np.int64),
        np.concatenate([[0], np.cumsum(lengths, dtype=np.int64)]),
    )


class _Reader:
    """Little-endian fields of a binary model file, with a clear error at its end."""

    def __init__(self, data: bytes, path: str):
        self.data, self.path, self.at = data, path, 0

    def take(self, fmt: str):
        size = struct.calcsize("<" + fmt)
        if self.at + size > len(self.data):
            raise ColmapError(f"{self.path}: cut short at byte {self.at}")
        out = struct.unpack_from("<" + fmt, self.data, self.at)
        self.at += size
        return out

    def array(self, dtype, count: int) -> np.ndarray:
        dt = np.dtype(dtype)
        if count < 0 or self.at + dt.itemsize * count > len(self.data):
            raise ColmapError(f"{self.path}: cut short at byte {self.at}")
        out = np.frombuffer(self.data, dt, count, self.at)
        self.at += dt.itemsize * count
        return out

    def name(self) -> str:
        end = self.data.find(b"\0", self.at)
        if end < 0:
            raise ColmapError(f"{self.path}: an image name has no end")
        try:
            out = self.data[self.at : end].decode("utf-8")
        except UnicodeDecodeError:
            raise ColmapError(f"{self.path}: an image name is not UTF-8") from None
        self.at = end + 1
        return out


def _cameras_bin(data: bytes, path: str) -> dict[int, Camera]:
    r = _Reader(data, path)
    cams = {}
    for _ in range(r.take("Q")[0]):
        cam_id, model_id, width, height = r.take("iiQQ")
        if model_id not in CAMERA_MODELS:
            raise ColmapError(f"{path}: camera {cam_id}: unknown model id {model_id}")
        name, n = CAMERA_MODELS[model_id]
        cams[cam_id] = Camera(cam_id, name, width, height, tuple(r.take(f"{n}d")))
    return cams


POINT2D = np.dtype([("x", "<f8"), ("y", "<f8"), ("id", "<i8")])


def _images_bin(data: bytes, path: str) -> dict[int, Image]:
    r = _Reader(data, path)
    images = {}
    for _ in range(r.take("Q")[0]):
        image_id, qw, qx, qy, qz, tx, ty, tz, cam_id = r.take("i7di")
        name = r.name()
        pts = r.array(POINT2D, r.take("Q")[0])
        images[image_id] = Image(
            image_id,
            (qw, qx, qy, qz),
            (tx, ty, tz),
            cam_id,
            name,
            np.stack([pts["x"], pts["y"]], 1),
            pts["id"].astype(np.int64),
        )
    return images


def _points_bin(data: bytes, path: str) -> Points:
    r = _Reader(data, path)
    ids, xyz, rgb, err, tracks, lengths = [], [], [], [], [], []
    for _ in range(r.take("Q")[0]):
        pid, x, y, z, cr, cg, cb, e, n = r.take("Q3d3BdQ")
        ids.append(pid)
        xyz.append((x, y, z))
        rgb.append((cr, cg, cb))
        err.append(e)
        tracks.append(r.array("<i4", 2 * n).astype(np.int64))
        lengths.append(n)
    return _points(ids, xyz, rgb, err, tracks, lengths)


def _parse(read, path: str):
    try:
        return read(_read(path), path)
    except ColmapError:
        raise
    except (ValueError, IndexError, OverflowError) as exc:  # a number that is none
        raise ColmapError(f"{path}: not a COLMAP model file ({exc})") from None


def read_model(folder: str) -> Model:
    """The sparse model in `folder` (`cameras`, `images`, `points3D`, all `.bin` or all
    `.txt`; binary where both are present, as COLMAP itself prefers)."""
    for ext, readers in (
        (".bin", (_cameras_bin, _images_bin, _points_bin)),
        (".txt", (_cameras_txt, _images_txt, _points_txt)),
    ):
        paths = [os.path.join(folder, n + ext) for n in ("cameras", "images", "points3D")]
        if all(os.path.exists(p) for p in paths):
            cams, images, points = (_parse(read, p) for read, p in zip(readers, paths))
            break
    else:
        raise ColmapError(
            f"{folder}: no COLMAP model (cameras, images and points3D as .bin or .txt)"
        )
    for im in images.values():
        if im.camera_id not in cams:
            raise ColmapError(f"{folder}: image {im.id} names camera {im.camera_id}, not in it")
    return Model(cams, images, points)


# -- writing ---------------------------------------------------------------------------------


def write_model(model: Model, folder: str, binary: bool = False) -> None:
    """`model` as COLMAP writes it (text or binary), into `folder` (made if missing)."""
    os.makedirs(folder, exist_ok=True)
    p = model.points
    if binary:
        with open(os.path.join(folder, "cameras.bin"), "wb") as f:
            f.write(struct.pack("<Q", len(model.cameras)))
            for c in model.cameras.values():
                f.write(struct.pack("<iiQQ", c.id, MODEL_IDS[c.model], c.width, c.height))
                f.write(struct.pack(f"<{len(c.params)}d", *c.params))
        with open(os.path.join(folder, "images.bin"), "wb") as f:
            f.write(struct.pack("<Q", len(model.images)))
            for im in model.images.values():
                f.write(struct.pack("<i7di", im.id, *im.qvec, *im.tvec, im.camera_id))
                f.write(im.name.encode() + b"\0" + struct.pack("<Q", len(im.xys)))
                pts = np.zeros(len(im.xys), POINT2D)
                pts["x"], pts["y"], pts["id"] = im.xys[:, 0], im.xys[:, 1], im.point3d_ids
                f.write(pts.tobytes())
        with open(os.path.join(folder, "points3D.bin"), "wb") as f:
            f.write(struct.pack("<Q", len(p.ids)))
            for k in range(len(p.ids)):
                track = p.track[p.offsets[k] : p.offsets[k + 1]]
                f.write(
                    struct.pack("<Q3d3BdQ", p.ids[k], *p.xyz[k], *p.rgb[k], p.error[k], len(track))
                )
                f.write(track.astype("<i4").tobytes())
        return
    with open(os.path.join(folder, "cameras.txt"), "w") as f:
        f.write("# CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n")
        for c in model.cameras.values():
            params = " ".join(repr(float(v)) for v in c.params)
            f.write(f"{c.id} {c.model} {c.width} {c.height} {params}\n")
    with open(os.path.join(folder, "images.txt"), "w") as f:
        f.write("# IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n")
        f.write("# POINTS2D[] as (X, Y, POINT3D_ID)\n")
        for im in model.images.values():
            pose = " ".join(repr(float(v)) for v in (*im.qvec, *im.tvec))
            f.write(f"{im.id} {pose} {im.camera_id} {im.name}\n")
            f.write(
                " ".join(f"{x!r} {y!r} {i}" for (x, y), i in zip(im.xys.tolist(), im.point3d_ids))
                + "\n"
            )
    with open(os.path.join(folder, "points3D.txt"), "w") as f:
        f.write("# POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n")
        for k in range(len(p.ids)):
            track = p.track[p.offsets[k] : p.offsets[k + 1]].ravel()
            fields = [p.ids[k], *map(repr, p.xyz[k].tolist()), *p.rgb[k], repr(float(p.error[k]))]
            f.write(" ".join(map(str, [*fields, *track.tolist()])) + "\n")
