"""The thesis' variants trained on the demo export at CPU size, two seeds each, beside the
thesis' own figures for the same rows (docs/variants.md is written from its output).

A study, not a speed benchmark: `make bench` does not run it (about 4-5 minutes per run of
two epochs on 2 cores). Every run is the `demo-cpu` recipe with the row's model (and data)
and `--epochs` epochs of `--pairs` pairs, scored on the whole test file of its own modality
(AMOS Patches test mAP, all 90 ordered pairs of the first 10 images per test view); SIFT on
the same grey test file is the floor. A row's spread is the difference between its two
seeds: a margin between rows smaller than their spreads says nothing.

Usage: python -m bench.variants [--rows modality] [--seeds 0,1] [--epochs 2] [--pairs 16384]
           [--finished-only]
           [--grey demo/export] [--rgb EXPORT_RGB] [--runs DIR] [--json OUT]
EXPORT_RGB is `amos-curator export --preset demo --set modality=rgb`'s folder (the grey
export's sets in colour).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import time
from dataclasses import dataclass

import numpy as np

from trainer.config import TrainConfig, presets


@dataclass(frozen=True)
class Variant:
    """One row: a model (and the data modality it reads) and the thesis' figure for it."""

    name: str
    model: str
    data: str  # "grey" or "rgb"
    thesis_amos: float | None  # AMOS Patches test mAP in %, the thesis' table
    table: str  # the thesis table the row comes from


def _h8(name: str, model: str, thesis: float | None, table: str) -> Variant:
    return Variant(name, model, "grey", thesis, table)


# The thesis' tables give HardNet8 itself different figures (49.09, 42.42, 43.77): each
# table was trained on its own data and schedule; compare within a table only.
ROWS = {
    "modality": (
        _h8("grey, HardNet8", "HardNet8", 49.09, "modality"),
        Variant("RGB, HardNet8, 3 input channels", "HardNet8-rgb", "rgb", 47.56, "modality"),
        Variant(
            "RGB, HardNet8, learned colour conversion",
            "HardNet8-rgb-learned",
            "rgb",
            49.31,
            "modality",
        ),
    ),
    "isize": (
        _h8("HardNet8, input 32", "HardNet8", 42.42, "isize"),
        _h8("HardNet8, input 48", "HardNet8-in48", 43.12, "isize"),
        _h8("HardNet8, input 64", "HardNet8-in64", 43.98, "isize"),
    ),
    "finalpool": (
        _h8("Conv 8x8x256 (HardNet8)", "HardNet8", 43.77, "finalpool"),
        _h8("Conv 4x4x16/4", "HardNet8-local4", 44.50, "finalpool"),
        _h8("Conv 3x3x16/2, p=1", "HardNet8-local3", 44.78, "finalpool"),
        # the non-learned pools before the larger receptive fields: the cheaper runs first
        _h8("MaxPool 8x8", "HardNet8-maxpool", 38.58, "finalpool"),
        _h8("AvgPool 8x8 (thesis: fails to learn)", "HardNet8-avgpool", None, "finalpool"),
        _h8("(Conv 3x3/2, p=1)^1 -> Conv 4x4", "HardNet8-rf1", 42.00, "finalpool"),
        _h8("(Conv 3x3/2, p=1)^2 -> Conv 2x2", "HardNet8-rf2", 39.14, "finalpool"),
        _h8(
            "(Conv 3x3/1, p=0)^3 -> Conv 2x2 (thesis: fails to learn)",
            "HardNet8-rf3",
            None,
            "finalpool",
        ),
    ),
}


def _files(export: str) -> tuple[str, str]:
    """(train, test) patch sets of an export folder: the .pt files, or the folders the
    export writes instead when a split is over its memory budget."""
    out = []
    for split in ("train", "test"):
        pt = os.path.join(export, f"{split}_patches.pt")
        out.append(pt if os.path.exists(pt) else os.path.join(export, f"{split}_patches"))
    return out[0], out[1]


def data_key(path: str) -> str:
    """8 hex digits naming a training file as it is now (its path and modification time): a
    run is reused only on the data it was trained on."""
    st = os.stat(path)
    return hashlib.sha1(f"{os.path.abspath(path)}:{st.st_mtime_ns}".encode()).hexdigest()[:8]


def same_sets(grey: str, rgb: str) -> None:
    """Refuse an RGB export whose sets are not the grey export's (points, views, mask)."""
    from pipeline.patchsets.file import load_patches

    for g, c in zip(_files(grey), _files(rgb)):
        a, b = load_patches(g), load_patches(c)
        for k in ("LAFs", "cam_idxs", "patches_mask"):
            if not np.array_equal(a[k].numpy(), b[k].numpy()):
                raise SystemExit(f"{c} does not hold the sets of {g} ({k} differ): re-export")


def run_row(
    v: Variant, seed: int, export: str, runs: str, epochs: int, pairs: int, train_new: bool = True
) -> dict | None:
    """Train one row with one seed (reusing a finished run of the same settings) and score
    it on the whole test file; None when the run is not there and `train_new` is False."""
    from trainer.cli import load_run_model
    from trainer.evaluate import amos_test, model_describer
    from trainer.train import train

    train_file, test_file = _files(export)
    with open(presets()["demo-cpu"]) as f:
        preset = json.load(f)
    preset.pop("_about", None)
    preset.update(
        datasets=[train_file],
        test=[test_file],
        model=v.model,
        seed=seed,
        epochs=epochs,
        pairs_per_epoch=pairs,
        matching=[],
    )
    cfg = TrainConfig.from_dict(preset)
    out = os.path.join(runs, f"{v.model}-s{seed}-e{epochs}x{pairs}-{data_key(train_file)}")
    started = time.time()
    done = os.path.exists(os.path.join(out, "model.pt"))
    if not done and not train_new:
        return None
    if not done:  # an interrupted run of the same settings continues from its checkpoint
        status = train(cfg, out, resume=os.path.exists(os.path.join(out, "config.json")))
        if status["state"] != "done":
            raise RuntimeError(f"{out}: {status}")
    seconds = time.time() - started
    # the score is kept beside the run, for the test file as it is now: a reused run is
    # not evaluated again (about 40 s each)
    cache, key = os.path.join(out, "variants_score.json"), data_key(test_file)
    try:
        with open(cache) as f:
            kept = json.load(f)
        amos = kept["amos_map"] if kept.get("test_key") == key else None
    except (OSError, ValueError, KeyError):
        amos = None
    if amos is None:
        amos = amos_test(test_file, model_describer(load_run_model(out)))
        with open(cache, "w") as f:
            json.dump({"test": test_file, "test_key": key, "amos_map": amos}, f)
    return {"seed": seed, "amos_map": amos, "train_s": None if done else seconds, "run": out}


def _sift(test_file: str) -> float:
    from trainer.evaluate import amos_test, sift_describe

    return amos_test(test_file, sift_describe)


def markdown(rows: list[dict], sift: float, epochs: int, pairs: int) -> str:
    """The results table, AMOS test mAP in %."""
    lines = [
        "| thesis table | variant | thesis | seed 0 | seed 1 | mean | spread |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        vals = [100 * s["amos_map"] for s in r["seeds"]]
        cells = [f"{x:.2f}" for x in vals] + ["-"] * (2 - len(vals))
        thesis = "-" if r["thesis_amos"] is None else f"{r['thesis_amos']:.2f}"
        spread = f"{max(vals) - min(vals):.2f}" if len(vals) > 1 else "-"
        row = [r["table"], r["name"], thesis, *cells, f"{np.mean(vals):.2f}", spread]
        lines.append("| " + " | ".join(row) + " |")
    lines.append(f"| | SIFT (the grey test file) | - | {100 * sift:.2f} | | | |")
    lines.append("")
    lines.append(f"{epochs} epochs x {pairs} pairs per run (`demo-cpu` otherwise).")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--rows", default="modality", help=f"comma-separated tables: {', '.join(ROWS)}")
    p.add_argument("--seeds", default="0,1")
    p.add_argument("--epochs", type=int, default=2)
    p.add_argument("--pairs", type=int, default=16384)
    p.add_argument("--grey", default="demo/export", help="the grey export folder")
    p.add_argument("--rgb", default="", help="the same export with modality=rgb")
    p.add_argument("--runs", default="demo/runs/variants", help="where the runs go (reused)")
    p.add_argument("--json", help="write the results here too")
    p.add_argument(
        "--finished-only",
        action="store_true",
        help="train nothing: the table of the runs already there",
    )
    a = p.parse_args(argv)
    seeds = [int(s) for s in a.seeds.split(",")]
    variants = [v for name in a.rows.split(",") for v in ROWS[name.strip()]]
    if any(v.data == "rgb" for v in variants) and not a.rgb:
        p.error("RGB rows need --rgb (an export with --set modality=rgb)")
    if a.rgb:
        same_sets(a.grey, a.rgb)
    rows = []
    for v in variants:
        export = a.rgb if v.data == "rgb" else a.grey
        seeds_out = []
        for seed in seeds:
            r = run_row(v, seed, export, a.runs, a.epochs, a.pairs, not a.finished_only)
            if r is None:
                continue
            print(f"{v.name}, seed {seed}: AMOS test mAP {100 * r['amos_map']:.2f}", flush=True)
            seeds_out.append(r)
        if seeds_out:
            rows.append({**v.__dict__, "seeds": seeds_out})
    sift = _sift(_files(a.grey)[1])
    print()
    print(markdown(rows, sift, a.epochs, a.pairs))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(
                {
                    "rows": rows,
                    "sift_amos_map": sift,
                    "epochs": a.epochs,
                    "pairs_per_epoch": a.pairs,
                    "machine": f"{platform.machine()}, {os.cpu_count()} cores",
                    "date": time.strftime("%Y-%m-%d"),
                },
                f,
                indent=1,
            )


if __name__ == "__main__":
    main()
