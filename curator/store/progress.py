"""Store queries of stage progress: which unit of which stage was done with which
settings (`stage_state`, what resume reads) and which stage ran when (`stage_runs`)."""

from __future__ import annotations

import datetime as dt
import json

from curator.store.results import StageSummary
from curator.store.types import StageRun


def now() -> str:
    """The time now, UTC, to the second (ISO 8601): how the store stamps rows."""
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")


class ProgressQueries:
    """Mixed into `Store`: needs `self._db`, `self.write()` and `self._rows()`."""

    def stage_version(self, stage: str, key: str) -> str | None:
        """The settings fingerprint a unit of a stage (a camera, a view) was done with."""
        row = self._db.execute(
            "SELECT version FROM stage_state WHERE stage = ? AND key = ?", (stage, key)
        ).fetchone()
        return row[0] if row else None

    def stage_summaries(self, stage: str) -> list[StageSummary]:
        """The per-unit summaries a stage left (e.g. singletons per camera), in key order."""
        return [
            StageSummary(r["key"], json.loads(r["summary_json"] or "{}"))
            for r in self._rows(
                "SELECT key, summary_json FROM stage_state WHERE stage = ? ORDER BY key", (stage,)
            )
        ]

    @staticmethod
    def _forget_progress(db, stage: str, keys: list[str]) -> None:
        """Inside a write: the units `keys` of `stage` are to be done again."""
        db.conn.executemany(
            "DELETE FROM stage_state WHERE stage = ? AND key = ?", [(stage, k) for k in keys]
        )

    @staticmethod
    def _mark_done(db, stage, key, version, summary=None):
        db["stage_state"].upsert(
            {
                "stage": stage,
                "key": key,
                "version": version,
                "summary_json": json.dumps(summary or {}),
            },
            pk=("stage", "key"),
        )

    def record_stage_run(self, stage: str, config: dict, started_at: str, summary: dict) -> None:
        """Remember that a stage ran, when, with which resolved config and what it did."""
        with self.write() as db:
            db["stage_runs"].insert(
                {
                    "stage": stage,
                    "config_json": json.dumps(config),
                    "started_at": started_at,
                    "finished_at": now(),
                    "summary_json": json.dumps(summary),
                }
            )

    def stage_runs(self, limit: int = 50) -> list[StageRun]:
        """The most recent stage runs."""
        rows = self._rows("SELECT * FROM stage_runs ORDER BY id DESC LIMIT ?", (limit,))
        return [StageRun.from_row(r) for r in rows]
