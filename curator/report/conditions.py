"""Where each acquisition condition goes (synthetic truth): the frames of kept cameras ->
appearance representatives -> members of their camera's kept view -> registered -> in views
of the latest export. AMOS Patches exist for illumination and weather change, so a pipeline
that keeps only daylight shows up here as a night row with a recall of 0."""

from __future__ import annotations

import numpy as np

from curator.store import Store
from pipeline.conditions import CLASSES, of_members
from pipeline.register import corner_displacement

CONDITIONS = ("clear", "overcast", "rain", "snow", "fog", "dusk", "night")
WEATHER = ("overcast", "rain", "snow", "fog")
STEPS = ("representatives", "in_kept_view", "registered", "exported")  # each loses frames
COLUMNS = ("frames", "no_view", "other_viewpoint") + STEPS


def conditions_of(flags: list[str]) -> list[str]:
    """The conditions a truth frame counts under: its weather (clear when none) and its time
    of day (dusk/dawn, night) when not daylight."""
    weather = [f for f in flags if f in WEATHER] or ["clear"]
    return weather + [f for f in ("dusk", "night") if f in flags]


def _camera(store: Store, camera_id: str, timgs: dict, exported: dict) -> dict:
    """For one kept camera: the image ids at each funnel step, the true viewpoint of its kept
    view, and per registered image its corner error against the true homography."""
    out = {
        "representatives": {r.image.id for r in store.representatives(camera_id)},
        "in_kept_view": set(),
        "registered": set(),
        "exported": set(),
        "view": None,
        "err": {},
    }
    for v in store.views(camera_id=camera_id):
        if v.registered is None and v.status == "dropped":
            continue  # a cluster the views stage did not keep
        members = store.view_members(v.id)
        ref = timgs.get(members[0].path)
        out["view"] = ref and ref["view"]
        for m in members:
            out["in_kept_view"].add(m.image_id)
            if not (v.usable and m.status == "ok"):
                continue
            out["registered"].add(m.image_id)
            if v.id in exported:
                out["exported"].add(m.image_id)
            t = timgs.get(m.path)
            if ref and t and m is not members[0] and t["view"] == ref["view"]:
                H_true = np.array(t["H"]) @ np.linalg.inv(np.array(ref["H"]))
                out["err"][m.image_id] = corner_displacement(m.H_refined, H_true, m.size)
    return out


def condition_funnel(store: Store, truth: dict) -> dict[str, dict]:
    """Per condition, the counts of `COLUMNS` over frames whose scene is visible (truth
    `visible`, true when absent), `recall` = registered / frames of the kept viewpoint, and the
    registration error of those frames against the truth (median, p95, px). Two columns hold
    the frames the thesis' one-view-per-camera rule leaves out whatever their condition:
    `no_view`, frames of a camera none of whose viewpoints is large enough to be its view
    (e.g. a camera switching between three), and `other_viewpoint`, frames of a switching
    camera's other viewpoints."""
    rows = {c: dict.fromkeys(COLUMNS, 0) for c in CONDITIONS}
    errors = {c: [] for c in CONDITIONS}
    exports = store.exports()
    exported = store.exported_views(exports[0].id) if exports else {}
    for cam in store.cameras("kept"):
        timgs = truth["cameras"].get(cam.id, {}).get("images", {})
        sets = _camera(store, cam.id, timgs, exported)
        for im in store.camera_images(cam.id):
            t = timgs.get(im.path)
            if (
                t is None
                or not t.get("visible", True)
                or any(f.startswith("corrupt") for f in t["flags"])
            ):
                continue
            for c in conditions_of(t["flags"]):
                row = rows[c]
                row["frames"] += 1
                row["no_view"] += sets["view"] is None
                row["other_viewpoint"] += sets["view"] is not None and t["view"] != sets["view"]
                for col in STEPS:
                    row[col] += im.id in sets[col]
                if im.id in sets["err"]:
                    errors[c].append(sets["err"][im.id])
    for c, row in rows.items():
        n = row["frames"] - row["no_view"] - row["other_viewpoint"]
        row["recall"] = row["registered"] / n if n else None
        e = errors[c]
        row["err_median_px"] = float(np.median(e)) if e else None
        row["err_p95_px"] = float(np.percentile(e, 95)) if e else None
    return rows


def format_condition_funnel(rows: dict[str, dict]) -> str:
    """The funnel as a table, one row per condition, the recall last."""
    head = (
        "condition "
        + " ".join(f"{c.replace('_', ' '):>15}" for c in COLUMNS)
        + "  error px (median / p95)  recall"
    )
    lines = [
        "per condition (kept cameras, visible frames; a frame counts under its weather "
        "and its time of day; recall = registered / frames of the kept viewpoint):",
        head,
    ]
    for c, r in rows.items():
        rec = "   —" if r["recall"] is None else f"{r['recall']:.2f}"
        err = (
            "—"
            if r["err_median_px"] is None
            else f"{r['err_median_px']:.3f} / {r['err_p95_px']:.3f}"
        )
        lines.append(
            f"{c:<9} " + " ".join(f"{r[k]:>15}" for k in COLUMNS) + f"  {err:>24}  {rec:>6}"
        )
    return "\n".join(lines)


TRUE_LIGHT = ("day", "dusk", "fog", "night")  # truth's side of the light table


def light_table(store: Store, truth: dict) -> dict[str, dict[str, int]]:
    """How the measured light (`pipeline.conditions`) of the members of kept views compares
    with the truth: {truth light: {measured class: frames}}. A frame's truth light is night,
    else fog, else dusk (daylight < 0.9), else day; frames the truth marks invisible are left
    out."""
    out = {t: dict.fromkeys(CLASSES, 0) for t in TRUE_LIGHT}
    for v in store.views():
        if v.registered is None and v.status == "dropped":
            continue
        timgs = truth["cameras"].get(v.camera_id, {}).get("images", {})
        members = store.view_members(v.id)
        for m, light in zip(members, of_members(members)):
            t = timgs.get(m.path)
            if light is None or t is None or not t.get("visible", True):
                continue
            flags = t["flags"]
            true = next((f for f in ("night", "fog", "dusk") if f in flags), "day")
            out[true][light] += 1
    return out


def format_light_table(table: dict[str, dict[str, int]]) -> str:
    """The light table, truth in rows, measured classes in columns."""
    lines = [
        "measured light of kept views' members (rows: truth; columns: pipeline.conditions):",
        "truth   " + "".join(f"{c:>8}" for c in CLASSES),
    ]
    lines += [f"{t:<8}" + "".join(f"{row[c]:>8}" for c in CLASSES) for t, row in table.items()]
    return "\n".join(lines)
