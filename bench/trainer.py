"""Training-step throughput against its own floor, in one run.

For HardNet and HardNet8 prints samples/s (patches/s: two per pair) of
  - the whole training step: sampling + gather on the device + batched augmentation +
    forward + backward + optimiser step, as `trainer.train` runs it;
  - forward + backward alone on one prepared batch (the peer: what the model costs);
and their ratio (target on CPU: whole step within 1.15x of forward + backward), in fp32 and
in bf16 mixed precision (`precision: bf16`; native on CPUs with AMX / AVX512-BF16, emulated
and slow elsewhere — the header says which); `--layouts channels_last,contiguous` adds the
default memory layout, to see what the channels-last layout of training buys.

Usage: python bench/trainer.py [TRAIN_PATCHES] [--batch 256] [--steps 10] [--device auto]
           [--precision fp32,bf16] [--layouts channels_last,contiguous] [--models HardNet]
(default demo/export/train_patches.pt, after `make demo`).
"""
from __future__ import annotations

import argparse
import os
import sys
import time

# `python bench/trainer.py` puts bench/ first on sys.path, where this file would shadow the
# `trainer` package it measures: drop that entry so `import trainer` finds the package.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _HERE]

import torch  # noqa: E402

from trainer.config import DatasetSpec, TrainConfig  # noqa: E402
from trainer.session import Session, lr_at, native_bf16, resolve_device  # noqa: E402


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def measure(path: str, model: str, batch: int, steps: int, device: str,
            precision: str = "fp32", layout: str = "channels_last",
            rounds: int = 4) -> tuple[float, float]:
    """(whole-step patches/s, forward+backward patches/s), each the best of `rounds`
    interleaved passes of `steps` steps (a shared 2-core machine is noisy)."""
    cfg = TrainConfig(datasets=(DatasetSpec(path),), model=model, batch_size=batch,
                      pairs_per_epoch=batch * (rounds * steps + 2), epochs=1, lr=1.0,
                      device=device, precision=precision)
    s = Session(cfg)
    rng = s.rng(0)
    s.mixture.start_epoch(rng)
    total = cfg.total_steps()
    s.step(s.batch(rng, 0, 0).x, 0.1)  # warm-up: allocator, kernels
    x = s.batch(rng, 1, 1).x  # the prepared batch of the forward+backward peer
    if layout == "contiguous":  # the default layout, to measure what channels-last buys
        s.model.to(memory_format=torch.contiguous_format)
    k = 1

    def whole_pass() -> float:
        nonlocal k
        t0 = time.perf_counter()
        for _ in range(steps):
            k += 1
            s.step(s.batch(rng, k, k).x, lr_at(cfg, k, total))
        _sync(s.device)
        return steps * batch * 2 / (time.perf_counter() - t0)

    def peer_pass() -> float:
        s.model.train()
        t0 = time.perf_counter()
        for _ in range(steps):
            loss, _ = s.loss(x)
            s.opt.zero_grad(set_to_none=True)
            loss.backward()
        _sync(s.device)
        return steps * batch * 2 / (time.perf_counter() - t0)

    best = {whole_pass: 0.0, peer_pass: 0.0}
    for r in range(rounds):  # alternate which goes first: neither always gets a warmer machine
        for run in (list(best) if r % 2 == 0 else list(best)[::-1]):
            best[run] = max(best[run], run())
    return best[whole_pass], best[peer_pass]


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("path", nargs="?", default="demo/export/train_patches.pt")
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--device", default="auto")
    p.add_argument("--precision", default="fp32,bf16", help="comma-separated: fp32, bf16")
    p.add_argument("--layouts", default="channels_last",
                   help="comma-separated: channels_last (what training uses), contiguous")
    p.add_argument("--models", default="HardNet,HardNet8")
    a = p.parse_args()
    device = resolve_device(a.device)
    print(f"{a.path}, batch {a.batch} pairs ({2 * a.batch} patches), {a.steps} steps, "
          f"device {device}, torch threads {torch.get_num_threads()}, native bf16: "
          f"{native_bf16(device)}")
    for layout in a.layouts.split(","):
        for precision in a.precision.split(","):
            for model in a.models.split(","):
                whole, fb = measure(a.path, model, a.batch, a.steps, a.device, precision,
                                    layout)
                print(f"{model:9s} {precision:4s} {layout:13s} whole step {whole:6.0f} "
                      f"patches/s   forward+backward alone {fb:6.0f} patches/s   ratio "
                      f"{fb / whole:.3f}x (target <= 1.15)")


if __name__ == "__main__":
    main()
