"""Store queries of the embedding maps (mixed into Store)."""

from __future__ import annotations

from curator.store.results import EMBED_STAGE
from curator.store.types import MapPoint


class MapQueries:
    """Mixed into `Store`: needs `self.write()`, `self._rows()` and the progress helpers."""

    def descriptors(self, camera_id: str) -> list[tuple[int, bytes]]:
        """Every image of a camera with a global descriptor: (image id, the descriptor as
        stored: float32 bytes), in id order."""
        return [
            (r["image_id"], r["descriptor"])
            for r in self._rows(
                "SELECT image_id, descriptor FROM appearance WHERE camera_id = ? ORDER BY image_id",
                (camera_id,),
            )
        ]

    def save_embedding(
        self, camera_id: str, points: list[tuple[int, float, float]], version: str, summary: dict
    ) -> None:
        """Replace a camera's map atomically."""
        with self.write() as db:
            self._forget_map(db, camera_id)
            db["embedding"].insert_all(
                [{"image_id": i, "camera_id": camera_id, "x": x, "y": y} for i, x, y in points]
            )
            self._mark_done(db, EMBED_STAGE, camera_id, version, summary)

    def _forget_map(self, db, camera_id: str) -> None:
        """Inside a write: a camera's map is gone, as is the embed stage's record of it."""
        db.execute("DELETE FROM embedding WHERE camera_id = ?", (camera_id,))
        self._forget_progress(db, EMBED_STAGE, [camera_id])

    def embedding(self, camera_id: str, limit: int = 20_000) -> list[MapPoint]:
        """A camera's map points (evenly subsampled to at most `limit`) with what colours
        them: the appearance cluster, the view the image is a member of (and that view's
        status), the filter verdict of sampled images, the time."""
        n = self._db.execute(
            "SELECT COUNT(*) FROM embedding WHERE camera_id = ?", (camera_id,)
        ).fetchone()[0]
        step = max(1, -(-n // limit))
        rows = self._rows(
            "SELECT e.image_id, e.x, e.y, i.taken_at, i.path, a.cluster, "
            "a.is_representative, iv.passed, "
            "(SELECT vi.view_id FROM view_images vi JOIN views v ON v.id = vi.view_id "
            " WHERE vi.image_id = e.image_id ORDER BY v.status = 'dropped', v.id LIMIT 1) "
            "AS view_id, "
            "(SELECT v.status FROM view_images vi JOIN views v ON v.id = vi.view_id "
            " WHERE vi.image_id = e.image_id ORDER BY v.status = 'dropped', v.id LIMIT 1) "
            "AS view_status "
            "FROM embedding e JOIN images i ON i.id = e.image_id "
            "LEFT JOIN appearance a ON a.image_id = e.image_id "
            "LEFT JOIN image_verdicts iv ON iv.image_id = e.image_id "
            "WHERE e.camera_id = ? AND e.image_id % ? = 0 ORDER BY e.image_id",
            (camera_id, step),
        )
        return [MapPoint.from_row(r) for r in rows]
