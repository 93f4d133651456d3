"""COLMAP sparse models as patch sets (thesis: IMW Phototourism patches; its public
`extract_patches`), for the trainer's Brown-kind data with source image ids.

Modules:
- `model`: COLMAP sparse models, read and written (text and binary).
- `patches`: One crop per observation of a 3-D point, written as a Brown-kind patch file.
"""

from pipeline.colmap.model import Camera, ColmapError, Image, Model, Points, read_model, write_model
from pipeline.colmap.patches import Crops, cut_patches, plan_crops

__all__ = [
    "Camera",
    "ColmapError",
    "Crops",
    "Image",
    "Model",
    "Points",
    "cut_patches",
    "plan_crops",
    "read_model",
    "write_model",
]
