"""Batched, on-device preparation of patches for the network (thesis: AMOS augmentation).

The thesis' chain per patch of an AMOS pair, drawn independently: reflect-pad 10, random
affine (rotation +-25 deg, scale 0.8-1.4, x-shear +-25 deg), centre crop 64, random resized
crop to 32 (area 0.7-1.0, aspect 0.9-1.1); then, shared by the patches of a set, transpose
and horizontal flip with p = 0.5 each. Brown data: 64 -> 32 and the shared flips only.
A network with a larger input (table "isize": 48, 64) sees the same windows at its own side.

`strength` (0..1, thesis 1) scales the geometric ranges together — rotation, shear, the logs
of the scale and aspect ranges and the crop's missing area — for data whose test-time
geometry is milder than the thesis' (e.g. detector jitter as in HPatches: strength ~0.3).

All of it is one 2x3 matrix per patch, applied by a single `affine_grid` + `grid_sample`
over the whole batch on the training device (reflection padding stands for the reflect
pad). Patches are first reduced by block averaging (2x2 for a 32-px input, none for 48 or
64), so the final bilinear sampling runs near 1:1 and does not alias. Without augmentation
the same path yields the centre 64 px of an AMOS patch (or all of a Brown one) at the
network's input size, the input used for evaluation.

`photometric` (0..1, thesis 0: its AMOS data alone supplied the illumination changes) adds,
per patch and drawn independently, what a webcam's response does to a surface between two
frames and a per-patch normalisation cannot undo: a tone curve (gamma e^+-0.5 at 1) and a
multiplicative shading ramp across the patch (log-gain slope up to +-0.3 per half-width,
any direction), clipped at white as a sensor saturates.

Patches have C channels, 1 (grey) or 3 (RGB); every draw is shared by a patch's channels.
`to_channels` gives a network the channels it takes: grey repeated for an RGB network, the
luminance of RGB for a grey one (so grey benchmarks score RGB models and the other way).

`deregister` (pixels of the stored patch, thesis figure "The Importance of View
Registration") shifts every patch by that distance in its own random direction, so the
images of a set are no longer registered to each other (shifting a whole set alike, as the
public code's option does, keeps them registered).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from pipeline.patchsets.file import LUMA
from trainer.architectures import INPUT

CROP = 64  # the central window (of a 96-px AMOS patch) the network sees

ROTATION = 25.0  # degrees, +-
SCALE = (0.8, 1.4)
SHEAR = 25.0  # degrees, +- (x shear)
AREA = (0.7, 1.0)  # random resized crop: share of the 64 x 64 window
ASPECT = (0.9, 1.1)

LOG_GAMMA = 0.5  # photometric: tone curve x^g, log g uniform in +-LOG_GAMMA
RAMP = 0.3  # photometric: log-gain slope per half-width of the patch, at most


def _uniform(n: int, lo: float, hi: float, gen: torch.Generator, device) -> torch.Tensor:
    return lo + (hi - lo) * torch.rand(n, generator=gen, device=device)


def _flips(n_sets: int, gen: torch.Generator, device) -> torch.Tensor:
    """(n_sets, 2, 2) transpose / horizontal-flip matrices, p = 0.5 each."""
    t = torch.rand(n_sets, generator=gen, device=device) < 0.5
    h = torch.rand(n_sets, generator=gen, device=device) < 0.5
    eye = torch.eye(2, device=device).expand(n_sets, 2, 2)
    swap = torch.tensor([[0.0, 1.0], [1.0, 0.0]], device=device)
    m = torch.where(t[:, None, None], swap.expand(n_sets, 2, 2), eye)
    flip = torch.diag(torch.tensor([-1.0, 1.0], device=device))
    return torch.where(h[:, None, None], m @ flip, m)


def _amos_matrices(
    k: int, gen: torch.Generator, device, strength: float = 1.0, side: int = INPUT
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per patch: (k, 2, 2) linear part and (k, 2) shift mapping output pixels (centred) to
    source pixels (centred) of the patch, before the shared flips; `strength` scales the
    ranges (1: the thesis')."""
    a = torch.deg2rad(_uniform(k, -ROTATION * strength, ROTATION * strength, gen, device))
    s = _uniform(k, SCALE[0] ** strength, SCALE[1] ** strength, gen, device)
    sh = torch.tan(torch.deg2rad(_uniform(k, -SHEAR * strength, SHEAR * strength, gen, device)))
    c, si, z, o = torch.cos(a), torch.sin(a), torch.zeros_like(a), torch.ones_like(a)
    R = torch.stack([torch.stack([c, -si], 1), torch.stack([si, c], 1)], 1)
    Sh = torch.stack([torch.stack([o, sh], 1), torch.stack([z, o], 1)], 1)
    A_inv = torch.linalg.inv(R @ Sh * s[:, None, None])  # output of the affine -> its input
    area = _uniform(k, 1.0 - (1.0 - AREA[0]) * strength, AREA[1], gen, device) * CROP * CROP
    ratio = torch.exp(
        _uniform(k, math.log(ASPECT[0]) * strength, math.log(ASPECT[1]) * strength, gen, device)
    )
    w = torch.sqrt(area * ratio).clamp(max=CROP)
    h = torch.sqrt(area / ratio).clamp(max=CROP)
    x0 = torch.rand(k, generator=gen, device=device) * (CROP - w)
    y0 = torch.rand(k, generator=gen, device=device) * (CROP - h)
    crop = torch.diag_embed(torch.stack([w / side, h / side], 1))
    shift = torch.stack([x0 + w / 2 - CROP / 2, y0 + h / 2 - CROP / 2], 1)
    return A_inv @ crop, (A_inv @ shift[:, :, None])[:, :, 0]


def _photometric(x: torch.Tensor, gen: torch.Generator, strength: float) -> torch.Tensor:
    """(N, C, s, s) patches in [0, 255], each through its own tone curve and shading ramp
    (the same for its channels)."""
    N, _, s, _ = x.shape
    dev = x.device
    gamma = torch.exp(_uniform(N, -LOG_GAMMA * strength, LOG_GAMMA * strength, gen, dev))
    angle = _uniform(N, 0.0, 2 * math.pi, gen, dev)
    slope = _uniform(N, 0.0, RAMP * strength, gen, dev)
    c = torch.linspace(-1.0, 1.0, s, device=dev)
    ramp = (slope * torch.cos(angle))[:, None, None, None] * c + (slope * torch.sin(angle))[
        :, None, None, None
    ] * c[:, None]  # (N, 1, s, s)
    y = (x / 255.0).clamp(0.0, 1.0) ** gamma[:, None, None, None]
    return (255.0 * y * torch.exp(ramp)).clamp(max=255.0)


def prepare(
    patches: torch.Tensor,
    kind: str,
    augment: bool,
    gen: torch.Generator | None = None,
    strength: float = 1.0,
    photometric: float = 0.0,
    side: int = INPUT,
    deregister: float = 0.0,
) -> torch.Tensor:
    """uint8 (B, n, S, S) or (B, n, C, S, S) sets -> float (B, n, C, side, side) network
    input in [0, 255] (C = 1 for the first form).

    `kind` "amos" (S = 96: centre 64 window, full augmentation) or "brown" (S = 64: whole
    patch, shared flips only). Random draws come from `gen` (on the patches' device);
    `strength` scales the AMOS ranges (1: the thesis'), `photometric` the per-patch tone
    curve and shading ramp (0: none, the thesis'); `side`: the network's input size;
    `deregister`: every patch shifted on its own by that many pixels (needs `gen`).
    """
    if patches.ndim == 4:
        patches = patches[:, :, None]
    B, n, C, S, _ = patches.shape
    device = patches.device
    window = CROP if kind == "amos" else S
    block = max(1, window // side)  # source pixels per output pixel, whole
    x = patches.reshape(B * n, C, S, S).float()
    if block > 1:
        x = F.avg_pool2d(x, block)
    lin = torch.eye(2, device=device).expand(B * n, 2, 2) * (window / side)
    shift = torch.zeros(B * n, 2, device=device)
    if augment:
        if gen is None:
            raise ValueError("augmentation needs a torch.Generator")
        if kind == "amos":
            lin, shift = _amos_matrices(B * n, gen, device, strength, side)
        lin = lin @ _flips(B, gen, device).repeat_interleave(n, 0)
    if deregister > 0:
        if gen is None:
            raise ValueError("de-registration needs a torch.Generator")
        a = _uniform(B * n, 0.0, 2 * math.pi, gen, device)
        shift = shift + deregister * torch.stack([torch.cos(a), torch.sin(a)], 1)
    # centred full-resolution pixels -> grid_sample's [-1, 1] (align_corners=False)
    theta = torch.cat([lin * (side / 2) / (S / 2), (shift / (S / 2))[:, :, None]], 2)
    grid = F.affine_grid(theta, (B * n, C, side, side), align_corners=False)
    out = F.grid_sample(x, grid, mode="bilinear", padding_mode="reflection", align_corners=False)
    if augment and photometric > 0:
        out = _photometric(out, gen, photometric)
    return out.reshape(B, n, C, side, side)


def to_input(
    patches: torch.Tensor, kind: str = "amos", side: int = INPUT, channels: int = 1
) -> torch.Tensor:
    """uint8 (N, S, S) or (N, C, S, S) patches -> float (N, channels, side, side), no
    augmentation (`to_channels`)."""
    p = fewer_channels(patches if patches.ndim == 4 else patches[:, None], channels)
    return to_channels(prepare(p[:, None], kind, augment=False, side=side)[:, 0], channels)


def fewer_channels(patches: torch.Tensor, channels: int) -> torch.Tensor:
    """Patches (..., C, S, S) reduced to `channels` before `prepare` where that is fewer
    (RGB for a grey network: its luminance, so that its augmentation runs on grey, as on
    grey data); unchanged otherwise (repeating grey is done after, on the small input)."""
    if patches.shape[-3] <= channels:
        return patches
    return to_channels(patches.float(), channels)


def to_channels(x: torch.Tensor, channels: int) -> torch.Tensor:
    """Float (..., C, S, S) patches with `channels` channels: as they are when C is that,
    grey repeated (C = 1 -> 3), or the luminance of RGB (3 -> 1, `LUMA`)."""
    c = x.shape[-3]
    if c == channels:
        return x
    if c == 1:
        return x.expand(*x.shape[:-3], channels, *x.shape[-2:])
    if c == 3 and channels == 1:
        w = torch.tensor(LUMA, dtype=x.dtype, device=x.device)
        return (x * w[:, None, None]).sum(-3, keepdim=True)
    raise ValueError(f"patches of {c} channels cannot feed a network of {channels}")
