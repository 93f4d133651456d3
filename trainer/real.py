"""Scoring a real-photograph pairs file (`pipeline.real_pairs` writes it; `amos-curator
real-pairs OUT` or `make demo` makes one): per pair, HPatches matching AP of the reference
patches against the target patches, for every descriptor, and the mean."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from pipeline.patchsets.file import PatchFileError, load_patches
from trainer.metrics import matching_ap

Describe = Callable[[torch.Tensor, str], np.ndarray]


def real_check(
    describers: dict[str, Describe], path: str
) -> tuple[dict[str, dict[str, float]], dict[str, int]]:
    """({descriptor: {pair name: AP, ..., "mean": mean AP}}, {pair name: patch sets}) for
    the pairs file at `path` (views of two images: reference, target)."""
    data = load_patches(path)
    ps, cams, names = data["patch_sets"], data["cam_idxs"].numpy(), data["view_names"]
    if ps.shape[1] != 2:
        raise PatchFileError(f"{path}: a pairs file has two images per set, not {ps.shape[1]}")
    counts = {name: int((cams == k).sum()) for k, name in enumerate(names)}
    if min(counts.values(), default=0) < 2:
        raise PatchFileError(f"{path}: every pair needs at least 2 patch sets")
    out: dict[str, dict[str, float]] = {}
    for dname, describe in describers.items():
        res = {}
        for k, name in enumerate(names):
            sel = torch.from_numpy(np.nonzero(cams == k)[0])
            ref, tgt = describe(ps[sel, 0], "amos"), describe(ps[sel, 1], "amos")
            res[name] = matching_ap(ref, tgt)
        res["mean"] = float(np.mean(list(res.values())))
        out[dname] = res
    return out, counts


def format_real(results: dict[str, dict[str, float]], counts: dict[str, int]) -> str:
    """One row per pair (its patch-set count first), one column per descriptor, mAP in %."""
    names = list(results)
    width = max([10, *map(len, names)]) + 2
    rows = [(p, str(n)) for p, n in counts.items()] + [("mean", "")]
    lines = ["pair".ljust(24) + "sets".rjust(6) + "".join(n.rjust(width) for n in names)]
    for pair, n in rows:
        lines.append(
            pair.ljust(24)
            + n.rjust(6)
            + "".join(f"{100 * results[d][pair]:.2f}".rjust(width) for d in names)
        )
    return "\n".join(lines)
