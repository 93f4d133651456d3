"""Reading webcam image files: header probing without decoding pixels, and guarded decoding.

Every failure is returned (probe) or raised as `ImageError` with a sentence a user can act on;
callers record it as a row with an error instead of crashing.
"""

from __future__ import annotations

import contextlib
import errno
import functools
import hashlib
import io
import os
import signal
import stat
import threading
import warnings
import zipfile
from dataclasses import dataclass

import cv2
import numpy as np
from PIL import Image, UnidentifiedImageError

SUPPORTED_FORMATS = ("JPEG", "PNG")
DEFAULT_MAX_PIXELS = 100_000_000  # 100 MP: far above any webcam, far below a decompression bomb
DEFAULT_MAX_BYTES = 256 * 2**20  # a file larger than this is not read (webcam JPEGs: ~100 kB)
DEFAULT_FILE_SECONDS = 30.0  # reading one file may take at most this long (stalled mounts)
MIN_SIDE = 8  # narrower images are no camera frames (and break filters)

_REDUCED = {
    False: {
        1: cv2.IMREAD_GRAYSCALE,
        2: cv2.IMREAD_REDUCED_GRAYSCALE_2,
        4: cv2.IMREAD_REDUCED_GRAYSCALE_4,
        8: cv2.IMREAD_REDUCED_GRAYSCALE_8,
    },
    True: {
        1: cv2.IMREAD_COLOR,
        2: cv2.IMREAD_REDUCED_COLOR_2,
        4: cv2.IMREAD_REDUCED_COLOR_4,
        8: cv2.IMREAD_REDUCED_COLOR_8,
    },
}
FULL = 0  # `long_side` meaning: decode at full resolution


class ImageError(Exception):
    """A file that cannot be used as an image; the message says why."""


@dataclass(frozen=True)
class ImageHeader:
    """What the file header says, plus the byte size and a content hash (for frozen streams)."""

    width: int | None
    height: int | None
    format: str | None
    nbytes: int
    sha1: str | None
    error: str | None = None


def check_header(data: bytes, max_pixels: int = DEFAULT_MAX_PIXELS) -> tuple[int, int, str]:
    """Parse width, height and format from the header in `data`; raise ImageError if unusable.

    No pixels are decoded. JPEG files must end with the end-of-image marker and PNG files with
    an IEND chunk, so truncated uploads (common on webcam servers) are caught here.
    """
    if not data:
        raise ImageError("empty file (0 bytes)")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(io.BytesIO(data)) as im:
                width, height, fmt = im.width, im.height, im.format
    except Image.DecompressionBombError as exc:
        raise ImageError(f"image too large (decompression-bomb guard): {exc}") from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError):
        raise ImageError("not an image: the content is not a recognised image format") from None
    if fmt not in SUPPORTED_FORMATS:
        raise ImageError(f"unsupported image format {fmt}: only JPEG and PNG are accepted")
    if width * height > max_pixels:
        raise ImageError(
            f"image too large: header declares {width}x{height} "
            f"({width * height / 1e6:.0f} MP, limit {max_pixels / 1e6:.0f} MP)"
        )
    if width <= 0 or height <= 0:
        raise ImageError(f"invalid dimensions {width}x{height}")
    if min(width, height) < MIN_SIDE:
        raise ImageError(f"image too small to use: {width}x{height} (a side under {MIN_SIDE} px)")
    # Some servers pad files with zero bytes after the end marker; that is harmless.
    tail = data.rstrip(b"\x00")[-16:]
    if fmt == "JPEG" and not tail.endswith(b"\xff\xd9"):
        raise ImageError("truncated JPEG: no end-of-image marker")
    if fmt == "PNG" and b"IEND" not in tail:
        raise ImageError("truncated PNG: no IEND chunk")
    return width, height, fmt


_KINDS = (
    (stat.S_ISFIFO, "a FIFO"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
    (stat.S_ISDIR, "a folder"),
)


def refuse_irregular(st: os.stat_result, what: str) -> None:
    """ImageError unless `st` is a regular file's: a FIFO blocks a reader, a device (a link
    to `/dev/zero`) never ends, a socket or a folder holds no file."""
    for test, kind in _KINDS:
        if test(st.st_mode):
            raise ImageError(f"not a regular file ({kind}); only {what} files are read")


@contextlib.contextmanager
def time_limit(seconds: float, what: str):
    """Raise ImageError if the block takes longer than `seconds` (main thread only: signals
    are delivered there; worker processes and the CLI run stages in their main thread)."""
    if not seconds or threading.current_thread() is not threading.main_thread():
        yield
        return

    def expired(signum, frame):
        raise ImageError(f"{what} took longer than {seconds:g} s")

    old = signal.signal(signal.SIGALRM, expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def read_file(
    path: str, max_bytes: int = DEFAULT_MAX_BYTES, seconds: float = DEFAULT_FILE_SECONDS
) -> bytes:
    """The bytes of a regular file of at most `max_bytes`, read within `seconds`; anything
    else (a FIFO, a device, a socket, a folder, a larger file, a stalled read) is an
    ImageError. Opened non-blocking, so a FIFO can never hang the caller.

    A path through a zip (`<camera>/2019.03.zip/20190301_120000.jpg`) reads that member
    without extracting anything (`read_member`): AMOS ships one zip per camera and month."""
    with time_limit(seconds, "reading the file"):
        try:
            fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
        except OSError as exc:
            # ENOTDIR: a component of the path is a file, e.g. the zip holding the image
            inside = split_zip_path(path) if exc.errno in (errno.ENOTDIR, errno.ENOENT) else None
            if inside:
                return read_member(*inside, max_bytes)
            raise ImageError(f"cannot read file: {exc.strerror or exc}") from None
        with os.fdopen(fd, "rb") as f:
            st = os.fstat(f.fileno())
            refuse_irregular(st, "image")
            if st.st_size > max_bytes:
                raise ImageError(f"file too large: {st.st_size} bytes (limit {max_bytes})")
            try:
                data = f.read(max_bytes + 1)
            except OSError as exc:
                raise ImageError(f"cannot read file: {exc.strerror or exc}") from None
    if len(data) > max_bytes:  # it grew while being read
        raise ImageError(f"file too large: more than {max_bytes} bytes")
    return data


ZIP_SUFFIX = ".zip"
MAX_INFLATE = 20  # a member may inflate this much: JPEG/PNG barely deflate, a bomb ~1000x


def split_zip_path(path: str) -> tuple[str, str] | None:
    """(zip file, member name) when `path` runs through a zip file (`a/2019.03.zip/x.jpg`),
    else None. The member must be a safe name (`safe_member`): `..` never leaves the zip."""
    parts = path.split("/")
    for i, part in enumerate(parts[:-1]):
        if part.lower().endswith(ZIP_SUFFIX):
            outer, member = "/".join(parts[: i + 1]), "/".join(parts[i + 1 :])
            if os.path.isfile(outer):
                return (outer, member) if safe_member(member) else None
    return None


def safe_member(name: str) -> bool:
    """A zip member name that addresses a file inside the zip: relative, no `..`, no
    backslashes or NULs (hostile zips name members `../../etc/x.jpg`)."""
    return (
        bool(name)
        and not name.startswith("/")
        and "\\" not in name
        and "\0" not in name
        and all(p not in ("", ".", "..") for p in name.split("/"))
    )


@functools.lru_cache(maxsize=8)
def _open_zip(path: str, size: int, mtime_ns: int) -> zipfile.ZipFile:
    # Keyed by size and mtime: a month's zip that grows on the server is opened afresh.
    # Opening parses the central directory (~10 ms for a month of frames); kept per process.
    return zipfile.ZipFile(path)


def open_zip(path: str) -> zipfile.ZipFile:
    """The (cached) open ZipFile of `path`; ImageError if it is no readable zip."""
    try:
        st = os.stat(path)
        # before zipfile opens it: it reads a device whole looking for the directory's end
        refuse_irregular(st, "zip")
        return _open_zip(os.path.realpath(path), st.st_size, st.st_mtime_ns)
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        raise ImageError(f"corrupt or truncated zip: {exc}") from None


def read_member(
    zip_path: str, member: str | zipfile.ZipInfo, max_bytes: int = DEFAULT_MAX_BYTES
) -> bytes:
    """The bytes of one member of a zip, at most `max_bytes` (the size it declares and the
    size it inflates to are both checked: a zip bomb declares a small one)."""
    zf = open_zip(zip_path)
    try:
        info = member if isinstance(member, zipfile.ZipInfo) else zf.getinfo(member)
    except KeyError:
        raise ImageError(f"no member {member} in the zip") from None
    if info.file_size > max_bytes:
        raise ImageError(f"file too large: {info.file_size} bytes (limit {max_bytes})")
    if info.file_size > MAX_INFLATE * max(info.compress_size, 1) + 2**16:
        raise ImageError(
            f"member inflates {info.file_size / max(info.compress_size, 1):.0f}x "
            f"(images do not compress; a zip bomb does)"
        )
    try:
        with zf.open(info) as f:
            data = f.read(max_bytes + 1)
    except Exception as exc:  # noqa: BLE001 - CRC, truncation, zlib/lzma data errors,
        # encryption, unknown compression: whatever the member is, it is a bad file
        raise ImageError(f"cannot read zip member: {exc}") from None
    if len(data) > max_bytes:
        raise ImageError(f"file too large: more than {max_bytes} bytes")
    return data


def probe_file(
    path: str,
    max_pixels: int = DEFAULT_MAX_PIXELS,
    max_bytes: int = DEFAULT_MAX_BYTES,
    seconds: float = DEFAULT_FILE_SECONDS,
) -> ImageHeader:
    """Read one file and return its header facts, or the reason it cannot be used."""
    try:
        data = read_file(path, max_bytes, seconds)
    except ImageError as exc:
        return ImageHeader(None, None, None, 0, None, str(exc))
    return probe_bytes(data, max_pixels)


def probe_bytes(data: bytes, max_pixels: int = DEFAULT_MAX_PIXELS) -> ImageHeader:
    """The header facts of an image's bytes (a file's or a zip member's), or why not."""
    sha1 = hashlib.sha1(data).hexdigest()
    try:
        width, height, fmt = check_header(data, max_pixels)
    except ImageError as exc:
        return ImageHeader(None, None, None, len(data), sha1, str(exc))
    return ImageHeader(width, height, fmt, len(data), sha1)


def reduction_factor(width: int, height: int, long_side: int) -> int:
    """Largest DCT-domain reduction (1, 2, 4, 8) that keeps the long side >= `long_side`."""
    longest = max(width, height)
    for factor in (8, 4, 2):
        if longest // factor >= long_side:
            return factor
    return 1


def decode_gray(
    data: bytes,
    long_side: int,
    max_pixels: int = DEFAULT_MAX_PIXELS,
    color: bool = False,
    orientation: bool = True,
) -> np.ndarray:
    """Decode `data` to grayscale (or BGR) uint8 with long side `long_side` (FULL: as is),
    turned as its EXIF orientation says unless `orientation` is False (the stored pixel grid,
    which is what COLMAP's coordinates refer to).

    Uses libjpeg's reduced decoding where it can (cheaper than a full decode, no quality loss
    at the target size), then an area resize to exactly the working resolution. Images smaller
    than the working resolution are returned at their own size: upscaling would make
    Var(Laplacian) meaningless.
    """
    width, height, _ = check_header(data, max_pixels)
    long_side = long_side or max(width, height)
    flag = _REDUCED[color][reduction_factor(width, height, long_side)]
    if not orientation:
        flag |= cv2.IMREAD_IGNORE_ORIENTATION
    try:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), flag)
        if img is None:
            raise ImageError("cannot decode image data (corrupt file)")
        h, w = img.shape[:2]
        scale = long_side / max(h, w)
        if scale < 1.0:
            size = (max(1, round(w * scale)), max(1, round(h * scale)))
            # After the DCT reduction the remaining factor is below 2 (unless the decoder
            # could not reduce, e.g. PNG): bilinear is 3x cheaper than area and no aliasing.
            interp = cv2.INTER_LINEAR if scale >= 0.5 else cv2.INTER_AREA
            img = cv2.resize(img, size, interpolation=interp)
    except cv2.error as exc:  # whatever OpenCV refuses is a bad file, never a crash
        raise ImageError(f"cannot decode image data: {exc.err or exc}") from None
    return img


def read_gray(
    path: str,
    long_side: int,
    max_pixels: int = DEFAULT_MAX_PIXELS,
    color: bool = False,
    orientation: bool = True,
) -> np.ndarray:
    """`decode_gray` on a file (`read_file`'s guards); raises ImageError for unreadable files."""
    return decode_gray(read_file(path), long_side, max_pixels, color, orientation)


def shrink(img: np.ndarray, long_side: int) -> np.ndarray:
    """`img` area-resampled so its long side is at most `long_side` (never enlarged)."""
    h, w = img.shape[:2]
    scale = long_side / max(h, w)
    if scale >= 1:
        return img
    return cv2.resize(
        img, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=cv2.INTER_AREA
    )
