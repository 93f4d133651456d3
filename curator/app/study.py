"""Handlers of the Train tab's "which views to train on" section: start a `subsets` job
from the training form (its config, the first chosen export) and show the newest study as
it fills in (its plot and table, `trainer.subsets`)."""

from __future__ import annotations

import json
import os

import numpy as np
import pandas as pd

from curator.app import jobs
from curator.app.services import Services
from curator.app.text import md_text
from trainer.subsets import figures, plot

DEFAULT_MATCHING = ["real"]  # when the training config names no source: the photographs


def parse_numbers(text: str, what: str) -> list[int]:
    """ "4, 8" -> [4, 8]; a ValueError naming `what` for anything else."""
    try:
        values = [int(x) for x in str(text).replace(" ", "").split(",") if x]
    except ValueError:
        raise ValueError(f"{what}: whole numbers separated by commas, got {text!r}") from None
    if not values:
        raise ValueError(f"{what}: give at least one")
    return values


def start_study(
    sv: Services, config_text: str, exports: list[str], sizes: str, rules: list[str], seeds: str
) -> str:
    """Queue the study of the first chosen export with the training config shown; the
    message says what happened (or what is wrong)."""
    try:
        cfg = json.loads(config_text or "{}")
        if not isinstance(cfg, dict):
            raise ValueError("the training config must be a JSON object")
        if not exports:
            raise ValueError("choose an export above: the study picks views of its train set")
        cfg.pop("datasets", None)  # each run trains on its subset of the export
        cfg["pca_dataset"] = -1 if cfg.get("pca_dim", 0) == 0 else 0
        cfg["matching"] = cfg.get("matching") or DEFAULT_MATCHING
        cfg.update(
            export=os.path.dirname(os.path.abspath(exports[0])),
            sizes=parse_numbers(sizes, "views per subset"),
            rules=list(rules or []),
            seeds=parse_numbers(seeds, "seeds"),
        )
    except (ValueError, json.JSONDecodeError) as exc:
        return f"**Not started:** {md_text(exc)}"
    return jobs.start_job(sv, "subsets", json.dumps(cfg), "{}")


def _newest(sv: Services):
    """(job, study dict) of the newest `subsets` job that has written a study, or None."""
    for job in sv.store.jobs(100):
        if job.kind != "subsets":
            continue
        folder = job.params.get("run_dir") or sv.workspace.run_dir(job.id)
        try:
            with open(os.path.join(folder, "study.json")) as f:
                return job, json.load(f)
        except (OSError, ValueError):
            if job.state in ("queued", "running"):
                return job, None
    return None


def study_stamp(sv: Services) -> str:
    """Changes when the newest study's figures do (its plot and table are sent only then)."""
    found = _newest(sv)
    if found is None:
        return ""
    job, study = found
    runs = sum(len(s["runs"]) for s in study["subsets"]) if study else 0
    return f"{job.id}:{job.state}:{runs}"


def study_view(sv: Services) -> tuple[str, np.ndarray | None, pd.DataFrame]:
    """(a line on the newest study, its plot, its table: model MMA@3 / AUC@3 per subset
    and condition, each seed, beside RootSIFT)."""
    found = _newest(sv)
    if found is None:
        return "No study yet.", None, pd.DataFrame()
    job, study = found
    head = f"Study job **#{job.id}** ({job.state}"
    if job.state in ("queued", "running"):
        head += f", {md_text(job.message or '')}"
    if study is None:
        return head + "): no run finished yet.", None, pd.DataFrame()
    runs = sum(len(s["runs"]) for s in study["subsets"])
    head += (
        f"): {runs} runs on {md_text(study['export'])} ({int(study['views'])} train views). "
        "The plot: the model's MMA@3 px against the number of views it trained on, a line "
        "per rule, the seeds' range as bars, SIFT and RootSIFT dashed."
    )
    mma, auc = figures(study, "mma@3"), figures(study, "auc@3")
    rows = [
        {
            "subset": f"{m['rule']} ({m['views']} views)",
            "pairs": f"{m['source']}: {m['group']}",
            "MMA@3 % per seed": " / ".join(f"{100 * x:.1f}" for x in m["model"]),
            "spread": round(100 * (max(m["model"]) - min(m["model"])), 1)
            if len(m["model"]) > 1
            else None,
            "RootSIFT MMA@3 %": round(100 * m["rootsift"], 1),
            "AUC@3 % per seed": " / ".join(f"{100 * x:.1f}" for x in a["model"]),
            "RootSIFT AUC@3 %": round(100 * a["rootsift"], 1),
        }
        for m, a in zip(mma, auc)
    ]
    return head, plot(study), pd.DataFrame(rows)
