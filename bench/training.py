"""Training-step throughput against its own floor, in one run.

For HardNet and HardNet8 prints samples/s (patches/s: two per pair) of
  - the whole training step: sampling + gather on the device + batched augmentation +
    forward + backward + optimiser step, as `trainer.train` runs it;
  - forward + backward alone on one prepared batch (the peer: what the model costs);
and their ratio (target on CPU: whole step within 1.15x of forward + backward).

Usage: python bench/training.py [TRAIN_PATCHES] [--batch 256] [--steps 6] [--device auto]
(default demo/export/train_patches.pt, after `make demo`).
"""
from __future__ import annotations

import argparse
import time

import torch

from trainer.config import DatasetSpec, TrainConfig
from trainer.session import Session, lr_at


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def measure(path: str, model: str, batch: int, steps: int, device: str) -> tuple[float, float]:
    """(whole-step patches/s, forward+backward patches/s)."""
    cfg = TrainConfig(datasets=(DatasetSpec(path),), model=model, batch_size=batch,
                      pairs_per_epoch=batch * (steps + 2), epochs=1, lr=1.0, device=device)
    s = Session(cfg)
    rng = s.rng(0)
    s.mixture.start_epoch(rng)
    total = cfg.total_steps()
    s.step(s.batch(rng, 0, 0).x, 0.1)  # warm-up: allocator, kernels
    _sync(s.device)
    t0 = time.perf_counter()
    for k in range(1, steps + 1):
        s.step(s.batch(rng, k, k).x, lr_at(cfg, k, total))
    _sync(s.device)
    whole = steps * batch * 2 / (time.perf_counter() - t0)
    x = s.batch(rng, steps + 1, steps + 1).x
    s.model.train()
    _sync(s.device)
    t0 = time.perf_counter()
    for _ in range(steps):
        loss, _ = s.loss(x)
        s.opt.zero_grad(set_to_none=True)
        loss.backward()
    _sync(s.device)
    fb = steps * batch * 2 / (time.perf_counter() - t0)
    return whole, fb


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("path", nargs="?", default="demo/export/train_patches.pt")
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--steps", type=int, default=6)
    p.add_argument("--device", default="auto")
    a = p.parse_args()
    print(f"{a.path}, batch {a.batch} pairs ({2 * a.batch} patches), {a.steps} steps, "
          f"device {a.device}, torch threads {torch.get_num_threads()}")
    for model in ("HardNet", "HardNet8"):
        whole, fb = measure(a.path, model, a.batch, a.steps, a.device)
        print(f"{model:9s} whole step {whole:8.0f} patches/s   forward+backward alone "
              f"{fb:8.0f} patches/s   ratio {fb / whole:.3f}x (target <= 1.15)")


if __name__ == "__main__":
    main()
