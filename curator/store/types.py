"""What the store hands out where callers need structure: views and their members, with
homographies as arrays. The homography text coding and the "registered kept view" rule live
here and nowhere else."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, fields

import numpy as np

from pipeline.filters import ImageStats

# The stored vocabulary: fields, never prefixes of a free-text reason.
VIEW_STATUSES = ("auto", "accepted", "rejected", "dropped")
MEMBER_STATUSES = ("pending", "ok", "failed", "dropped", "excluded")
# how a member of a view was registered: the reference itself, ECC on intensities, or ECC on
# structure images (night, dusk, fog: the illumination-robust path, its correlation on
# another scale)
REFERENCE, INTENSITY, STRUCTURE = "reference", "intensity", "structure"
REGISTRATION_METHODS = (REFERENCE, INTENSITY, STRUCTURE)
# what links two cameras in `places`: a duplicate stream, or one place from two viewpoints
DUPLICATE, SAME_PLACE = "duplicate stream", "same place"
PLACE_KINDS = (DUPLICATE, SAME_PLACE)


def encode_h(H: np.ndarray | None) -> str | None:
    """A homography as the store keeps it: JSON text of 9 numbers, row-major."""
    return None if H is None else json.dumps([round(float(v), 10) for v in np.ravel(H)])


def decode_h(text: str | None) -> np.ndarray | None:
    """The stored text of a homography as a 3x3 float array (None stays None)."""
    return None if text is None else np.array(json.loads(text), float).reshape(3, 3)


class Row:
    """A typed row read straight from a query: `from_row` takes the columns named like its
    fields (a missing one is None)."""

    __slots__ = ()

    @classmethod
    def from_row(cls, row: dict):
        return cls(**{f.name: row.get(f.name) for f in fields(cls)})


@dataclass(frozen=True, slots=True)
class Camera(Row):
    """One camera folder of the archive and the filter stage's verdict on it."""

    id: str
    root: str  # the camera folder
    n_images: int
    n_unreadable: int
    status: str  # pending / kept / rejected
    reason: str | None  # why it was rejected (or kept with a note)


@dataclass(frozen=True, slots=True)
class Image(Row):
    """One file of a camera as ingest found it: its size and format from the header, or why
    it could not be read."""

    id: int
    camera_id: str
    path: str  # relative to the camera root (a zip member: `<month>.zip/<name>`)
    taken_at: str | None  # ISO time from the file name (UTC), None when it has none
    width: int | None
    height: int | None
    format: str | None
    bytes: int | None
    mtime_ns: int | None
    sha1: str | None  # of the file's bytes: repeated frames share it
    error: str | None  # why it cannot be read; None for a readable image


@dataclass(frozen=True, slots=True)
class CameraTile(Row):
    """One camera of the Cameras grid: its verdict and the image that stands for it."""

    id: str
    root: str
    status: str  # pending / kept / rejected
    reason: str | None
    n_images: int
    n_sampled: int | None  # None before the filter stage measured it
    n_passed: int | None
    sample_path: str | None  # a readable sampled image, a passing one first (None: none)


@dataclass(frozen=True, slots=True)
class ViewTile(Row):
    """One view of the Views grid: its state, the value it is sorted by, the latest
    decision on it, and where its reference image is."""

    id: int
    camera_id: str
    status: str
    split: str | None
    reason: str | None
    n_images: int
    quality: float | None
    sort_key: float  # the grid order's value (the id for "id", a quality with a sentinel)
    version: int | None  # the id of its latest decision (None: never decided)
    ref_path: str  # the reference image, relative to `root`
    ref_sha1: str | None
    root: str

    def key(self, order: str) -> tuple:
        """Its key in grid order `order` (what `view_page`'s `after` takes)."""
        return (self.sort_key, self.id) if order.startswith("quality") else (self.id,)


@dataclass(frozen=True, slots=True)
class FailedImage(Row):
    """An image recorded with an error (unreadable, truncated, too large ...)."""

    camera_id: str
    path: str
    error: str


@dataclass(frozen=True, slots=True)
class MemberRegistration(Row):
    """How one non-reference member of a view registered (for the summary report)."""

    view_id: int
    view_status: str
    status: str  # pending / ok / failed / dropped
    reason: str | None
    method: str | None  # the ECC path: intensity, or structure (night, dusk, fog)
    ecc_rho: float | None
    corner_err: float | None  # px the ECC refinement moved the corners


@dataclass(frozen=True, slots=True)
class StageRun:
    """One recorded run of a stage: when, with which resolved config, what it did."""

    id: int
    stage: str
    config: dict
    started_at: str
    finished_at: str
    summary: dict

    @classmethod
    def from_row(cls, row: dict) -> StageRun:
        return cls(
            row["id"],
            row["stage"],
            json.loads(row["config_json"] or "{}"),
            row["started_at"],
            row["finished_at"],
            json.loads(row["summary_json"] or "{}"),
        )


@dataclass(frozen=True, slots=True)
class MapPoint:
    """One image on a camera's embedding map, with what colours it."""

    image_id: int
    x: float
    y: float
    taken_at: str | None
    path: str
    cluster: int | None  # its appearance cluster
    is_representative: bool | None
    passed: bool | None  # the filter verdict of a sampled image (None: not sampled)
    view_id: int | None  # the view it is a member of (a kept one first)
    view_status: str | None

    @classmethod
    def from_row(cls, row: dict) -> MapPoint:
        out = {f.name: row.get(f.name) for f in fields(cls)}
        for k in ("is_representative", "passed"):
            out[k] = None if out[k] is None else bool(out[k])
        return cls(**out)


@dataclass(frozen=True, slots=True)
class MemberDescriptor:
    """A registered member of a view with its global descriptor (the places stage)."""

    image_id: int
    file: str  # absolute path of the image
    descriptor: np.ndarray  # float32 (d,)


@dataclass(frozen=True, slots=True)
class ViewDescriptors:
    """A usable view (registered, not dropped) and its registered members' descriptors."""

    view_id: int
    camera_id: str
    members: tuple[MemberDescriptor, ...]


@dataclass(frozen=True, slots=True)
class SharedFrames:
    """Two cameras with byte-identical readable frames (camera_a < camera_b)."""

    camera_a: str
    camera_b: str
    shared: int  # distinct identical frames
    readable_a: int  # readable frames of each camera
    readable_b: int


@dataclass(frozen=True, slots=True)
class SampledImage:
    """An image of a camera's filter sample: the file, its statistics and its verdict."""

    image: Image
    lap_var: float | None  # sharpness (variance of the Laplacian)
    mean_luma: float | None
    sky_frac: float | None
    dyn_score: float | None  # dynamic content; None when the camera's sample was too short
    stats_error: str | None  # why its statistics could not be computed
    passed: bool | None  # None until a verdict was made
    fails: tuple[str, ...]  # the thresholds it fails (filter codes)

    @classmethod
    def from_row(cls, row: dict) -> SampledImage:
        return cls(
            Image.from_row(row),
            row["lap_var"],
            row["mean_luma"],
            row["sky_frac"],
            row["dyn_score"],
            row["stats_error"],
            None if row["passed"] is None else bool(row["passed"]),
            tuple(f for f in (row["fails"] or "").split(",") if f),
        )


@dataclass(frozen=True)
class CameraSample:
    """What a camera's verdict is derived from, as the filter stage stored it: its counts
    and its sampled images' statistics and sizes (deciding again needs no pixel)."""

    camera_id: str
    stats_version: str  # the statistics settings' fingerprint
    n_images: int
    n_unreadable: int
    n_repeated: int
    stats: tuple[ImageStats, ...]
    sizes: dict[int, tuple[int, int]]  # image id -> (width, height)

    @property
    def counts(self) -> dict[str, int]:
        """The counts a camera verdict is made from (`pipeline.filters.camera_verdict`)."""
        return {
            "n_images": self.n_images,
            "n_unreadable": self.n_unreadable,
            "n_repeated": self.n_repeated,
        }


@dataclass(frozen=True, slots=True)
class Representative:
    """A camera's image that stands for its appearance cluster, with its global descriptor
    (the appearance clustering's, float32)."""

    image: Image
    descriptor: np.ndarray

    @classmethod
    def from_row(cls, row: dict) -> Representative:
        return cls(Image.from_row(row), np.frombuffer(row["descriptor"], np.float32))


@dataclass(frozen=True, slots=True)
class Place(Row):
    """Two cameras filming one place (`places` stage), with the evidence: a duplicate
    stream (identical frames) or one scene verified by matching two of their images."""

    camera_a: str  # camera_a < camera_b
    camera_b: str
    kind: str  # PLACE_KINDS
    view_a: int | None
    view_b: int | None
    image_a: int | None  # the frames that matched (None: the views' references)
    image_b: int | None
    inliers: int | None
    matches: int | None
    sad: float | None
    shared_frames: int | None  # duplicate streams: how many frames are identical

    def end(self, camera_id: str) -> str:
        """Which end of the link `camera_id` is: "a" or "b"."""
        return "a" if camera_id == self.camera_a else "b"

    def camera(self, end: str) -> str:
        return self.camera_a if end == "a" else self.camera_b

    def view(self, end: str) -> int | None:
        return self.view_a if end == "a" else self.view_b

    def image(self, end: str) -> int | None:
        return self.image_a if end == "a" else self.image_b


@dataclass(frozen=True)
class Job:
    """One job of the queue: a stage (or a training) with its settings, and where it is."""

    id: int
    kind: str  # a stage name of the registry
    params: dict  # {"config": the stage's config, **its inputs}
    state: str  # queued / running / done / failed / cancelled
    progress: float | None
    message: str | None
    pid: int | None  # the worker process running it
    worker: str | None  # host:pid of that worker
    heartbeat_at: float | None
    cancel_requested: int | None
    on_orphan: str  # fail / requeue: what happens when its worker dies
    attempts: int | None
    log_path: str | None
    result: dict | None
    created_at: float | None
    started_at: float | None
    finished_at: float | None
    claim_token: str | None  # only the holder of the current claim may write for it
    executor: str | None  # where its units ran (an executor spec)
    dashboard: str | None  # the Dask dashboard to watch them on


@dataclass(frozen=True)
class Run:
    """A training run mirrored from its run directory (`curator.runs.mirror_run`)."""

    id: int
    job_id: int | None  # the job that ran it (None: mirrored from a directory)
    run_dir: str
    state: str  # starting / running / done / failed / cancelled
    config: dict  # the resolved TrainConfig as JSON
    summary: dict | None  # status, last loss, evaluations
    created_at: float
    updated_at: float


@dataclass(frozen=True, slots=True)
class Decision(Row):
    """One row of a view's decision log (never changed once written; an undo is a row)."""

    id: int | None  # None until the store appends it
    view_id: int | None
    action: str  # accept / reject / split / drop_image / restore_image / restore_view / undo
    value: str | None = None  # reject: the reason; split: train / test / none
    note: str | None = None
    image_id: int | None = None  # drop_image / restore_image
    undoes: int | None = None  # undo: the id of the decision it undoes
    at: str | None = None  # when (ISO 8601, UTC)
    client: str | None = None  # the reviewer


@dataclass(frozen=True)
class ViewState:
    """What the decisions of a view add up to (`curator.decisions.replay`), which the store
    writes onto the view in the same transaction as the decision."""

    status: str  # auto / accepted / rejected / dropped (a restore undone)
    reason: str | None
    split: str
    excluded: frozenset[int]
    registered: int | None = None  # set when a restore (or its undo) changes it


@dataclass(frozen=True, slots=True)
class Metric:
    """One value of a training run's curves or evaluations at a step (`curator.runs` names
    the keys: loss, lr, pairs_per_s, eval/<descriptor>/<benchmark>)."""

    step: int
    key: str
    value: float


@dataclass(frozen=True, slots=True)
class SetLoss:
    """A training patch set's mean hardest-negative edge over a run's last epoch (loss minus
    the margin), and how often the set was drawn."""

    set_index: int
    mean_edge: float
    count: int
    export_id: int | None  # the export whose patch file the set is in


@dataclass(frozen=True)
class Export:
    """One export: its folder, the resolved settings it ran with and what it wrote."""

    id: int
    path: str
    params: dict  # the export's config (and inputs) as JSON
    counts: dict  # what it wrote: views, sets, patches per split ...
    created_at: str


@dataclass(frozen=True, slots=True)
class View(Row):
    """One viewpoint cluster of a camera and its review state."""

    id: int
    camera_id: str
    reference_image_id: int
    status: str  # auto / accepted / rejected / dropped
    split: str  # train / test / none
    reason: str | None
    n_found: int | None
    n_images: int | None
    registered: int | None  # 1 registered, 0 registration failed, None not tried
    mask_path: str | None  # relative to the workspace cache
    quality: float | None  # worst ECC correlation of its members

    @property
    def usable(self) -> bool:
        """Registered and not dropped: what review, reports and exports work with."""
        return self.registered == 1 and self.status != "dropped"


@dataclass(frozen=True, slots=True)
class ViewMember:
    """One image of a view with its registration figures; the reference maps by identity."""

    view_id: int
    image_id: int
    path: str  # relative to the camera root
    root: str  # the camera folder
    taken_at: str | None
    width: int | None
    height: int | None
    sha1: str | None
    status: str  # pending / ok / failed / dropped / excluded
    inliers: int | None
    sad: float | None
    corner_px: float | None
    ecc_rho: float | None
    corner_err: float | None
    reason: str | None
    method: str | None  # REGISTRATION_METHODS; None until registered, or when it failed
    mean_grey: float | None  # light numbers of the views stage (`pipeline.conditions`);
    detail: float | None  # None for members of views it did not keep
    H_initial: np.ndarray | None  # reference -> image, from feature matching
    H_refined: np.ndarray | None  # after ECC (None until registered or when it failed)

    @property
    def file(self) -> str:
        """The image file."""
        return os.path.join(self.root, self.path)

    @property
    def H(self) -> np.ndarray | None:
        """The best homography known: refined when there is one, else the initial one."""
        return self.H_refined if self.H_refined is not None else self.H_initial

    @property
    def size(self) -> tuple[int, int]:
        return (self.width, self.height)

    @classmethod
    def from_row(cls, row: dict) -> ViewMember:
        names = {f.name for f in fields(cls)} - {"H_initial", "H_refined"}
        return cls(
            **{k: row.get(k) for k in names},
            H_initial=decode_h(row.get("h_initial")),
            H_refined=decode_h(row.get("h_refined")),
        )
