"""Image pairs with a true homography for the matching evaluation (`trainer.matching`).

Three sources, each a list of `Pair`s with a group (what the pair tests):
- `photo_pairs`: scikit-image's photographs relit, warped and both (`pipeline.real_pairs`;
  nothing the synthetic renderer uses); groups `illum`, `view`, `both`.
- `synthetic_pairs`: a synthetic archive (`amos-curator synth`) and its `truth.json`: in each
  view of each camera that should be kept, a clear day frame against frames of other
  conditions; groups `day-day` (the control), `day-night`, `day-dusk`, `clear-fog`,
  `summer-snow`. The homography a -> b is `H_b @ inv(H_a)` (the truth's convention).
- `hpatches_sequences`: an `hpatches-sequences-release` folder (`<seq>/1.ppm .. 6.ppm`,
  `H_1_2 .. H_1_6`); groups `illum` (`i_*`) and `view` (`v_*`). The 8 sequences whose images
  are far larger than the rest are left out, as D2-Net's evaluation (and those after it) do.

`source_pairs(spec)` picks the source from a spec: `real`, or a folder holding `truth.json`
(synthetic) or HPatches sequences.
"""

from __future__ import annotations

import os

import numpy as np

from pipeline.config import read_json
from trainer.describe import read_image
from trainer.matching import Pair

SYNTH_GROUPS = ("day-day", "day-night", "day-dusk", "clear-fog", "summer-snow")
HPATCHES_EXCLUDED = (
    "i_contruction",
    "i_crownnight",
    "i_dc",
    "i_pencils",
    "i_whitebuilding",
    "v_artisans",
    "v_astronautis",
    "v_talent",
)
SUMMER = (5, 6, 7, 8, 9)
DEFECTS = ("frozen", "blurred", "underexposed")  # flags that make a frame no test of light


def photo_pairs(seed: int = 0) -> list[Pair]:
    """scikit-image's photographs: three targets each (`pipeline.real_pairs`)."""
    from pipeline.real_pairs import photo_targets

    return [Pair(f"{t.name}/{t.target}", t.target, t.ref, t.img, t.H) for t in photo_targets(seed)]


def _frame_group(flags: list[str]) -> str | None:
    """What a frame is compared to a clear day frame: the group's name, or None."""
    if any(f in DEFECTS or f.startswith("corrupt") for f in flags):
        return None
    if "night" in flags:
        return "day-night"
    if "dusk" in flags:
        return "day-dusk"
    if "fog" in flags:
        return "clear-fog"
    if "snow" in flags:
        return "summer-snow"
    if not flags:
        return "day-day"
    return None  # overcast, rain: not a group of its own


def _inside(root: str, *parts: str) -> str:
    """`root/parts...`, refused (ImageError) when the truth file's names lead outside it."""
    from pipeline.imageio import ImageError

    path = os.path.realpath(os.path.join(root, *parts))
    if os.path.commonpath([path, os.path.realpath(root)]) != os.path.realpath(root):
        raise ImageError(f"{os.path.join(*parts)}: outside the archive {root}")
    return path


def synthetic_pairs(root: str, per_group: int = 10) -> list[Pair]:
    """Pairs from a synthetic archive (module docstring): per kept camera and view, its first
    clear day frame (a summer one for `summer-snow`) against the frames of each group; at
    most `per_group` pairs per group, taken from the cameras in turn (one pair per camera
    and view, then a second, ...) so that a group spans as many scenes as it can."""
    from pipeline.imageio import FULL, ImageError, read_gray

    truth = read_json(os.path.join(root, "truth.json"), 1 << 30, "truth file")
    cams = truth.get("cameras") if isinstance(truth, dict) else None
    if not isinstance(cams, dict):
        raise ValueError(f"{root}/truth.json: not a synthetic archive's truth (no cameras)")
    # per group, per (camera, view): [(reference frame, other frame), ...]
    found: dict[str, dict[tuple[str, int], list]] = {g: {} for g in SYNTH_GROUPS}
    for cam, entry in sorted(cams.items()):
        if not entry.get("keep") or entry.get("kind") == "moved":
            continue
        by_view: dict[int, list[tuple[str, dict]]] = {}
        for rel, im in sorted(entry["images"].items()):
            if im.get("visible", True):
                by_view.setdefault(int(im["view"]), []).append((rel, im))
        for view, frames in by_view.items():
            grouped = [(f, _frame_group(f[1]["flags"])) for f in frames]
            day = [f for f, g in grouped if g == "day-day"]
            summer = [f for f in day if int(f[1]["taken_at"][5:7]) in SUMMER]
            for g in SYNTH_GROUPS:
                ref = (summer if g == "summer-snow" else day)[:1]
                if ref:
                    others = [f for f, fg in grouped if fg == g and f[0] != ref[0][0]]
                    found[g][(cam, view)] = [(ref[0], o) for o in others]
    out: list[Pair] = []
    for g in SYNTH_GROUPS:
        queues = list(found[g].items())
        taken, depth = 0, 0
        while taken < per_group and any(len(q) > depth for _, q in queues):
            for (cam, view), q in queues:
                if depth >= len(q) or taken >= per_group:
                    continue
                (ref_rel, ref_im), (rel, im) = q[depth]
                try:
                    a = read_gray(_inside(root, cam, ref_rel), FULL)
                    b = read_gray(_inside(root, cam, rel), FULL)
                except ImageError:
                    continue
                H = np.asarray(im["H"], np.float64) @ np.linalg.inv(ref_im["H"])
                out.append(Pair(f"{cam}/{view}/{rel}", g, a, b, H))
                taken += 1
            depth += 1
    return out


def _read_h(path: str) -> np.ndarray:
    H = np.loadtxt(path, dtype=np.float64)
    if H.shape != (3, 3) or not np.isfinite(H).all():
        raise ValueError(f"{path}: not a 3 x 3 homography")
    return H


def hpatches_sequences(root: str, excluded=HPATCHES_EXCLUDED) -> list[Pair]:
    """The pairs (1, k), k = 2..6, of every sequence in an hpatches-sequences-release folder."""
    seqs = sorted(
        d
        for d in os.listdir(root)
        if os.path.isfile(os.path.join(root, d, "H_1_2")) and d not in excluded
    )
    if not seqs:
        raise FileNotFoundError(f"no HPatches sequences (folders with H_1_2) under {root}")
    out = []
    for seq in seqs:
        folder = os.path.join(root, seq)
        a = read_image(os.path.join(folder, "1.ppm"))
        for k in range(2, 7):
            b = read_image(os.path.join(folder, f"{k}.ppm"))
            H = _read_h(os.path.join(folder, f"H_1_{k}"))
            group = "illum" if seq.startswith("i_") else "view"
            out.append(Pair(f"{seq}/1-{k}", group, a, b, H))
    return out


def is_hpatches_sequences(root: str) -> bool:
    return os.path.isdir(root) and any(
        os.path.isfile(os.path.join(root, d, "H_1_2")) for d in os.listdir(root)
    )


def source_kind(spec: str) -> str:
    """ "real", "synthetic" or "hpatches" for a source spec; FileNotFoundError for a spec
    that is none of them (checked before a run trains, not after)."""
    if spec == "real":
        return "real"
    if not os.path.isdir(spec):
        raise FileNotFoundError(f"matching source {spec}: not `real` and not a folder")
    if os.path.isfile(os.path.join(spec, "truth.json")):
        return "synthetic"
    if is_hpatches_sequences(spec):
        return "hpatches"
    raise FileNotFoundError(
        f"matching source {spec}: neither a synthetic archive (truth.json) nor HPatches "
        "sequences (folders with H_1_2)"
    )


def source_label(spec: str, taken=()) -> str:
    """How results name a source: `real`, or its kind and folder name (`synthetic: archive`),
    made unique against the labels `taken` already."""
    kind = "real" if spec == "real" else source_kind(spec)
    label = kind if kind == "real" else f"{kind}: {os.path.basename(os.path.normpath(spec))}"
    k, unique = 2, label
    while unique in taken:
        unique, k = f"{label} ({k})", k + 1
    return unique


def source_pairs(spec: str, per_group: int = 10, seed: int = 0) -> tuple[str, list[Pair]]:
    """(source name, pairs) for `real`, a synthetic archive folder or an HPatches sequences
    folder."""
    kind = source_kind(spec)
    if kind == "real":
        return kind, photo_pairs(seed)
    if kind == "synthetic":
        return kind, synthetic_pairs(spec, per_group)
    return kind, hpatches_sequences(spec)
