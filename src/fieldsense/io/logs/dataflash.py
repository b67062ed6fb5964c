"""ArduPilot DataFlash logs (binary ``.bin``, and text ``.log``), through ``pymavlink.DFReader``.

- Position: a message with ``Lat, Lng, Alt`` (deg, deg, m; default ``POS``), converted to
  east-north-up about ``geodetic_origin`` or, by default, the first fix, on the WGS84
  ellipsoid (geodetic -> ECEF -> ENU); rows at latitude = longitude = 0 (no fix) are
  rejected. Or a local north-east-down message with ``PN, PE, PD`` (``XKF1``) or
  ``PX, PY, PZ`` (``VISP``) in metres.
- Attitude: ``Roll, Pitch, Yaw`` in degrees, front-right-down body in north-east-down
  (default ``ATT``); converted to the forward-left-up body in east-north-up.
- Temperature: ``temperature_topic.temperature_field``, default ``TEMP.Temp``, the message of
  ArduPilot's temperature-sensor library (``AP_TemperatureSensor``: ``TimeUS, Instance,
  Temp``). A message with an instance column (``Instance``, ``I`` or ``C``) is filtered:
  the temperature to ``temperature_instance``, the others to 0.
- Time: the message's ``TimeUS`` column (microseconds since boot, ArduPilot since 2015);
  else ``T`` (milliseconds since boot: the GPS message of older firmware, whose ``TimeMS``
  is the GPS time of week); else ``TimeMS`` (milliseconds since boot, older firmware).
  Millisecond stamps become microsecond ticks, so messages of both kinds share one clock.
  A message with none of these is refused, naming it.

Binary logs are first cut into whole records (:func:`~fieldsense.io.logs.resync.
dataflash_records`): a cut-off last record or a damaged stretch is left out and counted
(``LogOptions.strict`` refuses the log instead). The whole records are indexed by
``pymavlink`` (``DFReader_binary``: its record offsets, formats and field multipliers); the
wanted messages are then decoded with numpy in one go, with the same multipliers (tests
compare with ``pymavlink``'s own messages). Text logs are read message by message with
``DFReader_text``.
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fieldsense._typing import Array
from fieldsense.errors import InputError
from fieldsense.geometry.geodesy import GeodeticOrigin, geodetic_to_enu
from fieldsense.io.logs.align import (
    LogStreams,
    Stream,
    Ticks,
    checked_ticks,
    euler_ned_frd_to_enu_flu,
    ned_to_enu,
    no_stream,
    timed,
)
from fieldsense.io.logs.options import LogOptions
from fieldsense.io.logs.resync import Damage, dataflash_records

Records = dict[str, Array]

US_PER_S = 1_000_000
TIME_COLUMNS = (("TimeUS", 1), ("T", 1000), ("TimeMS", 1000))
"""Time columns in order of preference and their microseconds per unit (module docstring)."""
POSE_MESSAGE = "POS"
ATTITUDE_MESSAGE = "ATT"
TEMPERATURE_MESSAGE = "TEMP"
TEMPERATURE_FIELD = "Temp"
INSTANCE_COLUMNS = ("Instance", "I", "C")
LOCAL_COLUMNS = (("PN", "PE", "PD"), ("PX", "PY", "PZ"))


def read_dataflash(path: Path, options: LogOptions, temperature: bool = True) -> LogStreams:
    """The pose and temperature streams of a DataFlash log (rules in the module docstring).

    Raises
    ------
    InputError
        For a file that is not a DataFlash log, is truncated or corrupt, or lacks a message
        or a column.

    ``temperature=False``: the readings come from elsewhere; the temperature stream is empty.
    """
    pose = options.pose_topic or POSE_MESSAGE
    attitude = options.attitude_topic or ATTITUDE_MESSAGE
    temp = options.temperature_topic or TEMPERATURE_MESSAGE
    field = options.temperature_field or TEMPERATURE_FIELD
    names = [pose, attitude, temp] if temperature else [pose, attitude]
    with path.open("rb") as fh:
        binary = fh.read(2) == b"\xa3\x95"
    found, damage = read_records(path, names, binary, strict=options.strict)
    p = _instance(found[pose], 0)
    a = _instance(found[attitude], 0)
    position, what = _position(path, pose, p, options)
    angles = [np.radians(_column(path, attitude, a, c)) for c in ("Roll", "Pitch", "Yaw")]
    streams = LogStreams(
        format="dataflash",
        ticks_per_s=US_PER_S,
        position=Stream(*_timed(path, pose, p, position), f"{pose} (DataFlash, {what})"),
        attitude=Stream(
            *_timed(path, attitude, a, euler_ned_frd_to_enu_flu(*angles)),
            f"{attitude} (DataFlash, Roll Pitch Yaw deg)",
        ),
        temperature=no_stream(),
        damage=damage,
    )
    if not temperature:
        return streams
    r = _instance(found[temp], options.temperature_instance)
    return replace(
        streams,
        temperature=Stream(
            *_timed(path, temp, r, _column(path, temp, r, field)),
            f"{temp} (DataFlash, instance {options.temperature_instance}), field {field!r}",
        ),
    )


def _position(path: Path, name: str, rec: Records, options: LogOptions) -> tuple[Array, str]:
    """Local east-north-up positions of a geodetic or a local north-east-down message."""
    if all(c in rec for c in ("Lat", "Lng", "Alt")):
        lat, lon, alt = rec["Lat"], rec["Lng"], rec["Alt"]
        fix = np.isfinite(lat) & np.isfinite(lon) & np.isfinite(alt) & ((lat != 0) | (lon != 0))
        if not fix.any():
            raise InputError(f"{path}: message {name!r} has no position fix")
        ticks = _ticks(path, name, rec)
        fix &= ticks >= 0  # a damaged time: no fix to take the origin from
        if not fix.any():
            raise InputError(f"{path}: message {name!r} has no position fix")
        first = int(np.argmax(fix & (ticks == ticks[fix].min())))
        origin = options.geodetic_origin or (
            float(lat[first]),
            float(lon[first]),
            float(alt[first]),
        )
        enu = np.full((lat.size, 3), np.nan)  # rows without a fix stay NaN: rejected
        enu[fix] = geodetic_to_enu(lat[fix], lon[fix], alt[fix], GeodeticOrigin(*origin))
        return enu, f"Lat Lng Alt about {origin[0]:.7f} {origin[1]:.7f} {origin[2]:.2f}"
    for columns in LOCAL_COLUMNS:
        if all(c in rec for c in columns):
            ned = np.column_stack([rec[c] for c in columns])
            return ned_to_enu(ned), " ".join(columns) + " NED"
    raise InputError(
        f"{path}: message {name!r} has neither Lat, Lng, Alt nor PN, PE, PD nor PX, PY, PZ; "
        f"columns: {', '.join(rec)}"
    )


def _instance(rec: Records, instance: int) -> Records:
    """The rows of ``rec`` of one instance, if the message has an instance column."""
    column = next((c for c in INSTANCE_COLUMNS if c in rec), None)
    if column is None:
        return rec
    keep = rec[column] == instance
    return {name: values[keep] for name, values in rec.items()}


def _timed(path: Path, name: str, rec: Records, values: Array) -> tuple[Ticks, Array]:
    """The message's ticks (:func:`_ticks`) and ``values``, damaged times' rows NaN."""
    return timed(_ticks(path, name, rec), values)


def _column(path: Path, name: str, rec: Records, column: str) -> Array:
    """Column ``column`` of message ``name``; refused, listing the columns, if absent."""
    if column not in rec:
        raise InputError(
            f"{path}: message {name!r} has no column {column!r}; columns: {', '.join(rec)}"
        )
    return rec[column]


def _ticks(path: Path, name: str, rec: Records) -> NDArray[np.int64]:
    """The message's time (module docstring) as int64 microseconds since boot, ``-1``
    where damaged (:func:`~fieldsense.io.logs.align.checked_ticks`)."""
    for column, us in TIME_COLUMNS:
        if column in rec:
            return checked_ticks(rec[column], us)
    raise InputError(
        f"{path}: message {name!r} has no time column (TimeUS, T or TimeMS), so it cannot be "
        f"placed on the log's clock; columns: {', '.join(rec)}; choose another message "
        "(--pose-topic, --attitude-topic, --temperature-topic)"
    )


@contextlib.contextmanager
def _captured_output() -> Iterator[list[str]]:
    """Capture what is written to file descriptors 1 and 2 (``pymavlink`` prints from C too).

    Yields a list that holds the captured text once the block has finished.
    """
    said: list[str] = []
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        saved = [os.dup(1), os.dup(2)]
    except OSError:  # no standard descriptors (a detached process): nothing to capture
        yield said
        return
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 1)
        os.dup2(sink.fileno(), 2)
        try:
            yield said
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
            sink.seek(0)
            said.append(sink.read().decode("utf-8", "replace"))


def _indexer() -> Any:
    """``DFReader_binary`` without its clock search.

    Messages are timed here by their time column, never by ``pymavlink``'s clock, and
    finding that clock reads every message of a log that has no GPS message (an indoor
    flight): about 17 s per million records, measured. The override keeps ``pymavlink``'s
    microsecond clock, the one it picks for modern logs.
    """
    from pymavlink.DFReader import DFReader_binary

    class Indexer(DFReader_binary):
        def init_clock(self) -> None:
            self._rewind(keep_messages=True)
            self.init_clock_usec()

    return Indexer


def _open_binary(path: Path) -> Any:
    """``pymavlink``'s binary reader of ``path`` (a file of whole records)."""
    with _captured_output():
        try:
            return _indexer()(str(path))
        except Exception as exc:  # pymavlink raises bare Exception for bad formats
            text = str(exc).splitlines()
            problem = text[0] if text else type(exc).__name__
            raise InputError(f"{path}: not a readable DataFlash log ({problem})") from None


def _refuse_damage(path: Path, damage: Damage, size: int) -> None:
    """``strict``: refuse a log with a cut-off tail or a damaged stretch, saying where."""
    if not damage:
        return
    first = damage.where[0]
    if len(damage.where) == 1 and first.endswith("cut-off last record"):
        raise InputError(
            f"{path}: truncated DataFlash log (the last record is cut off: {first}); "
            "without --strict-log the whole records are read"
        )
    raise InputError(
        f"{path}: corrupt DataFlash log ({damage.bytes} of {size} bytes in no whole record, "
        f"first {first}); without --strict-log the whole records are read"
    )


def read_records(
    path: Path, names: list[str], binary: bool = True, *, strict: bool = False
) -> tuple[dict[str, Records], Damage]:
    """The numeric columns of messages ``names`` of a binary (or a text) DataFlash log.

    Returns ``{name: {column: (n,) values}}``, values scaled as ``pymavlink`` scales them
    (``L`` columns in degrees, ``c`` in units of the hundredths stored), and what was left
    out of a binary log (module docstring).

    Raises
    ------
    InputError
        For a log that is not DataFlash, lacks a message, or (``strict``) has a cut-off tail
        or a damaged stretch.
    """
    if not binary:
        return _read_text(path, names), Damage()
    data = path.read_bytes()
    whole, damage = dataflash_records(data)
    if strict:
        _refuse_damage(path, damage, len(data))
    if not whole:
        raise InputError(f"{path}: not a DataFlash log (no whole record)")
    if not damage:
        return _read_binary(path, names), damage
    with tempfile.TemporaryDirectory(prefix="fieldsense-") as tmp:
        repaired = Path(tmp) / path.name
        repaired.write_bytes(whole)
        try:
            return _read_binary(repaired, names), damage
        except InputError as exc:
            raise InputError(str(exc).replace(str(repaired), str(path))) from None


def _read_binary(path: Path, names: list[str]) -> dict[str, Records]:
    """The columns of messages ``names`` of a binary log, decoded with numpy."""
    reader = _open_binary(path)
    try:
        out = {}
        for name in names:
            type_id = _type_id(path, reader, name)
            out[name] = _decode(reader, type_id)
        return out
    finally:
        reader.close()


def _type_id(path: Path, reader: Any, name: str) -> int:
    """The type number of message ``name``; refused, listing the messages, if absent."""
    type_id = reader.name_to_id.get(name)
    if type_id is None or not reader.offsets[type_id]:
        present = sorted(
            f.name for t, f in reader.formats.items() if reader.offsets[t] and f.name != "FMT"
        )
        raise InputError(f"{path}: no message {name!r} in the log; messages: {', '.join(present)}")
    return int(type_id)


def _decode(reader: Any, type_id: int) -> Records:
    """Numeric columns of every record of ``type_id``, scaled as ``pymavlink`` scales them."""
    fmt = reader.formats[type_id]
    codes = re.findall(r"(\d*)([a-zA-Z?])", fmt.msg_struct)
    dtype = np.dtype([(f"f{k}", f"S{n or 1}" if c == "s" else f"<{c}")
                      for k, (n, c) in enumerate(codes)])  # fmt: skip
    offsets = np.asarray(reader.offsets[type_id], dtype=np.int64)
    raw = np.frombuffer(reader.data_map, dtype=np.uint8)
    rows = raw[offsets[:, None] + 3 + np.arange(dtype.itemsize)]
    del raw  # release the map before pymavlink closes it
    records = rows.view(dtype).reshape(-1)
    out: Records = {}
    for k, (column, mult) in enumerate(zip(fmt.columns, fmt.msg_mults, strict=False)):
        values = records[f"f{k}"]
        if values.dtype.kind in "iuf":
            with np.errstate(invalid="ignore"):  # a signalling NaN stays NaN: rejected later
                scaled = values.astype(float)
            if mult is not None:
                scaled = scaled / (1 / mult) if 0.0 < mult < 1.0 else scaled * mult
            out[column] = scaled
    return out


def _read_text(path: Path, names: list[str]) -> dict[str, Records]:
    """The columns of messages ``names`` of a text log, through ``pymavlink.DFReader_text``."""
    from pymavlink.DFReader import DFReader_is_text_log, DFReader_text

    try:
        text = DFReader_is_text_log(str(path))
    except UnicodeDecodeError:
        text = False
    if not text:
        raise InputError(f"{path}: not a DataFlash log (neither binary records nor text FMT lines)")
    with _captured_output():
        reader = DFReader_text(str(path))
        rows: dict[str, list[list[float]]] = {name: [] for name in names}
        columns: dict[str, list[str]] = {}
        while (m := reader.recv_match(type=names, strict=True)) is not None:
            name = m.get_type()
            columns[name] = list(m.get_fieldnames())
            rows[name].append([_number(getattr(m, c)) for c in columns[name]])
        reader.close()
    for name in names:
        if not rows[name]:
            present = sorted(n for n, c in reader.counts.items() if c and n != "FMT")
            listed = ", ".join(present)
            raise InputError(f"{path}: no message {name!r} in the log; messages: {listed}")
    tables = {n: np.asarray(rows[n], dtype=float).T for n in names}
    return {n: dict(zip(columns[n], tables[n], strict=True)) for n in names}


def _number(value: Any) -> float:
    """A field as a float (NaN for text)."""
    try:
        return float(value)
    except (TypeError, ValueError):
        return float("nan")
