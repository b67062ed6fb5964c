"""The one guard around third-party file readers: one line naming the file, and a time bound.

The libraries that decode flight logs and thermal images (``rosbags``, ``pyulog``,
``pymavlink``, ``flirpy``, ``tifffile``, OpenCV, netCDF4) raise whatever their parsers
meet on a corrupt file (``AssertionError``, ``MemoryError``, ``OverflowError``,
``ZeroDivisionError``, ``apsw.CorruptError``, ...), and a few loop for ever on some.
:func:`guarded` wraps the call of such a reader:

- any ``Exception`` other than :class:`~fieldsense.errors.InputError` becomes an
  ``InputError`` of one line: ``"<file>: not a readable <what> (<Type>: <first line>)"``;
  an ``InputError`` passes, its control characters (a newline in a name read from the
  file) written as escapes;
- the reader runs under a watchdog (``SIGALRM``, main thread only) that stops it after
  :func:`time_limit` seconds (:data:`BASE_S` plus :data:`PER_MIB_S` per MiB of the file) with
  an ``InputError`` saying so. The watchdog interrupts Python code only: a loop inside a C
  extension is not stopped, so the structures known to make a library loop are checked
  first (:func:`check_ulog_definitions`, :func:`check_seq_frames`).

:func:`unit_quaternions` is the check every attitude stream goes through: finite, with a
norm that is neither zero nor overflows (computed on the row scaled by its largest entry).
"""

from __future__ import annotations

import mmap
import signal
import struct
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType

import numpy as np
from numpy.typing import NDArray

from fieldsense._typing import Array
from fieldsense.errors import InputError
from fieldsense.io.tables import PathLike

BASE_S = 60.0
"""Seconds any file may take to read, whatever its size."""
PER_MIB_S = 10.0
"""Further seconds per MiB of the file (a generous bound: readers here decode far faster)."""
DETAIL_CHARS = 160
"""At most this many characters of a library's own message are kept."""


class _ExpiredError(BaseException):
    """Raised by the watchdog's signal handler inside the guarded reader (not an
    ``Exception``, so a library's ``except Exception`` cannot swallow it)."""


def time_limit(path: PathLike) -> float:
    """Seconds a reader may spend on ``path``: :data:`BASE_S` + :data:`PER_MIB_S` per MiB."""
    p = Path(path)
    try:
        files = [f for f in p.rglob("*") if f.is_file()] if p.is_dir() else [p]
        size = sum(f.stat().st_size for f in files)
    except OSError:
        size = 0
    return BASE_S + PER_MIB_S * size / 2**20


def one_line(exc: BaseException) -> str:
    """``Type: first line of the message``, at most :data:`DETAIL_CHARS` characters."""
    lines = [s.strip() for s in str(exc).splitlines() if s.strip()]
    text = f"{type(exc).__name__}: {lines[0]}" if lines else type(exc).__name__
    return text if len(text) <= DETAIL_CHARS else text[: DETAIL_CHARS - 3] + "..."


def printable(text: str) -> str:
    """``text`` with control characters (newlines included) written as escapes: one line."""
    return "".join(repr(c)[1:-1] if ord(c) < 32 else c for c in text)


@contextmanager
def guarded(path: PathLike, what: str, *, seconds: float | None = None) -> Iterator[None]:
    """Run the ``with`` body (a third-party reader of ``path``) under the guard.

    Parameters
    ----------
    path
        The file (or folder) being read; named in every error.
    what
        What the file should be, e.g. ``"ROS bag"``: ``"<path>: not a readable <what> (...)"``.
    seconds
        The time bound (s); default :func:`time_limit` of ``path``. ``0`` disables it.

    Raises
    ------
    InputError
        For anything the body raises except ``BaseException`` s that are not ``Exception``
        (``KeyboardInterrupt``, ``SystemExit``), which pass through; ``InputError`` s pass
        through unchanged.
    """
    limit = time_limit(path) if seconds is None else float(seconds)
    try:
        with _watchdog(limit):
            yield
    except InputError as exc:
        text = str(exc)
        if not any(ord(c) < 32 for c in text):
            raise
        raise InputError(printable(text)) from None  # a name read from the file, say
    except _ExpiredError:
        raise InputError(
            f"{path}: reading this {what} did not finish within {limit:.0f} s "
            "(a corrupt structure that makes the reader loop?)"
        ) from None
    except Exception as exc:  # the guard's purpose: whatever a reader library raises
        raise InputError(f"{path}: not a readable {what} ({one_line(exc)})") from None


@contextmanager
def _watchdog(seconds: float) -> Iterator[None]:
    """Raise :class:`_ExpiredError` in the body after ``seconds`` (main thread, no timer set)."""
    usable = (
        seconds > 0
        and hasattr(signal, "setitimer")
        and threading.current_thread() is threading.main_thread()
        and signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)
    )
    if not usable:
        yield
        return

    def expire(signum: int, frame: FrameType | None) -> None:
        raise _ExpiredError

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)


def unit_quaternions(q: Array) -> tuple[NDArray[np.bool_], Array]:
    """Which rows of ``q`` ``(m, 4)`` are usable quaternions, and those rows made unit.

    A row is usable when all four entries are finite and not all zero. The norm is taken
    of the row divided by its largest magnitude, so neither ``1e215`` (whose square
    overflows) nor ``1e-200`` (whose square underflows) is lost; rejected rows come back NaN.
    """
    a = np.asarray(q, dtype=float).reshape(-1, 4)
    good = np.all(np.isfinite(a), axis=1)
    scale = np.max(np.abs(np.where(good[:, None], a, 0.0)), axis=1)
    good &= scale > 0
    safe = np.where(good, scale, 1.0)[:, None]
    scaled = np.where(good[:, None], a, 0.0) / safe
    norm = np.linalg.norm(scaled, axis=1, keepdims=True)
    unit = np.where(good[:, None], scaled / np.where(norm > 0, norm, 1.0), np.nan)
    return good, unit


ULOG_HEADER = 16
ULOG_MAGIC = b"ULog\x01\x12\x35"
ULOG_END_OF_DEFINITIONS = (ord("A"), ord("L"), ord("C"))
"""Message types that start the data section (add-logged-message, logging, tagged logging)."""
ULOG_KNOWN = tuple(ord(c) for c in "IMFPQB")
"""Definition-section types ``pyulog`` parses (info, info-multiple, format, parameter,
parameter default, flag bits); another type with size 0 or above 10,000 bytes, or type 0,
is skipped one byte at a time, as ``pyulog`` does."""


def check_ulog_definitions(path: PathLike) -> None:
    """Refuse a ULog file whose definitions section runs past the end of the file.

    ``pyulog``'s definition loop, meeting an unknown message whose declared size is longer
    than what is left of the file, seeks back further than it read and never ends. This
    walks the section the same way (3-byte headers: ``uint16`` size, ``uint8`` type) and
    stops at the first data-section message or the end of the file.
    """
    try:
        with Path(path).open("rb") as fh, _mapped(fh.fileno()) as data:
            _walk_ulog(path, data)
    except OSError as exc:
        raise InputError(f"{path}: cannot be read ({exc.strerror or exc})") from None


def _walk_ulog(path: PathLike, data: bytes | mmap.mmap) -> None:
    if bytes(data[:7]) != ULOG_MAGIC:
        return  # not ULog: pyulog refuses it at once
    end, at = len(data), ULOG_HEADER
    while at + 3 <= end:
        size, kind = struct.unpack_from("<HB", data, at)
        if kind in ULOG_END_OF_DEFINITIONS:
            return
        if at + 3 + size > end:
            raise InputError(
                f"{path}: corrupt ULog file (definition message at byte {at} declares "
                f"{size} bytes, past the end of the file at byte {end})"
            )
        skipped = kind not in ULOG_KNOWN and (kind == 0 or size == 0 or size > 10000)
        at += 1 if skipped else 3 + size


FFF_MAGIC = b"FFF\x00"
FFF_HEADER = struct.Struct("<4s16sIIIIH7HIII")  # flirpy.io.fff's header layout
FFF_RECORD = struct.Struct("<HHIIIIIII")


def check_seq_frames(path: PathLike) -> int:
    """The number of FFF frames of a FLIR SEQ file, refusing a frame header of size zero.

    ``flirpy.io.seq.Seq`` walks the file frame by frame, each frame's extent taken from its
    header (the end of the record directory or of the furthest record); a frame whose
    extent is shorter than its own header stops the walk here rather than making ``flirpy``
    loop (an extent of 0 never advances).
    """
    try:
        with Path(path).open("rb") as fh, _mapped(fh.fileno()) as data:
            return _walk_seq(path, data)
    except OSError as exc:
        raise InputError(f"{path}: cannot be read ({exc.strerror or exc})") from None


def _walk_seq(path: PathLike, data: bytes | mmap.mmap) -> int:
    end, at, frames = len(data), 0, 0
    while at + FFF_HEADER.size <= end and data[at : at + 4] == FFF_MAGIC:
        big = int.from_bytes(data[at + 0x14 : at + 0x18], "little") > 200  # as flirpy decides
        order = ">" if big else "<"
        directory, count = struct.unpack_from(order + "II", data, at + 0x18)
        extent = directory + count * FFF_RECORD.size
        for i in range(count):
            rec = at + directory + i * FFF_RECORD.size
            if rec + FFF_RECORD.size > end:
                break
            offset, length = struct.unpack_from(order + "II", data, rec + 12)
            extent = max(extent, offset + length)
        if extent < FFF_HEADER.size:
            raise InputError(
                f"{path}: corrupt FLIR SEQ file (frame {frames} at byte {at} declares "
                f"{extent} bytes, less than its own {FFF_HEADER.size}-byte header)"
            )
        frames += 1
        at += extent
    return frames


@contextmanager
def _mapped(fd: int) -> Iterator[bytes | mmap.mmap]:
    """The file's bytes, memory-mapped (an empty file gives ``b''``)."""
    try:
        m = mmap.mmap(fd, 0, access=mmap.ACCESS_READ)
    except ValueError:  # an empty file cannot be mapped
        yield b""
        return
    try:
        yield m
    finally:
        m.close()
