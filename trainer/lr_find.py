"""The LR range test (Smith) used to pick the 1-cycle peak: train with the learning rate
growing exponentially from `lr_min` to `lr_max`, record the smoothed loss, stop when it
explodes, and suggest the rate of steepest descent (the thesis' final models: lr 3)."""

from __future__ import annotations

import dataclasses
import json
import math
import os

import numpy as np

from trainer.config import TrainConfig
from trainer.session import Session


def lr_range_test(
    cfg: TrainConfig,
    out: str | None = None,
    steps: int = 100,
    lr_min: float = 1e-3,
    lr_max: float = 100.0,
    smooth: float = 0.9,
) -> dict:
    """Run the test; returns (and writes to `out`/lr_find.json) {lrs, losses, suggested}."""
    session = Session(dataclasses.replace(cfg, pairs_per_epoch=steps * cfg.batch_size, epochs=1))
    rng = session.rng(0)
    session.mixture.start_epoch(rng)
    lrs, losses = [], []
    avg, best = 0.0, math.inf
    for k in range(steps):
        lr = lr_min * (lr_max / lr_min) ** (k / max(1, steps - 1))
        loss, _ = session.step(session.batch(rng, k, k).x, lr)
        if not math.isfinite(loss):
            break
        avg = smooth * avg + (1 - smooth) * loss
        debiased = avg / (1 - smooth ** (k + 1))  # bias-corrected running mean
        lrs.append(lr)
        losses.append(debiased)
        best = min(best, debiased)
        if debiased > 4 * best and k > 10:
            break
    result = {"lrs": lrs, "losses": losses, "suggested": suggest(lrs, losses)}
    if out:
        os.makedirs(out, exist_ok=True)
        with open(os.path.join(out, "lr_find.json"), "w") as f:
            json.dump(result, f, indent=2)
    return result


def suggest(lrs: list[float], losses: list[float]) -> float | None:
    """The learning rate where the smoothed loss falls fastest (per log-lr), ignoring the
    noisy first and exploding last tenth of the curve."""
    if len(lrs) < 10:
        return None
    lo, hi = len(lrs) // 10, len(lrs) - len(lrs) // 10
    slope = np.gradient(np.array(losses), np.log(np.array(lrs)))
    return float(lrs[lo + int(np.argmin(slope[lo:hi]))])
