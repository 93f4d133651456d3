"""`python -m trainer {train,evaluate,describe,export,lr-find,reduce,config}`: the trainer
on its own, on any machine with torch (a GPU box included); it reads exported files and
images and writes run directories and feature files, never the curator's store."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np
import torch

from pipeline.config import ConfigError
from pipeline.patchsets.file import PatchFileError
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
    if args.hpatches_tasks and not args.hpatches:
        print("--hpatches-tasks needs --hpatches RELEASE", file=sys.stderr)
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
        k: evaluate_all(
            d,
            args.amos,
            args.hpatches,
            args.brown,
            args.max_sets,
            args.hpatches_tasks,
            args.hpatches_split,
        )
        for k, d in describers.items()
    }
    if not any(rows.values()) and not args.real and not args.matching:
        print(
            "nothing to evaluate: give --amos, --hpatches, --brown, --real or --matching",
            file=sys.stderr,
        )
        return 2
    if any(rows.values()):
        print(format_table(rows))
    if args.real:
        from trainer.real import format_real, real_check

        real, counts = real_check(describers, args.real)
        print(format_real(real, counts))
        for k, res in real.items():
            rows[k].update({f"real/{name}": v for name, v in res.items()})
    out = {k: v for k, v in rows.items() if v}
    if args.matching:
        out["matching"] = _matching(args)
    if args.json:
        _write_json(args.json, out)
    return 0


def _write_json(path: str, obj) -> None:
    with open(path, "w") as f:
        json.dump(obj, f, indent=2)


def _matching_describers(args) -> dict:
    """The matching evaluation's rows: SIFT and RootSIFT (their own descriptors at the same
    keypoints), raw pixels, the untrained network, the model."""
    from trainer.describe import (
        at_keypoints,
        network_describer,
        pixels_describer,
        rootsift_features,
        sift_features,
    )

    mag = args.magnification
    out = {}
    if not args.no_sift:
        out.update({"SIFT": sift_features, "RootSIFT": rootsift_features})
    if args.pixels:
        out["pixels"] = at_keypoints(pixels_describer, mag)
    if args.untrained:
        for k, m in load_untrained(args.model).items():
            out[k] = at_keypoints(network_describer(m), mag)
    if args.model:
        name = os.path.basename(os.path.normpath(args.model))
        out[name] = at_keypoints(network_describer(load_run_model(args.model)), mag)
    return out


def _matching(args) -> dict:
    """`--matching SOURCE...`: {source: {group: {descriptor: figures}}}, printed as tables."""
    from functools import partial

    from tqdm import tqdm

    from trainer.matching import evaluate_pairs, format_matching
    from trainer.pairs import source_label, source_pairs

    describers = _matching_describers(args)
    out = {}
    for spec in args.matching:
        name = source_label(spec, out)
        _, pairs = source_pairs(spec, args.per_group)
        if not pairs:
            raise FileNotFoundError(f"{spec}: no pairs with a true homography")
        res = evaluate_pairs(
            describers,
            pairs,
            args.max_keypoints,
            args.ratio,
            progress=partial(tqdm, total=len(pairs), desc=name, unit="pair"),
        )
        print(f"== matching: {name} ({spec}), magnification {args.magnification}")
        print(format_matching(res))
        out[name] = res
    return out


def _describe(args) -> int:
    """`describe`: one .npz of keypoints and descriptors per image (trainer.describe)."""
    from tqdm import tqdm

    from pipeline.imageio import ImageError
    from trainer.describe import (
        Keypoints,
        describe_image,
        network_describer,
        read_image,
        save_features,
        takes_colour,
    )

    stems = [os.path.splitext(os.path.basename(p))[0] for p in args.images]
    twice = sorted({s for s in stems if stems.count(s) > 1})
    if twice:
        raise ValueError(f"images with the same name would share one .npz: {', '.join(twice)}")
    describe = network_describer(load_run_model(args.model), args.device)
    colour = takes_colour(describe)  # an RGB model reads the images in colour
    os.makedirs(args.out, exist_ok=True)
    failed = 0
    for path in tqdm(args.images, desc="describe", unit="image"):
        stem = os.path.splitext(os.path.basename(path))[0]
        try:
            kps = None
            if args.keypoints:
                rows = np.load(os.path.join(args.keypoints, stem + ".npy"), allow_pickle=False)
                kps = Keypoints.from_array(rows)
            feats = describe_image(
                describe,
                read_image(path, colour=colour),
                kps,
                args.magnification,
                args.max_keypoints,
            )
        except (ImageError, OSError, ValueError) as exc:
            print(f"error: {path}: {exc}", file=sys.stderr)
            failed += 1
            continue
        save_features(os.path.join(args.out, stem + ".npz"), feats)
    print(f"described {len(args.images) - failed} of {len(args.images)} images -> {args.out}")
    return 1 if failed else 0


def _export(args) -> int:
    """`export`: the run's model as TorchScript, checked against the model on random
    patches before it is written."""
    from trainer.models import export_torchscript

    diff = export_torchscript(load_run_model(args.model), args.torchscript)
    print(f"{args.torchscript}: TorchScript, max |difference| to the model {diff:.2e}")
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
    from pipeline.patchsets.file import load_patches

    per_set = load_patches(args.data)["patches_mask"].sum(1).numpy()
    kept = choose_sets(mean, count, per_set, args.order, args.patches)
    info = write_reduced(args.data, kept, args.out)
    print(
        f"kept {info['sets']} of {info['of_sets']} sets ({info['patches']} patches, "
        f"order {args.order}) -> {args.out}"
    )
    return 0


def _convert(args) -> int:
    """Between a patch file and its folder of `.npy` arrays, both ways: an AMOS Patches
    `.pt` and a patch folder (`pipeline.patchsets.folder`), a Brown tuple and a track folder
    (`pipeline.patchsets.tracks`)."""
    from pipeline.patchsets.file import is_brown_file, load_patches, to_file, to_folder
    from pipeline.patchsets.folder import is_patch_folder, verify_folder
    from pipeline.patchsets.tracks import (
        brown_to_tracks,
        is_track_folder,
        load_tracks,
        tracks_to_brown,
        verify_tracks,
    )

    if os.path.exists(args.dst):
        raise ConfigError(f"{args.dst} exists: remove it or name another")
    # a folder's every byte is checked against its checksum before it is copied
    if is_track_folder(args.src) or is_brown_file(args.src):
        if is_track_folder(args.src):
            verify_tracks(args.src)
            tracks_to_brown(args.src, args.dst)
            t = load_tracks(args.src)
        else:
            t = load_tracks(brown_to_tracks(args.src, args.dst))
        what = f"{len(t['patches'])} patches of {len(t['labels'])} tracks"
    else:
        if is_patch_folder(args.src):
            verify_folder(args.src)
            to_file(args.src, args.dst)
        else:
            to_folder(args.src, args.dst)
        what = f"{len(load_patches(args.dst)['patch_sets'])} patch sets"
    print(f"{what}: {args.src} -> {args.dst}")
    return 0


def _colmap(args) -> int:
    """A COLMAP sparse model's patches as a Brown-kind file (`pipeline.colmap`)."""
    from tqdm import tqdm

    from pipeline.colmap import cut_patches, read_model

    if os.path.exists(args.out):
        raise ConfigError(f"{args.out} exists: remove it or name another")
    model = read_model(args.model)
    with tqdm(unit="image", desc="cutting") as bar:
        info = cut_patches(
            model,
            args.images,
            args.out,
            args.side,
            args.min_track,
            lambda done, total: (setattr(bar, "total", total), bar.update(done - bar.n)),
        )
    print(
        f"{info['patches']} patches of {info['points']} points from {info['images']} images "
        f"-> {args.out}"
        + (", their image ids beside it" if args.out.endswith(".pt") else " (a track folder)")
        + f" (skipped: {info['skipped_border']} at "
        "the border, "
        f"{info['skipped_track']} of points with fewer than {args.min_track} crops)"
    )
    return 0


def _subsets(args) -> int:
    from trainer.subsets import StudyConfig, run_study

    given = [f"export={args.export}"] + [
        f"{k}={json.dumps([int(x) if k != 'rules' else x.strip() for x in v.split(',')])}"
        for k, v in (("sizes", args.sizes), ("rules", args.rules), ("seeds", args.seeds))
    ]
    study = StudyConfig.load(args.config, [*given, *args.set])
    run_study(study, args.out)
    print(f"study: {os.path.join(args.out, 'study.md')} and study.png")
    return 0


def _subsets_parser(sub) -> None:
    s = sub.add_parser(
        "subsets",
        help="which views to train on: nested subsets of an export, scored on image matching",
    )
    s.add_argument("export", help="an export folder (its manifest names the views)")
    s.add_argument("--config", required=True, help="the recipe (with `matching` sources)")
    s.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    s.add_argument("--sizes", default="4,8", help="views per subset (comma-separated)")
    s.add_argument("--rules", default="diverse,random,all", help="diverse, random, accepted, all")
    s.add_argument("--seeds", default="0,1", help="each subset is trained with each seed")
    s.add_argument("--out", required=True, help="folder of the runs, study.md and study.png")


def _describe_options(p: argparse.ArgumentParser) -> None:
    from trainer.describe import MAGNIFICATION, MAX_KEYPOINTS

    p.add_argument(
        "--magnification",
        type=float,
        default=MAGNIFICATION,
        help="patch side in image pixels per keypoint size (docs/matching.md)",
    )
    p.add_argument("--max-keypoints", type=int, default=MAX_KEYPOINTS, help="per image")


def _evaluate_parser(sub) -> None:
    e = sub.add_parser("evaluate", help="evaluate a model against SIFT (patches, matching)")
    e.add_argument("--model", help="run directory or TorchScript file")
    e.add_argument("--amos", action="append", default=[], help="AMOS Patches test file")
    e.add_argument("--hpatches", help="HPatches release folder")
    e.add_argument(
        "--hpatches-tasks",
        help="hpatches-benchmark's tasks/ folder: adds verification and retrieval (--hpatches)",
    )
    e.add_argument("--hpatches-split", default="a", help="the tasks' split (a, b, c, full …)")
    e.add_argument(
        "--brown", action="append", default=[], help="Brown-format pairs file, or track folder"
    )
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
    e.add_argument(
        "--matching",
        action="append",
        default=[],
        metavar="SOURCE",
        help="image-level matching (keypoints, descriptors, mutual NN, RANSAC homography) "
        "on `real` (scikit-image's photographs), a synthetic archive folder (its truth.json) "
        "or an hpatches-sequences-release folder",
    )
    _describe_options(e)
    e.add_argument("--ratio", type=float, default=0.0, help="Lowe's ratio test (0: off)")
    e.add_argument("--per-group", type=int, default=10, help="synthetic pairs per group")
    e.add_argument("--json", help="also write the results here")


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
    _evaluate_parser(sub)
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
    d = sub.add_parser("describe", help="keypoints and descriptors of images (.npz each)")
    d.add_argument("--model", required=True, help="run directory or TorchScript file")
    d.add_argument("images", nargs="+", metavar="IMAGE")
    d.add_argument("--out", required=True, help="folder for <image name>.npz")
    d.add_argument(
        "--keypoints",
        metavar="DIR",
        help="the caller's keypoints: DIR/<image name>.npy, (n, 4) rows x, y, size, angle",
    )
    d.add_argument("--device", default="cpu")
    _describe_options(d)
    x = sub.add_parser("export", help="a run's model as a TorchScript file")
    x.add_argument("--model", required=True, help="run directory")
    x.add_argument("--torchscript", required=True, metavar="OUT")
    c = sub.add_parser(
        "convert",
        help="a patch file into a folder of mapped .npy arrays, or back (AMOS Patches: a patch "
        "folder; Brown: a track folder)",
    )
    c.add_argument(
        "src", help="a .pt patch file (AMOS Patches or Brown), or a patch or track folder"
    )
    c.add_argument("dst", help="the folder (from a file) or the .pt file (from a folder)")
    m = sub.add_parser(
        "colmap",
        help="cut a COLMAP model's patches (IMW Phototourism) into a Brown-kind file",
    )
    m.add_argument("model", help="the sparse model folder (cameras, images, points3D)")
    m.add_argument("images", help="the folder its image names are relative to")
    m.add_argument(
        "out",
        help="a .pt file to write (labels: point ids; image ids beside it), or any other name: "
        "a track folder (no second copy on disk, for scenes larger than memory)",
    )
    m.add_argument("--side", type=int, default=64, help="patch side in pixels")
    m.add_argument("--min-track", type=int, default=2, help="crops a point needs to be kept")
    _subsets_parser(sub)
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
        commands = {
            "train": _train,
            "evaluate": _evaluate,
            "lr-find": _lr_find,
            "reduce": _reduce,
            "describe": _describe,
            "export": _export,
            "convert": _convert,
            "colmap": _colmap,
            "subsets": _subsets,
        }
        return commands[args.cmd](args)
    except (ConfigError, PatchFileError, FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
