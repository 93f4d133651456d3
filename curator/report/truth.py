"""Accuracy of the pipeline against a synthetic archive's `truth.json`."""

from __future__ import annotations

import os

import numpy as np

from curator.report.summary import funnel
from curator.store import Store
from curator.store.types import DUPLICATE
from pipeline.contact_sheet import Tile, contact_sheet, write_png
from pipeline.overlay import boxes_mask, iou
from pipeline.register import corner_displacement


def _ratio(a: int, b: int) -> float | None:
    return a / b if b else None


def selection_report(store: Store, truth: dict) -> dict:
    """Camera-selection precision/recall ("kept" is the positive class) and the mistakes."""
    cams = {c.id: c for c in store.cameras()}
    tcams = truth["cameras"]
    both = sorted(set(cams) & set(tcams))
    kept = {c for c in both if cams[c].status == "kept"}
    good = {c for c in both if tcams[c]["keep"]}
    tp, fp, fn = len(kept & good), len(kept - good), len(good - kept)

    def entry(c):
        return {
            "camera": c,
            "kind": tcams[c]["kind"],
            "truth_reasons": tcams[c]["reasons"],
            "status": cams[c].status,
            "reason": cams[c].reason,
        }

    by_kind: dict[str, dict] = {}
    for c in both:
        k = by_kind.setdefault(tcams[c]["kind"], {"cameras": 0, "kept": 0})
        k["cameras"] += 1
        k["kept"] += c in kept
    errors = {(e.camera_id, e.path) for e in store.image_errors()}
    broken = {
        (c, p)
        for c in both
        for p, im in tcams[c]["images"].items()
        if any(f.startswith("corrupt") for f in im["flags"])
    }
    return {
        "cameras": len(both),
        "kept": len(kept),
        "should_keep": len(good),
        "precision": _ratio(tp, tp + fp),
        "recall": _ratio(tp, tp + fn),
        "wrongly_kept": [entry(c) for c in sorted(kept - good)],
        "wrongly_rejected": [entry(c) for c in sorted(good - kept)],
        "by_kind": dict(sorted(by_kind.items())),
        "pending": sorted(c for c in both if cams[c].status == "pending"),
        "not_in_truth": sorted(set(cams) - set(tcams)),
        "broken_files": {
            "in_truth": len(broken),
            "recorded": len(broken & errors),
            "missed": sorted(f"{c}/{p}" for c, p in broken - errors),
            "other_errors": len(errors - broken),
        },
    }


def format_report(rep: dict) -> str:
    """The report as text for a terminal."""
    pct = lambda v: "n/a" if v is None else f"{v:.3f}"  # noqa: E731
    lines = [
        f"camera selection: {rep['kept']} kept of {rep['cameras']} "
        f"({rep['should_keep']} should be kept)",
        f"  precision {pct(rep['precision'])}   recall {pct(rep['recall'])}",
        "  kind        cameras  kept",
    ]
    for kind, k in rep["by_kind"].items():
        lines.append(f"  {kind:<10} {k['cameras']:>8} {k['kept']:>5}")
    for title, key in (("wrongly kept", "wrongly_kept"), ("wrongly rejected", "wrongly_rejected")):
        for e in rep[key]:
            lines.append(
                f"  {title}: {e['camera']} ({e['kind']}, truth: "
                f"{', '.join(e['truth_reasons']) or 'good'}) - {e['reason']}"
            )
    if rep["pending"]:
        lines.append(f"  not filtered yet: {len(rep['pending'])} cameras (run `filter`)")
    b = rep["broken_files"]
    lines.append(
        f"broken files: {b['recorded']} of {b['in_truth']} recorded as errors"
        f"{', missed: ' + ', '.join(b['missed'][:5]) if b['missed'] else ''}; "
        f"{b['other_errors']} other error rows"
    )
    return "\n".join(lines)


def selection_sheet(store: Store, out_png: str, truth: dict | None = None) -> str:
    """A contact sheet of every camera (a passing sample image where there is one), green
    when kept, red when rejected, amber where the decision disagrees with `truth`."""
    tcams = (truth or {}).get("cameras", {})
    tiles, codes = [], store.verdict_codes()
    for cam in store.cameras():
        sample = store.sampled_images(cam.id)
        readable = [im for im in sample if not im.stats_error]
        path = os.path.join(cam.root, readable[0].image.path) if readable else None
        kept = cam.status == "kept"
        status = "good" if kept else "bad" if cam.status == "rejected" else None
        kind = tcams.get(cam.id, {}).get("kind")
        if cam.id in tcams and tcams[cam.id]["keep"] != kept:
            status = "warn"
        why = "kept" if kept else (codes.get(cam.id) or cam.reason or cam.status)
        tiles.append(
            Tile(
                path,
                f"{cam.id}" + (f"  [{kind}]" if kind else ""),
                f"{why}  ({cam.n_images} images)",
                status,
            )
        )
    n_kept = sum(t.status in ("good",) for t in tiles)
    title = f"camera selection: {len(tiles)} cameras - green kept, red rejected" + (
        ", amber disagrees with truth.json" if truth else ""
    )
    write_png(out_png, contact_sheet(tiles, title=title))
    return f"{out_png} ({len(tiles)} cameras, {n_kept} kept)"


def views_report(store: Store, truth: dict | None = None) -> dict:
    """The funnel cameras -> kept -> views -> registered (`summary.funnel`), and, with
    `truth`, the purity of every kept view and the error of its homographies against the
    true ones."""
    rep = {"funnel": funnel(store)}
    if not truth:
        return rep
    views = store.views()
    registered = [v for v in views if v.usable]
    rep.update(_accuracy(store, registered, views, truth["cameras"]))
    return rep


def _registration_errors(store: Store, v, timgs: dict) -> tuple[float, list, list, list]:
    """(purity, feature-warp errors, refined errors, refined errors of every two members)
    of one registered view vs the truth. The first three are about (reference, member)
    pairs; the last about every pair of members, which is what a patch set's
    correspondences rest on whichever frame is the reference."""
    members = [m for m in store.view_members(v.id) if m.status == "ok"]
    labels = [timgs[m.path]["view"] for m in members]
    major = max(set(labels), key=labels.count)
    ref = members[0]
    H_ref = np.array(timgs[ref.path]["H"])
    init, refined = [], []
    for m in members[1:]:
        if timgs[m.path]["view"] != major or timgs[ref.path]["view"] != major:
            continue
        H_true = np.array(timgs[m.path]["H"]) @ np.linalg.inv(H_ref)
        init.append(corner_displacement(m.H_initial, H_true, ref.size))
        refined.append(corner_displacement(m.H_refined, H_true, ref.size))
    same = [m for m in members if timgs[m.path]["view"] == major]
    Hs = [np.asarray(m.H_refined) for m in same]
    Ts = [np.array(timgs[m.path]["H"]) for m in same]
    pairwise = [
        corner_displacement(Hs[b] @ np.linalg.inv(Hs[a]), Ts[b] @ np.linalg.inv(Ts[a]), ref.size)
        for a in range(len(same))
        for b in range(a + 1, len(same))
    ]
    return labels.count(major) / len(labels), init, refined, pairwise


def _accuracy(store: Store, registered: list, views: list, tcams: dict) -> dict:
    """Purity of the views and registration error of their homographies against truth."""
    purity, err_init, err_ref, err_pairs, per_view = [], [], [], [], []
    for v in registered:
        p, init, errs, pairs = _registration_errors(store, v, tcams[v.camera_id]["images"])
        purity.append(p)
        err_init += init
        err_ref += errs
        err_pairs += pairs
        per_view.append(
            {
                "view": v.id,
                "camera": v.camera_id,
                "kind": tcams[v.camera_id]["kind"],
                "purity": p,
                "max_err_px": max(errs) if errs else None,
            }
        )
    q = lambda a, p: float(np.percentile(a, p)) if a else None  # noqa: E731
    split, cluster_purity = {}, []
    for v in views:  # every cluster the views stage found, kept or not
        labels = [tcams[v.camera_id]["images"][m.path]["view"] for m in store.view_members(v.id)]
        major = max(set(labels), key=labels.count)
        cluster_purity.append(labels.count(major) / len(labels))
        t = tcams[v.camera_id]
        if t["kind"] == "switching" and len(labels) >= 3:
            s = split.setdefault(v.camera_id, {"true_views": t["n_views"], "found": set()})
            s["found"].add(major)
    split = {
        c: {"true_views": s["true_views"], "true_views_found": len(s["found"])}
        for c, s in split.items()
    }
    return {
        "min_purity": min(purity) if purity else None,
        "min_purity_all_clusters": min(cluster_purity) if cluster_purity else None,
        "mean_purity": float(np.mean(purity)) if purity else None,
        "corner_err_initial_px": {"median": q(err_init, 50), "p95": q(err_init, 95)},
        "corner_err_refined_px": {
            "median": q(err_ref, 50),
            "p95": q(err_ref, 95),
            "max": q(err_ref, 100),
            "pairs": len(err_ref),
        },
        "corner_err_member_pairs_px": {
            "median": q(err_pairs, 50),
            "p95": q(err_pairs, 95),
            "pairs": len(err_pairs),
        },
        "switching_cameras": split,
        "views": per_view,
    }


def format_views_report(rep: dict) -> str:
    """The views report as text."""
    f = rep["funnel"]
    lines = ["views funnel: " + " -> ".join(f"{k.replace('_', ' ')} {v}" for k, v in f.items())]
    if "min_purity" in rep:
        num = lambda v: "n/a" if v is None else f"{v:.3f}"  # noqa: E731
        ei, er = rep["corner_err_initial_px"], rep["corner_err_refined_px"]
        lines += [
            f"  view purity: min {num(rep['min_purity'])}, mean {num(rep['mean_purity'])} "
            f"(registered views); min {num(rep['min_purity_all_clusters'])} (all clusters)",
            f"  corner error vs truth (px): features median {num(ei['median'])} "
            f"p95 {num(ei['p95'])}; refined median {num(er['median'])} "
            f"p95 {num(er['p95'])} max {num(er['max'])} over {er['pairs']} pairs",
        ]
        ep = rep.get("corner_err_member_pairs_px")
        if ep and ep["pairs"]:
            lines.append(
                f"  between any two members (what patch sets rest on): refined median "
                f"{num(ep['median'])} p95 {num(ep['p95'])} over {ep['pairs']} pairs"
            )
        for c, s in rep["switching_cameras"].items():
            lines.append(
                f"  switching camera {c}: {s['true_views_found']} of {s['true_views']} "
                "true viewpoints found as separate clusters"
            )
    return "\n".join(lines)


def overlay_report(store: Store, truth: dict) -> dict:
    """Burnt-in overlays found against the truth's boxes: IoU per camera with an overlay
    (target >= 0.8), cameras where one was found but none exists, and for every camera
    that moved while keeping its overlay, whether its largest view mixes the viewpoints
    (the overlay would have joined them)."""
    (found, tcams), per, false = (store.overlays(), truth["cameras"]), {}, []
    for cam, t in sorted(tcams.items()):
        if cam not in found:
            continue  # the views stage did not look at it (rejected camera)
        size = tuple(t["size"])
        if t.get("overlays"):
            per[cam] = iou(boxes_mask(found[cam], size), boxes_mask(t["overlays"], size)) or 0.0
        elif found[cam]:
            false.append(cam)
    moved = {}
    for v in store.views():
        t = tcams.get(v.camera_id, {})
        if t.get("kind") != "moved" or v.status == "dropped":
            continue
        labels = [t["images"][m.path]["view"] for m in store.view_members(v.id)]
        moved[v.camera_id] = max(labels.count(k) for k in set(labels)) / len(labels)
    return {
        "iou": per,
        "min_iou": min(per.values()) if per else None,
        "false_overlays": false,
        "moved_view_purity": moved,
    }


def format_overlay_report(rep: dict) -> str:
    """The overlay report as text."""
    if not rep["iou"] and not rep["false_overlays"]:
        return "burnt-in overlays: none in the truth, none found"
    low = "n/a" if rep["min_iou"] is None else f"{rep['min_iou']:.3f}"
    lines = [
        f"burnt-in overlays: IoU with the truth min {low} over {len(rep['iou'])} "
        f"cameras (target >= 0.8); found where there is none: "
        f"{', '.join(rep['false_overlays']) or 'nowhere'}"
    ]
    lines += [f"  {cam}: IoU {v:.3f}" for cam, v in rep["iou"].items()]
    lines += [
        f"  moved camera {cam}: its view is {p:.2f} one viewpoint (1.00: the overlay "
        "did not join the two)"
        for cam, p in rep["moved_view_purity"].items()
    ]
    return "\n".join(lines)


def places_report(store: Store, truth: dict) -> dict:
    """Same-place links against the truth: every pair of cameras of one true place
    (`duplicate_of`, `same_place_as`) should be linked, no other pair."""
    groups: dict[str, set[str]] = {}
    for cam, t in truth["cameras"].items():
        partner = t.get("duplicate_of") or t.get("same_place_as")
        if partner:
            groups.setdefault(partner, {partner}).add(cam)
    true = {tuple(sorted((a, b))) for g in groups.values() for a in g for b in g if a < b}
    found = {(r.camera_a, r.camera_b): r.kind for r in store.places()}
    return {
        "true_pairs": len(true),
        "found": sorted(f"{a}-{b}" for a, b in set(found) & true),
        "missed": sorted(f"{a}-{b}" for a, b in true - set(found)),
        "false": sorted(f"{a}-{b}" for a, b in set(found) - true),
        "duplicates_flagged": sorted(f"{a}-{b}" for (a, b), k in found.items() if k == DUPLICATE),
    }


def format_places_report(rep: dict) -> str:
    """The same-place report as text."""
    if not rep["true_pairs"] and not rep["false"]:
        return "same place: no camera pair films one place in the truth, none linked"
    return (
        f"same place: {len(rep['found'])} of {rep['true_pairs']} true camera pairs linked"
        f" (duplicate streams flagged: {', '.join(rep['duplicates_flagged']) or 'none'}); "
        f"missed: {', '.join(rep['missed']) or 'none'}; false links: "
        f"{', '.join(rep['false']) or 'none'}"
    )
