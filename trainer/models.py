"""The HardNet family (thesis tables "Variants of the HardNet architecture", "isize" and
"finalpool"; the layer tables are `trainer.architectures`).

Every 3x3 convolution has no bias and is followed by BatchNorm2d(affine=False) and ReLU;
Dropout(0.3) precedes the head (originally one 8x8 convolution + BatchNorm); the output is
flattened and L2-normalised. Input: square patches of the model's `input_size` (32 px for
the original family) with `in_channels` channels (1 grey; 3 R, G, B for table "modality"),
each channel normalised per patch (zero mean, unit std). Layers live in an `nn.Sequential`
named `features` in kornia's order, so state dicts keep kornia's keys (`features.0.weight`,
...); the learned colour conversion is a `colour` Sequential in front of it.
"""

from __future__ import annotations

import torch
from torch import nn

from trainer.architectures import ARCHITECTURES, COLOUR, Pool


def unit_rows(y: torch.Tensor) -> torch.Tensor:
    """Rows scaled to unit L2 norm, in float32 whatever `y`'s precision (half precision's
    epsilon is 0: a zero row, as a flat patch gives, would become NaN), returned in it."""
    return nn.functional.normalize(y.float(), dim=1).to(y.dtype)


class HardNetFamily(nn.Module):
    """One member of the family; `HardNetFamily("HardNet8")`."""

    def __init__(self, name: str = "HardNet", dropout: float = 0.3):
        super().__init__()
        if name not in ARCHITECTURES:
            raise ValueError(f"unknown model {name!r}; one of {', '.join(ARCHITECTURES)}")
        self.name = name
        arch = ARCHITECTURES[name]
        self.input_size = arch.input  # an attribute: TorchScript cannot read a module global
        self.in_channels = arch.channels
        channels = arch.channels
        # thesis "Data Modality" (after Mishkin et al. 2017): 1x1 3 -> 10, BatchNorm without
        # affine, tanh, 1x1 10 -> 1, tanh; the grey network then sees its output
        self.colour = nn.Sequential()
        if arch.colour:
            self.colour = nn.Sequential(
                nn.Conv2d(channels, COLOUR, 1, bias=False),
                nn.BatchNorm2d(COLOUR, affine=False),
                nn.Tanh(),
                nn.Conv2d(COLOUR, 1, 1),
                nn.Tanh(),
            )
            channels = 1
        layers: list[nn.Module] = []
        for width, stride in arch.convs:
            layers += [
                nn.Conv2d(channels, width, 3, stride=stride, padding=1, bias=False),
                nn.BatchNorm2d(width, affine=False),
                nn.ReLU(),
            ]
            channels = width
        layers.append(nn.Dropout(dropout))
        for k, layer in enumerate(arch.head):
            if isinstance(layer, Pool):
                pool = nn.MaxPool2d if layer.kind == "max" else nn.AvgPool2d
                layers.append(pool(layer.kernel))
                continue
            width = layer.channels or arch.out
            layers += [
                nn.Conv2d(channels, width, layer.kernel, layer.stride, layer.padding, bias=False),
                nn.BatchNorm2d(width, affine=False),
            ]
            if k < len(arch.head) - 1:
                layers.append(nn.ReLU())
            channels = width
        self.features = nn.Sequential(*layers)
        self.dim = arch.dim
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.orthogonal_(m.weight, gain=0.6)
        # Channels-last weights make the activations channels-last too: oneDNN's fast
        # convolution path on CPU (~1.4x for HardNet training steps), tensor-core friendly
        # on CUDA. State dicts are unaffected (same keys, shapes and values).
        self.to(memory_format=torch.channels_last)

    @staticmethod
    def normalise_input(x: torch.Tensor) -> torch.Tensor:
        """Zero mean, unit standard deviation per patch and channel, computed in float32
        whatever the input's precision (a flat patch in half precision would be 0 / 0) and
        returned in it."""
        xf = x.float()
        flat = xf.flatten(2)
        mean = flat.mean(2)[:, :, None, None]
        std = flat.std(2)[:, :, None, None]
        return ((xf - mean) / (std + 1e-7)).to(x.dtype)

    def embed(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, S, S) float patches (C: `in_channels`, S: `input_size`) -> (B, features)
        unit descriptors."""
        side, c = self.input_size, self.in_channels
        if x.ndim != 4 or x.shape[1] != c or x.shape[2] != side or x.shape[3] != side:
            raise ValueError(
                "expected (B, "
                + str(c)
                + ", "
                + str(side)
                + ", "
                + str(side)
                + ") patches, got "
                + str(list(x.shape))
            )
        y = self.features(self.colour(self.normalise_input(x))).flatten(1)
        return unit_rows(y)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, S, S) float patches (C: `in_channels`, S: `input_size`) -> (B, dim) unit
        descriptors."""
        return self.embed(x)


class HardNetPCA(HardNetFamily):
    """A member followed by a PCA projection kept as buffers `mean` (D,) and `components`
    (D, dim), L2-normalised before and after: kornia's HardNet8 is HardNet8-512 + PCA 128,
    and its state dict loads into `HardNetPCA("HardNet8-512", 128)` and back."""

    def __init__(self, name: str = "HardNet8-512", dim: int = 128, dropout: float = 0.3):
        super().__init__(name, dropout)
        if not 0 < dim <= self.dim:
            raise ValueError(f"PCA dimension must be in 1..{self.dim}, got {dim}")
        self.register_buffer("mean", torch.zeros(self.dim))
        self.register_buffer("components", torch.eye(self.dim)[:, :dim].clone())
        self.dim = dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = (self.embed(x) - self.mean.to(x.dtype)) @ self.components.to(x.dtype)
        return unit_rows(y)


def build_model(name: str, pca_dim: int = 0, dropout: float = 0.3) -> HardNetFamily:
    """`HardNetFamily(name)`, or `HardNetPCA(name, pca_dim)` when pca_dim > 0."""
    return HardNetPCA(name, pca_dim, dropout) if pca_dim else HardNetFamily(name, dropout)


def n_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def export_torchscript(model: nn.Module, path: str, tolerance: float = 1e-5) -> float:
    """Write `model` (eval mode, on the CPU) as TorchScript at `path` after checking that
    the script gives the model's descriptors on seeded random and flat patches (max
    |difference| <= `tolerance`, else ValueError); returns the difference."""
    import os
    import warnings

    model = model.eval().cpu()
    gen = torch.Generator().manual_seed(0)
    side = model.input_size
    x = torch.rand(64, model.in_channels, side, side, generator=gen) * 255
    x[:4] = torch.tensor([0.0, 1.0, 128.0, 255.0])[:, None, None, None]  # flat patches
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # TorchScript's deprecation notice
        script = torch.jit.script(model)
    with torch.no_grad():
        diff = float((script(x) - model(x)).abs().max())
    if not diff <= tolerance:
        raise ValueError(f"TorchScript differs from the model by {diff:.2e} (> {tolerance})")
    tmp = f"{path}.tmp-{os.getpid()}"
    script.save(tmp)
    os.replace(tmp, path)
    return diff
