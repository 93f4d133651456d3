"""Store queries of the cameras that film one place (the `places` stage): the candidates'
descriptors and shared frames it reads, and the links it writes (`places`)."""

from __future__ import annotations

import os
from dataclasses import asdict

import numpy as np

from curator.store.results import PLACES_STAGE
from curator.store.types import MemberDescriptor, Place, SharedFrames, ViewDescriptors


class PlaceQueries:
    """Mixed into `Store`: needs `self._db`, `self.write()`, `self._rows()` and
    `self._mark_done()`."""

    # -- same place --------------------------------------------------------------------------
    def view_descriptors(self) -> list[ViewDescriptors]:
        """Per usable view (registered, not dropped): its camera and its registered members
        with their global descriptors, in view order."""
        rows = self._rows(
            "SELECT v.id AS view_id, v.camera_id, i.id AS image_id, i.path, c.root, "
            "a.descriptor FROM views v JOIN view_images vi ON vi.view_id = v.id "
            "JOIN images i ON i.id = vi.image_id JOIN cameras c ON c.id = v.camera_id "
            "JOIN appearance a ON a.image_id = i.id WHERE v.registered = 1 AND "
            "v.status != 'dropped' AND vi.status = 'ok' ORDER BY v.id, i.taken_at, i.path"
        )
        out: dict[int, tuple[str, list[MemberDescriptor]]] = {}
        for r in rows:
            _, members = out.setdefault(r["view_id"], (r["camera_id"], []))
            members.append(
                MemberDescriptor(
                    r["image_id"],
                    os.path.join(r["root"], r["path"]),
                    np.frombuffer(r["descriptor"], np.float32),
                )
            )
        return [ViewDescriptors(v, cam, tuple(m)) for v, (cam, m) in out.items()]

    def shared_frames(self) -> list[SharedFrames]:
        """Pairs of cameras with byte-identical readable frames (camera_a < camera_b)."""
        readable = dict(
            self._db.execute(
                "SELECT camera_id, COUNT(*) FROM images WHERE error IS NULL GROUP BY camera_id"
            )
        )
        rows = self._rows(
            "SELECT a.camera_id AS camera_a, b.camera_id AS camera_b, "
            "COUNT(DISTINCT a.sha1) AS shared FROM images a JOIN images b ON b.sha1 = a.sha1 "
            "AND b.camera_id > a.camera_id WHERE a.error IS NULL AND b.error IS NULL "
            "GROUP BY a.camera_id, b.camera_id"
        )
        return [
            SharedFrames(
                r["camera_a"],
                r["camera_b"],
                r["shared"],
                readable.get(r["camera_a"], 0),
                readable.get(r["camera_b"], 0),
            )
            for r in rows
        ]

    def save_places(self, links: list[Place], version: str, summary: dict) -> None:
        """Replace every same-place link in one transaction."""
        with self.write() as db:
            db.execute("DELETE FROM places")
            db["places"].insert_all(asdict(p) for p in links)
            self._mark_done(db, PLACES_STAGE, "all", version, summary)

    def places(self, camera_id: str | None = None) -> list[Place]:
        """Same-place links (of one camera, when given), strongest evidence first."""
        where = "WHERE camera_a = ? OR camera_b = ?" if camera_id else ""
        rows = self._rows(
            f"SELECT * FROM places {where} ORDER BY kind, inliers DESC, camera_a, camera_b",
            (camera_id, camera_id) if camera_id else (),
        )
        return [Place.from_row(r) for r in rows]
