"""Store queries of exports: each export and the patch sets it wrote (`exports`,
`patch_sets`), which loss heatmaps map back to views."""

from __future__ import annotations

import datetime as dt
import json

from curator.store.types import Export


class ExportQueries:
    """Mixed into `Store`: needs `self._db`, `self.write()` and `self._rows()`."""

    def record_export(self, path: str, params: dict, counts: dict, sets: list[dict]) -> int:
        """Remember an export and the patch sets it wrote (for loss heatmaps later)."""
        with self.write() as db:
            export_id = (
                db["exports"]
                .insert(
                    {
                        "path": path,
                        "params_json": json.dumps(params),
                        "counts_json": json.dumps(counts),
                        "created_at": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
                    }
                )
                .last_pk
            )
            db["patch_sets"].insert_all(
                [{**s, "export_id": export_id} for s in sets], batch_size=5000
            )
            return export_id

    def exports(self) -> list[Export]:
        """Recorded exports, newest first."""
        return [
            Export(
                r["id"],
                r["path"],
                json.loads(r["params_json"] or "{}"),
                json.loads(r["counts_json"] or "{}"),
                r["created_at"],
            )
            for r in self._rows("SELECT * FROM exports ORDER BY id DESC")
        ]

    def exported_views(self, export_id: int) -> dict[int, int]:
        """Patch sets per view of one export ({view id: sets})."""
        return dict(
            self._db.execute(
                "SELECT view_id, COUNT(*) FROM patch_sets WHERE export_id = ? GROUP BY view_id",
                (export_id,),
            ).fetchall()
        )
