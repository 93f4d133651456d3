"""Training-step throughput against its own floor, in one run.

For HardNet and HardNet8 prints samples/s (patches/s: two per pair) of
  - the whole training step: sampling + gather on the device + batched augmentation +
    forward + backward + optimiser step, as `trainer.train` runs it;
  - forward + backward alone on one prepared batch (the peer: what the model costs);
and their ratio (target on CPU: whole step within 1.15x of forward + backward), in fp32 and
in bf16 mixed precision (`precision: bf16`; native on CPUs with AMX / AVX512-BF16, emulated
and slow elsewhere — the header says which); `--layouts channels_last,contiguous` adds the
default memory layout, to see what the channels-last layout of training buys.

Usage: python -m bench.training [TRAIN_PATCHES] [--batch 256] [--steps 10] [--device auto]
           [--precision fp32,bf16] [--layouts channels_last,contiguous] [--models HardNet]
           [--quick]
(default demo/export/train_patches.pt, after `make demo`; --quick: a small generated patch
file, HardNet fp32, batch 32, 2 steps, 1 round).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np
import torch

from bench.core import Figure, bench_main
from pipeline.patchsets.file import save_patches
from trainer.config import DatasetSpec, TrainConfig
from trainer.session import Session, lr_at, native_bf16, resolve_device

NAME = "training"
DEFAULT = "demo/export/train_patches.pt"


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def small_patch_file(
    path: str, n_views: int = 4, sets_per_view: int = 24, n_imgs: int = 4, seed: int = 0
) -> str:
    """Write a small AMOS Patches file: textured 96x96 sets whose images differ in
    brightness, contrast and noise, enough sets for batches of 32 pairs."""
    rng = np.random.default_rng(seed)
    n = n_views * sets_per_view
    base = rng.uniform(0, 255, (n, 1, 1, 96, 96))
    gain = rng.uniform(0.6, 1.4, (1, n_imgs, 1, 1, 1))
    ps = np.clip(base * gain + rng.normal(0, 5, (n, n_imgs, 1, 96, 96)), 0, 255).astype(np.uint8)
    lafs = np.zeros((n, 2, 3), np.float32)
    lafs[:, 0, 0] = lafs[:, 1, 1] = 30
    lafs[:, 0, 2] = np.tile(np.arange(sets_per_view) * 40.0, n_views)
    lafs[:, 1, 2] = 50
    save_patches(
        path,
        ps,
        lafs,
        np.repeat(np.arange(n_views), sets_per_view),
        [f"v{i}" for i in range(n_views)],
        np.ones((n, n_imgs), bool),
    )
    return path


def measure(
    path: str,
    model: str,
    batch: int,
    steps: int,
    device: str,
    precision: str = "fp32",
    layout: str = "channels_last",
    rounds: int = 4,
) -> tuple[float, float]:
    """(whole-step patches/s, forward+backward patches/s), each the best of `rounds`
    interleaved passes of `steps` steps (a shared 2-core machine is noisy)."""
    cfg = TrainConfig(
        datasets=(DatasetSpec(path),),
        model=model,
        batch_size=batch,
        pairs_per_epoch=batch * (rounds * steps + 2),
        epochs=1,
        lr=1.0,
        device=device,
        precision=precision,
    )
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
        for run in list(best) if r % 2 == 0 else list(best)[::-1]:
            best[run] = max(best[run], run())
    return best[whole_pass], best[peer_pass]


def run(
    quick: bool = False,
    path: str | None = None,
    batch: int | None = None,
    steps: int | None = None,
    device: str = "auto",
    precision: str | None = None,
    layouts: str = "channels_last",
    models: str | None = None,
) -> list[Figure]:
    """Measure on the patch file `path` (default the demo export; with `quick` and no path, a
    small generated one) for every layout, precision and model (comma-separated); prints the
    lines and returns the figures."""
    batch = batch or (32 if quick else 256)
    steps = steps or (2 if quick else 10)
    precision = precision or ("fp32" if quick else "fp32,bf16")
    models = models or ("HardNet" if quick else "HardNet,HardNet8")
    rounds = 1 if quick else 4
    with tempfile.TemporaryDirectory() as tmp:
        if path is None and quick:
            path = small_patch_file(os.path.join(tmp, "train_patches.pt"))
        path = path or DEFAULT
        if not os.path.exists(path):
            raise SystemExit(
                f"{path} not found: run `make demo` first (or pass a patch file, or --quick)"
            )
        dev = resolve_device(device)
        print(
            f"{path}, batch {batch} pairs ({2 * batch} patches), {steps} steps, "
            f"device {dev}, torch threads {torch.get_num_threads()}, native bf16: "
            f"{native_bf16(dev)}"
        )
        figs = []
        for layout in layouts.split(","):
            for prec in precision.split(","):
                for model in models.split(","):
                    whole, fb = measure(path, model, batch, steps, device, prec, layout, rounds)
                    print(
                        f"{model:9s} {prec:4s} {layout:13s} whole step {whole:6.0f} "
                        f"patches/s   forward+backward alone {fb:6.0f} patches/s   ratio "
                        f"{fb / whole:.3f}x (target <= 1.15)"
                    )
                    what = f"{model} {prec} {layout}"
                    figs += [
                        Figure(
                            NAME,
                            f"{what} whole step",
                            whole,
                            "patches/s",
                            f"forward+backward alone {fb:.0f} patches/s",
                            fb / whole,
                            "ratio <= 1.15",
                        ),
                        Figure(
                            NAME,
                            f"{what} forward+backward alone",
                            fb,
                            "patches/s",
                            f"batch {batch} pairs, {dev}",
                        ),
                    ]
    return figs


def main(argv: list[str] | None = None) -> None:
    """`python -m bench.training [TRAIN_PATCHES] [options] [--quick] [--json OUT]`."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "path",
        nargs="?",
        default=None,
        metavar="TRAIN_PATCHES",
        help=f"AMOS Patches file (default {DEFAULT})",
    )
    p.add_argument("--batch", type=int, default=None, help="pairs per batch (default 256)")
    p.add_argument("--steps", type=int, default=None, help="steps per pass (default 10)")
    p.add_argument("--device", default="auto")
    p.add_argument(
        "--precision", default=None, help="comma-separated: fp32, bf16 (default fp32,bf16)"
    )
    p.add_argument(
        "--layouts",
        default="channels_last",
        help="comma-separated: channels_last (what training uses), contiguous",
    )
    p.add_argument("--models", default=None, help="comma-separated (default HardNet,HardNet8)")
    bench_main(
        NAME, run, p, ("path", "batch", "steps", "device", "precision", "layouts", "models"), argv
    )


if __name__ == "__main__":
    main()
