"""A global image descriptor from a TorchScript model in a local file (e.g. an AlexNet fc6
or a NetVLAD exported by the user): the alternative to the classical descriptor of
`pipeline.appearance`. Nothing is downloaded."""

from __future__ import annotations

import os
from collections.abc import Callable

import cv2
import numpy as np
import torch

_MEAN = np.float32([0.485, 0.456, 0.406])
_STD = np.float32([0.229, 0.224, 0.225])


def load_global_model(
    path: str, size: int = 224, batch: int = 32
) -> Callable[[list[np.ndarray]], np.ndarray]:
    """Return `describe(bgr_images) -> (n, d)` L2-normalised descriptors from the model at
    `path` (TorchScript, input (B, 3, size, size) ImageNet-normalised RGB)."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"global descriptor model not found: {path}")
    model = torch.jit.load(path, map_location="cpu").eval()

    def describe(images: list[np.ndarray]) -> np.ndarray:
        out = []
        for k in range(0, len(images), batch):
            x = np.stack(
                [
                    (
                        cv2.resize(im, (size, size), interpolation=cv2.INTER_AREA)[
                            ..., ::-1
                        ].astype(np.float32)
                        / 255
                        - _MEAN
                    )
                    / _STD
                    for im in images[k : k + batch]
                ]
            )
            with torch.inference_mode():
                y = model(torch.from_numpy(x.transpose(0, 3, 1, 2).copy())).flatten(1)
            out.append(torch.nn.functional.normalize(y, dim=1).numpy())
        return np.concatenate(out) if out else np.zeros((0, 1), np.float32)

    return describe
