"""Walking a webcam archive: the AMOS layout `<camera>/<YYYY.MM>/<YYYYMMDD_HHMMSS>.jpg`
and the flat layout `<camera>/*.jpg`. Pure file-system code; the store never appears here.
"""
from __future__ import annotations

import datetime as dt
import os
import re
from dataclasses import dataclass, field

from pipeline.imageio import DEFAULT_FILE_SECONDS, DEFAULT_MAX_BYTES, DEFAULT_MAX_PIXELS, probe_file

IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png")
_STAMP = re.compile(r"(\d{8})_(\d{6})")


@dataclass(frozen=True)
class ImageRecord:
    """One image file of a camera; `path` is relative to the camera folder (POSIX)."""

    path: str
    taken_at: str | None
    width: int | None
    height: int | None
    format: str | None
    bytes: int
    mtime_ns: int
    sha1: str | None
    error: str | None


@dataclass(frozen=True)
class CameraScan:
    """The files of one camera folder that were new or changed since the last scan."""

    camera_id: str
    root: str
    records: list[ImageRecord] = field(default_factory=list)
    n_ignored: int = 0  # files with other extensions


def parse_timestamp(name: str) -> str | None:
    """ISO timestamp from an AMOS file name (`20190301_120000.jpg`), or None if absent/invalid."""
    m = _STAMP.search(name)
    if not m:
        return None
    try:
        return dt.datetime.strptime(m.group(1) + m.group(2), "%Y%m%d%H%M%S").isoformat()
    except ValueError:
        return None


def list_camera_dirs(archive: str) -> list[tuple[str, str]]:
    """(camera_id, absolute folder) for every sub-folder of `archive`, sorted by id."""
    return camera_dirs(archive)[0]


def camera_dirs(archive: str, known: dict[str, str] | None = None
                ) -> tuple[list[tuple[str, str]], list[tuple[str, str]]]:
    """(cameras, skipped): (camera_id, absolute folder) of every sub-folder of `archive`, and
    (name, reason) of the linked folders that would ingest images twice: a link into the
    archive itself (e.g. `loop -> .`) or to a folder another camera (here, or already in
    `known`: camera id -> folder) already covers."""
    if not os.path.isdir(archive):
        raise FileNotFoundError(f"archive folder not found: {archive}")
    top = os.path.realpath(archive)
    entries = []
    with os.scandir(archive) as it:
        for entry in it:
            if entry.is_dir(follow_symlinks=True) and not entry.name.startswith("."):
                entries.append((display_name(entry.name), os.path.abspath(entry.path),
                                entry.is_symlink()))
    covered = {os.path.realpath(p): c for c, p in (known or {}).items()}
    covered.update({os.path.realpath(p): c for c, p, link in entries if not link})
    cameras, skipped = [], []
    for cam, path, link in sorted(entries):
        target = os.path.realpath(path)
        if link and covered.get(target, cam) != cam:
            skipped.append((cam, f"a link to camera {covered[target]}'s folder"))
        elif link and (target == top or top.startswith(target + os.sep)):
            skipped.append((cam, f"a link to the archive itself or above it ({target})"))
        else:
            covered.setdefault(target, cam)
            cameras.append((cam, path))
    return cameras, skipped


def display_name(name: str) -> str:
    """A file name as valid UTF-8 text; undecodable bytes appear as `\\xNN`."""
    return os.fsencode(name).decode("utf-8", errors="backslashreplace")


def _is_utf8(name: str) -> bool:
    try:
        name.encode("utf-8")
        return True
    except UnicodeEncodeError:  # os.fsdecode kept undecodable bytes as surrogates
        return False


def scan_camera(camera_id: str, root: str, known: dict[str, tuple[int, int]] | None = None,
                max_pixels: int = DEFAULT_MAX_PIXELS, max_bytes: int = DEFAULT_MAX_BYTES,
                seconds: float = DEFAULT_FILE_SECONDS) -> CameraScan:
    """Probe every image file under `root` not already in `known` (path -> (bytes, mtime_ns)).

    Files are visited in sorted order so that repeated runs produce rows in the same order.
    A file that cannot be used becomes a record with `error` set.
    """
    known = known or {}
    records: list[ImageRecord] = []
    ignored = 0
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames.sort()
        for name in sorted(filenames):
            full = os.path.join(dirpath, name)
            rel = os.path.relpath(full, root).replace(os.sep, "/")
            if not name.lower().endswith(IMAGE_EXTENSIONS):
                ignored += 1
                continue
            try:
                st = os.stat(full)
                size, mtime = st.st_size, st.st_mtime_ns
            except OSError:
                size, mtime = 0, 0
            shown = display_name(rel)
            if known.get(shown) == (size, mtime):
                continue
            if not _is_utf8(rel):
                records.append(ImageRecord(shown, None, None, None, None, size, mtime, None,
                                           "file name is not valid UTF-8; rename the file"))
                continue
            head = probe_file(full, max_pixels, max_bytes, seconds)
            records.append(ImageRecord(rel, parse_timestamp(name), head.width, head.height,
                                       head.format, head.nbytes or size, mtime, head.sha1,
                                       head.error))
    return CameraScan(camera_id, root, records, ignored)
