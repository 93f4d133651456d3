"""The store's schema: numbered migrations, applied in order and tracked in
`PRAGMA user_version`. Append new migrations; never edit an applied one."""

from __future__ import annotations

import os

import sqlite_utils


def _m1_foundation(db: sqlite_utils.Database) -> None:
    db["cameras"].create(
        {
            "id": str,
            "root": str,
            "n_images": int,
            "n_unreadable": int,
            "status": str,
            "reason": str,
        },
        pk="id",
        defaults={"n_images": 0, "n_unreadable": 0, "status": "pending"},
    )
    db["images"].create(
        {
            "id": int,
            "camera_id": str,
            "path": str,
            "taken_at": str,
            "width": int,
            "height": int,
            "format": str,
            "bytes": int,
            "mtime_ns": int,
            "sha1": str,
            "error": str,
        },
        pk="id",
        foreign_keys=[("camera_id", "cameras", "id")],
    )
    db["images"].create_index(["camera_id", "path"], unique=True)
    db["image_stats"].create(
        {
            "image_id": int,
            "stats_version": str,
            "lap_var": float,
            "mean_luma": float,
            "sky_frac": float,
            "dyn_score": float,
            "error": str,
        },
        pk="image_id",
        foreign_keys=[("image_id", "images", "id")],
    )
    db["image_verdicts"].create(
        {"image_id": int, "passed": int, "fails": str},
        pk="image_id",
        foreign_keys=[("image_id", "image_stats", "image_id")],
    )
    db["camera_verdicts"].create(
        {
            "camera_id": str,
            "stats_version": str,
            "config_json": str,
            "n_images": int,
            "n_unreadable": int,
            "n_repeated": int,
            "n_sampled": int,
            "n_passed": int,
            "kept": int,
            "reason": str,
            "codes": str,
        },
        pk="camera_id",
        foreign_keys=[("camera_id", "cameras", "id")],
    )
    db["stage_runs"].create(
        {
            "id": int,
            "stage": str,
            "config_json": str,
            "started_at": str,
            "finished_at": str,
            "summary_json": str,
        },
        pk="id",
    )


def _m2_views(db: sqlite_utils.Database) -> None:
    db["stage_state"].create(
        {"stage": str, "key": str, "version": str, "summary_json": str}, pk=("stage", "key")
    )
    db["appearance"].create(
        {
            "image_id": int,
            "camera_id": str,
            "cluster": int,
            "is_representative": int,
            "descriptor": bytes,
        },
        pk="image_id",
        foreign_keys=[("image_id", "images", "id"), ("camera_id", "cameras", "id")],
    )
    db["appearance"].create_index(["camera_id"])
    db["views"].create(
        {
            "id": int,
            "camera_id": str,
            "reference_image_id": int,
            "status": str,
            "split": str,
            "reason": str,
            "n_found": int,
            "n_images": int,
            "registered": int,
            "mask_path": str,
        },  # mask_path: under the cache
        pk="id",
        foreign_keys=[("camera_id", "cameras", "id"), ("reference_image_id", "images", "id")],
        defaults={"split": "none"},
    )
    db["views"].create_index(["camera_id"])
    db["view_images"].create(
        {
            "view_id": int,
            "image_id": int,
            "h_initial": str,
            "inliers": int,
            "sad": float,
            "corner_px": float,
            "h_refined": str,
            "ecc_rho": float,
            "corner_err": float,
            "status": str,
            "reason": str,
        },
        pk=("view_id", "image_id"),
        foreign_keys=[("view_id", "views", "id"), ("image_id", "images", "id")],
    )


def _m3_review(db: sqlite_utils.Database) -> None:
    db["views"].add_column("quality", float)  # worst ECC correlation of its members
    db["views"].create_index(["status", "id"])
    db["views"].create_index(["quality", "id"])
    db["decisions"].create(
        {
            "id": int,
            "view_id": int,
            "image_id": int,
            "action": str,
            "value": str,
            "note": str,
            "undoes": int,
            "at": str,
            "client": str,
        },
        pk="id",
        foreign_keys=[("view_id", "views", "id")],
    )
    db["decisions"].create_index(["view_id", "id"])


def _m4_exports(db: sqlite_utils.Database) -> None:
    db["exports"].create(
        {"id": int, "path": str, "params_json": str, "counts_json": str, "created_at": str}, pk="id"
    )
    db["patch_sets"].create(
        {
            "id": int,
            "export_id": int,
            "view_id": int,
            "split": str,
            "x": float,
            "y": float,
            "scale": float,
            "angle": float,
            "method": str,
        },
        pk="id",
        foreign_keys=[("export_id", "exports", "id"), ("view_id", "views", "id")],
    )
    db["patch_sets"].create_index(["export_id", "view_id"])


def _m5_jobs(db: sqlite_utils.Database) -> None:
    db["jobs"].create(
        {
            "id": int,
            "kind": str,
            "params_json": str,
            "state": str,
            "progress": float,
            "message": str,
            "pid": int,
            "worker": str,
            "heartbeat_at": float,
            "cancel_requested": int,
            "on_orphan": str,
            "attempts": int,
            "log_path": str,
            "result_json": str,
            "created_at": float,
            "started_at": float,
            "finished_at": float,
        },
        pk="id",
    )
    db["jobs"].create_index(["state", "id"])
    db["runs"].create(
        {
            "id": int,
            "job_id": int,
            "run_dir": str,
            "state": str,
            "config_json": str,
            "summary_json": str,
            "created_at": float,
            "updated_at": float,
        },
        pk="id",
    )
    db["runs"].create_index(["run_dir"], unique=True)
    db["run_metrics"].create(
        {"run_id": int, "step": int, "key": str, "value": float},
        pk=("run_id", "step", "key"),
        foreign_keys=[("run_id", "runs", "id")],
    )
    db["set_losses"].create(
        {"run_id": int, "export_id": int, "set_index": int, "mean_edge": float, "count": int},
        pk=("run_id", "set_index"),
        foreign_keys=[("run_id", "runs", "id")],
    )


def _m6_trust(db: sqlite_utils.Database) -> None:
    # Every claim of a job gets a fresh token: only its holder may write for the job.
    db["jobs"].add_column("claim_token", str)
    # The folders a person allowed (CLI ingest, `serve --data-root`); jobs can never add one.
    db["data_roots"].create({"path": str, "source": str}, pk="path")
    roots = {os.path.dirname(r[0]) for r in db.execute("SELECT root FROM cameras")}
    db["data_roots"].insert_all(
        [{"path": p, "source": "cameras before schema 6"} for p in sorted(roots) if p]
    )
    # An export's patch sets outlive the views they were cut from (pipeline reruns replace
    # views; the export folder keeps its own copy of what it needs).
    db["patch_sets"].transform(drop_foreign_keys=["view_id"])


def _m7_maps(db: sqlite_utils.Database) -> None:
    # 2-D maps of every image by its global descriptor (the `embed` stage)
    db["embedding"].create(
        {"image_id": int, "camera_id": str, "x": float, "y": float},
        pk="image_id",
        foreign_keys=[("image_id", "images", "id")],
    )
    db["embedding"].create_index(["camera_id"])


def _m8_leases(db: sqlite_utils.Database) -> None:
    # `serve --lease`: the view a reviewer was handed, so the next reviewer gets another one
    db["view_leases"].create({"view_id": int, "client": str, "until": float}, pk="view_id")


def _m9_light(db: sqlite_utils.Database) -> None:
    # per view member, the light numbers the views stage measures (night, dim, fog, day)
    db["view_images"].add_column("mean_grey", float)
    db["view_images"].add_column("detail", float)


def _m10_overlays(db: sqlite_utils.Database) -> None:
    # per camera, the burnt-in overlays (clocks, logos) the views stage found: boxes in
    # image pixels, masked out of matching, ECC and the view mask
    db["overlays"].create(
        {"camera_id": str, "boxes_json": str, "note": str},
        pk="camera_id",
        foreign_keys=[("camera_id", "cameras", "id")],
    )


def _m11_places(db: sqlite_utils.Database) -> None:
    # pairs of cameras filming one place (`places` stage): a duplicate stream (identical
    # frames) or the same scene verified by matching, with the evidence
    db["places"].create(
        {
            "camera_a": str,
            "camera_b": str,
            "kind": str,
            "view_a": int,
            "view_b": int,
            "image_a": int,
            "image_b": int,
            "inliers": int,
            "matches": int,
            "sad": float,
            "shared_frames": int,
        },
        pk=("camera_a", "camera_b"),
    )
    db["images"].create_index(["sha1"])  # duplicate streams: identical frames by hash


def _m12_job_executor(db: sqlite_utils.Database) -> None:
    # where a job's units ran (an executor spec) and the Dask dashboard to watch them on
    db["jobs"].add_column("executor", str)
    db["jobs"].add_column("dashboard", str)


def _m13_registration_method(db: sqlite_utils.Database) -> None:
    # how each member registered, as a field (it was read off the start of `reason`)
    db["view_images"].add_column("method", str)
    db.execute(
        "UPDATE view_images SET method = CASE "
        "WHEN image_id = (SELECT reference_image_id FROM views v WHERE v.id = view_id) "
        "AND h_refined IS NOT NULL THEN 'reference' "
        "WHEN status IN ('ok', 'excluded') AND reason LIKE 'structure ECC%' THEN 'structure' "
        "WHEN status IN ('ok', 'excluded') AND h_refined IS NOT NULL THEN 'intensity' END"
    )


# Append only; a migration's index + 1 is the schema version it brings the store to.
MIGRATIONS = [
    _m1_foundation,
    _m2_views,
    _m3_review,
    _m4_exports,
    _m5_jobs,
    _m6_trust,
    _m7_maps,
    _m8_leases,
    _m9_light,
    _m10_overlays,
    _m11_places,
    _m12_job_executor,
    _m13_registration_method,
]
