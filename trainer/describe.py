"""Descriptors of whole images: DoG keypoints, one keypoint -> patch convention, batched
inference (`python -m trainer describe --model RUN IMAGE... --out DIR`).

The convention (drawn in docs/matching.md):
- Keypoints are OpenCV SIFT's (`cv2.SIFT_create`, its defaults: 3 layers per octave,
  contrast threshold 0.04, edge threshold 10, sigma 1.6), strongest first, or given by the
  caller as (x, y, size, angle) in OpenCV's own meaning: `size` is the keypoint's diameter
  (2 sigma of the detected blob) and `angle` its orientation in degrees, measured in image
  coordinates (x right, y down), i.e. clockwise on the screen; a picture turned 90 degrees
  clockwise gives its keypoints angles 90 degrees larger (tested).
- A keypoint's patch is the square of side `magnification * size` image pixels centred on it
  and turned by its angle, sampled to the network's 32 x 32 input from the level of a
  Gaussian pyramid whose pixel is closest to (not smaller than) the patch's pixel, so a large
  patch is not aliased. `magnification` 6 is SIFT's own descriptor window (4 cells of 3 sigma)
  and kornia's frame (`mr_size=6`); 12 is close to what this project's trained models see
  (the network's 64-px window of an exported 96-px patch spans 0.889 s, s = 30 sigma).
- Pixels outside the image repeat the border (OpenCV's BORDER_REPLICATE).
- A model that takes RGB (table "modality") gets colour patches (R, G, B, the same
  geometry) from a colour image; from a grey image, grey repeated in its three channels.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from pipeline.patches import pyramid
from trainer.architectures import INPUT, MAGNIFICATION

MAX_KEYPOINTS = 2000
MAX_LEVEL = 6


@dataclass(frozen=True)
class Keypoints:
    """Keypoints of one image: `xy` (n, 2) pixels (x right, y down, pixel centres at
    integers), `size` (n,) diameters in pixels, `angle` (n,) degrees as OpenCV gives them,
    `response` (n,) detector strength (0 for given keypoints), `octave` (n,) OpenCV's packed
    octave (0 for given keypoints): SIFT's own descriptor reads its pyramid level from it, so
    the SIFT baseline at detected keypoints is exactly OpenCV's `detectAndCompute`."""

    xy: np.ndarray
    size: np.ndarray
    angle: np.ndarray
    response: np.ndarray
    octave: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.xy)

    @classmethod
    def empty(cls) -> Keypoints:
        z = np.zeros(0, np.float32)
        return cls(np.zeros((0, 2), np.float32), z, z, z, np.zeros(0, np.int32))

    @classmethod
    def from_array(cls, rows: np.ndarray) -> Keypoints:
        """(n, 4) rows x, y, size, angle (degrees), as a caller gives them."""
        a = np.asarray(rows, np.float32).reshape(-1, 4)
        if not np.isfinite(a).all() or (a[:, 2] <= 0).any():
            raise ValueError("keypoints need finite x, y, angle and a positive size")
        z = np.zeros(len(a), np.float32)
        return cls(a[:, :2].copy(), a[:, 2].copy(), a[:, 3].copy(), z, np.zeros(len(a), np.int32))

    @classmethod
    def from_cv(cls, kps) -> Keypoints:
        if not len(kps):
            return cls.empty()
        return cls(
            np.array([k.pt for k in kps], np.float32),
            np.array([k.size for k in kps], np.float32),
            np.array([k.angle for k in kps], np.float32),
            np.array([k.response for k in kps], np.float32),
            np.array([k.octave for k in kps], np.int32),
        )

    def to_cv(self) -> list:
        octave = np.zeros(len(self), np.int32) if self.octave is None else self.octave
        return [
            cv2.KeyPoint(float(x), float(y), float(s), float(a), float(r), int(o))
            for (x, y), s, a, r, o in zip(self.xy, self.size, self.angle, self.response, octave)
        ]


def to_gray(image: np.ndarray) -> np.ndarray:
    """A uint8 grayscale image from a grey or BGR(A) uint8 array."""
    if image.dtype != np.uint8:
        raise ValueError(f"images are uint8, not {image.dtype}")
    if image.ndim == 2:
        return image
    if image.ndim == 3 and image.shape[2] in (3, 4):
        code = cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        return cv2.cvtColor(image, code)
    raise ValueError(f"an image is (H, W) or (H, W, 3|4), not {image.shape}")


def detect(gray: np.ndarray, max_keypoints: int = MAX_KEYPOINTS) -> Keypoints:
    """OpenCV SIFT (DoG) keypoints, strongest first, at most `max_keypoints` (an image with
    no texture has none)."""
    kps = cv2.SIFT_create(nfeatures=max_keypoints).detect(to_gray(gray), None)
    kps = sorted(kps, key=lambda k: -k.response)[:max_keypoints]
    return Keypoints.from_cv(kps)


def patch_affines(kps: Keypoints, magnification: float, side: int = INPUT) -> np.ndarray:
    """(n, 2, 3) matrices mapping patch pixels (u, v) to image pixels: the patch centre
    ((side - 1) / 2, (side - 1) / 2) goes to the keypoint, the patch's x axis to the
    keypoint's orientation, `side` patch pixels to `magnification * size` image pixels."""
    # OpenCV's angle is measured in image coordinates (y down): clockwise on the screen.
    a = np.deg2rad(kps.angle.astype(np.float64))
    step = magnification * kps.size.astype(np.float64) / side
    cos, sin = np.cos(a) * step, np.sin(a) * step
    A = np.stack([np.stack([cos, -sin], 1), np.stack([sin, cos], 1)], 1)
    c = (side - 1) / 2
    t = kps.xy.astype(np.float64) - A @ np.array([c, c])
    return np.concatenate([A, t[:, :, None]], axis=2)


def keypoint_patches(
    gray: np.ndarray,
    kps: Keypoints,
    magnification: float = MAGNIFICATION,
    side: int = INPUT,
    colour: bool = False,
) -> np.ndarray:
    """uint8 (n, side, side) patches of `kps` by the convention of the module docstring;
    `colour` and a BGR image: (n, 3, side, side) R, G, B patches."""
    if colour and gray.ndim == 3:
        rgb = cv2.cvtColor(gray[:, :, :3], cv2.COLOR_BGR2RGB)
        return np.ascontiguousarray(np.moveaxis(_cut(rgb, kps, magnification, side), -1, 1))
    return _cut(to_gray(gray), kps, magnification, side)


def _cut(image: np.ndarray, kps: Keypoints, magnification: float, side: int) -> np.ndarray:
    """(n, side, side[, channels]) patches of a grey or colour image, channels last."""
    out = np.zeros((len(kps), side, side, *image.shape[2:]), np.uint8)
    if not len(kps):
        return out
    M = patch_affines(kps, magnification, side)
    step = magnification * kps.size.astype(np.float64) / side  # image pixels per patch pixel
    levels = np.clip(np.floor(np.log2(np.maximum(step, 1.0))), 0, MAX_LEVEL).astype(int)
    pyr = pyramid(image, int(levels.max()) + 1)
    levels = np.minimum(levels, len(pyr) - 1)
    M = M / (2.0**levels)[:, None, None]  # pyrDown: x_l = x / 2^l
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    for j, (lvl, m) in enumerate(zip(levels.tolist(), M)):
        cv2.warpAffine(
            pyr[lvl], m, (side, side), dst=out[j], flags=flags, borderMode=cv2.BORDER_REPLICATE
        )
    return out


# uint8 (n, S, S) (or (n, 3, S, S) where its `channels` attribute is 3) -> float32 (n, d); S
# is the describer's `input_size` attribute where it has one (a network's input side), else
# INPUT
PatchDescribe = Callable[[np.ndarray], np.ndarray]


def input_side(describe: PatchDescribe) -> int:
    """The patch side `describe` takes."""
    return int(getattr(describe, "input_size", INPUT))


def takes_colour(describe: PatchDescribe) -> bool:
    """Whether `describe` takes RGB patches (a network of table "modality")."""
    return int(getattr(describe, "channels", 1)) == 3


# patches per forward pass: on the CPU a batch that stays in the caches is faster (HardNet,
# 2 cores: about 1 000-1 250 patches/s at 128, 650-700 at 512); a GPU wants large batches
CPU_BATCH, DEVICE_BATCH = 128, 1024


def network_describer(
    model: torch.nn.Module, device: torch.device | str = "cpu", batch: int | None = None
) -> PatchDescribe:
    """Descriptors of uint8 patches of the model's input size from `model` (eval mode, no
    gradients), `batch` at a time (default `CPU_BATCH` or `DEVICE_BATCH`); zero patches give
    a (0, d) array. Grey (n, S, S) or RGB (n, 3, S, S) patches, given the channels the model
    takes (`trainer.augment.to_channels`)."""
    from trainer.augment import to_channels

    model = model.eval().to(device)
    channels = int(getattr(model, "in_channels", 1))
    if batch is None:
        batch = CPU_BATCH if torch.device(device).type == "cpu" else DEVICE_BATCH

    def describe(patches: np.ndarray) -> np.ndarray:
        out = []
        with torch.no_grad():
            for i in range(0, len(patches), batch):
                x = torch.from_numpy(patches[i : i + batch]).to(device).float()
                x = to_channels(x[:, None] if x.ndim == 3 else x, channels)
                out.append(model(x).float().cpu().numpy())
        if out:
            return np.concatenate(out)
        return np.zeros((0, int(getattr(model, "dim", 128))), np.float32)

    describe.input_size = int(getattr(model, "input_size", INPUT))
    describe.channels = channels
    return describe


def pixels_describer(patches: np.ndarray) -> np.ndarray:
    """The network's input itself (32 x 32, zero mean, unit std per patch), L2-normalised:
    the floor a learned descriptor must clear."""
    x = patches.reshape(len(patches), INPUT * INPUT).astype(np.float32)
    x = x - x.mean(1, keepdims=True)
    return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-6)


@dataclass(frozen=True)
class Features:
    """Keypoints and their (n, d) float32 descriptors (unit L2 rows)."""

    keypoints: Keypoints
    descriptors: np.ndarray


def sift_features(gray: np.ndarray, kps: Keypoints, root: bool = False) -> np.ndarray:
    """OpenCV SIFT's own descriptors at `kps` (its own window and orientation), L2-normalised;
    `root`: RootSIFT (L1-normalised, square-rooted; Arandjelovic & Zisserman 2012)."""
    if not len(kps):
        return np.zeros((0, 128), np.float32)
    cv_kps = kps.to_cv()
    got, d = cv2.SIFT_create().compute(to_gray(gray), cv_kps)
    if d is None or len(got) != len(cv_kps):
        raise RuntimeError("OpenCV SIFT dropped keypoints it was given")
    d = d.astype(np.float32)
    if root:
        d = np.sqrt(d / np.maximum(d.sum(1, keepdims=True), 1e-8))
    return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-8)


def rootsift_features(gray: np.ndarray, kps: Keypoints) -> np.ndarray:
    """RootSIFT at `kps` (`sift_features(..., root=True)`)."""
    return sift_features(gray, kps, root=True)


def at_keypoints(describe: PatchDescribe, magnification: float = MAGNIFICATION):
    """A patch descriptor as a descriptor of an image at keypoints: cut, then describe."""

    def describe_at(gray: np.ndarray, kps: Keypoints) -> np.ndarray:
        return describe(keypoint_patches(gray, kps, magnification, input_side(describe)))

    return describe_at


def describe_image(
    describe: PatchDescribe,
    image: np.ndarray,
    keypoints: Keypoints | None = None,
    magnification: float = MAGNIFICATION,
    max_keypoints: int = MAX_KEYPOINTS,
) -> Features:
    """Detect (unless `keypoints` are given), cut and describe one image (BGR or grey; an
    RGB describer gets colour patches of a colour image)."""
    gray = to_gray(image)
    kps = detect(gray, max_keypoints) if keypoints is None else keypoints
    colour = takes_colour(describe) and image.ndim == 3
    patches = keypoint_patches(
        image if colour else gray, kps, magnification, input_side(describe), colour
    )
    return Features(kps, describe(patches))


def save_features(path: str, feats: Features) -> None:
    """One image's features as `.npz`: keypoints (n, 2) x, y; scales (n,) OpenCV sizes;
    angles (n,) degrees; responses (n,); descriptors (n, d) float32."""
    tmp = path + ".tmp.npz"
    np.savez(
        tmp,
        keypoints=feats.keypoints.xy,
        scales=feats.keypoints.size,
        angles=feats.keypoints.angle,
        responses=feats.keypoints.response,
        octaves=feats.keypoints.octave if feats.keypoints.octave is not None else 0,
        descriptors=feats.descriptors.astype(np.float32),
    )
    os.replace(tmp, path)


def load_features(path: str) -> Features:
    """What `save_features` wrote."""
    with np.load(path) as z:
        octave = z["octaves"] if "octaves" in z.files and z["octaves"].ndim else None
        kps = Keypoints(z["keypoints"], z["scales"], z["angles"], z["responses"], octave)
        return Features(kps, z["descriptors"])


def read_image(path: str, max_pixels: int = 100_000_000, colour: bool = False) -> np.ndarray:
    """A grayscale (`colour`: BGR) uint8 image at full resolution from a file, with the
    curator's guards (regular files only, bounded size): JPEG and PNG through the archive
    reader (header and pixel count checked first), anything else OpenCV reads (PPM, as
    HPatches ships) after the same file guards; `pipeline.imageio.ImageError` for what is
    not an image."""
    from pipeline.imageio import FULL, ImageError, decode_gray, read_file

    data = read_file(path)
    if data[:3] == b"\xff\xd8\xff" or data[:8] == b"\x89PNG\r\n\x1a\n":
        return decode_gray(data, FULL, max_pixels, color=colour)
    flag = cv2.IMREAD_COLOR if colour else cv2.IMREAD_GRAYSCALE
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flag)
    if img is None:
        raise ImageError(f"{path}: not an image OpenCV can read")
    pixels = img.shape[0] * img.shape[1]
    if pixels > max_pixels:
        raise ImageError(f"{path}: {pixels} pixels (limit {max_pixels})")
    return img


def footprint_sketch(
    gray: np.ndarray, kps: Keypoints, magnification: float = MAGNIFICATION, n: int = 60
) -> np.ndarray:
    """BGR picture of the `n` strongest keypoints' patch squares (the docs' figure)."""
    img = cv2.cvtColor(to_gray(gray), cv2.COLOR_GRAY2BGR)
    if not len(kps):
        return img
    M = patch_affines(kps, magnification, INPUT)[:n]
    e, c = INPUT - 1, (INPUT - 1) / 2
    corners = np.array([[0, 0, 1], [e, 0, 1], [e, e, 1], [0, e, 1]], np.float64)
    for m in M:
        pts = (corners @ m.T).round().astype(np.int32)
        cv2.polylines(img, [pts], True, (0, 200, 255), 1, cv2.LINE_AA)
        centre = (m @ [c, c, 1]).round().astype(int)
        tip = (m @ [e, c, 1]).round().astype(int)  # the patch's +x axis: the orientation
        cv2.line(img, tuple(centre.tolist()), tuple(tip.tolist()), (0, 0, 255), 1, cv2.LINE_AA)
    return img
