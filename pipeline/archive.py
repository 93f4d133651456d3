"""Walking a webcam archive: AMOS as distributed (`<camera>/<YYYY.MM>.zip` holding
`<YYYYMMDD_HHMMSS>.jpg` members, read in place), the same unpacked
(`<camera>/<YYYY.MM>/<YYYYMMDD_HHMMSS>.jpg`) and the flat layout `<camera>/*.jpg`. An image in
a zip is addressed as `<YYYY.MM>.zip/<member>` (`pipeline.imageio.read_file` reads it).
Pure file-system code; the store never appears here.
"""

from __future__ import annotations

import datetime as dt
import os
import re
import zipfile
import zoneinfo
from dataclasses import dataclass, field

from pipeline.imageio import (
    DEFAULT_FILE_SECONDS,
    DEFAULT_MAX_BYTES,
    DEFAULT_MAX_PIXELS,
    ZIP_SUFFIX,
    ImageError,
    open_zip,
    probe_bytes,
    probe_file,
    read_member,
    safe_member,
    time_limit,
)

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


AMOS_TIMEZONE = "America/Chicago"  # AMOS names frames by the download server's clock
_UTC = dt.UTC


def timezone(name: str) -> dt.tzinfo:
    """The zone `name` (IANA, e.g. `America/Chicago`, or `UTC`); ValueError if unknown."""
    if name.upper() == "UTC":
        return _UTC
    try:
        return zoneinfo.ZoneInfo(name)
    except (zoneinfo.ZoneInfoNotFoundError, ValueError):
        raise ValueError(
            f"unknown time zone {name!r}: use an IANA name such as {AMOS_TIMEZONE} (AMOS) or UTC"
        ) from None


def parse_timestamp(name: str, zone: dt.tzinfo = _UTC, after: str | None = None) -> str | None:
    """UTC ISO time (`2019-03-01T18:00:00Z`) of an AMOS file name (`20190301_120000.jpg`)
    whose clock runs in `zone`, or None if absent/invalid. Daylight saving: a wall time the
    clock showed twice (autumn) is the first, or the second when the first would come
    before `after` (the previous frame's time in the order the frames were stored: a zip's
    order is the download order). A real clock never shows a skipped one (spring)."""
    m = _STAMP.search(name)
    if not m:
        return None
    try:
        wall = dt.datetime.strptime(m.group(1) + m.group(2), "%Y%m%d%H%M%S")
    except ValueError:
        return None
    stamp = _iso(wall.replace(tzinfo=zone).astimezone(_UTC))
    if after is not None and stamp < after:
        second = _iso(wall.replace(tzinfo=zone, fold=1).astimezone(_UTC))
        stamp = second if second >= after else stamp
    return stamp


def _iso(t: dt.datetime) -> str:
    return t.replace(tzinfo=None).isoformat() + "Z"


def list_camera_dirs(archive: str) -> list[tuple[str, str]]:
    """(camera_id, absolute folder) for every sub-folder of `archive`, sorted by id."""
    return camera_dirs(archive)[0]


def camera_dirs(
    archive: str, known: dict[str, str] | None = None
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
                entries.append(
                    (display_name(entry.name), os.path.abspath(entry.path), entry.is_symlink())
                )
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


def scan_camera(
    camera_id: str,
    root: str,
    known: dict[str, tuple[int, int]] | None = None,
    max_pixels: int = DEFAULT_MAX_PIXELS,
    max_bytes: int = DEFAULT_MAX_BYTES,
    seconds: float = DEFAULT_FILE_SECONDS,
    zone: str = "UTC",
) -> CameraScan:
    """Probe every image file under `root` (loose, or a member of a `.zip`) not already in
    `known` (path -> (bytes, mtime_ns)); file names' times are read in time zone `zone`.

    Files are visited in sorted order so that repeated runs produce rows in the same order.
    A file that cannot be used becomes a record with `error` set; so does a zip that cannot
    be opened (one record for the zip itself).
    """
    known, tz = known or {}, timezone(zone)
    records: list[ImageRecord] = []
    ignored = 0
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames.sort()
        for name in sorted(filenames):
            full = os.path.join(dirpath, name)
            rel = os.path.relpath(full, root).replace(os.sep, "/")
            if name.lower().endswith(ZIP_SUFFIX) and _is_utf8(rel):
                found, n_other = scan_zip(full, rel, known, max_pixels, max_bytes, seconds, tz)
                records += found
                ignored += n_other
                continue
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
                records.append(
                    ImageRecord(
                        shown,
                        None,
                        None,
                        None,
                        None,
                        size,
                        mtime,
                        None,
                        "file name is not valid UTF-8; rename the file",
                    )
                )
                continue
            head = probe_file(full, max_pixels, max_bytes, seconds)
            records.append(
                ImageRecord(
                    rel,
                    parse_timestamp(name, tz),
                    head.width,
                    head.height,
                    head.format,
                    head.nbytes or size,
                    mtime,
                    head.sha1,
                    head.error,
                )
            )
    return CameraScan(camera_id, root, records, ignored)


MAX_MEMBERS = 65535  # a month at one frame a minute is 44640; more is no webcam month


def scan_zip(
    full: str,
    rel: str,
    known: dict[str, tuple[int, int]],
    max_pixels: int,
    max_bytes: int,
    seconds: float,
    tz: dt.tzinfo,
) -> tuple[list[ImageRecord], int]:
    """(records, other members) of the image members of zip `full` (at `rel` in the camera
    folder) not in `known`: headers read from the members, nothing extracted. A member's
    `mtime_ns` holds its CRC-32 (members' own DOS times are often zeroed), so a month's zip
    that grows on the server re-probes only its new or changed members. A name the zip
    holds twice is read once (its last entry, as unzip does); an unsafe one is recorded
    under a neutral name, never read."""
    size = 0
    try:
        size = os.stat(full).st_size
        with time_limit(seconds, "reading the zip's directory"):
            infos = open_zip(full).infolist()
        if len(infos) > MAX_MEMBERS:
            raise ImageError(f"zip holds {len(infos)} members (more than {MAX_MEMBERS})")
    except (ImageError, OSError) as exc:
        msg = str(exc) if isinstance(exc, ImageError) else f"cannot read file: {exc.strerror}"
        return (
            []
            if known.get(rel) == (size, 0)
            else [ImageRecord(rel, None, None, None, None, size, 0, None, msg)]
        ), 0
    last = {info.filename: k for k, info in enumerate(infos)}
    records, ignored, previous = [], 0, None
    for k, info in enumerate(infos):  # the zip's own order: the order frames were added
        name = info.filename
        if info.is_dir() or last[name] != k:
            continue
        if not name.lower().endswith(IMAGE_EXTENSIONS):
            ignored += 1
            continue
        safe = safe_member(name)
        path = f"{rel}/{name}" if safe else f"{rel}/#{k}"
        stamp = parse_timestamp(os.path.basename(name), tz, previous) if safe else None
        previous = stamp or previous
        if known.get(path) == (info.file_size, info.CRC):
            continue
        if not safe:
            records.append(
                ImageRecord(
                    path,
                    None,
                    None,
                    None,
                    None,
                    info.file_size,
                    info.CRC,
                    None,
                    "unsafe name in the zip (absolute or with ..): "
                    f"{display_name(name)[:120]}; not read",
                )
            )
            continue
        try:
            with time_limit(seconds, "reading the file"):
                head = probe_bytes(read_member(full, info, max_bytes), max_pixels)
        except ImageError as exc:
            records.append(
                ImageRecord(path, stamp, None, None, None, info.file_size, info.CRC, None, str(exc))
            )
            continue
        records.append(
            ImageRecord(
                path,
                stamp,
                head.width,
                head.height,
                head.format,
                head.nbytes,
                info.CRC,
                head.sha1,
                head.error,
            )
        )
    records.sort(key=lambda r: r.path)  # rows in name order, as for loose files
    return records, ignored


def pack_like_amos(src: str, dst: str) -> int:
    """Write the unpacked AMOS-layout archive `src` (`<camera>/<YYYY.MM>/<file>`) to `dst` as
    AMOS ships it, one `<camera>/<YYYY.MM>.zip` per month holding that month's files (in
    name order; stored, as JPEGs do not deflate). Returns the number of files packed."""
    n = 0
    for cam, root in list_camera_dirs(src):
        for month in sorted(os.listdir(root)):
            folder = os.path.join(root, month)
            if not os.path.isdir(folder):
                continue
            os.makedirs(os.path.join(dst, cam), exist_ok=True)
            with zipfile.ZipFile(os.path.join(dst, cam, month + ZIP_SUFFIX), "w") as z:
                for name in sorted(os.listdir(folder)):
                    z.write(os.path.join(folder, name), name)
                    n += 1
    return n
