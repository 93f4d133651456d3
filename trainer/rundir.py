"""The run directory: the contract between the trainer and whoever watches it (the curator).

  config.json     the resolved TrainConfig
  status.json     {state, step, total_steps, epoch, progress, heartbeat, pid, message}
                  state: starting, running, done, failed, cancelled; rewritten atomically
  metrics.jsonl   one JSON object per line: {"step", "loss", "lr", "pairs_per_s", ...} for
                  training, {"step", "epoch", "eval": {name: value}} for evaluations
  checkpoints/    epoch_<k>.pt and last.pt (model, optimiser, step, accumulators)
  model.pt        final state dict;  model.ts  the same model as TorchScript
  untrained.pt    {"fresh": state dict as initialised, "calibrated": the same weights with
                  BatchNorm statistics measured on training batches}, written at step 0
  set_losses.npz  per training dataset k: mean_edge_<k> (N_sets,), count_<k> (NaN/0 where
                  a set was not drawn in the last epoch), for loss heatmaps and reduction
  cancel          created by anyone to stop the run after the current step
  train.log       human-readable log lines
  job-config.json the config a job asked for;  stdout.log  the trainer process's output
  heatmaps/       <view>.png loss heatmaps (written by the curator when a run is done)
  matching.json   image matching of the final model, SIFT and RootSIFT (config `matching`):
                  {source: {group: {descriptor: {pairs, keypoints, matches, mma@1..10,
                  auc@1/3/5}}}}; also a metrics line {"step", "epoch", "matching": ...}

No other module spells these names: readers and writers go through `RunDir`.
"""

from __future__ import annotations

import json
import os
import time

STATES = ("starting", "running", "done", "failed", "cancelled")


class RunDir:
    """A run directory; `create=False` only reads (nothing is made on disk)."""

    CONFIG, STATUS, METRICS, LOSSES = (
        "config.json",
        "status.json",
        "metrics.jsonl",
        "set_losses.npz",
    )
    MODEL, LOG, STDOUT, JOB_CONFIG, CANCEL = (
        "model.pt",
        "train.log",
        "stdout.log",
        "job-config.json",
        "cancel",
    )
    UNTRAINED = "untrained.pt"
    MATCHING = "matching.json"

    def __init__(self, path: str, create: bool = True):
        self.path = path
        if create:
            os.makedirs(os.path.join(path, "checkpoints"), exist_ok=True)

    def file(self, name: str) -> str:
        return os.path.join(self.path, name)

    def read_json(self, name: str) -> dict | None:
        """A JSON file of the run, or None while it is absent or half-written."""
        try:
            with open(self.file(name)) as f:
                return json.load(f)
        except (FileNotFoundError, json.JSONDecodeError):
            return None

    def read_config(self) -> dict | None:
        """The resolved config (config.json) as a dict, None before the trainer wrote it."""
        return self.read_json(self.CONFIG)

    def has_run(self) -> bool:
        return os.path.exists(self.file(self.CONFIG))

    def read_losses(self) -> dict | None:
        """set_losses.npz as {name: array}, or None before the run finished an epoch."""
        import numpy as np  # numpy only where losses are read

        try:
            with np.load(self.file(self.LOSSES)) as z:
                return {k: z[k] for k in z.files}
        except (FileNotFoundError, OSError, ValueError):
            return None

    def heatmap_file(self, view: str) -> str:
        return self.file(os.path.join("heatmaps", f"{view}.png"))

    def log_tail(self, lines: int = 15) -> str:
        """The last lines of train.log ("" before there is one)."""
        try:
            with open(self.file(self.LOG)) as f:
                return "".join(f.readlines()[-lines:])
        except FileNotFoundError:
            return ""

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
        self.write_json(self.STATUS, new)
        return new

    def read_status(self) -> dict | None:
        return self.read_json(self.STATUS)

    def metric(self, **row) -> None:
        """Append one line to metrics.jsonl (a line is written whole, then flushed)."""
        with open(self.file(self.METRICS), "a") as f:
            f.write(json.dumps(row, sort_keys=True) + "\n")

    def log(self, message: str) -> None:
        line = time.strftime("%Y-%m-%d %H:%M:%S ") + message
        with open(self.file(self.LOG), "a") as f:
            f.write(line + "\n")
        print(line, flush=True)

    def cancel_requested(self) -> bool:
        return os.path.exists(self.file(self.CANCEL))

    def request_cancel(self) -> None:
        open(self.file(self.CANCEL), "w").close()


def read_metrics(path: str) -> list[dict]:
    """Rows of a run's metrics.jsonl; a torn last line (a run killed mid-write) is skipped."""
    rows = []
    try:
        with open(os.path.join(path, RunDir.METRICS)) as f:
            for line in f:
                try:
                    rows.append(json.loads(line))
                except json.JSONDecodeError:
                    continue
    except FileNotFoundError:
        pass
    return rows
