"""Handlers of the Train tab's image-matching section: a finished run's `matching.json`
(mirrored into its summary) as a table per source and group, and MMA against the threshold
(docs/matching.md)."""

from __future__ import annotations

import pandas as pd

from curator.app.services import Services

MATCHING_COLUMNS = (("mma@1", "MMA@1 %"), ("mma@3", "MMA@3 %"), ("mma@5", "MMA@5 %"))
AUC_COLUMNS = (("auc@1", "AUC@1 %"), ("auc@3", "AUC@3 %"), ("auc@5", "AUC@5 %"))


BASELINES = ("sift", "rootsift")  # shown first: the rows the model must beat


def _matching_of(sv: Services, run_id: int | None) -> dict:
    """The run's matching results in reading order (the run directory stores its JSON with
    sorted keys): per source, the groups with "all" last, the baselines before the model."""
    run = sv.store.run(int(run_id)) if run_id else None
    found = (run.summary or {}).get("matching") if run else None
    if not isinstance(found, dict):
        return {}
    out = {}
    for source, groups in found.items():
        if not isinstance(groups, dict) or "error" in groups:
            out[source] = groups if isinstance(groups, dict) else {"error": str(groups)}
            continue
        order = sorted(groups, key=lambda g: g == "all")
        out[source] = {
            g: dict(
                sorted(
                    groups[g].items(),
                    key=lambda kv: BASELINES.index(kv[0]) if kv[0] in BASELINES else 9,
                )
            )
            for g in order
        }
    return out


def matching_table(sv: Services, run_id: int | None) -> pd.DataFrame:
    """The run's image matching (config `matching`, docs/matching.md): per source and group
    of pairs, the model beside SIFT and RootSIFT at the same keypoints — MMA (with the
    matches it counts), corner-error AUC."""
    rows = []
    for source, groups in _matching_of(sv, run_id).items():
        if "error" in groups:  # a source the trainer could not read: said, not tabulated
            rows.append({"pairs": f"{source}: {groups['error']}", "descriptor": "-"})
            continue
        for group, descs in groups.items():
            for name, r in descs.items():
                row = {"pairs": f"{source}: {group} ({r.get('pairs', 0)})", "descriptor": name}
                row.update({label: round(100 * r.get(k, 0.0), 1) for k, label in MATCHING_COLUMNS})
                row["matches"] = round(r.get("matches", 0.0), 1)
                row.update({label: round(100 * r.get(k, 0.0), 1) for k, label in AUC_COLUMNS})
                rows.append(row)
    return pd.DataFrame(rows)


def mma_curves(sv: Services, run_id: int | None) -> pd.DataFrame:
    """MMA against the threshold (1..10 px) per descriptor, over all pairs of each source."""
    rows = []
    for source, groups in _matching_of(sv, run_id).items():
        if "error" in groups:
            continue
        descs = groups.get("all") or next(iter(groups.values()), {})
        for name, r in descs.items():
            for t in range(1, 11):
                if f"mma@{t}" in r:
                    rows.append(
                        {
                            "threshold (px)": t,
                            "MMA %": round(100 * r[f"mma@{t}"], 2),
                            "descriptor": f"{name} · {source}",
                        }
                    )
    return pd.DataFrame(rows, columns=["threshold (px)", "MMA %", "descriptor"])
