"""The run directory: the contract between the trainer and whoever watches it (the curator).

  config.json     the resolved TrainConfig
  status.json     {state, step, total_steps, epoch, progress, heartbeat, pid, message}
                  state: starting, running, done, failed, cancelled; rewritten atomically
  metrics.jsonl   one JSON object per line: {"step", "loss", "lr", "pairs_per_s", ...} for
                  training, {"step", "epoch", "eval": {name: value}} for evaluations
  checkpoints/    epoch_<k>.pt and last.pt (model, optimiser, step, accumulators)
  model.pt        final state dict;  model.ts  the same model as TorchScript
  set_losses.npz  per training dataset k: mean_edge_<k> (N_sets,), count_<k> (NaN/0 where
                  a set was not drawn in the last epoch), for loss heatmaps and reduction
  cancel          created by anyone to stop the run after the current step
  train.log       human-readable log lines
"""
from __future__ import annotations

import json
import os
import time

STATES = ("starting", "running", "done", "failed", "cancelled")


class RunDir:
    def __init__(self, path: str):
        self.path = path
        os.makedirs(os.path.join(path, "checkpoints"), exist_ok=True)

    def file(self, name: str) -> str:
        return os.path.join(self.path, name)

    def write_json(self, name: str, obj) -> None:
        """Write atomically (temporary name, then rename): a reader never sees half a file."""
        tmp = self.file(f".{name}.tmp-{os.getpid()}")
        with open(tmp, "w") as f:
            json.dump(obj, f, indent=2, sort_keys=True)
        os.replace(tmp, self.file(name))

    def status(self, state: str, **fields) -> dict:
        """Rewrite status.json; `heartbeat` is the time of this call."""
        assert state in STATES, state
        old = self.read_status() or {}
        new = {**old, **fields, "state": state, "heartbeat": time.time(), "pid": os.getpid()}
        self.write_json("status.json", new)
        return new

    def read_status(self) -> dict | None:
        try:
            with open(self.file("status.json")) as f:
                return json.load(f)
        except (FileNotFoundError, json.JSONDecodeError):
            return None

    def metric(self, **row) -> None:
        """Append one line to metrics.jsonl (a line is written whole, then flushed)."""
        with open(self.file("metrics.jsonl"), "a") as f:
            f.write(json.dumps(row, sort_keys=True) + "\n")

    def log(self, message: str) -> None:
        line = time.strftime("%Y-%m-%d %H:%M:%S ") + message
        with open(self.file("train.log"), "a") as f:
            f.write(line + "\n")
        print(line, flush=True)

    def cancel_requested(self) -> bool:
        return os.path.exists(self.file("cancel"))

    def request_cancel(self) -> None:
        open(self.file("cancel"), "w").close()


def read_metrics(path: str) -> list[dict]:
    """Rows of a run's metrics.jsonl; a torn last line (a run killed mid-write) is skipped."""
    rows = []
    try:
        with open(os.path.join(path, "metrics.jsonl")) as f:
            for line in f:
                try:
                    rows.append(json.loads(line))
                except json.JSONDecodeError:
                    continue
    except FileNotFoundError:
        pass
    return rows
