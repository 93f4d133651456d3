"""Handlers of the Jobs and Train pages: queue jobs from config forms, list jobs and runs,
a run's curves, evaluations, heatmaps and model file. Plain functions of `Services` that
return what the components show; the state lives in the store, so a reload or a server
restart shows the same."""

from __future__ import annotations

import html
import json
import os
import re
import time
from dataclasses import asdict

import pandas as pd

from curator import heatmaps
from curator import jobs as jobq
from curator import runs as runs_mod
from curator.app.services import Services
from curator.app.text import md_text
from curator.stages.registry import STAGES
from curator.store import StoreError
from curator.store.types import Job
from pipeline.config import field_info, fields_of, read_json, to_dict
from trainer.config import TrainConfig, presets
from trainer.rundir import RunDir

STAGE_KINDS = tuple(n for n, s in STAGES.items() if n != "train")  # the Jobs tab's stages
TRAIN_CHOICES = ("combine", "model", "sampler", "positives")  # the Train tab's widgets


def _json(obj) -> str:
    return json.dumps(obj, indent=2, sort_keys=True)


def _default_inputs(sv: Services, kind: str) -> dict:
    st = STAGES[kind]
    inputs: dict = {"workers": 1, "executor": ""} if st.parallel else {}
    for i in st.inputs:
        if i.kind == "flag":
            inputs[i.name] = False  # nothing destructive is a default (overwrite included)
        elif i.name == "archive":
            roots = sorted({os.path.dirname(c.root) for c in sv.store.cameras()})
            inputs[i.name] = roots[0] if roots else ""
        elif i.name == "out":
            inputs[i.name] = sv.workspace.default_export()
    return inputs


def settings_table(cls: type) -> str:
    """Every setting of a config as a markdown table: name, default, limits, meaning."""
    rows = ["| setting | default | allowed | what it does |", "|---|---|---|---|"]
    for f in fields_of(cls):
        allowed = (
            ", ".join(map(str, f.choices))
            if f.choices
            else " – ".join("" if v is None else str(v) for v in (f.lo, f.hi))
            if (f.lo, f.hi) != (None, None)
            else ""
        )
        rows.append(
            f"| `{f.path}` | `{json.dumps(f.default)}` | {allowed} | {f.about.replace('|', '/')} |"
        )
    return "\n".join(rows)


def _last_settings(sv: Services, kind: str) -> dict:
    """The settings the last export (or filter run, an Apply in the Cameras tab included)
    was made with: the form starts from them, so a newcomer's first click repeats what is in
    effect instead of silently undoing it."""
    if kind == "filter" and (stored := sv.store.verdict_config()) is not None:
        return to_dict(stored)
    if kind != "export" or not sv.store.exports():
        return jobq.default_config(kind)
    return jobq.default_config(kind) | sv.store.exports()[0].params


def stage_form(sv: Services, kind: str) -> tuple[str, str, str]:
    """(config JSON, inputs JSON, settings explained) for a stage kind: its defaults, or for
    the export the settings of the last export."""
    inputs = "\n".join(f"- `{i.name}`: {i.about}" for i in STAGES[kind].inputs)
    if STAGES[kind].parallel:
        inputs += (
            "\n- `workers`, `executor`: where the units run: empty, the worker's own "
            "(`worker --executor`; else `workers` local processes); `local:N`; "
            "`cluster` (the Dask cluster the worker was started with)"
        )
    about = (
        f"**{kind}**: {STAGES[kind].about}.\n\n"
        + (f"Inputs:\n{inputs}\n\n" if inputs else "")
        + settings_table(STAGES[kind].config)
    )
    return _json(_last_settings(sv, kind)), _json(_default_inputs(sv, kind)), about


def start_job(sv: Services, kind: str, config_text: str, inputs_text: str) -> str:
    """Queue a job from the form; the message says what happened (or what is wrong)."""
    try:
        config = json.loads(config_text or "{}")
        inputs = json.loads(inputs_text or "{}")
        if not isinstance(inputs, dict):
            raise ValueError("the inputs must be a JSON object")
        jid = jobq.submit(sv.store, kind, config, roots=sv.roots, **inputs)
    except (ValueError, TypeError, json.JSONDecodeError, StoreError) as exc:
        return f"**Not started:** {md_text(exc)}"  # it may quote a path or a name
    return f"Queued {kind} job **#{jid}**; a worker picks it up within a second."


def _age(t: float | None) -> str:
    if not t:
        return ""
    s = time.time() - t
    return f"{s:.0f} s ago" if s < 120 else f"{s / 60:.0f} min ago"


JOB_COLUMNS = [
    "id",
    "kind",
    "state",
    "progress",
    "result",
    "took",
    "started",
    "runs on",
    "message",
    "log",
]
_DASHBOARD = re.compile(r"^https?://[A-Za-z0-9.\-\[\]:]+(/[A-Za-z0-9._/\-]*)?$")


def _result(job: Job) -> str:
    res = job.result or {}
    if job.state != "done" or not isinstance(res, dict):
        return ""
    return ", ".join(
        f"{k} {v}"
        for k, v in res.items()
        if not isinstance(v, (dict, list)) and k not in ("path", "note", "run_dir")
    )[:160]


def jobs_table(sv: Services, limit: int = 30) -> pd.DataFrame:
    """Newest jobs: state, progress, what a finished one did, how long it took, its log.
    Selecting a row offers to cancel that job."""
    rows = []
    for j in sv.store.jobs(limit):
        end = j.finished_at or (time.time() if j.state == "running" else None)
        took = f"{end - j.started_at:.0f} s" if end and j.started_at else ""
        rows.append(
            {
                "id": j.id,
                "kind": j.kind,
                "state": j.state,
                "progress": f"{100 * (j.progress or 0):.0f} %",
                "result": _result(j),
                "took": took,
                "started": _age(j.started_at),
                "runs on": j.executor or "",
                "message": j.message,
                "log": j.log_path or "",
            }
        )
    return pd.DataFrame(rows, columns=JOB_COLUMNS)


def dashboards(sv: Services, limit: int = 30) -> str:
    """Markdown links to the Dask dashboards of running jobs (only well-formed http(s)
    addresses the worker recorded; nothing else of a job is rendered as markdown)."""
    links = sorted(
        {
            (j.dashboard, j.executor)
            for j in sv.store.jobs(limit)
            if j.state == "running" and j.dashboard and _DASHBOARD.match(j.dashboard)
        }
    )
    return " · ".join(
        f"Watch the cluster (`{on.replace('`', '')}`): [Dask dashboard]({url})" for url, on in links
    )


def cancel(sv: Services, job_id) -> str:
    try:
        state = sv.store.cancel_job(int(job_id))
    except (TypeError, ValueError):
        return "Give a job id."
    except StoreError as exc:
        return f"⚠ {exc}"
    if state is None:
        return f"No job #{job_id}."
    return f"Job #{int(job_id)}: {state}" + (" (stopping)" if state == "running" else "")


# -- training ----------------------------------------------------------------------------


def export_choices(sv: Services) -> list[str]:
    """Train files of the recorded exports (newest first) that still exist."""
    return runs_mod.train_files(sv.store)


def train_choices() -> dict[str, list]:
    """The values the Train tab's dropdowns offer (from the config's declared choices)."""
    return {
        k: list(field_info(TrainConfig, k).choices)
        for k in TRAIN_CHOICES
        if field_info(TrainConfig, k).choices
    }


def preset_values(preset: str) -> dict:
    """The Train tab's widget values of a preset (what the widgets show when it is chosen)."""
    cfg = TrainConfig.load(preset)
    return {k: getattr(cfg, k) for k in TRAIN_CHOICES}


def _with_exports(datasets: list, exports: list[str], pca: int) -> tuple[list, int]:
    """A preset's datasets with `exports` where its first AMOS dataset was (its other AMOS
    datasets dropped, the rest kept in order), and the index of the dataset the PCA is fitted
    on moved with it (-1 stays -1; a PCA on a replaced AMOS dataset goes to the first
    export)."""
    out, moved, placed = [], -1, False
    for i, d in enumerate(datasets):
        amos = not isinstance(d, dict) or d.get("kind", "amos") == "amos"
        if amos and not placed:
            start, placed = len(out), True
            out += [{"path": p, "kind": "amos", "frequency": 1.0} for p in exports]
        if i == pca:
            moved = start if amos else len(out)
        if not amos:
            out.append(d)
    if not placed:
        out = [{"path": p, "kind": "amos", "frequency": 1.0} for p in exports] + out
        moved = pca + len(exports) if pca >= 0 else -1
    return out, moved if pca >= 0 else -1


def compose_train(preset: str, exports: list[str], **choices) -> str:
    """The training config the Train form describes, as JSON (validated): the preset with
    the chosen exports in place of its AMOS datasets (its other datasets, e.g. Liberty, stay),
    and the widget values (`combine`, `model`, `sampler`, `positives`) where they differ from
    the preset's, so a preset is never replaced by widget defaults."""
    data = read_json(presets()[preset])
    if exports:
        data["datasets"], data["pca_dataset"] = _with_exports(
            data.get("datasets", []), exports, data.get("pca_dataset", -1)
        )
        data["test"] = [t for t in map(runs_mod.test_file_of, exports) if t]
    base = preset_values(preset)
    changed = {k: v for k, v in choices.items() if k in TRAIN_CHOICES and v != base[k]}
    if "positives" in changed:
        changed["positives"] = int(changed["positives"])
    return TrainConfig.from_dict({**data, **changed}).to_json()


def start_training(sv: Services, config_text: str) -> str:
    return start_job(sv, "train", config_text, "{}")


def _eval_of(summary: dict | None, descriptor: str) -> dict:
    return ((summary or {}).get("eval") or {}).get(descriptor) or {}


def runs_table(sv: Services) -> pd.DataFrame:
    """Runs side by side: the settings that differ between them, the last loss and the
    evaluations; the SIFT baseline (same test patches) as its own row."""
    runs = sv.store.runs()
    if not runs:
        return pd.DataFrame(columns=["run", "state"])
    keys = sorted({k for r in runs for k in r.config})
    differing = [
        k
        for k in keys
        if len({json.dumps(r.config.get(k), sort_keys=True) for r in runs}) > 1
        or len(runs) == 1
        and k in ("model", "sampler", "batch_size", "epochs", "lr")
    ]
    rows = []
    for r in runs:
        row = {"run": r.id, "state": r.state}
        row.update(
            {
                k: json.dumps(r.config.get(k))
                if isinstance(r.config.get(k), (list, dict))
                else r.config.get(k)
                for k in differing
            }
        )
        row["last loss"] = round((r.summary or {}).get("loss", float("nan")), 4)
        for name, v in _eval_of(r.summary, "model").items():
            row[f"{name} (mAP %)"] = round(100 * v, 2)
        rows.append(row)
    sift = next((_eval_of(r.summary, "sift") for r in runs if _eval_of(r.summary, "sift")), {})
    if sift:
        rows.append(
            {
                "run": "SIFT",
                "state": "baseline",
                **{f"{n} (mAP %)": round(100 * v, 2) for n, v in sift.items()},
            }
        )
    return pd.DataFrame(rows)


def run_choices(sv: Services) -> list[tuple[str, int]]:
    return [(f"#{r.id} {r.config.get('model')} · {r.state}", r.id) for r in sv.store.runs()]


def run_state(sv: Services, run_id: int | None) -> str | None:
    run = sv.store.run(int(run_id)) if run_id else None
    return run.state if run else None


def curves(sv: Services, run_id: int | None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(loss curve, learning-rate curve) of a run as step/value frames."""
    empty = pd.DataFrame({"step": [], "value": []})
    if not run_id:
        return empty, empty
    loss = pd.DataFrame([asdict(m) for m in sv.store.run_metrics(int(run_id), "loss")])
    lr = pd.DataFrame([asdict(m) for m in sv.store.run_metrics(int(run_id), "lr")])
    return (loss if len(loss) else empty), (lr if len(lr) else empty)


def run_detail(sv: Services, run_id: int | None) -> tuple[str, pd.DataFrame, str, str | None]:
    """(status line, evaluations per epoch, log tail, model file or None) of a run."""
    if not run_id:
        return "No run selected.", pd.DataFrame(), "", None
    run = sv.store.run(int(run_id))
    if run is None:
        return f"No run #{run_id}.", pd.DataFrame(), "", None
    st = (run.summary or {}).get("status", {})
    rate = sv.store.run_metrics(run.id, "pairs_per_s")
    subset = int(run.config.get("eval_max_sets") or 0)
    scope = f"first {subset} sets per test view" if subset else "every test set"
    line = (
        f"**Run #{run.id}** · {run.state} · evaluated on {scope} · "
        f"step {st.get('step', 0)} of "
        f"{st.get('total_steps', '?')} ({100 * st.get('progress', 0):.0f} %)"
        + (f" · {rate[-1].value:.0f} pairs/s" if rate else "")
        + f" · `{run.run_dir}`"
    )
    evals = [m for m in sv.store.run_metrics(run.id) if m.key.startswith("eval/")]
    table = pd.DataFrame(
        [
            {
                "step": m.step,
                "descriptor": m.key.split("/")[1],
                "benchmark": "/".join(m.key.split("/")[2:]),
                "mAP %": round(100 * m.value, 2),
            }
            for m in evals
        ]
    )
    rundir = RunDir(run.run_dir, create=False)
    model = rundir.file(RunDir.MODEL)
    return line, table, rundir.log_tail(), model if os.path.exists(model) else None


def cancel_run(sv: Services, run_id: int | None) -> str:
    run = sv.store.run(int(run_id)) if run_id else None
    if not run or not run.job_id:
        return "This run was not started as a job here."
    return cancel(sv, run.job_id)


def heatmap_views(sv: Services, run_id: int | None) -> tuple[list[str], str]:
    """(view names by share of high-loss sets, an HTML list whose items open the view's
    review page when clicked)."""
    rows = heatmaps.view_losses(sv.store, int(run_id)) if run_id else []
    items = "".join(
        f'<div class="amos-loss-row" data-view="{r["view_id"]}">'
        f"<b>{html.escape(str(r['view']))}</b> · "
        f"{100 * r['high_share']:.0f} % of {r['sets']} sets above "
        f"{r['margin']:.1f} · "
        f'mean {r["mean_loss"]:.3f} <span class="amos-open">review →</span></div>'
        for r in rows
        if r["view_id"]
    )
    body = (
        f'<div class="amos-loss-list">{items}</div>'
        if items
        else "<p>No per-set losses yet: they are written when a run finishes.</p>"
    )
    return [r["view"] for r in rows], body


def heatmap_image(sv: Services, run_id: int | None, view: str | None):
    """The heatmap of one view as an RGB array (or None)."""
    if not run_id or not view:
        return None
    img = heatmaps.heatmap(sv.store, int(run_id), view)
    return None if img is None else img[:, :, ::-1]


def heatmap_scale(sv: Services, run_id: int | None) -> str:
    """The heading of the heatmap panel with the run's colour scale."""
    run = sv.store.run(int(run_id)) if run_id else None
    margin = float(run.config.get("loss_margin", 1.0)) if run else 1.0
    return f"### Loss per set (mean edge + margin): {heatmaps.scale_text(margin)}"
