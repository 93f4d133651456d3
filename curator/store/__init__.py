"""The SQLite store: the only package that speaks SQL.

One file, WAL journal (readers never block the writer), foreign keys on every connection,
a 30 s busy timeout plus retries for two writers at once, and numbered migrations tracked in
`PRAGMA user_version`. Write groups run in `BEGIN IMMEDIATE` transactions so a killed process
leaves either all or nothing of a unit of work (one camera).

Each table is written by one module (another calls its helper); the one exception is the
review module, which replays the decisions log into a view's review state.

Modules:
- `pipeline`: what the pipeline stages write and read (cameras, images, filter verdicts,
  appearance clusters, views and their members, overlays).
- `places`: the cameras that film one place (the `places` stage).
- `review`: the review app's pages by key, the append-only decisions log with the view state
  derived from it, and view leases.
- `exports`: each export and the patch sets it wrote.
- `progress`: which unit of which stage was done with which settings (resume), and which
  stage ran when.
- `jobs`: the job queue and the mirrored training runs.
- `maps`: the embedding maps.
- `schema`: the numbered migrations, tracked in `PRAGMA user_version`.
- `results`: what the stages hand the store to write (`CameraSelection`, `ClusteredImage`,
  `NewView`, `MemberRefinement`, `ViewOutcome` ...) and the names of the stages whose
  progress the store records.
- `types`: the frozen dataclasses that cross the boundary (`Camera`, `Image`,
  `CameraTile`, `SampledImage`, `CameraSample`, `Representative`, `View`, `ViewMember`, `Place`,
  `Decision`, `Job`, `Run`, `Export` ...) and the stored vocabulary (statuses, registration
  methods, place kinds).
"""

from __future__ import annotations

import contextlib
import os
import sqlite3
import threading
import time
from collections.abc import Iterable, Iterator

import sqlite_utils

from curator.store.exports import ExportQueries
from curator.store.jobs import JobQueries
from curator.store.maps import MapQueries
from curator.store.pipeline import PipelineQueries
from curator.store.places import PlaceQueries
from curator.store.progress import ProgressQueries, now
from curator.store.review import ReviewQueries
from curator.store.schema import MIGRATIONS
from curator.store.types import View, ViewMember, decode_h, encode_h

__all__ = [
    "Fenced",
    "ReadOnlyStore",
    "Store",
    "StoreError",
    "View",
    "ViewMember",
    "decode_h",
    "encode_h",
    "now",
]


class StoreError(RuntimeError):
    """A store that cannot do what was asked; the message says why."""


class ReadOnlyStore(StoreError):
    """A write on a store that was opened read-only."""


class Fenced(StoreError):
    """A write for a job whose claim this worker no longer holds (another worker took it)."""


class Store(
    PipelineQueries,
    PlaceQueries,
    ReviewQueries,
    ExportQueries,
    ProgressQueries,
    JobQueries,
    MapQueries,
):
    """A handle on one store file; safe to share between threads (one connection each)."""

    def __init__(self, path: str, read_only: bool = False):
        self.path = str(path)
        self.read_only = read_only
        self.fence: tuple[int, str] | None = None  # (job id, claim token): see `write`
        self._local = threading.local()
        if read_only:
            self._check_current()
        else:
            self._migrate()

    # -- connections and transactions ------------------------------------------------------
    @property
    def _db(self) -> sqlite_utils.Database:
        """This thread's sqlite-utils Database (created on first use)."""
        db = getattr(self._local, "db", None)
        if db is None:
            db = self._local.db = sqlite_utils.Database(self._connect())
        return db

    def _connect(self) -> sqlite3.Connection:
        if not self.read_only:
            conn = sqlite3.connect(self.path, timeout=30, check_same_thread=False)
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA foreign_keys=ON")
            conn.execute("PRAGMA synchronous=NORMAL")  # WAL keeps this crash-safe
            return conn
        # Read-only: never switch the journal mode or migrate. A WAL store in a folder we
        # cannot write has no -shm to share: then read it as immutable (a snapshot).
        for query in ("mode=ro", "immutable=1"):
            try:
                conn = sqlite3.connect(
                    f"file:{os.path.abspath(self.path)}?{query}",
                    uri=True,
                    timeout=30,
                    check_same_thread=False,
                )
                conn.execute("SELECT 1 FROM sqlite_master LIMIT 1")
                return conn
            except sqlite3.OperationalError:
                continue
        raise StoreError(f"cannot read the store {self.path}")

    def close(self) -> None:
        """Close this thread's connection."""
        db = getattr(self._local, "db", None)
        if db is not None:
            db.close()
            self._local.db = None

    @contextlib.contextmanager
    def write(self, retries: int = 5) -> Iterator[sqlite_utils.Database]:
        """A write transaction (BEGIN IMMEDIATE), retried when another writer holds the lock.

        With `fence` set to (job id, token), every transaction first checks that the job is
        still claimed with that token, so a worker that was frozen while another took its job
        over can write nothing more for it (`Fenced`)."""
        if self.read_only:
            raise ReadOnlyStore(
                f"the store {self.path} is open read-only; nothing can be "
                "changed (restart without --read-only, on a writable copy)"
            )
        db = self._db
        for attempt in range(retries):
            try:
                db.execute("BEGIN IMMEDIATE")
                break
            except sqlite3.OperationalError as exc:
                if "locked" not in str(exc) or attempt == retries - 1:
                    raise
                time.sleep(0.2 * (attempt + 1))
        try:
            if self.fence is not None:
                row = db.execute(
                    "SELECT claim_token FROM jobs WHERE id = ?", [self.fence[0]]
                ).fetchone()
                if row is None or row[0] != self.fence[1]:
                    raise Fenced(f"job {self.fence[0]} is no longer claimed by this worker")
            yield db
        except BaseException:
            db.conn.rollback()
            raise
        db.conn.commit()

    def _check_current(self) -> None:
        version = self.schema_version()
        if version < len(MIGRATIONS):
            raise StoreError(
                f"the store {self.path} is at schema {version} and needs "
                f"migrating to {len(MIGRATIONS)}: open it once writable"
            )

    def _migrate(self) -> None:
        with self.write() as db:
            version = db.execute("PRAGMA user_version").fetchone()[0]
            for i, migration in enumerate(MIGRATIONS[version:], start=version + 1):
                migration(db)
                db.execute(f"PRAGMA user_version={i}")

    def checkpoint(self) -> None:
        """Move the write-ahead log into the database file (its size is then the store's)."""
        self._db.execute("PRAGMA wal_checkpoint(TRUNCATE)")

    def backup(self, path: str) -> None:
        """A consistent copy of the whole store at `path` (safe while others write)."""
        dst = sqlite3.connect(path)
        try:
            self._db.conn.backup(dst)
        finally:
            dst.close()

    def schema_version(self) -> int:
        """The migration number this store is at."""
        return self._db.execute("PRAGMA user_version").fetchone()[0]

    def _rows(self, sql: str, params: Iterable = ()) -> list[dict]:
        """Rows of a query as dicts (for the query mixins only)."""
        cur = self._db.execute(sql, tuple(params))
        cols = [c[0] for c in cur.description]
        return [dict(zip(cols, r)) for r in cur.fetchall()]

    def counts(self) -> dict[str, int]:
        """Row count of every table."""
        return {t: self._db[t].count for t in self._db.table_names()}
