"""The `export` stage: AMOS Patches files, AMOS Views folders and a manifest (thesis:
"Extracting AMOS Patches", "AMOS Patches Test Set").

Which views: accepted views go to training and views marked `test` to the test file; when no
view was reviewed at all, every registered view goes to training (the manifest says so) and
`test_views` of them, chosen by seed, are held out. Files of one kind must share an image
count: views with fewer images are padded with empty patches marked False in `patches_mask`.
Everything is written into `<out>.partial-<pid>` and renamed at the end, so a killed export
never leaves a folder that looks complete.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
from dataclasses import asdict, dataclass

import cv2
import numpy as np

from curator.roots import forbidden_target
from curator.stages.base import Input, Stage, StageContext, StageResult
from curator.stages.export.mix import light_mix, mix_counts, mix_lines
from curator.stages.export.split import LeakError, select_views
from curator.store import Store, View, ViewMember
from curator.workspace import Workspace
from pipeline.config import ConfigError, section, setting, to_dict
from pipeline.contact_sheet import write_png
from pipeline.detect import (
    HessianConfig,
    SamplingConfig,
    hessian_points,
    representative_image,
    sample_points,
    sift_points,
)
from pipeline.imageio import FULL, read_file, read_gray
from pipeline.patches import (
    PATCH,
    collisions,
    cut_view,
    draw_points,
    laf,
    median_ncc,
    patch_sheet,
)
from pipeline.patchsets.file import (
    EXPORT_FILES,
    PatchSink,
    brown_images,
    load_patches,
    save_brown,
    to_brown,
)
from pipeline.patchsets.folder import sha256_file

FILES = EXPORT_FILES  # the export's file names (pipeline.patchsets.file holds them)
MANIFEST_FORMAT = "amos-curator-export/1"


class ExportError(ConfigError):
    """An export that cannot be made; the message says why and what to do."""


@dataclass(frozen=True)
class ExportConfig:
    """Settings of the export stage."""

    method: str = setting(
        "hessian",
        choices=("hessian", "sampling"),
        about=("train centres: hessian (2020, deterministic) or sampling (2019)"),
    )
    detector: HessianConfig = section(HessianConfig)
    sampling: SamplingConfig = section(SamplingConfig)
    sets_total: int = setting(
        30000, lo=1, about="with method=sampling: sets over all views, by area"
    )
    test_images: int = setting(
        10, lo=2, about="the test file uses the first 10 images of a test view"
    )
    test_views: int = setting(
        -1,
        lo=-1,
        about=(
            "when nothing was reviewed: hold out this many views as test, "
            "whole cameras at a time (-1: `test_share` of them, at least "
            "1 of 2 or more; 0: none)"
        ),
    )
    test_share: float = setting(0.1, lo=0, hi=1, about="with test_views=-1: this share")
    train_views: str = setting(
        "reviewed",
        choices=("reviewed", "all"),
        about=(
            "once views were reviewed: reviewed trains on the accepted ones; all also on "
            "every registered view nobody reviewed (the manifest gives each view's status: "
            "`python -m trainer subsets` compares accepted with all)"
        ),
    )
    collisions: bool = setting(False, about="also store, per set, the colliding sets of its view")
    modality: str = setting(
        "grey",
        choices=("grey", "rgb"),
        about=(
            "grey: 1-channel patches (the AMOS Patches release); rgb: 3 channels, R, G, B, "
            "the same sets (points and angles come from the grey images either way)"
        ),
    )
    patch_format: str = setting(
        "auto",
        choices=("auto", "file", "folder"),
        about=(
            "file: one .pt per split; folder: .npy arrays, memory-mapped when read; auto: "
            "file while a split's patches fit `memory_budget_mb`, else folder"
        ),
    )
    memory_budget_mb: int = setting(
        4096, lo=1, about="with patch_format=auto: the patches one split may hold in memory"
    )
    brown_pairs: int = setting(0, lo=0, about="> 0: also write train_brown.pt with this many pairs")
    seed: int = setting(0, lo=0, about="angles, sampling and held-out views")
    allow_leak: bool = setting(
        False,
        about=(
            "export even when a test view's place is also in training (a "
            "`places` link: duplicate stream or same place)"
        ),
    )


def view_names(views: list[View]) -> dict[int, str]:
    """Folder name per view: `<camID>`, or `<camID>_<k>` when a camera has several."""
    per_cam: dict[str, list[int]] = {}
    for v in sorted(views, key=lambda v: v.id):
        per_cam.setdefault(v.camera_id, []).append(v.id)
    return {
        vid: cam if len(ids) == 1 else f"{cam}_{k}"
        for cam, ids in per_cam.items()
        for k, vid in enumerate(ids)
    }


def _members(store: Store, view: View, limit: int | None) -> list[ViewMember]:
    return [m for m in store.view_members(view.id) if m.status == "ok"][:limit]


def load_view(store: Store, ws: Workspace, view: View, limit: int | None):
    """(members, full-size grey images, refined homographies, usable-pixel mask) of a view's
    first `limit` registered members: what its patches are cut from."""
    members = _members(store, view, limit)
    grays = [read_gray(m.file, FULL) for m in members]
    Hs = [m.H_refined for m in members]
    mask = cv2.imread(ws.resolve(view.mask_path), cv2.IMREAD_GRAYSCALE) if view.mask_path else None
    return members, grays, Hs, mask


def colour_images(members: list[ViewMember]) -> list[np.ndarray]:
    """The members' full-size images as RGB (H, W, 3) uint8, in member order."""
    # converted, not a reversed view: warpAffine would copy a strided image on every call
    return [cv2.cvtColor(read_gray(m.file, FULL, color=True), cv2.COLOR_BGR2RGB) for m in members]


def _cut(grays, Hs, mask, cfg: ExportConfig, rng, test: bool, n_sample: int, images=None):
    """(sets, points, angles) of one view: points found on the grey images, patches cut from
    `images` (the colour ones) when given, else from the grey ones."""
    if test:
        pts, angles = sift_points(representative_image(grays, "mean", rng), mask)
    elif cfg.method == "hessian":
        pts = hessian_points(
            representative_image(grays, cfg.detector.representative, rng), mask, cfg.detector
        )
        angles = rng.uniform(-180, 180, len(pts))
    elif cfg.method == "sampling":
        pts = sample_points(grays, mask, n_sample, rng, cfg.sampling)
        angles = rng.uniform(-180, 180, len(pts))
    else:
        raise ExportError(f"method must be hessian or sampling, not {cfg.method!r}")
    sets, kept = cut_view(grays if images is None else images, Hs, pts, angles)
    return sets, pts[kept], angles[kept]


def _write_split(store, ws, views, names, cfg, rng, test, out, sets_rows, progress):
    """Cut every view of one file, write the file, the view folders and the pictures."""
    if not views:
        return 0, None
    limit = cfg.test_images if test else None
    # Sizes come from the store: only one view's images are in memory at a time.
    rows = {v.id: _members(store, v, limit) for v in views}
    n_imgs = max(len(r) for r in rows.values())
    area = sum(r[0].width * r[0].height for r in rows.values())
    views = sorted(views, key=lambda v: names[v.id])
    all_names = [names[v.id] for v in views]
    split = "test" if test else "train"
    rgb = cfg.modality == "rgb"
    sink = PatchSink(
        os.path.join(out, FILES[split]),
        os.path.join(out, FILES[f"{split}_folder"]),
        n_imgs,
        PATCH,
        all_names,
        cfg.patch_format,
        cfg.memory_budget_mb << 20,
        channels=3 if rgb else 1,
    )
    coll = []
    for cam_idx, v in enumerate(progress(views, len(views))):
        members, grays, Hs, mask = load_view(store, ws, v, limit)
        name = names[v.id]
        n_sample = round(cfg.sets_total * grays[0].size / area)
        images = colour_images(members) if rgb else None
        sets, pts, angles = _cut(grays, Hs, mask, cfg, rng, test, n_sample, images)
        if not rgb:
            sets = sets[:, :, None]  # (n, images, 1, S, S): the file's channel axis
        padded = np.zeros((len(sets), n_imgs, 3 if rgb else 1, PATCH, PATCH), np.uint8)
        padded[:, : len(grays)] = sets
        m = np.zeros((len(sets), n_imgs), bool)
        m[:, : len(grays)] = True
        sink.add(padded, laf(pts), np.full(len(sets), cam_idx, np.int64), m)
        base = len(coll)
        if cfg.collisions:
            coll += [[base + j for j in c] for c in collisions(pts)]
        sets_rows += [
            {
                "view_id": v.id,
                "split": "test" if test else "train",
                "x": float(x),
                "y": float(y),
                "scale": float(s),
                "angle": float(a),
                "method": "sift" if test else cfg.method,
            }
            for (x, y, s), a in zip(pts, angles)
        ]
        _write_view_folder(out, "Test" if test else "Train", name, members, Hs, mask)
        sheet = patch_sheet(sets if rgb else sets[:, :, 0])
        write_png(
            os.path.join(out, "sheets", f"{name}_sets.png"), sheet[..., ::-1] if rgb else sheet
        )
        write_png(os.path.join(out, "sheets", f"{name}_points.png"), draw_points(grays[0], pts))
    path = sink.close(coll if cfg.collisions else None)
    if cfg.brown_pairs and not test and path != sink.file:
        raise ExportError(
            f"brown_pairs needs the train sets in memory, and they are over memory_budget_mb "
            f"({cfg.memory_budget_mb}): export with brown_pairs 0 or a larger budget"
        )
    data = load_patches(path)  # mapped, not read
    ps, masks_all = data["patch_sets"].numpy(), data["patches_mask"].numpy()
    if cfg.brown_pairs and not test:
        save_brown(
            os.path.join(out, FILES["brown"]),
            *to_brown(ps, masks_all, cfg.brown_pairs, rng),
            brown_images(masks_all, data["cam_idxs"].numpy()),
        )
    return len(ps), median_ncc(ps, masks_all)


def _write_view_folder(out, split, name, members, Hs, mask):
    """`Train/<name>/` images (copied) + one homography text file per non-reference image
    (named like the image, no extension, np.loadtxt-able), and `Masks/<name>.png`."""
    folder = os.path.join(out, split, name)
    os.makedirs(folder, exist_ok=True)
    for m, H in zip(members, Hs):
        fname = os.path.basename(m.path)
        data = read_file(m.file)  # the file, or its zip member (read first: no empty file)
        with open(os.path.join(folder, fname), "wb") as f:
            f.write(data)
        if m is not members[0]:
            np.savetxt(os.path.join(folder, os.path.splitext(fname)[0]), H / H[2, 2])
    os.makedirs(os.path.join(out, "Masks"), exist_ok=True)
    if mask is not None:
        cv2.imwrite(os.path.join(out, "Masks", f"{name}.png"), mask)


def run_export(store: Store, cfg: ExportConfig, ctx: StageContext) -> StageResult:
    """Write the AMOS Patches export of the store's views into the folder `out` (input)."""
    out = os.path.abspath(ctx.inputs.get("out") or ctx.workspace.default_export())
    _check_target(store, out, bool(ctx.inputs.get("overwrite")))
    try:
        train, test, note = select_views(store, cfg)
    except LeakError as exc:
        raise ExportError(str(exc)) from None
    if not train and not test:
        raise ExportError(
            "nothing to export: no accepted or registered views "
            "(run the pipeline up to `register`, or accept views in the app)"
        )
    partial = f"{out}.partial-{os.getpid()}"
    try:
        return _export(store, cfg, ctx, out, partial, train, test, note)
    except ExportError:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    except OSError as exc:
        if exc.errno not in (errno.ENOSPC, errno.EDQUOT):
            raise
        # a full disk is the user's to fix, not a crash: nothing half-written stays behind
        shutil.rmtree(partial, ignore_errors=True)
        free = shutil.disk_usage(os.path.dirname(out)).free
        raise ExportError(
            f"out of disk space writing the export to {out} ({free / 1e9:.1f} GB free now); "
            "nothing was written and an earlier export there is untouched: free space, or "
            "export elsewhere (--out)"
        ) from None


def _export(store, cfg, ctx, out, partial, train, test, note) -> StageResult:
    names = view_names(train + test)
    shutil.rmtree(partial, ignore_errors=True)
    os.makedirs(partial)
    rng = np.random.default_rng(cfg.seed)
    sets_rows: list[dict] = []
    n_train, ncc_train = _write_split(
        store, ctx.workspace, train, names, cfg, rng, False, partial, sets_rows, ctx.progress
    )
    n_test, ncc_test = _write_split(
        store, ctx.workspace, test, names, cfg, rng, True, partial, sets_rows, ctx.progress
    )
    mix = {
        v.id: light_mix(store, v, _members(store, v, cfg.test_images if v in test else None))
        for v in train + test
    }
    counts = {
        "train_views": len(train),
        "test_views": len(test),
        "train_sets": n_train,
        "test_sets": n_test,
        **mix_counts(train, test, mix, sets_rows, ncc_train, ncc_test),
    }
    manifest = {
        "format": MANIFEST_FORMAT,
        "note": note,
        "config": to_dict(cfg),
        "counts": counts,
        "views": {
            names[v.id]: {
                "view_id": v.id,
                "camera": v.camera_id,
                "split": "test" if v in test else "train",
                "status": v.status,
                **mix[v.id],
            }
            for v in train + test
        },
        "decisions_used": store.decision_ids([v.id for v in train + test]),
        "places": [asdict(p) for p in store.places()],
        "files": {os.path.relpath(p, partial): sha256_file(p) for p in sorted(_walk(partial))},
    }
    with open(os.path.join(partial, FILES["manifest"]), "w") as f:
        json.dump(manifest, f, indent=2)
    _keep_times(partial, out, manifest["files"])
    _replace(partial, out)
    store.record_export(out, to_dict(cfg), counts, sets_rows)
    return StageResult(
        len(train) + len(test),
        len(train) + len(test),
        {"path": out, **counts, "note": note},
        f"{n_train} train sets from {len(train)} views, {n_test} test sets "
        f"from {len(test)} views -> {out}\n{mix_lines(counts)}\n  {note}",
    )


def _check_target(store: Store, out: str, overwrite: bool) -> None:
    """Refuse an export folder whose replacement could destroy anything but an export."""
    why = forbidden_target(store, out)
    if why:
        raise ExportError(f"cannot export to {out}: {why}")
    if not os.path.lexists(out):
        return
    if not overwrite:
        raise ExportError(f"{out} exists; pass --overwrite to replace it")
    if (
        os.path.islink(out)
        or not os.path.isdir(out)
        or (read_manifest(out) or {}).get("format") != MANIFEST_FORMAT
    ):
        raise ExportError(
            f"{out} exists and is not an export of this tool (no {FILES['manifest']}"
            f" of format {MANIFEST_FORMAT}); --overwrite only replaces exports"
        )


def _replace(partial: str, out: str) -> None:
    """Move the finished export into place (the old one goes only once the new one is in)."""
    if os.path.exists(out):
        old = f"{out}.old-{os.getpid()}"
        os.replace(out, old)
        os.replace(partial, out)
        shutil.rmtree(old)
    else:
        os.replace(partial, out)


def _keep_times(partial: str, out: str, digests: dict[str, str]) -> None:
    """Files the new export writes with the same content as the old one keep the old file's
    modification time: "this data is newer than that training run" stays true only when the
    data changed (`amos-curator train` reuses a finished run on older data)."""
    old = (read_manifest(out) or {}).get("files", {})
    for rel, digest in digests.items():
        if old.get(rel) == digest and os.path.exists(os.path.join(out, rel)):
            st = os.stat(os.path.join(out, rel))
            os.utime(os.path.join(partial, rel), ns=(st.st_atime_ns, st.st_mtime_ns))


def read_manifest(folder: str) -> dict | None:
    """The manifest of an export folder, or None when it has none (or an unreadable one)."""
    try:
        with open(os.path.join(folder, FILES["manifest"])) as f:
            return json.load(f)
    except (OSError, json.JSONDecodeError):
        return None


def _walk(root: str):
    for d, _, fs in os.walk(root):
        for f in fs:
            yield os.path.join(d, f)


STAGE = Stage(
    "export",
    ExportConfig,
    run_export,
    "AMOS Patches files, AMOS Views folders and manifest",
    unit="view",
    in_run_all=False,
    parallel=False,
    inputs=(
        Input("out", "path", "export folder (default: export/ beside the store)"),
        Input("overwrite", "flag", "replace an existing export"),
    ),
)
