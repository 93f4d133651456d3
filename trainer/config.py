"""The training configuration: one frozen dataclass whose defaults are the thesis' values
(chapters "HardNet Descriptor" and "Improving HardNet"), read from and written to JSON.

A run directory's `config.json` is `TrainConfig.to_json()` of the resolved config, so a run
can be repeated from its own directory.
"""
from __future__ import annotations

import dataclasses
import glob
import json
import os
import typing
from dataclasses import dataclass

SAMPLERS = ("views", "uniform", "pairs", "collisions")
COMBINE = ("batch", "epoch", "in_batch")
OPTIMIZERS = ("sgd", "adamw")
SCHEDULES = ("linear", "onecycle", "constant")
KINDS = ("amos", "brown")
PRECISIONS = ("fp32", "bf16", "auto")


class TrainConfigError(ValueError):
    """A setting that does not exist, has the wrong type, or cannot work with the data."""


@dataclass(frozen=True)
class DatasetSpec:
    path: str                      # an AMOS Patches file (.pt) or a Brown/PhotoTour tuple file
    kind: str = "amos"             # amos: patch sets of views; brown: 64x64 patches + labels
    frequency: float = 1.0         # share of batches (combine=batch/epoch) or of a batch (in_batch)


@dataclass(frozen=True)
class TrainConfig:
    datasets: tuple[DatasetSpec, ...] = ()  # training data; several are combined by `combine`
    test: tuple[str, ...] = ()     # AMOS Patches test files evaluated after every epoch
    model: str = "HardNet"         # HardNet, HardNet7x2, HardNet8, HardNet8x2, HardNet8-512, HardNet9
    pca_dim: int = 0               # fit PCA to this many outputs at the end (0: none; 128 for 8-512)
    sampler: str = "views"         # views (public default), uniform, pairs, collisions
    views_per_batch: int = 0       # uniform/pairs/collisions: source views per batch (0: all)
    positives: int = 2             # images per set in a batch; > 2 uses the generalised loss
    loss_margin: float = 1.0       # triplet margin M (thesis: ~0.5 is best on IMW)
    anchor_swap: bool = True       # hardest negative over both the row and the column
    combine: str = "batch"         # batch (frequencies per batch), epoch (blocks), in_batch
    augment: bool = True           # the thesis' AMOS augmentation (Brown: shared flips only)
    batch_size: int = 1024         # pairs (sets) per batch
    pairs_per_epoch: int = 5_000_000  # an "epoch" is this many generated pairs
    epochs: int = 10               # thesis experiments: 10 epochs of 5 M pairs
    optimizer: str = "sgd"         # sgd (momentum 0.9) or adamw (the public 2020 code)
    lr: float = 20.0               # peak learning rate (thesis SGD: 20; 1-cycle final models: 3)
    schedule: str = "linear"       # linear decay to 0, onecycle (warm-up + cosine), constant
    warmup: float = 0.25           # onecycle: share of the steps spent warming up
    weight_decay: float = 1e-4     # SGD: 1e-4 (HardNet); adamw: 0.01 (decoupled)
    momentum: float = 0.9          # SGD momentum
    dropout: float = 0.3           # before the final 8x8 convolution
    seed: int = 0                  # sampling, augmentation, dropout and initialisation
    device: str = "auto"           # auto (CUDA when present, else CPU), cpu, cuda, cuda:1
    threads: int = 0               # CPU threads for torch (0: all cores)
    precision: str = "fp32"        # fp32, bf16 (mixed precision: bf16 convolutions, fp32 loss
                                   # and weights) or auto (bf16 where the device computes it
                                   # natively: CPUs with AMX / AVX512-BF16, CUDA with bf16)
    log_every: int = 10            # steps between metrics.jsonl lines
    eval_max_sets: int = 0         # per test view, evaluate the first N sets only (0: all)
    eval_batch: int = 1024         # patches per forward pass during evaluation
    sift_baseline: bool = True     # evaluate OpenCV SIFT on the same test patches
    max_nonfinite: int = 5         # consecutive NaN/inf losses skipped before the run fails

    def steps_per_epoch(self) -> int:
        return max(1, self.pairs_per_epoch // self.batch_size)

    def total_steps(self) -> int:
        return self.steps_per_epoch() * self.epochs

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict) -> "TrainConfig":
        """Build from a (partial) dict; unknown keys and wrong types are errors."""
        data = {k: v for k, v in data.items() if not k.startswith("_")}  # "_about": comments
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise TrainConfigError(f"unknown training setting(s): {', '.join(unknown)}; known: "
                                   f"{', '.join(sorted(names))}")
        specs = []
        for d in data.pop("datasets", ()):
            d = {"path": d} if isinstance(d, str) else d
            bad = sorted(set(d) - {f.name for f in dataclasses.fields(DatasetSpec)})
            if bad:
                raise TrainConfigError(f"unknown dataset setting(s): {', '.join(bad)}")
            specs.append(DatasetSpec(**d))
        hints = typing.get_type_hints(cls)
        for key, value in data.items():
            kind = hints[key]
            if kind is float and isinstance(value, int) and not isinstance(value, bool):
                data[key] = float(value)
            elif typing.get_origin(kind) is tuple:
                data[key] = tuple([value] if isinstance(value, str) else value)
            elif kind in (int, str, bool) and type(value) is not kind:
                raise TrainConfigError(f"{key} must be {kind.__name__}, got {value!r}")
        cfg = cls(datasets=tuple(specs), **data)
        cfg.check()
        return cfg

    @classmethod
    def load(cls, path: str, overrides: typing.Sequence[str] = ()) -> "TrainConfig":
        """Read a JSON config file (or a preset by name, see PRESETS), then apply
        `key=value` overrides (JSON values)."""
        if not os.path.exists(path) and path in presets():
            path = presets()[path]
        try:
            with open(path) as f:
                data = json.load(f)
        except FileNotFoundError:
            raise TrainConfigError(f"no config file {path}") from None
        except json.JSONDecodeError as exc:
            raise TrainConfigError(f"{path} is not JSON: {exc}") from None
        for item in overrides:
            key, sep, text = item.partition("=")
            if not sep:
                raise TrainConfigError(f"override {item!r} is not key=value")
            try:
                data[key] = json.loads(text)
            except json.JSONDecodeError:
                data[key] = text  # bare strings: model=HardNet8
        return cls.from_dict(data)

    def check(self) -> None:
        """Refuse settings that cannot work, with the reason."""
        from trainer.models import ARCHITECTURES
        choices = {"sampler": SAMPLERS, "combine": COMBINE, "optimizer": OPTIMIZERS,
                   "schedule": SCHEDULES, "model": tuple(ARCHITECTURES),
                   "precision": PRECISIONS}
        for key, allowed in choices.items():
            if getattr(self, key) not in allowed:
                raise TrainConfigError(f"{key} must be one of {', '.join(allowed)}, got "
                                       f"{getattr(self, key)!r}")
        for d in self.datasets:
            if d.kind not in KINDS:
                raise TrainConfigError(f"dataset kind must be amos or brown, got {d.kind!r}")
            if not d.frequency > 0:
                raise TrainConfigError(f"dataset frequency must be > 0 ({d.path})")
        if self.batch_size < 2:
            raise TrainConfigError("batch_size must be at least 2 (negatives come from the batch)")
        if self.positives < 2:
            raise TrainConfigError("positives must be at least 2")
        if self.epochs < 1 or self.pairs_per_epoch < 1:
            raise TrainConfigError("epochs and pairs_per_epoch must be positive")
        if not self.lr > 0 or not 0 <= self.warmup < 1:
            raise TrainConfigError("lr must be > 0 and warmup in [0, 1)")


PRESETS = os.path.join(os.path.dirname(__file__), "presets")


def presets() -> dict[str, str]:
    """Named configs shipped with the trainer (name -> file): demo-cpu, thesis-sgd,
    final-onecycle; each explains itself in its "_about" entry."""
    return {os.path.splitext(os.path.basename(p))[0]: p
            for p in sorted(glob.glob(os.path.join(PRESETS, "*.json")))}


def default_config_text() -> str:
    """The defaults as a JSON file a user can edit (`python -m trainer config`)."""
    return TrainConfig(datasets=(DatasetSpec("export/train_patches.pt"),),
                       test=("export/test_patches.pt",)).to_json()

