"""Flight logs into the readings table (DESIGN section 9): CSV, ROS bags, PX4 ULog, ArduPilot.

:func:`read_log` chooses the reader by the file's first bytes, or else by its name:

====================  ============================================  ======================
format                recognised by                                 read through
====================  ============================================  ======================
readings CSV          ``.csv``                                      ``io.readings``
ROS 1 bag             ``#ROSBAG V2.0``, ``.bag``                    ``rosbags``
ROS 2 bag             a folder with ``metadata.yaml``; ``.db3``     ``rosbags``
                      (SQLite), ``.mcap``
PX4 ULog              ``ULog`` magic, ``.ulg``                      ``pyulog``
ArduPilot DataFlash   ``0xA3 0x95`` records, ``.bin``; text ``.log``  ``pymavlink``
====================  ============================================  ======================

Every log gives the same table: ``t`` in seconds from the first position sample, position
(m, world east-north-up, minus ``LogOptions.local_origin``), facing (the body's down axis
rotated by the interpolated attitude), value (degC) and node ``''``. The rules for time,
interpolation and drops are those of :mod:`fieldsense.io.logs.align`; the options are
:class:`LogOptions`. A CSV file is read by :func:`~fieldsense.io.readings.read_readings`
and then only the value range applies (options that have no meaning for it are refused).

Examples
--------
>>> from fieldsense.io.logs import LogOptions
>>> LogOptions().min_c, LogOptions().max_c
(-70.0, 380.0)
"""

from __future__ import annotations

from dataclasses import fields, replace
from pathlib import Path

import numpy as np

from fieldsense.errors import InputError
from fieldsense.geometry.area import Area
from fieldsense.io.guard import check_ulog_definitions, guarded
from fieldsense.io.logs.align import LogReport, LogStreams, assemble, refuse_empty
from fieldsense.io.logs.options import LogOptions
from fieldsense.io.readings import ReadingsTable
from fieldsense.io.tables import PathLike

__all__ = ["LogOptions", "LogReport", "log_format", "read_log"]

MAGIC = (
    (b"ULog\x01\x12\x35", "ulog"),
    (b"#ROSBAG V2.0", "rosbag1"),
    (b"SQLite format 3\x00", "rosbag2"),
    (b"\x89MCAP", "rosbag2"),
    (b"\xa3\x95", "dataflash"),
)
SUFFIXES = {
    ".csv": "csv",
    ".bag": "rosbag1",
    ".db3": "rosbag2",
    ".mcap": "rosbag2",
    ".ulg": "ulog",
    ".bin": "dataflash",
    ".log": "dataflash",
}
BAG_SUFFIX = {b"#ROSBAG V2.0": ".bag", b"SQLite format 3\x00": ".db3", b"\x89MCAP": ".mcap"}
FORMAT_NAMES = {
    "rosbag1": "ROS 1 bag",
    "rosbag2": "ROS 2 bag",
    "ulog": "ULog file",
    "dataflash": "DataFlash log",
}
CSV_OPTIONS = ("min_c", "max_c", "strict")
"""The only options that apply to a readings CSV file (its reader is always strict)."""


def log_format(path: Path) -> str:
    """``'csv'``, ``'rosbag1'``, ``'rosbag2'``, ``'ulog'`` or ``'dataflash'``: what ``path`` is.

    Raises
    ------
    InputError
        For a missing path, a folder that is not a ROS 2 bag, an unrecognised file, or a bag
        storage file whose name does not match its contents (``rosbags`` goes by the name).
    """
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            return "rosbag2"
        files = sorted([*path.glob("*.mcap"), *path.glob("*.db3")])
        hint = f"; a recording cut off has none: name its storage file, {files[0]}" if files else ""
        raise InputError(f"{path}: a folder but not a ROS 2 bag (no metadata.yaml{hint})")
    try:
        with path.open("rb") as fh:
            head = fh.read(16)
    except FileNotFoundError:
        raise InputError(f"{path}: no such file or folder") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    for magic, kind in MAGIC:
        if head.startswith(magic):
            suffix = BAG_SUFFIX.get(magic)
            if suffix is not None and path.suffix != suffix:
                raise InputError(f"{path}: a {kind} storage file must be named *{suffix}")
            return kind
    by_name = SUFFIXES.get(path.suffix.lower())
    if by_name is None:
        raise InputError(
            f"{path}: not a recognised flight log (expected .csv, .bag, a ROS 2 bag folder, "
            ".db3, .mcap, .ulg, .bin or .log)"
        )
    return by_name


def read_log(
    path: PathLike,
    options: LogOptions | None = None,
    *,
    area: Area | None = None,
    values: PathLike | None = None,
) -> tuple[ReadingsTable, LogReport]:
    """Read a flight log (any format of the module docstring) into the readings table.

    Parameters
    ----------
    path
        The log: a file, or a ROS 2 bag folder.
    options
        Topics, fields, clock offset, valid range, pose gap, origins; default
        :class:`LogOptions` ``()``.
    area
        When given, readings whose ``(x, y)`` (m) lies outside it are dropped and counted.
    values
        A ``t,value`` CSV file of readings logged apart from the poses
        (:mod:`fieldsense.io.logs.values`); the log then gives only the poses.

    Returns
    -------
    table, report
        The readings kept, in time order, and what was read, used and dropped.

    Raises
    ------
    InputError
        With one line naming the file and the problem: unreadable, truncated or corrupt
        logs, unknown or ambiguous topics, missing fields, or no reading left. Whatever a
        reader library raises, and a reader that does not finish in time, is reported the
        same way (:func:`fieldsense.io.guard.guarded`).
    """
    options = LogOptions() if options is None else options
    where = Path(path)
    kind = log_format(where)
    if kind == "csv":
        if values is not None:
            raise InputError(
                f"{path}: a readings CSV file has its own values; --values needs a flight log "
                "(bag, ULog, DataFlash) for the poses"
            )
        return _read_csv(where, options, area)
    with guarded(where, FORMAT_NAMES[kind]):  # any library failure: one line, bounded time
        if kind == "ulog":
            check_ulog_definitions(where)
        if values is None:
            return assemble(_streams(where, kind, options), options, str(path), area)
        from fieldsense.io.logs.values import read_values

        streams = _streams(where, kind, options, temperature=False)
    readings, missing = read_values(Path(values), streams.ticks_per_s)
    joined = replace(streams, temperature=readings, missing=missing)
    return assemble(joined, options, str(path), area)


def _streams(path: Path, kind: str, options: LogOptions, temperature: bool = True) -> LogStreams:
    """The streams of a log of format ``kind`` (readers imported lazily); without
    ``temperature``, an empty readings stream."""
    if kind in ("rosbag1", "rosbag2"):
        from fieldsense.io.logs.rosbag import read_bag

        return read_bag(path, options, temperature)
    if kind == "ulog":
        from fieldsense.io.logs.ulog import read_ulog

        return read_ulog(path, options, temperature)
    from fieldsense.io.logs.dataflash import read_dataflash

    return read_dataflash(path, options, temperature)


def _read_csv(
    path: Path, options: LogOptions, area: Area | None
) -> tuple[ReadingsTable, LogReport]:
    """A readings CSV file, with the value range applied."""
    from fieldsense.io.readings import read_readings

    default = LogOptions()
    unused = [
        f.name
        for f in fields(LogOptions)
        if f.name not in CSV_OPTIONS and getattr(options, f.name) != getattr(default, f.name)
    ]
    if unused:
        raise InputError(
            f"{path}: a readings CSV file has one clock and no topics; "
            f"log option{'s' * (len(unused) > 1)} {', '.join(unused)} do not apply"
        )
    table, csv_report = read_readings(path, area)
    valid = (table.value >= options.min_c) & (table.value <= options.max_c)
    report = LogReport(
        path=str(path),
        format="csv",
        sources=(f"readings CSV, attitude: {csv_report.attitude}",),
        read=csv_report.read,
        kept=int(valid.sum()),
        dropped_missing=csv_report.dropped_missing,
        dropped_value=int((~valid).sum()),
        dropped_outside_area=csv_report.dropped_outside,
    )
    refuse_empty(report)
    return table.take(np.flatnonzero(valid)), report
