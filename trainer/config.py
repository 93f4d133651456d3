"""The training configuration: one frozen dataclass whose defaults are the thesis' values
(chapters "HardNet Descriptor" and "Improving HardNet"), in the project's one config dialect
(`pipeline.config`: typed from-dict, `key=value` overrides, presets, describe).

A run directory's `config.json` is `TrainConfig.to_json()` of the resolved config, so a run
can be repeated from its own directory.
"""

from __future__ import annotations

import json
import os
import typing
from dataclasses import dataclass
from typing import ClassVar

import pipeline.config as dialect
from pipeline.config import setting
from trainer.architectures import ARCHITECTURES, MAGNIFICATION

SAMPLERS = ("views", "uniform", "pairs", "collisions", "images")
COMBINE = ("batch", "epoch", "in_batch")
OPTIMIZERS = ("sgd", "adamw")
SCHEDULES = ("linear", "onecycle", "constant")
KINDS = ("amos", "brown")
PRECISIONS = ("fp32", "bf16", "auto")
LOSSES = ("auto", "triplet", "generalised")


@dataclass(frozen=True)
class DatasetSpec:
    shorthand: ClassVar[str] = dialect.setting(
        "path", about="a dataset may be given as its path alone"
    )

    path: str = dialect.setting(
        about="an AMOS Patches file (.pt) or patch folder, or a Brown/PhotoTour tuple file or "
        "track folder"
    )
    kind: str = setting("amos", choices=KINDS, about="amos: sets of views; brown: 64x64 + labels")
    frequency: float = setting(
        1.0, lo=1e-6, about="share of batches (batch/epoch) or of a batch (in_batch)"
    )
    images: str = dialect.setting(
        "",
        about=(
            "brown: a text file whose first column is each patch's source image id (UBC's "
            "interest.txt), for the images sampler when the file itself has none"
        ),
    )

    views: tuple[str, ...] = dialect.setting(
        (),
        about="amos: train on these views only (names from the file's view_names; empty: all)",
    )

    def __post_init__(self):
        if self.images and self.kind != "brown":
            raise ValueError(f"{self.path}: image ids are given for brown data only")
        if self.views and self.kind != "amos":
            raise ValueError(f"{self.path}: views are chosen in amos data only")


@dataclass(frozen=True)
class TrainConfig:
    datasets: tuple[DatasetSpec, ...] = dialect.setting(
        (), about="training data; several are combined by `combine`"
    )
    test: tuple[str, ...] = dialect.setting(
        (), about="AMOS Patches test files evaluated after every epoch"
    )
    model: str = setting("HardNet", choices=tuple(ARCHITECTURES), about="a HardNet-family network")
    pca_dim: int = setting(0, lo=0, about="fit PCA to this many outputs at the end (0: none)")
    pca_dataset: int = setting(
        -1,
        lo=-1,
        hi=63,
        about=(
            "fit the PCA on this dataset alone (its place in `datasets`, from 0; "
            "HardNet8-PT: Liberty); -1: on batches mixed as in training"
        ),
    )
    sampler: str = setting(
        "views",
        choices=SAMPLERS,
        about="views (public default), uniform, ...; images: few source images per batch",
    )
    views_per_batch: int = setting(
        0, lo=0, about="uniform/pairs/collisions: views per batch (0: all)"
    )
    positives: int = setting(
        2, lo=2, hi=64, about="images per set in a batch (the loss: see `loss`)"
    )
    loss: str = setting(
        "auto",
        choices=LOSSES,
        about=(
            "triplet: hardest-in-batch with anchor swap (2 positives only); generalised: "
            "negatives among all patches of other sets (HardNet8-Univ: with 2); auto: "
            "triplet for 2 positives, else generalised"
        ),
    )
    loss_margin: float = setting(1.0, lo=0.0, about="triplet margin M (thesis: ~0.5 best on IMW)")
    anchor_swap: bool = dialect.setting(
        True, about="hardest negative over both the row and the column"
    )
    combine: str = setting("batch", choices=COMBINE, about="how several datasets share batches")
    augment: bool = dialect.setting(
        True, about="the thesis' AMOS augmentation (Brown: shared flips only)"
    )
    augment_strength: float = setting(
        1.0,
        lo=0.0,
        hi=1.0,
        about=(
            "scales its geometric ranges (1: rotation/shear +-25 deg, "
            "scale 0.8-1.4, crop area 0.7-1)"
        ),
    )
    photometric: float = setting(
        0.0,
        lo=0.0,
        hi=1.0,
        about=(
            "per-patch tone curve and shading ramp (0: none, the thesis'; "
            "1: gamma e^+-0.5, ramp +-0.3)"
        ),
    )
    deregister: float = setting(
        0.0,
        lo=0.0,
        hi=32.0,
        about=(
            "the thesis' registration study: every patch of a set shifted on its own by this "
            "many pixels of the stored patch, in a random direction (0: none)"
        ),
    )
    batch_size: int = setting(1024, lo=2, about="pairs (sets) per batch; negatives come from it")
    pairs_per_epoch: int = setting(5_000_000, lo=1, about='an "epoch" is this many generated pairs')
    epochs: int = setting(10, lo=1, about="thesis experiments: 10 epochs of 5 M pairs")
    optimizer: str = setting("sgd", choices=OPTIMIZERS, about="sgd (momentum 0.9) or adamw (2020)")
    lr: float = setting(20.0, lo=1e-12, about="peak learning rate (thesis SGD: 20; 1-cycle: 3)")
    schedule: str = setting("linear", choices=SCHEDULES, about="linear to 0, onecycle, constant")
    warmup: float = setting(0.25, lo=0.0, hi=0.99, about="onecycle: share of steps warming up")
    weight_decay: float = setting(
        1e-4, lo=0.0, about="SGD: 1e-4 (HardNet); adamw: 0.01 (decoupled)"
    )
    momentum: float = setting(0.9, lo=0.0, hi=1.0, about="SGD momentum")
    dropout: float = setting(0.3, lo=0.0, hi=1.0, about="before the final 8x8 convolution")
    seed: int = setting(0, lo=0, about="sampling, augmentation, dropout and initialisation")
    device: str = dialect.setting(
        "auto", about="auto (CUDA when present, else CPU), cpu, cuda, cuda:1"
    )
    threads: int = setting(0, lo=0, hi=1024, about="CPU threads for torch (0: all cores)")
    precision: str = setting(
        "fp32",
        choices=PRECISIONS,
        about=(
            "fp32, bf16 autocast, or auto bf16: bf16 convolutions, fp32 "
            "loss and weights; auto: bf16 where the device computes it "
            "natively (CPUs with AMX / AVX512-BF16, CUDA with bf16), else "
            "fp32"
        ),
    )
    log_every: int = setting(10, lo=1, about="steps between metrics.jsonl lines")
    eval_max_sets: int = setting(0, lo=0, about="per test view, evaluate the first N sets (0: all)")
    eval_batch: int = setting(1024, lo=1, about="patches per forward pass during evaluation")
    sift_baseline: bool = dialect.setting(
        True, about="evaluate OpenCV SIFT on the same test patches"
    )
    matching: tuple[str, ...] = dialect.setting(
        (),
        about="after training, image matching on these sources (`real`, a synthetic archive, "
        "HPatches sequences) for the model, SIFT and RootSIFT (docs/matching.md)",
    )
    magnification: float = setting(
        MAGNIFICATION, lo=0.5, hi=64.0, about="matching: patch side per keypoint size"
    )
    max_nonfinite: int = setting(5, lo=0, about="consecutive NaN/inf losses skipped, then fail")

    def __post_init__(self):
        dim = ARCHITECTURES[self.model].dim if self.model in ARCHITECTURES else 0
        if self.pca_dim > dim > 0:
            raise ValueError(f"pca_dim {self.pca_dim} is more than {self.model}'s {dim} outputs")
        if self.loss == "triplet" and self.positives != 2:
            raise ValueError(
                f"loss=triplet takes 2 positives, got {self.positives}: use "
                "loss=generalised (or auto)"
            )

    def loss_kind(self) -> str:
        """The loss a batch gets: "triplet" or "generalised"."""
        if self.loss == "auto":
            return "triplet" if self.positives == 2 else "generalised"
        return self.loss

    def steps_per_epoch(self) -> int:
        return max(1, self.pairs_per_epoch // self.batch_size)

    def total_steps(self) -> int:
        return self.steps_per_epoch() * self.epochs

    def to_dict(self) -> dict:
        return dialect.to_dict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict) -> TrainConfig:
        """Build from a (partial) dict, checked by type and range (`pipeline.config`)."""
        return dialect.from_dict(cls, data)

    @classmethod
    def load(cls, path: str, overrides: typing.Sequence[str] = ()) -> TrainConfig:
        """A preset by name (see `presets()`) or a JSON config file, then `key=value`
        overrides (typed by the setting: JSON for lists, bare text for names)."""
        return dialect.load(cls, path, presets(), overrides)


PRESETS = os.path.join(os.path.dirname(__file__), "presets")


def presets() -> dict[str, str]:
    """Named configs shipped with the trainer (name -> file): demo-cpu, thesis-sgd,
    hardnet8-univ, hardnet8-pt; each explains itself in its "_about" entry."""
    return dialect.presets_in(PRESETS)


def default_config_text() -> str:
    """The defaults as a JSON file a user can edit (`python -m trainer config`)."""
    return TrainConfig(
        datasets=(DatasetSpec("export/train_patches.pt"),), test=("export/test_patches.pt",)
    ).to_json()
