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


def _frame_group(flags: list[str], month: int) -> str | None:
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


def synthetic_pairs(root: str, per_group: int = 4, max_cameras: int = 0) -> list[Pair]:
    """Pairs from a synthetic archive (module docstring): per kept camera and view, its first
    clear day frame (a summer one for `summer-snow`) against up to `per_group` frames per
    group; `max_cameras` > 0 reads only the first cameras."""
    from pipeline.imageio import FULL, ImageError, read_gray

    truth = read_json(os.path.join(root, "truth.json"), 1 << 30, "truth file")
    cams = truth.get("cameras") if isinstance(truth, dict) else None
    if not isinstance(cams, dict):
        raise ValueError(f"{root}/truth.json: not a synthetic archive's truth (no cameras)")
    out: list[Pair] = []
    kept = [(c, e) for c, e in sorted(cams.items()) if e.get("keep") and e.get("kind") != "moved"]
    for cam, entry in kept[: max_cameras or None]:
        by_view: dict[int, list[tuple[str, dict]]] = {}
        for rel, im in sorted(entry["images"].items()):
            if im.get("visible", True):
                by_view.setdefault(int(im["view"]), []).append((rel, im))
        for view, frames in by_view.items():
            groups: dict[str, list[tuple[str, dict]]] = {}
            refs: dict[str, tuple[str, dict]] = {}
            for rel, im in frames:
                month = int(im["taken_at"][5:7])
                g = _frame_group(im["flags"], month)
                if g is None:
                    continue
                if g == "day-day":
                    refs.setdefault("day", (rel, im))
                    if month in SUMMER:
                        refs.setdefault("summer", (rel, im))
                groups.setdefault(g, []).append((rel, im))
            for g in SYNTH_GROUPS:
                ref = refs.get("summer" if g == "summer-snow" else "day")
                if ref is None:
                    continue
                others = [f for f in groups.get(g, []) if f[0] != ref[0]][:per_group]
                for rel, im in others:
                    try:
                        a = read_gray(os.path.join(root, cam, ref[0]), FULL)
                        b = read_gray(os.path.join(root, cam, rel), FULL)
                    except ImageError:
                        continue
                    H = np.asarray(im["H"], np.float64) @ np.linalg.inv(ref[1]["H"])
                    out.append(Pair(f"{cam}/{view}/{rel}", g, a, b, H))
    return out


def _read_h(path: str) -> np.ndarray:
    H = np.loadtxt(path, dtype=np.float64)
    if H.shape != (3, 3) or not np.isfinite(H).all():
        raise ValueError(f"{path}: not a 3 x 3 homography")
    return H


def _read_ppm(path: str) -> np.ndarray:
    """A grey image from an HPatches file (PPM, which the archive reader refuses), read with
    the archive reader's file guards (regular file, bounded size)."""
    import cv2

    from pipeline.imageio import ImageError, read_file

    img = cv2.imdecode(np.frombuffer(read_file(path), np.uint8), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise ImageError(f"{path}: not an image OpenCV can read")
    return img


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
        a = _read_ppm(os.path.join(folder, "1.ppm"))
        for k in range(2, 7):
            b = _read_ppm(os.path.join(folder, f"{k}.ppm"))
            H = _read_h(os.path.join(folder, f"H_1_{k}"))
            group = "illum" if seq.startswith("i_") else "view"
            out.append(Pair(f"{seq}/1-{k}", group, a, b, H))
    return out


def is_hpatches_sequences(root: str) -> bool:
    return os.path.isdir(root) and any(
        os.path.isfile(os.path.join(root, d, "H_1_2")) for d in os.listdir(root)
    )


def source_pairs(spec: str, per_group: int = 4, seed: int = 0) -> tuple[str, list[Pair]]:
    """(source name, pairs) for `real`, a synthetic archive folder or an HPatches sequences
    folder."""
    if spec == "real":
        return "real", photo_pairs(seed)
    if not os.path.isdir(spec):
        raise FileNotFoundError(f"{spec}: not `real` and not a folder")
    if os.path.isfile(os.path.join(spec, "truth.json")):
        return "synthetic", synthetic_pairs(spec, per_group)
    if is_hpatches_sequences(spec):
        return "hpatches", hpatches_sequences(spec)
    raise FileNotFoundError(
        f"{spec}: neither a synthetic archive (truth.json) nor HPatches sequences (H_1_2)"
    )
