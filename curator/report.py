"""Accuracy of the pipeline against a synthetic archive's `truth.json`."""
from __future__ import annotations

import os

from curator.store import Store
from pipeline.contact_sheet import Tile, contact_sheet, write_png


def _ratio(a: int, b: int) -> float | None:
    return a / b if b else None


def selection_report(store: Store, truth: dict) -> dict:
    """Camera-selection precision/recall ("kept" is the positive class) and the mistakes."""
    cams = {c["id"]: c for c in store.cameras()}
    tcams = truth["cameras"]
    both = sorted(set(cams) & set(tcams))
    kept = {c for c in both if cams[c]["status"] == "kept"}
    good = {c for c in both if tcams[c]["keep"]}
    tp, fp, fn = len(kept & good), len(kept - good), len(good - kept)

    def entry(c):
        return {"camera": c, "kind": tcams[c]["kind"], "truth_reasons": tcams[c]["reasons"],
                "status": cams[c]["status"], "reason": cams[c]["reason"]}

    by_kind: dict[str, dict] = {}
    for c in both:
        k = by_kind.setdefault(tcams[c]["kind"], {"cameras": 0, "kept": 0})
        k["cameras"] += 1
        k["kept"] += c in kept
    errors = {(e["camera_id"], e["path"]) for e in store.image_errors()}
    broken = {(c, p) for c in both for p, im in tcams[c]["images"].items()
              if any(f.startswith("corrupt") for f in im["flags"])}
    return {
        "cameras": len(both), "kept": len(kept), "should_keep": len(good),
        "precision": _ratio(tp, tp + fp), "recall": _ratio(tp, tp + fn),
        "wrongly_kept": [entry(c) for c in sorted(kept - good)],
        "wrongly_rejected": [entry(c) for c in sorted(good - kept)],
        "by_kind": dict(sorted(by_kind.items())),
        "pending": sorted(c for c in both if cams[c]["status"] == "pending"),
        "not_in_truth": sorted(set(cams) - set(tcams)),
        "broken_files": {"in_truth": len(broken), "recorded": len(broken & errors),
                         "missed": sorted(f"{c}/{p}" for c, p in broken - errors),
                         "other_errors": len(errors - broken)},
    }


def format_report(rep: dict) -> str:
    """The report as text for a terminal."""
    pct = lambda v: "n/a" if v is None else f"{v:.3f}"  # noqa: E731
    lines = [f"camera selection: {rep['kept']} kept of {rep['cameras']} "
             f"({rep['should_keep']} should be kept)",
             f"  precision {pct(rep['precision'])}   recall {pct(rep['recall'])}",
             "  kind        cameras  kept"]
    for kind, k in rep["by_kind"].items():
        lines.append(f"  {kind:<10} {k['cameras']:>8} {k['kept']:>5}")
    for title, key in (("wrongly kept", "wrongly_kept"), ("wrongly rejected", "wrongly_rejected")):
        for e in rep[key]:
            lines.append(f"  {title}: {e['camera']} ({e['kind']}, truth: "
                         f"{', '.join(e['truth_reasons']) or 'good'}) - {e['reason']}")
    if rep["pending"]:
        lines.append(f"  not filtered yet: {len(rep['pending'])} cameras (run `filter`)")
    b = rep["broken_files"]
    lines.append(f"broken files: {b['recorded']} of {b['in_truth']} recorded as errors"
                 f"{', missed: ' + ', '.join(b['missed'][:5]) if b['missed'] else ''}; "
                 f"{b['other_errors']} other error rows")
    return "\n".join(lines)


def selection_sheet(store: Store, out_png: str, truth: dict | None = None) -> str:
    """A contact sheet of every camera (a passing sample image where there is one), green
    when kept, red when rejected, amber where the decision disagrees with `truth`."""
    tcams = (truth or {}).get("cameras", {})
    tiles = []
    for cam in store.cameras():
        sample = store.sampled_images(cam["id"])
        readable = [im for im in sample if not im["stats_error"]]
        path = os.path.join(cam["root"], readable[0]["path"]) if readable else None
        kept = cam["status"] == "kept"
        status = "good" if kept else "bad" if cam["status"] == "rejected" else None
        kind = tcams.get(cam["id"], {}).get("kind")
        if cam["id"] in tcams and tcams[cam["id"]]["keep"] != kept:
            status = "warn"
        codes = store.rows("SELECT codes FROM camera_verdicts WHERE camera_id = ?", (cam["id"],))
        why = "kept" if kept else (codes[0]["codes"] if codes and codes[0]["codes"] else
                                   cam["reason"] or cam["status"])
        tiles.append(Tile(path, f"{cam['id']}" + (f"  [{kind}]" if kind else ""),
                          f"{why}  ({cam['n_images']} images)", status))
    n_kept = sum(t.status in ("good",) for t in tiles)
    title = f"camera selection: {len(tiles)} cameras - green kept, red rejected" + \
        (", amber disagrees with truth.json" if truth else "")
    write_png(out_png, contact_sheet(tiles, title=title))
    return f"{out_png} ({len(tiles)} cameras, {n_kept} kept)"
