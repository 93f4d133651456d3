"""Store queries of the pipeline stages (ingest, filter, cluster, views, register): the
tables they write (`cameras`, `images`, `data_roots`, `image_stats`, `image_verdicts`,
`camera_verdicts`, `appearance`, `views`, `view_images`, `overlays`) and what they read."""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from dataclasses import asdict, fields

import numpy as np

from curator.store.results import (
    CLUSTER_STAGE,
    REGISTER_STAGE,
    VIEWS_STAGE,
    CameraSelection,
    ClusteredImage,
    MemberRefinement,
    NewView,
    Overlays,
    ViewOutcome,
)
from curator.store.types import (
    Camera,
    CameraSample,
    FailedImage,
    Image,
    MemberRegistration,
    Representative,
    SampledImage,
    View,
    ViewMember,
    encode_h,
)
from pipeline.config import ConfigError, from_dict, to_dict
from pipeline.filters import FilterConfig, ImageStats


class PipelineQueries:
    """Mixed into `Store`: needs `self._db`, `self.write()` and `self._rows()`."""

    # -- cameras and images (ingest) ---------------------------------------------------------
    def add_cameras(self, cameras: list[tuple[str, str]]) -> None:
        """Register (camera_id, root) pairs; existing cameras keep their state."""
        with self.write() as db:
            db.conn.executemany(
                "INSERT INTO cameras (id, root) VALUES (?, ?) "
                "ON CONFLICT(id) DO UPDATE SET root = excluded.root",
                cameras,
            )

    def image_index(self, camera_id: str) -> dict[str, tuple[int, int]]:
        """path -> (bytes, mtime_ns) of the images already known for a camera."""
        cur = self._db.execute(
            "SELECT path, bytes, mtime_ns FROM images WHERE camera_id = ?", (camera_id,)
        )
        return {p: (b, m) for p, b, m in cur}

    def add_images(self, camera_id: str, records: Iterable) -> None:
        """Insert new image records (or refresh changed files) and update camera counts.

        One transaction per camera: a killed ingest keeps whole cameras only.
        """
        rows = [
            (
                camera_id,
                r.path,
                r.taken_at,
                r.width,
                r.height,
                r.format,
                r.bytes,
                r.mtime_ns,
                r.sha1,
                r.error,
            )
            for r in records
        ]
        with self.write() as db:
            # A changed file invalidates what was measured on it.
            keys = [(camera_id, r[1]) for r in rows]
            for table in ("image_verdicts", "image_stats"):
                db.conn.executemany(
                    f"DELETE FROM {table} WHERE image_id IN (SELECT id FROM "
                    "images WHERE camera_id = ? AND path = ?)",
                    keys,
                )
            db.conn.executemany(
                "INSERT INTO images (camera_id, path, taken_at, width, height, format, bytes, "
                "mtime_ns, sha1, error) VALUES (?,?,?,?,?,?,?,?,?,?) "
                "ON CONFLICT(camera_id, path) DO UPDATE SET taken_at=excluded.taken_at, "
                "width=excluded.width, height=excluded.height, format=excluded.format, "
                "bytes=excluded.bytes, mtime_ns=excluded.mtime_ns, sha1=excluded.sha1, "
                "error=excluded.error",
                rows,
            )
            n, bad = db.execute(
                "SELECT COUNT(*), COUNT(error) FROM images WHERE camera_id = ?", (camera_id,)
            ).fetchone()
            db.execute(
                "UPDATE cameras SET n_images = ?, n_unreadable = ? WHERE id = ?",
                (n, bad, camera_id),
            )
            if n == 0:
                db.execute(
                    "UPDATE cameras SET reason = ? WHERE id = ? AND status = 'pending'",
                    ("camera folder contains no images", camera_id),
                )

    def data_roots(self) -> list[str]:
        """The folders a person allowed as data (archives, export targets), sorted."""
        return [r["path"] for r in self._rows("SELECT path FROM data_roots ORDER BY path")]

    def add_data_root(self, path: str, source: str) -> None:
        """Allow a folder as data; only the CLI and `serve --data-root` call this, never a
        job (a job may only use folders that are already allowed)."""
        with self.write() as db:
            db.execute(
                "INSERT OR IGNORE INTO data_roots (path, source) VALUES (?, ?)", (path, source)
            )

    def cameras(self, status: str | None = None) -> list[Camera]:
        """Cameras in id order, optionally only those with a given status."""
        if status is None:
            rows = self._rows("SELECT * FROM cameras ORDER BY id")
        else:
            rows = self._rows("SELECT * FROM cameras WHERE status = ? ORDER BY id", (status,))
        return [Camera.from_row(r) for r in rows]

    def camera(self, camera_id: str) -> Camera | None:
        """One camera, or None."""
        rows = self._rows("SELECT * FROM cameras WHERE id = ?", (camera_id,))
        return Camera.from_row(rows[0]) if rows else None

    def archive_roots(self, extra: str | None = None) -> list[str]:
        """The folders the store's cameras (and `extra`, about to be ingested) lie in,
        absolute: what a stage's workers must be able to read."""
        roots = [os.path.dirname(r["root"]) for r in self._rows("SELECT root FROM cameras")]
        return sorted({os.path.abspath(p) for p in (*roots, extra) if p})

    def camera_images(self, camera_id: str) -> list[Image]:
        """All images of a camera in time order (file name order when untimed)."""
        rows = self._rows(
            "SELECT * FROM images WHERE camera_id = ? ORDER BY taken_at IS NULL, taken_at, path",
            (camera_id,),
        )
        return [Image.from_row(r) for r in rows]

    def image_errors(self) -> list[FailedImage]:
        """Every image recorded with an error, with its camera."""
        rows = self._rows(
            "SELECT camera_id, path, error FROM images WHERE error IS NOT NULL "
            "ORDER BY camera_id, path"
        )
        return [FailedImage.from_row(r) for r in rows]

    # -- camera selection (filter) ---------------------------------------------------------
    def filter_is_current(self, camera_id: str, stats_version: str, n_images: int) -> bool:
        """True if the camera's statistics were computed with these settings on these files."""
        row = self._db.execute(
            "SELECT stats_version, n_images FROM camera_verdicts WHERE camera_id = ?", (camera_id,)
        ).fetchone()
        return row is not None and row[0] == stats_version and row[1] == n_images

    def save_camera_selection(self, selection: CameraSelection, stats: list[ImageStats]) -> None:
        """Replace a camera's statistics (measured with `selection.stats_version`) and
        verdicts in one transaction."""
        with self.write() as db:
            self._clear_selection(db, selection.camera_id)
            db["image_stats"].insert_all(
                {**asdict(s), "stats_version": selection.stats_version} for s in stats
            )
            self._save_verdicts(db, selection)

    def save_rethreshold(self, selections: list[CameraSelection]) -> None:
        """New verdicts for many cameras (statistics untouched), atomically."""
        with self.write() as db:
            for selection in selections:
                db.conn.executemany(
                    "DELETE FROM image_verdicts WHERE image_id = ?",
                    [(v.image_id,) for v in selection.images],
                )
                self._save_verdicts(db, selection)

    @staticmethod
    def _clear_selection(db, camera_id):
        ids = "SELECT id FROM images WHERE camera_id = ?"
        db.execute(f"DELETE FROM image_verdicts WHERE image_id IN ({ids})", (camera_id,))
        db.execute(f"DELETE FROM image_stats WHERE image_id IN ({ids})", (camera_id,))
        db.execute("DELETE FROM camera_verdicts WHERE camera_id = ?", (camera_id,))

    @staticmethod
    def _save_verdicts(db, sel: CameraSelection):
        db["image_verdicts"].insert_all(
            {"image_id": v.image_id, "passed": int(v.passed), "fails": ",".join(v.fails)}
            for v in sel.images
        )
        v = sel.verdict
        row = {
            "camera_id": sel.camera_id,
            "stats_version": sel.stats_version,
            "config_json": json.dumps(to_dict(sel.config), sort_keys=True),
            "n_images": sel.n_images,
            "n_unreadable": sel.n_unreadable,
            "n_repeated": sel.n_repeated,
            "n_sampled": v.n_sampled,
            "n_passed": v.n_passed,
            "kept": int(v.kept),
            "reason": v.reason,
            "codes": ",".join(v.codes),
        }
        db["camera_verdicts"].upsert(row, pk="camera_id")
        db.execute(
            "UPDATE cameras SET status = ?, reason = ? WHERE id = ?",
            ("kept" if v.kept else "rejected", v.reason, sel.camera_id),
        )

    def selection_inputs(self) -> list[CameraSample]:
        """Per filtered camera: its counts and its sampled images' statistics and sizes."""
        out = []
        for cv in self._rows("SELECT * FROM camera_verdicts ORDER BY camera_id"):
            rows = self._rows(
                "SELECT s.*, i.width, i.height FROM image_stats s "
                "JOIN images i ON i.id = s.image_id WHERE i.camera_id = ? "
                "ORDER BY s.image_id",
                (cv["camera_id"],),
            )
            names = [f.name for f in fields(ImageStats)]
            out.append(
                CameraSample(
                    cv["camera_id"],
                    cv["stats_version"],
                    cv["n_images"],
                    cv["n_unreadable"],
                    cv["n_repeated"],
                    tuple(ImageStats(**{k: r[k] for k in names}) for r in rows),
                    {r["image_id"]: (r["width"], r["height"]) for r in rows},
                )
            )
        return out

    def sampled_images(self, camera_id: str) -> list[SampledImage]:
        """A camera's sampled images with their statistics and verdicts (passing first)."""
        rows = self._rows(
            "SELECT i.*, s.lap_var, s.mean_luma, s.sky_frac, s.dyn_score, "
            "s.error AS stats_error, v.passed, v.fails FROM image_stats s "
            "JOIN images i ON i.id = s.image_id "
            "LEFT JOIN image_verdicts v ON v.image_id = s.image_id "
            "WHERE i.camera_id = ? ORDER BY v.passed DESC, i.taken_at, i.path",
            (camera_id,),
        )
        return [SampledImage.from_row(r) for r in rows]

    @staticmethod
    def _decided(db, camera_id: str | None = None, view_id: int | None = None) -> bool:
        """Whether a person has decided on a view (of the camera): checked inside the write
        that would replace or overwrite it, since a stage reads the reviewed views when it
        starts and a decision may land while it computes."""
        if view_id is not None:
            sql, arg = "SELECT 1 FROM decisions WHERE view_id = ? LIMIT 1", view_id
        else:
            sql = (
                "SELECT 1 FROM decisions d JOIN views v ON v.id = d.view_id "
                "WHERE v.camera_id = ? LIMIT 1"
            )
            arg = camera_id
        return db.execute(sql, (arg,)).fetchone() is not None

    def _drop_views(self, db, camera_id):
        views = "SELECT id FROM views WHERE camera_id = ?"
        view_ids = [str(r[0]) for r in db.execute(views, (camera_id,))]
        self._forget_progress(db, REGISTER_STAGE, view_ids)
        db.execute(f"DELETE FROM view_images WHERE view_id IN ({views})", (camera_id,))
        db.execute("DELETE FROM views WHERE camera_id = ?", (camera_id,))
        self._forget_progress(db, VIEWS_STAGE, [camera_id])
        db.execute("DELETE FROM overlays WHERE camera_id = ?", (camera_id,))

    # -- appearance clustering ---------------------------------------------------------------
    def save_appearance(
        self, camera_id: str, images: list[ClusteredImage], version: str, summary: dict
    ) -> bool:
        """Replace a camera's clusters (and everything computed from them) atomically;
        False (nothing written) when a person decided on one of its views meanwhile."""
        with self.write() as db:
            if self._decided(db, camera_id=camera_id):
                return False
            self._drop_views(db, camera_id)
            db.execute("DELETE FROM appearance WHERE camera_id = ?", (camera_id,))
            db["appearance"].insert_all(
                {
                    "image_id": im.image_id,
                    "camera_id": camera_id,
                    "cluster": im.cluster,
                    "is_representative": int(im.is_representative),
                    "descriptor": np.asarray(im.descriptor, np.float32).tobytes(),
                }
                for im in images
            )
            self._mark_done(db, CLUSTER_STAGE, camera_id, version, summary)
            return True

    def forget_clusters(self, camera_id: str) -> None:
        """Remove a camera's clusters and views (it is no longer kept), unless a person
        has decided on one of its views."""
        with self.write() as db:
            if self._decided(db, camera_id=camera_id):
                return
            self._drop_views(db, camera_id)
            self._forget_map(db, camera_id)
            db.execute("DELETE FROM appearance WHERE camera_id = ?", (camera_id,))
            self._forget_progress(db, CLUSTER_STAGE, [camera_id])

    def clustered_cameras(self) -> list[str]:
        """Cameras that have appearance clusters."""
        return [
            r["camera_id"]
            for r in self._rows("SELECT DISTINCT camera_id FROM appearance ORDER BY camera_id")
        ]

    def representatives(self, camera_id: str) -> list[Representative]:
        """The representative images of a camera (time order), with their descriptors."""
        rows = self._rows(
            "SELECT i.*, a.descriptor FROM appearance a "
            "JOIN images i ON i.id = a.image_id "
            "WHERE a.camera_id = ? AND a.is_representative = 1 "
            "ORDER BY i.taken_at, i.path",
            (camera_id,),
        )
        return [Representative.from_row(r) for r in rows]

    def overlays(self) -> dict[str, list[list[int]]]:
        """camera id -> boxes ([x0, y0, x1, y1], image pixels) of its burnt-in overlays, for
        every camera the views stage looked at (no boxes: none found)."""
        return {
            r["camera_id"]: json.loads(r["boxes_json"] or "[]")
            for r in self._rows("SELECT camera_id, boxes_json FROM overlays")
        }

    def overlay(self, camera_id: str) -> list[list[int]]:
        """Boxes of one camera's burnt-in overlays ([] when none were found)."""
        rows = self._rows("SELECT boxes_json FROM overlays WHERE camera_id = ?", (camera_id,))
        return json.loads(rows[0]["boxes_json"] or "[]") if rows else []

    # -- viewpoint clustering ----------------------------------------------------------------
    def save_views(
        self,
        camera_id: str,
        views: list[NewView],
        version: str,
        summary: dict,
        overlays: Overlays | None = None,
    ) -> bool:
        """Replace a camera's views (and the overlays found on it). False (nothing written)
        when a person decided on one of its views meanwhile."""
        with self.write() as db:
            if self._decided(db, camera_id=camera_id):
                return False
            self._drop_views(db, camera_id)
            if overlays is not None:
                db["overlays"].insert(
                    {
                        "camera_id": camera_id,
                        "note": overlays.note,
                        "boxes_json": json.dumps([list(b) for b in overlays.boxes]),
                    }
                )
            for v in views:
                view_id = (
                    db["views"]
                    .insert(
                        {
                            "camera_id": camera_id,
                            "reference_image_id": v.reference_image_id,
                            "status": v.status,
                            "reason": v.reason,
                            "n_found": v.n_found,
                            "n_images": v.n_images,
                        }
                    )
                    .last_pk
                )
                db["view_images"].insert_all(
                    {
                        "view_id": view_id,
                        "image_id": m.image_id,
                        "h_initial": encode_h(m.H_initial),
                        "inliers": m.inliers,
                        "sad": m.sad,
                        "corner_px": m.corner_px,
                        "status": "pending",
                        "mean_grey": m.mean_grey,
                        "detail": m.detail,
                    }
                    for m in v.members
                )
            self._mark_done(db, VIEWS_STAGE, camera_id, version, summary)
            return True

    def views(self, status: str | None = None, camera_id: str | None = None) -> list[View]:
        """Views, optionally filtered, in id order."""
        where, args = [], []
        if status:
            where.append("status = ?"), args.append(status)
        if camera_id:
            where.append("camera_id = ?"), args.append(camera_id)
        clause = f"WHERE {' AND '.join(where)}" if where else ""
        return [
            View.from_row(r) for r in self._rows(f"SELECT * FROM views {clause} ORDER BY id", args)
        ]

    def usable_views(self) -> list[View]:
        """Registered views that were not dropped (`View.usable`), in id order."""
        return [v for v in self.views() if v.usable]

    def view(self, view_id: int) -> View | None:
        """One view, or None."""
        rows = self._rows("SELECT * FROM views WHERE id = ?", (view_id,))
        return View.from_row(rows[0]) if rows else None

    def views_by_id(self, ids: list[int]) -> list[View]:
        """Views for the given ids (in that order; missing ids are skipped)."""
        rows = (
            {
                r["id"]: r
                for r in self._rows(
                    f"SELECT * FROM views WHERE id IN ({','.join('?' * len(ids))})", ids
                )
            }
            if ids
            else {}
        )
        return [View.from_row(rows[i]) for i in ids if i in rows]

    def views_to_register(self) -> list[View]:
        """Views the register stage works on: kept ones, and ones it dropped itself (so a
        new setting can take them back); views dropped as too small are left alone."""
        return [
            View.from_row(r)
            for r in self._rows(
                "SELECT * FROM views WHERE status = 'auto' OR registered IS NOT NULL ORDER BY id"
            )
        ]

    def view_members(self, view_id: int) -> list[ViewMember]:
        """A view's images with their registration figures, the reference first."""
        return [
            ViewMember.from_row(r)
            for r in self._rows(
                "SELECT vi.*, i.path, i.taken_at, i.width, i.height, i.sha1, c.root "
                "FROM view_images vi JOIN images i ON i.id = vi.image_id "
                "JOIN views v ON v.id = vi.view_id JOIN cameras c ON c.id = v.camera_id "
                "WHERE vi.view_id = ? ORDER BY vi.image_id != v.reference_image_id, "
                "i.taken_at, i.path",
                (view_id,),
            )
        ]

    def registration_rows(self) -> list[MemberRegistration]:
        """Every non-reference member of every view: view id and status, the member's
        status, reason, ECC correlation and ECC corner movement (for the summary report)."""
        rows = self._rows(
            "SELECT vi.view_id, v.status AS view_status, vi.status, vi.reason, vi.method, "
            "vi.ecc_rho, "
            "vi.corner_err FROM view_images vi JOIN views v ON v.id = vi.view_id "
            "WHERE vi.image_id != v.reference_image_id ORDER BY vi.view_id, vi.image_id"
        )
        return [MemberRegistration.from_row(r) for r in rows]

    def image_error_counts(self) -> dict[str, int]:
        """How many image rows carry each error message, most frequent first."""
        return dict(
            self._db.execute(
                "SELECT error, COUNT(*) AS n FROM images WHERE error IS NOT NULL GROUP BY error "
                "ORDER BY n DESC, error"
            )
        )

    # -- precise registration ----------------------------------------------------------------
    def save_registration(
        self, view_id: int, members: list[MemberRefinement], view: ViewOutcome, version: str
    ) -> bool:
        """Store per-image refinement results and the view's outcome atomically. False
        (nothing written) when a person decided on the view meanwhile: their decision
        stands, the replay of its log stays its state."""
        with self.write() as db:
            if self._decided(db, view_id=view_id):
                return False
            for m in members:
                row = {
                    "h_refined": encode_h(m.H_refined),
                    "ecc_rho": m.ecc_rho,
                    "corner_err": m.corner_err,
                    "status": m.status,
                    "reason": m.reason,
                    "method": m.method,
                }
                db["view_images"].update((view_id, m.image_id), row)
            outcome = {
                "status": view.status,
                "reason": view.reason,
                "registered": int(view.registered),
                "mask_path": view.mask_path,
                "quality": view.quality,
            }
            if view.n_images is not None:
                outcome["n_images"] = view.n_images
            db["views"].update(view_id, outcome)
            self._mark_done(db, REGISTER_STAGE, str(view_id), version)
            return True

    def verdict_config(self) -> FilterConfig | None:
        """The filter config the stored camera verdicts were made with, whole (statistics
        settings included: a caller that changes thresholds keeps the rest), or None before
        any filter run."""
        rows = self._rows("SELECT config_json FROM camera_verdicts LIMIT 1")
        if not rows:
            return None
        try:
            return from_dict(FilterConfig, json.loads(rows[0]["config_json"]))
        except (ConfigError, ValueError) as exc:
            from curator.store import StoreError

            raise StoreError(
                f"the stored filter settings cannot be read ({exc}); run "
                "`amos-curator filter` again"
            ) from None

    def verdict_codes(self) -> dict[str, str]:
        """camera id -> the machine-readable reasons of its verdict (comma-separated)."""
        return {
            r["camera_id"]: r["codes"] or ""
            for r in self._rows("SELECT camera_id, codes FROM camera_verdicts")
        }
