"""Accuracy of the pipeline against a synthetic archive's `truth.json`."""
from __future__ import annotations

from curator.store import Store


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
