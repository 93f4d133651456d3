"""The HardNet family's layer tables (thesis tables "Variants of the HardNet architecture",
"isize" and "finalpool"), as data apart from torch so that configs can name the models
without importing it.

A network is its 3x3 layers (channels, stride; each followed by BatchNorm and ReLU), then
Dropout and a head that pools the last feature map into the descriptor. The original head is
one convolution over the whole map (8x8 for a 32-px input: a fully connected layer, "global
pooling"); table "finalpool" replaces it by local pooling (strided block convolutions whose
outputs are concatenated, as SIFT's 4x4 cells), by more strided layers (larger receptive
fields), or by a non-learned max / average pooling. Table "isize" feeds HardNet8 48- and
64-px inputs by a stride of 2 in its last 3x3 layer (and a 6x6 head for 48). Table
"modality" feeds HardNet8 RGB patches: as 3 input channels, or through a learned colour
conversion (two 1x1 convolutions, 3 -> 10 -> 1, each followed by tanh; `COLOUR`) in front of
the grey network.
"""

from __future__ import annotations

from dataclasses import dataclass

INPUT = 32  # network input of the original family: 32 x 32 grayscale patches
COLOUR = 10  # the learned colour conversion's hidden width (thesis: 10 filters, then 1)
# On whole images (trainer.describe): a keypoint's patch spans MAGNIFICATION x its OpenCV size
MAGNIFICATION = 12.0


@dataclass(frozen=True)
class Conv:
    """A head convolution without bias: BatchNorm after it, and ReLU unless it is the last."""

    kernel: int
    channels: int = 0  # 0: the network's descriptor size (`Architecture.out`)
    stride: int = 1
    padding: int = 0


@dataclass(frozen=True)
class Pool:
    """A non-learned pooling over the whole last map, per channel ("max" or "avg")."""

    kind: str
    kernel: int


@dataclass(frozen=True)
class Architecture:
    """One network of the family. `out` is the number of channels of the head's last
    convolution; the descriptor has `dim` = that times the head's output cells."""

    convs: tuple[tuple[int, int], ...]  # 3x3 layers: (channels, stride), padding 1
    out: int
    input: int = INPUT
    head: tuple[Conv | Pool, ...] = (Conv(8),)
    channels: int = 1  # input channels: 1 grey, 3 RGB
    colour: bool = False  # RGB through the learned colour conversion to one channel

    def map_side(self) -> int:
        """Side of the feature map the head receives."""
        side = self.input
        for _, stride in self.convs:
            side = (side + 2 - 3) // stride + 1
        return side

    def cells(self) -> int:
        """Output cells (side x side) of the head: 1 for global pooling."""
        side = self.map_side()
        for layer in self.head:
            stride = layer.stride if isinstance(layer, Conv) else layer.kernel
            padding = layer.padding if isinstance(layer, Conv) else 0
            side = (side + 2 * padding - layer.kernel) // stride + 1
        return side * side

    @property
    def dim(self) -> int:
        """Descriptor length."""
        last = self.head[-1]
        channels = (last.channels or self.out) if isinstance(last, Conv) else self.convs[-1][0]
        return channels * self.cells()


_H8 = ((32, 1), (32, 1), (64, 2), (64, 1), (128, 2), (128, 1), (256, 1))
_H8_STRIDED = (*_H8[:-1], (256, 2))  # table "isize": stride 2 in the penultimate layer

ARCHITECTURES: dict[str, Architecture] = {
    "HardNet": Architecture(((32, 1), (32, 1), (64, 2), (64, 1), (128, 2), (128, 1)), 128),
    "HardNet7x2": Architecture(((64, 1), (64, 1), (128, 2), (128, 1), (256, 2), (256, 1)), 256),
    "HardNet8": Architecture(_H8, 256),
    "HardNet8x2": Architecture(
        ((64, 1), (64, 1), (128, 2), (128, 1), (256, 2), (256, 1), (512, 1)), 512
    ),
    "HardNet8-512": Architecture(_H8, 512),
    # the thesis table: 32, 32 | 64/2, 64, 128 | 128/2, 256, 256 | 8x8x256 (public HardNet_9_256)
    "HardNet9": Architecture(
        ((32, 1), (32, 1), (64, 2), (64, 1), (128, 1), (128, 2), (256, 1), (256, 1)), 256
    ),
    # table "isize": HardNet8 on larger inputs
    "HardNet8-in48": Architecture(_H8_STRIDED, 256, input=48, head=(Conv(6),)),
    "HardNet8-in64": Architecture(_H8_STRIDED, 256, input=64),
    # table "finalpool", local pooling: cells of the 8x8 map, each described apart
    "HardNet8-local4": Architecture(_H8, 16, head=(Conv(4, stride=4),)),  # 2x2 cells x 16
    "HardNet8-local3": Architecture(_H8, 16, head=(Conv(3, stride=2, padding=1),)),  # 4x4 x 16
    # table "finalpool", larger receptive fields: (3x3/2, p=1)^k or (3x3, p=0)^3, then the rest
    "HardNet8-rf1": Architecture(_H8, 256, head=(Conv(3, 256, 2, 1), Conv(4))),
    "HardNet8-rf2": Architecture(_H8, 256, head=(Conv(3, 256, 2, 1), Conv(3, 256, 2, 1), Conv(2))),
    "HardNet8-rf3": Architecture(
        _H8, 256, head=(Conv(3, 256), Conv(3, 256), Conv(3, 256), Conv(2))
    ),
    # table "finalpool", non-learned: a maximum or mean per channel of the 8x8 map
    "HardNet8-maxpool": Architecture(_H8, 256, head=(Pool("max", 8),)),
    "HardNet8-avgpool": Architecture(_H8, 256, head=(Pool("avg", 8),)),
    # table "modality": RGB patches as 3 input channels, or through the learned conversion
    "HardNet8-rgb": Architecture(_H8, 256, channels=3),
    "HardNet8-rgb-learned": Architecture(_H8, 256, channels=3, colour=True),
}

# The table's parameter counts in millions, as printed: cut, not rounded, after the digits
# shown (4.77 M is "4.7M", 19.1 M is "19M"); HardNet8-512 is not in the table (kornia's
# HardNet8 before its PCA).
THESIS_PARAMETERS_M = {
    "HardNet": "1.3",
    "HardNet7x2": "5.3",
    "HardNet8": "4.7",
    "HardNet8x2": "19",
    "HardNet9": "5.3",
}
