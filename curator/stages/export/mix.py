"""What an export holds, beyond its sets: per view the images registered on edges (the
illumination-robust path of `register`) and the images by light (`pipeline.conditions`);
per file the patches by light and how much corresponding patches differ (median NCC)."""

from __future__ import annotations

from collections import Counter

from curator.store import Store, View, ViewMember
from curator.store.types import STRUCTURE
from pipeline.conditions import CLASSES, of_members

LIGHT = CLASSES + ("unknown",)


def light_mix(store: Store, view: View, ok: list[ViewMember]) -> dict:
    """For a view's exported images `ok`: how many there are, how many were registered on
    edges, and how many were taken in each light (judged against all the view's members;
    "unknown" for members the views stage did not measure). Every patch set holds one patch
    per image, so this is each set's share of hard light too."""
    members = store.view_members(view.id)
    light = dict(zip((m.image_id for m in members), of_members(members)))
    n = Counter(light[m.image_id] or "unknown" for m in ok)
    return {
        "images": len(ok),
        "on_edges": sum(m.method == STRUCTURE for m in ok),
        "light": {c: n[c] for c in LIGHT},
    }


def mix_counts(
    train: list[View],
    test: list[View],
    mix: dict[int, dict],
    sets_rows: list[dict],
    ncc_train: float | None,
    ncc_test: float | None,
) -> dict:
    """The export's counts of hard light: images registered on edges and patches (one per set
    and image) by light, per split, and the median NCC of corresponding patches per file."""
    n_sets = Counter(r["view_id"] for r in sets_rows)
    out = {"train_median_ncc": ncc_train, "test_median_ncc": ncc_test}  # 1: gain + offset
    for split, views in (("train", train), ("test", test)):
        out[f"{split}_images_on_edges"] = sum(mix[v.id]["on_edges"] for v in views)
        out[f"{split}_patches_by_light"] = {
            c: sum(n_sets[v.id] * mix[v.id]["light"][c] for v in views) for c in LIGHT
        }
    return out


def mix_lines(counts: dict) -> str:
    """The summary lines of `mix_counts`, as the export prints them."""
    return (
        f"  images registered on edges (night, dusk, fog): "
        f"{counts['train_images_on_edges']} train, {counts['test_images_on_edges']} test\n"
        f"  patches by light ({' / '.join(LIGHT)}): "
        f"train {_shares(counts['train_patches_by_light'])}, "
        f"test {_shares(counts['test_patches_by_light'])}\n"
        f"  median NCC of corresponding patches (64 x 64 centre, all pairs of a set's first "
        f"10 images): train {_fmt(counts['train_median_ncc'])}, "
        f"test {_fmt(counts['test_median_ncc'])}"
    )


def _fmt(v: float | None) -> str:
    return "—" if v is None else f"{v:.3f}"


def _shares(by_light: dict) -> str:
    total = sum(by_light.values())
    return " / ".join(f"{100 * by_light[c] / total:.0f} %" if total else "—" for c in LIGHT)
