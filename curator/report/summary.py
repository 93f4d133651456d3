"""What a store holds, without any ground truth: the report a real archive gets.

The funnel from files to registered views, why cameras and views were dropped, how well the
members registered (ECC correlation, corner movement), how far the review is, and what was
exported and trained. `amos-curator report --db DB` prints it (`--json`, `--html FILE`);
`--truth` adds the accuracy sections of `curator.report.truth`.
"""

from __future__ import annotations

import base64
import html
import re
from collections import Counter

import cv2
import numpy as np

from curator.store import Store
from curator.store.results import VIEWS_STAGE
from curator.store.types import DUPLICATE, STRUCTURE
from pipeline.plots import histogram
from pipeline.register import EccConfig

QUANTILES = (5, 25, 50, 75, 95)


def _kind(reason: str | None) -> str:
    """A free-text reason without its numbers, so that reasons group
    (`correlation 0.612 below 0.7` -> `correlation # below #`)."""
    return re.sub(r"-?\d+(\.\d+)?", "#", reason or "—")[:80]


def _quantiles(values: list[float]) -> dict[str, float] | None:
    v = [x for x in values if x is not None]
    return {f"p{q}": float(np.percentile(v, q)) for q in QUANTILES} | {"n": len(v)} if v else None


def registered(store: Store) -> tuple[list[dict], list[dict], list[dict]]:
    """(members the register stage tried, those registered on intensity, those registered
    on edges): an edge (structure) correlation is on another scale than an intensity one.
    Members of views it never tried (dropped by the views stage) are left out."""
    rows = [r for r in store.registration_rows() if r.status != "pending"]
    plain, edges = [], []
    for r in rows:
        if r.status == "ok":
            (edges if r.method == STRUCTURE else plain).append(r)
    return rows, plain, edges


def funnel(store: Store) -> dict:
    """The funnel cameras -> kept -> clustered -> viewpoint clusters -> kept views ->
    registered views (no ground truth needed)."""
    cams = store.cameras()
    views = store.views()
    summaries = [s.values for s in store.stage_summaries(VIEWS_STAGE)]
    return {
        "cameras": len(cams),
        "kept_cameras": sum(c.status == "kept" for c in cams),
        "clustered_cameras": len(store.clustered_cameras()),
        "viewpoint_clusters": sum(s["clusters"] for s in summaries),
        "singletons": sum(s["singletons"] for s in summaries),
        # kept by the views stage = still auto, or dropped later by registration
        "views_kept": sum(v.status != "dropped" or v.registered is not None for v in views),
        "views_registered": sum(v.usable for v in views),
    }


def summary(store: Store) -> dict:
    """Every section of the report as plain data (what `--json` prints)."""
    cams = store.cameras()
    counts = store.counts()
    codes = store.verdict_codes()
    rejected = Counter(
        code
        for c in cams
        if c.status == "rejected"
        for code in (codes.get(c.id) or "other").split(",")
    )
    views = store.views()
    rows, plain, edges = registered(store)
    ok = plain + edges
    status = store.status_counts()
    errors = store.image_error_counts()
    return {
        "files": {
            "images": counts["images"],
            "unreadable": sum(errors.values()),
            "errors": dict(list(errors.items())[:8]),
        },
        "cameras": {
            "total": len(cams),
            **Counter(c.status for c in cams),
            "rejected_by_reason": dict(rejected.most_common()),
        },
        "views": {
            **funnel(store),
            "by_status": dict(sorted(Counter(v.status for v in views).items())),
            "dropped_by_reason": dict(
                Counter(_kind(v.reason) for v in views if v.status == "dropped").most_common()
            ),
        },
        "registration": {
            "members": dict(sorted(Counter(r.status for r in rows).items())),
            "not_registered_by_reason": dict(
                Counter(_kind(r.reason) for r in rows if r.status != "ok").most_common(8)
            ),
            "on_edges": len(edges),
            "ecc_rho": _quantiles([r.ecc_rho for r in plain]),
            "structure_rho": _quantiles([r.ecc_rho for r in edges]),
            "corner_move_px": _quantiles([r.corner_err for r in ok]),
        },
        "places": [
            {
                "camera_a": r.camera_a,
                "camera_b": r.camera_b,
                "kind": r.kind,
                "inliers": r.inliers,
                "shared_frames": r.shared_frames,
            }
            for r in store.places()
        ],
        "review": {
            "views": status["views"],
            "to_review": store.view_count("to review"),
            "decisions_by_reviewer": store.reviewer_counts(),
        },
        "exports": [
            {
                "path": e.path,
                "created_at": e.created_at,
                **{
                    k: e.counts.get(k)
                    for k in ("train_views", "test_views", "train_sets", "test_sets")
                },
            }
            for e in store.exports()
        ],
        "runs": [
            {
                "id": r.id,
                "state": r.state,
                "run_dir": r.run_dir,
                "mAP": ((r.summary or {}).get("eval") or {}).get("model"),
            }
            for r in store.runs()
        ],
    }


def _line(d: dict) -> str:
    return ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in d.items()) or "none"


def _q(d: dict | None, fmt: str) -> str:
    if not d:
        return "none"
    return " / ".join(format(d[f"p{q}"], fmt) for q in QUANTILES) + f" (p5/25/50/75/95 of {d['n']})"


def format_summary(s: dict) -> str:
    """The summary as text for a terminal."""
    f, c, v, r, rv = s["files"], s["cameras"], s["views"], s["registration"], s["review"]
    lines = [f"files: {f['images']} images, {f['unreadable']} unreadable"]
    lines += [f"  {n:>6}  {e}" for e, n in f["errors"].items()]
    lines.append("cameras: " + _line({k: n for k, n in c.items() if k != "rejected_by_reason"}))
    if c["rejected_by_reason"]:
        lines.append("  rejected by reason: " + _line(c["rejected_by_reason"]))
    lines.append("views: " + _line({k: n for k, n in v.items() if not isinstance(n, dict)}))
    lines.append("  by status: " + _line(v["by_status"]))
    lines += [f"  dropped ({n}): {why}" for why, n in v["dropped_by_reason"].items()]
    lines.append(
        "registration: members "
        + _line(r["members"])
        + f"; {r['on_edges']} registered on edges (night, dusk, fog)"
    )
    lines += [f"  not registered ({n}): {why}" for why, n in r["not_registered_by_reason"].items()]
    lines.append(f"  ECC correlation (intensity): {_q(r['ecc_rho'], '.3f')}")
    lines.append(f"  ECC correlation (edges: night, dusk, fog): {_q(r['structure_rho'], '.3f')}")
    lines.append(f"  ECC corner movement px: {_q(r['corner_move_px'], '.2f')}")
    lines += [
        f"same place: cameras {p['camera_a']} and {p['camera_b']} ({p['kind']}: "
        + (
            f"{p['shared_frames']} identical frames)"
            if p["kind"] == DUPLICATE
            else f"{p['inliers']} inliers)"
        )
        for p in s["places"]
    ] or ["same place: no camera pair linked"]
    lines.append(
        f"review: views {_line(rv['views'])}; {rv['to_review']} to review; "
        f"decisions by reviewer: {_line(rv['decisions_by_reviewer'])}"
    )
    lines += [
        f"export {e['path']} ({e['created_at']}): "
        + _line({k: e[k] for k in ("train_views", "test_views", "train_sets", "test_sets")})
        for e in s["exports"]
    ] or ["exports: none"]
    lines += [
        f"training run #{t['id']} ({t['state']}) {t['run_dir']}"
        + (": " + _line({k: f"{100 * m:.2f}" for k, m in t["mAP"].items()}) if t["mAP"] else "")
        for t in s["runs"]
    ] or ["training runs: none"]
    return "\n".join(lines)


def _png(img: np.ndarray) -> str:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    return "data:image/png;base64," + base64.b64encode(buf.tobytes()).decode()


def write_html(store: Store, s: dict, path: str) -> str:
    """One self-contained HTML page: the text report and the distributions as pictures."""
    _, plain, edges = registered(store)
    rho = [x.ecc_rho for x in plain]
    move = [x.corner_err for x in plain + edges]
    ecc = EccConfig()  # the red lines: the default acceptance limits
    plots = [
        histogram(np.array(rho, float), ecc.min_rho, "ECC correlation (intensity)"),
        histogram(np.array(move, float), ecc.max_shift_px, "ECC corner movement (px)"),
    ]
    imgs = "".join(f'<img src="{_png(p)}" alt="histogram">' for p in plots)
    page = (
        f"<!doctype html><meta charset=utf-8><title>AMOS Curator report</title>"
        f"<style>body{{font:14px system-ui;margin:2em}}pre{{background:#f6f6f6;"
        f"padding:1em}}img{{margin:0 1em 1em 0}}</style><h1>AMOS Curator report</h1>"
        f"<p>{html.escape(store.path)}</p>{imgs}<pre>{html.escape(format_summary(s))}</pre>"
    )
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(page)
    return path
