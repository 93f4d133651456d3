"""The HardNet family's layer tables (thesis table "Variants of the HardNet architecture"),
apart from torch so that configs can name the models without importing it."""

INPUT = 32  # network input: 32 x 32 grayscale patches
# On whole images (trainer.describe): a keypoint's patch spans MAGNIFICATION x its OpenCV size
MAGNIFICATION = 12.0

# name -> (3x3 layers as (channels, stride), output channels of the final 8x8 convolution)
ARCHITECTURES: dict[str, tuple[tuple[tuple[int, int], ...], int]] = {
    "HardNet": (((32, 1), (32, 1), (64, 2), (64, 1), (128, 2), (128, 1)), 128),
    "HardNet7x2": (((64, 1), (64, 1), (128, 2), (128, 1), (256, 2), (256, 1)), 256),
    "HardNet8": (((32, 1), (32, 1), (64, 2), (64, 1), (128, 2), (128, 1), (256, 1)), 256),
    "HardNet8x2": (((64, 1), (64, 1), (128, 2), (128, 1), (256, 2), (256, 1), (512, 1)), 512),
    "HardNet8-512": (((32, 1), (32, 1), (64, 2), (64, 1), (128, 2), (128, 1), (256, 1)), 512),
    # the thesis table: 32, 32 | 64/2, 64, 128 | 128/2, 256, 256 | 8x8x256 (public HardNet_9_256)
    "HardNet9": (((32, 1), (32, 1), (64, 2), (64, 1), (128, 1), (128, 2), (256, 1), (256, 1)), 256),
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
