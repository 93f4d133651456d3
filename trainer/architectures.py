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
    "HardNet9": (((32, 1), (32, 1), (64, 2), (64, 1), (64, 1), (128, 2), (128, 1), (128, 1)), 128),
}
