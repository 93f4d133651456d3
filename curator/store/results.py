"""What the stages hand the store to write: one frozen dataclass per unit of work, so no
dict of column names enters the store. The store turns them into rows (homographies into
their text coding, tuples of codes into comma-separated text, settings into JSON).

Also the stage names the store itself writes progress under: the store cannot import the
stages (imports go one way), so the names live here and each `Stage(...)` takes its name
from here; renaming a stage is one edit, and resume cannot silently break.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.filters import CameraVerdict, FilterConfig

FILTER_STAGE = "filter"
CLUSTER_STAGE = "cluster"
EMBED_STAGE = "embed"
VIEWS_STAGE = "views"
REGISTER_STAGE = "register"
PLACES_STAGE = "places"


@dataclass(frozen=True, slots=True)
class ImageVerdict:
    """The filter's verdict on one sampled image."""

    image_id: int
    fails: tuple[str, ...]  # the thresholds it fails (filter codes); () when it passes

    @property
    def passed(self) -> bool:
        return not self.fails


@dataclass(frozen=True, slots=True)
class CameraSelection:
    """The filter's verdict on one camera, with the counts and settings it was made from."""

    camera_id: str
    stats_version: str  # the statistics settings' fingerprint
    n_images: int
    n_unreadable: int
    n_repeated: int
    verdict: CameraVerdict
    config: FilterConfig  # the whole config the verdict was made with
    images: tuple[ImageVerdict, ...]  # the sampled images' verdicts


@dataclass(frozen=True, slots=True)
class ClusteredImage:
    """One image of a camera's appearance clustering."""

    image_id: int
    cluster: int
    is_representative: bool
    descriptor: np.ndarray  # float32 (d,): the global image descriptor


@dataclass(frozen=True, slots=True)
class NewMember:
    """An image of a view found by the views stage (registered later)."""

    image_id: int
    H_initial: np.ndarray  # 3x3: maps the image onto the view's reference
    inliers: int
    sad: float
    corner_px: float
    mean_grey: float | None  # its light (the dusk / night cue)
    detail: float | None  # its structure energy (the fog cue)


@dataclass(frozen=True, slots=True)
class NewView:
    """A view found by the views stage: kept for registration (`auto`) or dropped."""

    reference_image_id: int
    status: str  # auto / dropped
    reason: str | None  # why it was dropped
    n_found: int  # images the clustering put in it
    members: tuple[NewMember, ...]  # the images kept in it, the reference among them

    @property
    def n_images(self) -> int:
        return len(self.members)


@dataclass(frozen=True, slots=True)
class Overlays:
    """A camera's burnt-in overlays (time stamps, logos) as the views stage found them."""

    boxes: tuple[tuple[int, int, int, int], ...]  # x0, y0, x1, y1 in image pixels
    note: str | None = None


@dataclass(frozen=True, slots=True)
class MemberRefinement:
    """The register stage's result for one member of a view."""

    image_id: int
    H_refined: np.ndarray | None
    ecc_rho: float | None
    corner_err: float | None  # px the ECC refinement moved the corners
    status: str  # ok / failed / dropped
    reason: str | None
    method: str | None  # REFERENCE / INTENSITY / STRUCTURE (types.py); None when failed


@dataclass(frozen=True, slots=True)
class ViewOutcome:
    """The register stage's result for a whole view."""

    status: str  # auto (registered, awaiting review) / dropped
    reason: str | None
    registered: bool
    mask_path: str | None = None  # under the cache
    n_images: int | None = None  # members left; None: as the views stage counted them
    quality: float | None = None  # the worst intensity correlation


@dataclass(frozen=True, slots=True)
class StageSummary:
    """What a stage recorded about one unit (a camera, a view) it did."""

    key: str
    values: dict  # the stage's own figures, e.g. {"clusters": 3, "singletons": 1}
