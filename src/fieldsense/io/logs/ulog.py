"""PX4 ULog files (``.ulg``), through ``pyulog``.

- Position: a topic with fields ``x, y, z`` (m, north-east-down about PX4's local origin),
  by default ``vehicle_local_position``; samples whose ``xy_valid`` or ``z_valid`` flag is
  0 are rejected. Converted to east-north-up (``x_east = y_ned``, ``y_north = x_ned``,
  ``z_up = -z_ned``).
- Attitude: a topic with a quaternion ``q[0..3]`` (``w, x, y, z``, the front-right-down body
  in north-east-down), by default ``vehicle_attitude``; converted to the forward-left-up body
  in east-north-up (:func:`~fieldsense.io.logs.align.ned_frd_to_enu_flu`).
- Temperature: ``temperature_topic.temperature_field`` (default ``sensor_temperature`` and
  ``temperature``: PX4 has no standard topic for a payload thermometer, so name yours), of
  multi-instance ``temperature_instance``.
- Time: each topic's ``timestamp`` (microseconds since boot).

The file is first cut into its header and whole messages
(:func:`~fieldsense.io.logs.resync.ulog_records`): a cut-off last message or a damaged
stretch is left out, resynchronised by the message sizes, and counted (``LogOptions.strict``
refuses the file instead). ``pyulog`` then reads the whole messages; anything it still
reports as corrupt, or a message it finds cut, is refused.
"""

from __future__ import annotations

import contextlib
import io
import struct
from pathlib import Path
from typing import Any

import numpy as np

from fieldsense.errors import InputError
from fieldsense.io.logs.align import (
    LogStreams,
    Stream,
    checked_ticks,
    ned_frd_to_enu_flu,
    ned_to_enu,
    no_stream,
    timed,
)
from fieldsense.io.logs.options import LogOptions
from fieldsense.io.logs.resync import Damage, ulog_records

US_PER_S = 1_000_000
POSE_TOPIC = "vehicle_local_position"
ATTITUDE_TOPIC = "vehicle_attitude"
TEMPERATURE_TOPIC = "sensor_temperature"
TEMPERATURE_FIELD = "temperature"


class _Watched(io.BytesIO):
    """File contents that remember whether a read came back shorter than asked (a cut file).

    A read at the very end that returns nothing is the normal end of the file.
    """

    cut_at: int | None = None

    def read(self, size: int | None = -1, /) -> bytes:
        start = self.tell()
        data = super().read(size)
        if size is not None and size >= 0 and 0 < len(data) < size and self.cut_at is None:
            self.cut_at = start
        return data


def read_ulog(path: Path, options: LogOptions, temperature: bool = True) -> LogStreams:
    """The pose and temperature streams of a ULog file (rules in the module docstring).

    Raises
    ------
    InputError
        For a file that is not ULog, is truncated or corrupt, or lacks a topic or a field.

    ``temperature=False``: the readings come from elsewhere; the temperature stream is empty.
    """
    pose = options.pose_topic or POSE_TOPIC
    attitude = options.attitude_topic or ATTITUDE_TOPIC
    temp = options.temperature_topic or TEMPERATURE_TOPIC
    data, damage = _whole(path, path.read_bytes(), options.strict)
    ulog = _parse(path, data, [pose, attitude, temp] if temperature else [pose, attitude])
    p = _dataset(path, data, ulog, pose, 0)
    a = _dataset(path, data, ulog, attitude, 0)
    position = ned_to_enu(np.column_stack([_column(path, p, k) for k in ("x", "y", "z")]))
    for flag in ("xy_valid", "z_valid"):
        if flag in p.data:
            position[np.asarray(p.data[flag]) == 0] = np.nan
    q = np.column_stack([_column(path, a, f"q[{k}]") for k in range(4)])
    return LogStreams(
        format="ulog",
        ticks_per_s=US_PER_S,
        position=Stream(*timed(_ticks(path, p), position), f"{pose} (ULog, x y z NED)"),
        attitude=Stream(
            *timed(_ticks(path, a), ned_frd_to_enu_flu(q)), f"{attitude} (ULog, q FRD->NED)"
        ),
        temperature=_temperature(path, data, ulog, options) if temperature else no_stream(),
        damage=damage,
    )


def _temperature(path: Path, data: bytes, ulog: Any, options: LogOptions) -> Stream:
    """The readings stream of the options' topic and field."""
    temp = options.temperature_topic or TEMPERATURE_TOPIC
    field = options.temperature_field or TEMPERATURE_FIELD
    r = _dataset(path, data, ulog, temp, options.temperature_instance)
    return Stream(
        *timed(_ticks(path, r), _column(path, r, field)),
        f"{temp} (ULog, instance {options.temperature_instance}), field {field!r}",
    )


def _whole(path: Path, data: bytes, strict: bool) -> tuple[bytes, Damage]:
    """The header and whole messages of ``data``, and the damage (refused when ``strict``)."""
    if not data.startswith(b"ULog"):
        return data, Damage()  # not ULog: pyulog says so
    whole, damage = ulog_records(data)
    if strict and damage:
        first = damage.where[0]
        if len(damage.where) == 1 and first.endswith("cut-off last record"):
            raise InputError(
                f"{path}: truncated ULog file (the last message is cut off: {first}); "
                "without --strict-log the whole messages are read"
            )
        raise InputError(
            f"{path}: corrupt ULog file ({damage.bytes} of {len(data)} bytes in no whole "
            f"message, first {first}); without --strict-log the whole messages are read"
        )
    return whole, damage


def _parse(path: Path, data: bytes, names: list[str] | None) -> Any:
    """``pyulog.ULog`` of ``data`` (only topics ``names`` unless None), refusing bad files."""
    from pyulog import ULog, ULogException

    source = _Watched(data)
    printed = io.StringIO()
    try:
        with contextlib.redirect_stdout(printed):
            ulog = ULog(source, message_name_filter_list=names, disable_str_exceptions=True)
    except (ULogException, struct.error, ValueError, KeyError, IndexError, OverflowError) as exc:
        raise InputError(f"{path}: not a readable ULog file ({exc})") from None
    if ulog.file_corruption:
        said = [line for line in printed.getvalue().splitlines() if line.strip()]
        detail = said[0].strip() if said else "pyulog reports corrupt data"
        raise InputError(f"{path}: corrupt ULog file ({detail})")
    if source.cut_at is not None:
        raise InputError(
            f"{path}: truncated ULog file (the message at byte {source.cut_at} runs past the "
            f"end, byte {len(data)}: the file is cut off, or corrupt there)"
        )
    return ulog


def _dataset(path: Path, data: bytes, ulog: Any, name: str, instance: int) -> Any:
    """The logged data of topic ``name``, ``instance``; refused, listing the topics, if absent."""
    for dataset in ulog.data_list:
        if dataset.name == name and dataset.multi_id == instance:
            return dataset
    everything = _parse(path, data, None)
    present = sorted({f"{d.name}" + (f"[{d.multi_id}]" if d.multi_id else "")
                      for d in everything.data_list})  # fmt: skip
    what = f"topic {name!r}" + (f" instance {instance}" if instance else "")
    raise InputError(f"{path}: no {what} in the log; topics: {', '.join(present) or 'none'}")


def _column(path: Path, dataset: Any, field: str) -> np.ndarray:
    """Field ``field`` of ``dataset`` as float64; refused, listing the fields, if absent."""
    if field not in dataset.data:
        raise InputError(
            f"{path}: topic {dataset.name!r} has no field {field!r}; "
            f"fields: {', '.join(dataset.data)}"
        )
    with np.errstate(invalid="ignore"):  # a signalling NaN stays NaN, rejected downstream
        return np.asarray(dataset.data[field], dtype=float)


def _ticks(path: Path, dataset: Any) -> np.ndarray:
    """The ``timestamp`` column (us) as int64, ``-1`` where damaged
    (:func:`~fieldsense.io.logs.align.checked_ticks`)."""
    if "timestamp" not in dataset.data:
        raise InputError(f"{path}: topic {dataset.name!r} has no 'timestamp' field")
    return checked_ticks(dataset.data["timestamp"])
