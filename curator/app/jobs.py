"""Handlers of the Jobs and Train pages: queue jobs from config forms, list jobs and runs,
a run's curves, evaluations, heatmaps and model file. Plain functions of `Services` that
return what the components show; the state lives in the store, so a reload or a server
restart shows the same."""
from __future__ import annotations

import json
import os
import time

import pandas as pd

from curator import jobs as jobq
from curator import runs as runs_mod
from curator.app.services import Services
from curator.config import describe
from trainer.config import SAMPLERS, TrainConfig, presets

STAGE_KINDS = ("ingest", "filter", "cluster", "views", "register", "export")


def _json(obj) -> str:
    return json.dumps(obj, indent=2, sort_keys=True)


def stage_form(sv: Services, kind: str) -> tuple[str, str, str]:
    """(config JSON with defaults, inputs JSON, settings explained) for a stage kind."""
    cfg = jobq.KINDS[kind].config()
    inputs: dict = {"workers": 1}
    if kind == "ingest":
        roots = sorted({os.path.dirname(c["root"]) for c in sv.store.cameras()})
        inputs["archive"] = roots[0] if roots else ""
    if kind == "export":
        inputs.update(out=os.path.join(os.path.dirname(sv.store.path), "export"),
                      overwrite=True)
    about = "\n".join(f"    {line}" for line in describe(cfg))
    return _json(jobq.default_config(kind)), _json(inputs), about


def start_job(sv: Services, kind: str, config_text: str, inputs_text: str) -> str:
    """Queue a job from the form; the message says what happened (or what is wrong)."""
    try:
        config = json.loads(config_text or "{}")
        inputs = json.loads(inputs_text or "{}")
        jid = jobq.submit(sv.store, kind, config, **inputs)
    except (ValueError, TypeError, json.JSONDecodeError) as exc:
        return f"**Not started:** {exc}"
    return f"Queued {kind} job **#{jid}**; a worker picks it up within a second."


def _age(t: float | None) -> str:
    if not t:
        return ""
    s = time.time() - t
    return f"{s:.0f} s ago" if s < 120 else f"{s / 60:.0f} min ago"


def jobs_table(sv: Services, limit: int = 30) -> pd.DataFrame:
    """Newest jobs with state, progress and message."""
    rows = [{"id": j["id"], "kind": j["kind"], "state": j["state"],
             "progress": f"{100 * (j['progress'] or 0):.0f} %", "message": j["message"],
             "started": _age(j["started_at"]),
             "heartbeat / ended": _age(j["heartbeat_at"] if j["state"] == "running"
                                       else j["finished_at"])}
            for j in sv.store.jobs(limit)]
    return pd.DataFrame(rows, columns=["id", "kind", "state", "progress", "message",
                                       "started", "heartbeat / ended"])


def cancel(sv: Services, job_id) -> str:
    try:
        state = sv.store.cancel_job(int(job_id))
    except (TypeError, ValueError):
        return "Give a job id."
    if state is None:
        return f"No job #{job_id}."
    return f"Job #{int(job_id)}: {state}" + (" (stopping)" if state == "running" else "")


# -- training ----------------------------------------------------------------------------

def export_choices(sv: Services) -> list[str]:
    """Train files of the recorded exports (newest first) that still exist."""
    return runs_mod.train_files(sv.store)


def compose_train(preset: str, exports: list[str], combine: str, model: str, sampler: str,
                  positives: int) -> str:
    """The training config the Train form describes, as JSON (validated)."""
    with open(presets()[preset]) as f:
        data = json.load(f)
    if exports:
        data["datasets"] = [{"path": p, "kind": "amos", "frequency": 1.0} for p in exports]
        tests = [os.path.join(os.path.dirname(p), "test_patches.pt") for p in exports]
        data["test"] = [t for t in tests if os.path.exists(t)]
    data.update(combine=combine, model=model, sampler=sampler, positives=int(positives))
    cfg = TrainConfig.from_dict(data)
    return cfg.to_json()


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
    keys = sorted({k for r in runs for k in r["config"]})
    differing = [k for k in keys if len({json.dumps(r["config"].get(k), sort_keys=True)
                                         for r in runs}) > 1 or len(runs) == 1 and k in
                 ("model", "sampler", "batch_size", "epochs", "lr")]
    rows = []
    for r in runs:
        row = {"run": r["id"], "state": r["state"]}
        row.update({k: json.dumps(r["config"].get(k)) if isinstance(r["config"].get(k),
                    (list, dict)) else r["config"].get(k) for k in differing})
        row["last loss"] = round((r["summary"] or {}).get("loss", float("nan")), 4)
        for name, v in _eval_of(r["summary"], "model").items():
            row[f"{name} (mAP %)"] = round(100 * v, 2)
        rows.append(row)
    sift = next((_eval_of(r["summary"], "sift") for r in runs if _eval_of(r["summary"],
                                                                           "sift")), {})
    if sift:
        rows.append({"run": "SIFT", "state": "baseline",
                     **{f"{n} (mAP %)": round(100 * v, 2) for n, v in sift.items()}})
    return pd.DataFrame(rows)


def run_choices(sv: Services) -> list[tuple[str, int]]:
    return [(f"#{r['id']} {r['config'].get('model')} · {r['state']}", r["id"])
            for r in sv.store.runs()]


def run_state(sv: Services, run_id: int | None) -> str | None:
    run = sv.store.run(int(run_id)) if run_id else None
    return run["state"] if run else None


def curves(sv: Services, run_id: int | None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(loss curve, learning-rate curve) of a run as step/value frames."""
    empty = pd.DataFrame({"step": [], "value": []})
    if not run_id:
        return empty, empty
    loss = pd.DataFrame(sv.store.run_metrics(int(run_id), "loss"))
    lr = pd.DataFrame(sv.store.run_metrics(int(run_id), "lr"))
    return (loss if len(loss) else empty), (lr if len(lr) else empty)


def run_detail(sv: Services, run_id: int | None) -> tuple[str, pd.DataFrame, str, str | None]:
    """(status line, evaluations per epoch, log tail, model file or None) of a run."""
    if not run_id:
        return "No run selected.", pd.DataFrame(), "", None
    run = sv.store.run(int(run_id))
    if run is None:
        return f"No run #{run_id}.", pd.DataFrame(), "", None
    st = (run["summary"] or {}).get("status", {})
    rate = sv.store.run_metrics(run["id"], "pairs_per_s")
    line = (f"**Run #{run['id']}** · {run['state']} · step {st.get('step', 0)} of "
            f"{st.get('total_steps', '?')} ({100 * st.get('progress', 0):.0f} %)"
            + (f" · {rate[-1]['value']:.0f} pairs/s" if rate else "")
            + f" · `{run['run_dir']}`")
    evals = [m for m in sv.store.run_metrics(run["id"]) if m["key"].startswith("eval/")]
    table = pd.DataFrame([{"step": m["step"], "descriptor": m["key"].split("/")[1],
                           "benchmark": "/".join(m["key"].split("/")[2:]),
                           "mAP %": round(100 * m["value"], 2)} for m in evals])
    log = ""
    try:
        with open(os.path.join(run["run_dir"], "train.log")) as f:
            log = "".join(f.readlines()[-15:])
    except FileNotFoundError:
        pass
    model = os.path.join(run["run_dir"], "model.pt")
    return line, table, log, model if os.path.exists(model) else None


def cancel_run(sv: Services, run_id: int | None) -> str:
    run = sv.store.run(int(run_id)) if run_id else None
    if not run or not run["job_id"]:
        return "This run was not started as a job here."
    return cancel(sv, run["job_id"])


def heatmap_views(sv: Services, run_id: int | None) -> tuple[list[str], str]:
    """(view names by share of high-loss sets, an HTML list whose items open the view's
    review page when clicked)."""
    rows = runs_mod.view_losses(sv.store, int(run_id)) if run_id else []
    items = "".join(
        f'<div class="amos-loss-row" data-view="{r["view_id"]}">'
        f'<b>{r["view"]}</b> · {100 * r["high_share"]:.0f} % of {r["sets"]} sets above 1.0 · '
        f'mean {r["mean_loss"]:.3f} <span class="amos-open">review →</span></div>'
        for r in rows if r["view_id"])
    html = (f'<div class="amos-loss-list">{items}</div>' if items else
            "<p>No per-set losses yet: they are written when a run finishes.</p>")
    return [r["view"] for r in rows], html


def heatmap_image(sv: Services, run_id: int | None, view: str | None):
    """The heatmap of one view as an RGB array (or None)."""
    if not run_id or not view:
        return None
    img = runs_mod.heatmap(sv.store, int(run_id), view)
    return None if img is None else img[:, :, ::-1]
