"""Store queries of the review app: paged grids by key, view pages, and the append-only
decisions log with the view state derived from it."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import fields, replace

from curator.store.types import CameraTile, Decision, ViewState, ViewTile

# grid orders: name -> (the sort value, ORDER BY, the key expression, how the next page
# compares). Views without a quality (never registered) sort last in both directions.
_UP, _DOWN = "COALESCE(v.quality, 2.0)", "COALESCE(v.quality, -2.0)"
ORDERS = {
    "id": ("v.id", "v.id", "v.id", ">"),
    "quality ↑": (_UP, f"{_UP}, v.id", f"({_UP}, v.id)", ">"),
    "quality ↓": (_DOWN, f"{_DOWN} DESC, v.id DESC", f"({_DOWN}, v.id)", "<"),
}
ORDERS["quality"] = ORDERS["quality ↑"]
FILTERS = {
    # a camera rejected since its views were made (an Apply in the Cameras tab) leaves the
    # queue with them: nobody reviews what will not be exported
    "to review": "v.status = 'auto' AND v.registered = 1 AND "
    "(SELECT status FROM cameras c WHERE c.id = v.camera_id) != 'rejected'",
    "accepted": "v.status = 'accepted'",
    "rejected": "v.status = 'rejected'",
    "dropped": "v.status = 'dropped'",
    "all": "1",
}


class ReviewQueries:
    """Mixed into `Store`: needs `self._db`, `self.write()` and `self._rows()`."""

    def view_page(
        self,
        status: str = "to review",
        split: str | None = None,
        order: str = "id",
        after: tuple | None = None,
        limit: int = 200,
    ) -> list[ViewTile]:
        """One page of the views grid, by key (`after` = the last row's `key(order)`), never
        OFFSET."""
        where, args = [FILTERS[status]], []
        if split:
            where.append("v.split = ?"), args.append(split)
        sort_key, cols, key, cmp = ORDERS[order]
        if after is not None:
            marks = ", ".join("?" * len(after))
            where.append(f"{key} {cmp} ({marks})" if len(after) > 1 else f"{key} {cmp} ?")
            args += list(after)
        rows = self._rows(
            "SELECT v.id, v.camera_id, v.status, v.split, v.reason, v.n_images, v.quality, "
            f"{sort_key} AS sort_key, "
            "(SELECT MAX(d.id) FROM decisions d WHERE d.view_id = v.id) AS version, "
            "i.path AS ref_path, i.sha1 AS ref_sha1, c.root FROM views v "
            "JOIN images i ON i.id = v.reference_image_id JOIN cameras c ON c.id = v.camera_id "
            f"WHERE {' AND '.join(where)} ORDER BY {cols} LIMIT ?",
            args + [limit],
        )
        return [ViewTile.from_row(r) for r in rows]

    def camera_page(self, after: str | None = None, limit: int = 200) -> list[CameraTile]:
        """One page of the cameras grid by id, each with its verdict and a sample image."""
        rows = self._rows(
            "SELECT c.id, c.status, c.reason, c.n_images, c.root, cv.n_sampled, cv.n_passed, "
            "(SELECT i.path FROM image_stats s JOIN images i ON i.id = s.image_id "
            " LEFT JOIN image_verdicts v ON v.image_id = s.image_id "
            " WHERE i.camera_id = c.id AND s.error IS NULL "
            " ORDER BY v.passed DESC, i.id LIMIT 1) AS sample_path "
            "FROM cameras c LEFT JOIN camera_verdicts cv ON cv.camera_id = c.id "
            "WHERE c.id > ? ORDER BY c.id LIMIT ?",
            (after or "", limit),
        )
        return [CameraTile.from_row(r) for r in rows]

    def view_count(self, status: str = "to review") -> int:
        """How many views a grid filter holds."""
        return self._db.execute(f"SELECT COUNT(*) FROM views v WHERE {FILTERS[status]}").fetchone()[
            0
        ]

    def view_neighbour(
        self,
        view_id: int,
        step: int,
        status: str = "to review",
        free_for: str | None = None,
        at: float = 0.0,
    ) -> int | None:
        """The id of the next (step > 0) or previous view in id order within a filter; with
        `free_for`, skipping views another reviewer holds a lease on at time `at`."""
        op, direction = (">", "ASC") if step > 0 else ("<", "DESC")
        where, args = f"{FILTERS[status]} AND v.id {op} ?", [view_id]
        if free_for is not None:
            where += (
                " AND v.id NOT IN (SELECT view_id FROM view_leases WHERE client != ? AND until > ?)"
            )
            args += [free_for, at]
        row = self._db.execute(
            f"SELECT v.id FROM views v WHERE {where} ORDER BY v.id {direction} LIMIT 1", args
        ).fetchone()
        return row[0] if row else None

    def claim_view(
        self, after: int, step: int, status: str, client: str, at: float, seconds: float
    ) -> int | None:
        """The next (previous) view after `after` in a filter that no other reviewer holds,
        leased to `client` for `seconds` from `at` (epoch seconds); one transaction, so two
        reviewers asking at once are handed different views. A client holds one lease."""
        with self.write() as db:
            db.execute("DELETE FROM view_leases WHERE client = ? OR until <= ?", (client, at))
            vid = self.view_neighbour(after, step, status, free_for=client, at=at)
            if vid is not None:
                db["view_leases"].upsert(
                    {"view_id": vid, "client": client, "until": at + seconds}, pk="view_id"
                )
            return vid

    def status_counts(self) -> dict[str, dict[str, int]]:
        """Counts per status of cameras and views (for the overview)."""
        cams = dict(self._db.execute("SELECT status, COUNT(*) FROM cameras GROUP BY status"))
        views = dict(self._db.execute("SELECT status, COUNT(*) FROM views GROUP BY status"))
        return {"cameras": cams, "views": views}

    # -- decisions ---------------------------------------------------------------------------
    def decisions(self, view_id: int) -> list[Decision]:
        """Every decision on a view, oldest first."""
        rows = self._rows("SELECT * FROM decisions WHERE view_id = ? ORDER BY id", (view_id,))
        return [Decision.from_row(r) for r in rows]

    def decided_views(self, client: str, limit: int = 200) -> list[int]:
        """Views `client` decided on, the most recent decision first (each view once)."""
        rows = self._rows(
            "SELECT view_id, MAX(id) AS last FROM decisions WHERE client = ? "
            "AND action != 'undo' GROUP BY view_id ORDER BY last DESC LIMIT ?",
            (client, limit),
        )
        return [r["view_id"] for r in rows]

    def reviewer_counts(self) -> dict[str, int]:
        """Decisions per reviewer (undos included: they are work too)."""
        return dict(
            self._db.execute(
                "SELECT COALESCE(client, '?'), COUNT(*) FROM decisions "
                "GROUP BY client ORDER BY 2 DESC"
            ).fetchall()
        )

    def record_decision(
        self,
        view_id: int,
        make_row: Callable[[list[Decision]], Decision | None],
        fold: Callable[[list[Decision]], ViewState],
    ) -> Decision | None:
        """Append a decision and apply the view state it leads to, in one transaction.

        `make_row(history)` builds the new decision from the view's decisions so far (None:
        no-op); `fold(history)` derives the view's state from all of them. Because both run
        under the write lock, two tabs deciding at once cannot lose a decision.
        """
        with self.write() as db:
            history = self.decisions(view_id)
            row = make_row(history)
            if row is None:
                return None
            values = {f.name: getattr(row, f.name) for f in fields(Decision) if f.name != "id"}
            values["view_id"] = view_id
            row = replace(row, view_id=view_id, id=db["decisions"].insert(values).last_pk)
            state = fold([*history, row])
            db.execute(
                "UPDATE views SET status = ?, reason = ?, split = ?, "
                "registered = COALESCE(?, registered) WHERE id = ?",
                (state.status, state.reason, state.split, state.registered, view_id),
            )
            excluded = sorted(state.excluded)
            marks = ",".join("?" * len(excluded)) or "NULL"
            db.execute(
                f"UPDATE view_images SET status = CASE WHEN image_id IN ({marks}) "
                "THEN 'excluded' ELSE 'ok' END WHERE view_id = ? "
                "AND status IN ('ok', 'excluded')",
                (*excluded, view_id),
            )
            db.execute(
                "UPDATE views SET n_images = (SELECT COUNT(*) FROM view_images "
                "WHERE view_id = ? AND status = 'ok') WHERE id = ?",
                (view_id, view_id),
            )
            return row

    def reviewed(self) -> tuple[set[str], set[int]]:
        """(cameras, views) a person has decided on: the pipeline never recomputes them."""
        rows = self._rows(
            "SELECT DISTINCT v.camera_id, v.id FROM decisions d JOIN views v ON v.id = d.view_id"
        )
        return {r["camera_id"] for r in rows}, {r["id"] for r in rows}

    def decision_ids(self, view_ids: list[int]) -> list[int]:
        """Ids of the decisions on these views (what an export was based on)."""
        if not view_ids:
            return []
        marks = ",".join("?" * len(view_ids))
        return [
            r["id"]
            for r in self._rows(
                f"SELECT id FROM decisions WHERE view_id IN ({marks}) ORDER BY id", view_ids
            )
        ]
