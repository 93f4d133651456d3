"""`python -m trainer {train,evaluate,lr-find,reduce,config}`: the trainer on its own, on
any machine with torch (a GPU box included); it reads exported files and writes a run
directory, never the curator's store."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import torch

from pipeline.config import ConfigError
from pipeline.patchfile import PatchFileError
from trainer.config import TrainConfig, default_config_text
from trainer.rundir import RunDir


def load_run_model(path: str) -> torch.nn.Module:
    """A model from a run directory (config.json + model.pt) or a TorchScript file."""
    from trainer.models import build_model

    if os.path.isdir(path):
        with open(RunDir(path, create=False).file(RunDir.CONFIG)) as f:
            cfg = TrainConfig.from_dict(json.load(f))
        state = torch.load(
            RunDir(path, create=False).file(RunDir.MODEL), weights_only=True, map_location="cpu"
        )
        pca = state["components"].shape[1] if "components" in state else 0
        model = build_model(cfg.model, pca)
        model.load_state_dict(state)
        return model.eval()
    if not os.path.exists(path):
        raise FileNotFoundError(f"no model at {path}")
    return torch.jit.load(path, map_location="cpu").eval()


def load_untrained(run: str) -> dict[str, torch.nn.Module]:
    """The run's two untrained baselines ({"untrained_fresh", "untrained_calibrated"}) from
    its untrained.pt (written at step 0 by runs since the file exists)."""
    from trainer.models import build_model

    rd = RunDir(run, create=False)
    if not os.path.isdir(run) or not os.path.exists(rd.file(RunDir.UNTRAINED)):
        raise FileNotFoundError(
            f"{run}: no {RunDir.UNTRAINED} (--untrained needs a run "
            f"directory trained by this version)"
        )
    with open(rd.file(RunDir.CONFIG)) as f:
        cfg = TrainConfig.from_dict(json.load(f))
    states = torch.load(rd.file(RunDir.UNTRAINED), weights_only=True, map_location="cpu")
    out = {}
    for name in ("fresh", "calibrated"):
        model = build_model(cfg.model, 0)
        model.load_state_dict(states[name])
        out[f"untrained_{name}"] = model.eval()
    return out


def _train(args) -> int:
    from trainer.train import train

    if args.resume:
        cfg = None
    else:
        cfg = TrainConfig.load(args.config, args.set)
    out = args.out or os.path.join("runs", time.strftime("%Y%m%d-%H%M%S"))
    status = train(cfg, out, resume=args.resume)
    print(f"{status['state']}: {out}")
    return 0 if status["state"] in ("done", "cancelled") else 1


def _evaluate(args) -> int:
    from trainer.evaluate import (
        evaluate_all,
        format_table,
        model_describer,
        pixels_describe,
        sift_describe,
    )

    if args.untrained and not args.model:
        print("--untrained needs --model RUN", file=sys.stderr)
        return 2
    describers = {}  # the order of the table: baselines first, the model last
    if not args.no_sift:
        describers["SIFT"] = sift_describe
    if args.pixels:
        describers["pixels"] = pixels_describe
    if args.untrained:
        describers.update({k: model_describer(m) for k, m in load_untrained(args.model).items()})
    if args.model:
        describers[os.path.basename(os.path.normpath(args.model))] = model_describer(
            load_run_model(args.model)
        )
    rows = {
        k: evaluate_all(d, args.amos, args.hpatches, args.brown, args.max_sets)
        for k, d in describers.items()
    }
    if not any(rows.values()) and not args.real:
        print("nothing to evaluate: give --amos, --hpatches, --brown or --real", file=sys.stderr)
        return 2
    if any(rows.values()):
        print(format_table(rows))
    if args.real:
        from trainer.real import format_real, real_check

        real, counts = real_check(describers, args.real)
        print(format_real(real, counts))
        for k, res in real.items():
            rows[k].update({f"real/{name}": v for name, v in res.items()})
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)
    return 0


def _lr_find(args) -> int:
    from trainer.lr_find import lr_range_test

    res = lr_range_test(
        TrainConfig.load(args.config, args.set), args.out, args.steps, args.lr_min, args.lr_max
    )
    for lr, loss in list(zip(res["lrs"], res["losses"]))[:: max(1, len(res["lrs"]) // 20)]:
        print(f"lr {lr:10.4f}  loss {loss:.4f}")
    print(f"suggested peak lr: {res['suggested']}")
    return 0


def _reduce(args) -> int:
    from trainer.reduce import choose_sets, set_edges, write_reduced

    with open(RunDir(args.run, create=False).file(RunDir.CONFIG)) as f:
        cfg = TrainConfig.from_dict(json.load(f))
    state = torch.load(
        RunDir(args.run, create=False).file(RunDir.MODEL), weights_only=True, map_location="cpu"
    )
    mean, count = set_edges(cfg, state, args.data, args.batches)
    from pipeline.patchfile import load_patches

    per_set = load_patches(args.data)["patches_mask"].sum(1).numpy()
    kept = choose_sets(mean, count, per_set, args.order, args.patches)
    info = write_reduced(args.data, kept, args.out)
    print(
        f"kept {info['sets']} of {info['of_sets']} sets ({info['patches']} patches, "
        f"order {args.order}) -> {args.out}"
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m trainer", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train", help="train a descriptor into a run directory")
    t.add_argument("--config", help="JSON config (python -m trainer config prints one)")
    t.add_argument("--out", help="run directory (default runs/<time>)")
    t.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a setting (JSON value), e.g. --set batch_size=256",
    )
    t.add_argument("--resume", action="store_true", help="continue the run in --out")
    e = sub.add_parser("evaluate", help="evaluate a model and the SIFT baseline")
    e.add_argument("--model", help="run directory or TorchScript file")
    e.add_argument("--amos", action="append", default=[], help="AMOS Patches test file")
    e.add_argument("--hpatches", help="HPatches release folder")
    e.add_argument("--brown", action="append", default=[], help="Brown-format pairs file")
    e.add_argument("--max-sets", type=int, default=0, help="first N sets per test view")
    e.add_argument("--no-sift", action="store_true", help="skip the SIFT baseline")
    e.add_argument(
        "--pixels",
        action="store_true",
        help="add normalised raw pixels (32 x 32) as a second baseline",
    )
    e.add_argument(
        "--untrained",
        action="store_true",
        help="add the run's untrained network, fresh and BN-calibrated",
    )
    e.add_argument(
        "--real",
        metavar="PAIRS_FILE",
        help="a real-photograph pairs file (`amos-curator real-pairs OUT`: "
        "scikit-image's photographs relit, warped, and a real stereo pair), "
        "scored per pair and as the mean",
    )
    e.add_argument("--json", help="also write the results here")
    f = sub.add_parser("lr-find", help="LR range test for the 1-cycle peak")
    f.add_argument("--config", required=True)
    f.add_argument("--out")
    f.add_argument("--set", action="append", default=[])
    f.add_argument("--steps", type=int, default=100)
    f.add_argument("--lr-min", type=float, default=1e-3)
    f.add_argument("--lr-max", type=float, default=100.0)
    r = sub.add_parser("reduce", help="write a reduced patch file by per-set loss")
    r.add_argument("--run", required=True, help="run directory of the trained model")
    r.add_argument("--data", required=True, help="AMOS Patches file to reduce")
    r.add_argument("--out", required=True)
    r.add_argument("--order", default="medium", choices=("low", "medium", "high"))
    r.add_argument("--patches", type=int, required=True, help="patch budget X")
    r.add_argument("--batches", type=int, default=100, help="batches to average edges over")
    sub.add_parser("config", help="print a config file with every default")
    args = p.parse_args(argv)
    if args.cmd == "train" and not args.resume and not args.config:
        p.error("train needs --config (or --resume --out RUN)")
    if args.cmd == "train" and args.resume and not args.out:
        p.error("--resume needs --out RUN")
    try:
        if args.cmd == "config":
            print(default_config_text())
            return 0
        return {"train": _train, "evaluate": _evaluate, "lr-find": _lr_find, "reduce": _reduce}[
            args.cmd
        ](args)
    except (ConfigError, PatchFileError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
