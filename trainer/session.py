"""One training session's moving parts — data on the device, samplers, model, optimiser,
loss — and the single training step that `train`, the LR range test, the dataset reduction
and the benchmark all share."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np
import torch

from pipeline.config import ConfigError
from trainer.augment import fewer_channels, prepare, to_channels
from trainer.config import TrainConfig
from trainer.data import PatchData, load_dataset
from trainer.losses import generalised, hardest_triplet
from trainer.models import build_model
from trainer.samplers import Mixture, make_sampler


def resolve_device(name: str = "auto", threads: int = 0) -> torch.device:
    """CUDA when present (auto), else CPU with one torch thread per core (or `threads`)."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    device = torch.device(name)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device {name} requested but CUDA is not available")
    if device.type == "cpu":
        torch.set_num_threads(threads or os.cpu_count() or 1)
    return device


def native_bf16(device: torch.device) -> bool:
    """Whether `device` runs bfloat16 convolutions in hardware (CUDA with bf16; a CPU with
    AMX or AVX512-BF16), where mixed precision is a speed-up rather than an emulation."""
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    try:  # private probes; a torch without them is treated as "no"
        return bool(torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported())
    except AttributeError:
        return False


def resolve_precision(name: str, device: torch.device) -> torch.dtype | None:
    """The autocast dtype of a `precision` setting on `device` (None: plain fp32)."""
    if name == "auto":
        name = "bf16" if native_bf16(device) else "fp32"
    return torch.bfloat16 if name == "bf16" else None


def lr_at(cfg: TrainConfig, step: int, total: int) -> float:
    """Learning rate of `step` (0-based) of `total`: linear decay to 0 (the thesis' SGD),
    1-cycle (linear warm-up over `warmup`, then cosine decay to 0) or constant."""
    if cfg.schedule == "constant":
        return cfg.lr
    if cfg.schedule == "linear":
        return cfg.lr * (1 - step / total)
    warm = int(cfg.warmup * total)
    if step < warm:
        return cfg.lr * (step + 1) / warm
    return cfg.lr * 0.5 * (1 + math.cos(math.pi * (step - warm) / max(1, total - warm)))


@dataclass
class Batch:
    x: torch.Tensor  # (B, n, C, S, S) network input (C, S: the model's channels and side)
    parts: list[tuple[int, np.ndarray]]  # (dataset index, set indices) in order


class Session:
    def __init__(self, cfg: TrainConfig, device: torch.device | None = None):
        self.cfg = cfg
        self.device = device or resolve_device(cfg.device, cfg.threads)
        if not cfg.datasets:
            raise ConfigError("no training datasets in the config (datasets: [...])")
        self.datas: list[PatchData] = [
            load_dataset(d.path, d.kind, self.device, d.images, d.views) for d in cfg.datasets
        ]
        self.mixture = Mixture(
            self.datas,
            cfg.sampler,
            cfg.combine,
            cfg.batch_size,
            cfg.positives,
            cfg.views_per_batch,
            [d.frequency for d in cfg.datasets],
            cfg.steps_per_epoch(),
        )
        if cfg.pca_dataset >= len(self.datas):
            raise ConfigError(
                f"pca_dataset {cfg.pca_dataset}: there are {len(self.datas)} datasets "
                "(counted from 0)"
            )
        self._plain = None  # (dataset, sampler) of `plain_batch`
        torch.manual_seed(cfg.seed)
        self.model = build_model(cfg.model, 0, cfg.dropout).to(self.device)
        self.amp = resolve_precision(cfg.precision, self.device)
        params = self.model.parameters()
        if cfg.optimizer == "sgd":
            self.opt = torch.optim.SGD(
                params,
                lr=cfg.lr,
                momentum=cfg.momentum,
                dampening=cfg.momentum,
                weight_decay=cfg.weight_decay,
            )
        else:
            self.opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)

    def rng(self, epoch: int) -> np.random.Generator:
        """The sampling generator of an epoch: the same seed and epoch give the same batches."""
        return np.random.default_rng([self.cfg.seed, epoch])

    def generator(self, step: int) -> torch.Generator:
        """Augmentation draws of a step (and dropout, via the global seed)."""
        torch.manual_seed(self.cfg.seed * 1_000_003 + step)
        return torch.Generator(device=self.device).manual_seed(self.cfg.seed * 7_919 + step)

    def batch(
        self, rng: np.random.Generator, step: int, step_in_epoch: int, augment: bool | None = None
    ) -> Batch:
        """Sample, gather on the device and augment one batch (`augment` None: as training
        does, de-registration included; False: the plain patches, for fitting the PCA)."""
        gen = self.generator(step)
        aug = self.cfg.augment if augment is None else augment
        xs, parts = [], []
        for i, sets, cols in self.mixture.next(rng, step_in_epoch):
            data = self.datas[i]
            x = prepare(
                fewer_channels(data.gather(sets, cols), self.model.in_channels),
                data.kind,
                aug,
                gen,
                self.cfg.augment_strength,
                self.cfg.photometric,
                self.model.input_size,
                self.cfg.deregister if augment is None else 0.0,
            )
            xs.append(to_channels(x, self.model.in_channels))  # RGB and grey sets mix
            parts.append((i, sets))
        return Batch(torch.cat(xs), parts)

    def plain_batch(self, rng: np.random.Generator, dataset: int) -> torch.Tensor:
        """An unaugmented batch (B, n, C, S, S) of one dataset alone, drawn by the configured
        sampler (at most as many sets as the dataset has)."""
        cfg, data = self.cfg, self.datas[dataset]
        if self._plain is None or self._plain[0] != dataset:
            size = min(cfg.batch_size, len(data.usable(cfg.positives)))
            sampler = make_sampler(cfg.sampler, data, size, cfg.positives, cfg.views_per_batch)
            sampler.start_epoch(rng)
            self._plain = (dataset, sampler)
        sets, cols = self._plain[1].next(rng)
        patches = fewer_channels(data.gather(sets, cols), self.model.in_channels)
        x = prepare(patches, data.kind, False, side=self.model.input_size)
        return to_channels(x, self.model.in_channels)

    def loss(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(loss, edge per set) of a (B, n, C, S, S) batch."""
        B, n = x.shape[:2]
        with torch.autocast(
            self.device.type, dtype=self.amp or torch.bfloat16, enabled=self.amp is not None
        ):
            desc = self.model(x.flatten(0, 1))
        desc = desc.float().reshape(B, n, -1)  # distances and the loss in fp32
        if self.cfg.loss_kind() == "triplet":
            return hardest_triplet(
                desc[:, 0], desc[:, 1], self.cfg.loss_margin, self.cfg.anchor_swap
            )
        return generalised(desc, self.cfg.loss_margin)

    def step(self, x: torch.Tensor, lr: float) -> tuple[float, torch.Tensor | None]:
        """One optimiser step at `lr`; (loss, edges), edges None when the loss is not finite
        (the step is then skipped: no update)."""
        self.model.train()
        for g in self.opt.param_groups:
            g["lr"] = lr
        loss, edge = self.loss(x)
        value = float(loss.detach())
        if not math.isfinite(value):
            self.opt.zero_grad(set_to_none=True)
            return value, None
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        return value, edge
