"""Job queue and training-run queries (mixed into Store).

A job is claimed with one `UPDATE ... RETURNING` inside `BEGIN IMMEDIATE`, so two workers
never get the same row. Running jobs carry a heartbeat; `reap_orphans` settles the jobs of
dead workers (failed, or queued again when the job says so) and touches no other row.
"""

from __future__ import annotations

import json
import secrets
import time
from collections.abc import Callable
from dataclasses import fields

from curator.store.types import Job, Metric, Run, SetLoss

JOB_STATES = ("queued", "running", "done", "failed", "cancelled")
FINAL_STATES = JOB_STATES[2:]


def _job(row: dict | None) -> Job | None:
    if row is None:
        return None
    row = dict(row)
    row["params"] = json.loads(row.pop("params_json") or "{}")
    row["result"] = json.loads(row.pop("result_json") or "null")
    return Job(**{f.name: row.get(f.name) for f in fields(Job)})


def _run(row: dict) -> Run:
    return Run(
        row["id"],
        row["job_id"],
        row["run_dir"],
        row["state"],
        json.loads(row["config_json"] or "{}"),
        json.loads(row["summary_json"] or "null"),
        row["created_at"],
        row["updated_at"],
    )


class JobQueries:
    # -- jobs ------------------------------------------------------------------------------
    def enqueue_job(self, kind: str, params: dict, on_orphan: str = "fail") -> int:
        """Queue a job; `on_orphan` (fail / requeue) says what happens if its worker dies."""
        if on_orphan not in ("fail", "requeue"):
            raise ValueError("on_orphan must be fail or requeue")
        with self.write() as db:
            return (
                db["jobs"]
                .insert(
                    {
                        "kind": kind,
                        "params_json": json.dumps(params, sort_keys=True),
                        "state": "queued",
                        "progress": 0.0,
                        "message": "queued",
                        "cancel_requested": 0,
                        "on_orphan": on_orphan,
                        "attempts": 0,
                        "created_at": time.time(),
                    }
                )
                .last_pk
            )

    def claim_job(
        self, worker: str, pid: int, kinds: tuple[str, ...] | None = None, job_id: int | None = None
    ) -> Job | None:
        """Atomically take the oldest queued job (of `kinds`, or exactly `job_id`, if given)
        for this worker. The job comes with a fresh `claim_token`: a worker writes for the job
        through a store whose `fence` is (job id, token), so after a takeover it cannot."""
        where, params = "state = 'queued'", []
        if job_id is not None:
            where += " AND id = ?"
            params.append(job_id)
        if kinds:
            where += f" AND kind IN ({', '.join('?' * len(kinds))})"
            params += list(kinds)
        now = time.time()
        with self.write() as db:
            cur = db.execute(
                "UPDATE jobs SET state = 'running', worker = ?, pid = ?, started_at = ?, "
                "heartbeat_at = ?, attempts = attempts + 1, message = 'started', "
                "claim_token = ? "
                f"WHERE id = (SELECT id FROM jobs WHERE {where} ORDER BY id LIMIT 1) "
                "RETURNING *",
                [worker, pid, now, now, secrets.token_hex(8), *params],
            )
            cols = [c[0] for c in cur.description]
            row = cur.fetchone()
        return _job(dict(zip(cols, row))) if row else None

    def heartbeat_job(
        self, job_id: int, progress: float | None = None, message: str | None = None
    ) -> bool:
        """Record liveness (and progress); returns True when cancelling was requested."""
        sets, params = ["heartbeat_at = ?"], [time.time()]
        if progress is not None:
            sets.append("progress = ?")
            params.append(float(progress))
        if message is not None:
            sets.append("message = ?")
            params.append(message)
        with self.write() as db:
            db.execute(
                f"UPDATE jobs SET {', '.join(sets)} WHERE id = ? AND state = 'running'",
                [*params, job_id],
            )
            row = db.execute("SELECT cancel_requested FROM jobs WHERE id = ?", [job_id]).fetchone()
        return bool(row and row[0])

    def job_runs_on(self, job_id: int, executor: str, dashboard: str | None) -> None:
        """Record where a running job's units run (and the dashboard showing them)."""
        with self.write() as db:
            db.execute(
                "UPDATE jobs SET executor = ?, dashboard = ? WHERE id = ?",
                [executor, dashboard, job_id],
            )

    def finish_job(
        self, job_id: int, state: str, message: str, result=None, log_path: str | None = None
    ) -> None:
        """Settle a running job as done, failed or cancelled."""
        if state not in FINAL_STATES:
            raise ValueError(f"a job ends as one of {', '.join(FINAL_STATES)}, not {state!r}")
        with self.write() as db:
            db.execute(
                "UPDATE jobs SET state = ?, message = ?, result_json = ?, "
                "finished_at = ?, progress = CASE WHEN ? = 'done' THEN 1.0 "
                "ELSE progress END, log_path = COALESCE(?, log_path) "
                "WHERE id = ? AND state = 'running'",
                [state, message, json.dumps(result), time.time(), state, log_path, job_id],
            )

    def set_job_log(self, job_id: int, log_path: str) -> None:
        with self.write() as db:
            db.execute("UPDATE jobs SET log_path = ? WHERE id = ?", [log_path, job_id])

    def cancel_job(self, job_id: int) -> str | None:
        """Cancel: a queued job is cancelled at once, a running one is flagged for its
        worker (which stops within seconds). Returns the job's state after the call."""
        with self.write() as db:
            db.execute(
                "UPDATE jobs SET state = 'cancelled', message = 'cancelled before it "
                "started', finished_at = ? WHERE id = ? AND state = 'queued'",
                [time.time(), job_id],
            )
            db.execute(
                "UPDATE jobs SET cancel_requested = 1, message = 'cancelling' "
                "WHERE id = ? AND state = 'running'",
                [job_id],
            )
            row = db.execute("SELECT state FROM jobs WHERE id = ?", [job_id]).fetchone()
        return row[0] if row else None

    def reap_orphans(self, is_dead: Callable[[Job], bool]) -> list[int]:
        """Settle running jobs whose worker `is_dead(job)`: failed, or queued again when the
        job was enqueued with on_orphan='requeue'. Returns their ids."""
        reaped = []
        with self.write() as db:
            rows = self._rows("SELECT * FROM jobs WHERE state = 'running'")
            for job in map(_job, rows):
                if not is_dead(job):
                    continue
                if job.on_orphan == "requeue" and not job.cancel_requested:
                    db.execute(
                        "UPDATE jobs SET state = 'queued', worker = NULL, pid = NULL, "
                        "claim_token = NULL, message = 'requeued: its worker died' "
                        "WHERE id = ?",
                        [job.id],
                    )
                else:
                    db.execute(
                        "UPDATE jobs SET state = 'failed', finished_at = ?, "
                        "claim_token = NULL, message = 'its worker died' WHERE id = ?",
                        [time.time(), job.id],
                    )
                reaped.append(job.id)
        return reaped

    def job(self, job_id: int) -> Job | None:
        rows = self._rows("SELECT * FROM jobs WHERE id = ?", [job_id])
        return _job(rows[0]) if rows else None

    def jobs(self, limit: int = 50, kind: str | None = None) -> list[Job]:
        """Newest first."""
        if kind:
            rows = self._rows(
                "SELECT * FROM jobs WHERE kind = ? ORDER BY id DESC LIMIT ?", [kind, limit]
            )
        else:
            rows = self._rows("SELECT * FROM jobs ORDER BY id DESC LIMIT ?", [limit])
        return [_job(r) for r in rows]

    # -- training runs (mirrored from run directories) -------------------------------------
    def upsert_run(
        self,
        run_dir: str,
        job_id: int | None,
        config: dict,
        state: str,
        summary: dict | None = None,
    ) -> int:
        """Create or update the row of a run directory; returns its id."""
        with self.write() as db:
            row = db.execute("SELECT id FROM runs WHERE run_dir = ?", [run_dir]).fetchone()
            values = {
                "run_dir": run_dir,
                "job_id": job_id,
                "state": state,
                "config_json": json.dumps(config, sort_keys=True),
                "summary_json": json.dumps(summary),
                "updated_at": time.time(),
            }
            if row:
                db["runs"].update(row[0], values)
                return row[0]
            return db["runs"].insert({**values, "created_at": time.time()}).last_pk

    def add_run_metrics(self, run_id: int, rows: list[tuple[int, str, float]]) -> None:
        """(step, key, value) rows; a repeat of a known (step, key) is ignored (mirroring
        the same metrics.jsonl twice changes nothing)."""
        if not rows:
            return
        with self.write() as db:
            db["run_metrics"].insert_all(
                [{"run_id": run_id, "step": s, "key": k, "value": v} for s, k, v in rows],
                ignore=True,
            )

    def set_run_losses(
        self, run_id: int, export_id: int | None, edges: list[tuple[int, float, int]]
    ) -> None:
        """Per-set mean edges of a run's last epoch: (set index in train file, edge, count)."""
        with self.write() as db:
            db.execute("DELETE FROM set_losses WHERE run_id = ?", [run_id])
            db["set_losses"].insert_all(
                [
                    {
                        "run_id": run_id,
                        "export_id": export_id,
                        "set_index": i,
                        "mean_edge": e,
                        "count": c,
                    }
                    for i, e, c in edges
                ]
            )

    def runs(self, limit: int = 100) -> list[Run]:
        """Training runs, newest first."""
        return [_run(r) for r in self._rows("SELECT * FROM runs ORDER BY id DESC LIMIT ?", [limit])]

    def run(self, run_id: int) -> Run | None:
        """One training run, or None."""
        rows = self._rows("SELECT * FROM runs WHERE id = ?", [run_id])
        return _run(rows[0]) if rows else None

    def run_metrics(self, run_id: int, key: str | None = None) -> list[Metric]:
        """A run's metric values by step (one key, or all of them by step and key)."""
        if key:
            rows = self._rows(
                "SELECT step, key, value FROM run_metrics WHERE run_id = ? AND "
                "key = ? ORDER BY step",
                [run_id, key],
            )
        else:
            rows = self._rows(
                "SELECT step, key, value FROM run_metrics WHERE run_id = ? ORDER BY step, key",
                [run_id],
            )
        return [Metric(r["step"], r["key"], r["value"]) for r in rows]

    def run_losses(self, run_id: int) -> list[SetLoss]:
        """A finished run's per-set losses, by set index."""
        rows = self._rows(
            "SELECT set_index, mean_edge, count, export_id FROM set_losses "
            "WHERE run_id = ? ORDER BY set_index",
            [run_id],
        )
        return [SetLoss(r["set_index"], r["mean_edge"], r["count"], r["export_id"]) for r in rows]
