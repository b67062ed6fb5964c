"""Small flight logs for the log-reader tests, written by the formats' own rules.

- ROS 1 and ROS 2 bags: written by ``rosbags``' own writers (``rosbags.rosbag1.Writer``,
  ``rosbags.rosbag2.Writer``), messages serialised by the ``rosbags`` typestores.
- PX4 ULog: ``pyulog`` reads but does not build logs from scratch, so :func:`ulog_bytes`
  follows the ULog file format specification (docs.px4.io, "ULog File Format": a 16-byte
  header ``'U' 'L' 'o' 'g' 0x01 0x12 0x35``, version byte, uint64 start time in us; a flag-bits
  ``'B'`` message; format ``'F'`` messages ``name:type field;...``; then add-logged ``'A'``
  (uint8 multi id, uint16 message id, name) and data ``'D'`` (uint16 message id, fields packed,
  little-endian) messages, each behind a 3-byte header: uint16 payload size, uint8 type).
- ArduPilot DataFlash: :func:`dataflash_bytes` follows ArduPilot's binary log format
  (ardupilot.org "Adding a new Log Message" and ``AP_Logger/LogStructure.h``: every record is
  ``0xA3 0x95``, a type byte and the fields packed little-endian; type 128 ``FMT`` records
  ``Type B, Length B, Name char[4], Format char[16], Columns char[64]`` define the others).

The tests check that ``pyulog`` and ``pymavlink`` read these files back before using them.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

ULOG_MAGIC = b"ULog\x01\x12\x35"
ULOG_TYPES = {
    "int8_t": "b", "uint8_t": "B", "int16_t": "h", "uint16_t": "H", "int32_t": "i",
    "uint32_t": "I", "int64_t": "q", "uint64_t": "Q", "float": "f", "double": "d",
    "bool": "?", "char": "c",
}  # fmt: skip
"""ULog field types and their ``struct`` codes (the spec's table of binary types)."""

DATAFLASH_TYPES = {
    "b": "b", "B": "B", "h": "h", "H": "H", "i": "i", "I": "I", "f": "f", "d": "d",
    "n": "4s", "N": "16s", "Z": "64s", "c": "h", "C": "H", "e": "i", "E": "I", "L": "i",
    "M": "B", "q": "q", "Q": "Q",
}  # fmt: skip
"""DataFlash format characters and their stored ``struct`` codes (``LogStructure.h``)."""

DATAFLASH_HEAD = b"\xa3\x95"
FMT_TYPE = 128


@dataclass(frozen=True)
class Topic:
    """One logged message type: its fields ``(type, name)`` and rows (first field: time)."""

    fields: Sequence[tuple[str, str]]
    rows: Sequence[Sequence[Any]]


def _ulog_message(kind: str, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), ord(kind)) + payload


def _ulog_codes(fields: Sequence[tuple[str, str]]) -> str:
    """``struct`` codes for ULog fields such as ``("float[4]", "q")``."""
    codes = ""
    for ctype, _ in fields:
        base, _, count = ctype.partition("[")
        codes += ULOG_TYPES[base] * (int(count.rstrip("]")) if count else 1)
    return codes


def ulog_bytes(topics: Mapping[str, Topic], start_us: int = 0, version: int = 1) -> bytes:
    """A ULog file of ``topics``; each row's first value is its ``uint64_t timestamp`` (us).

    Rows of all topics are written in time order (ties: topic order), one data message each.
    Array fields take their elements flattened in the row, e.g. ``float[4] q`` four values.
    """
    out = bytearray(ULOG_MAGIC + struct.pack("<BQ", version, start_us))
    out += _ulog_message("B", bytes(16) + struct.pack("<3Q", 0, 0, 0))
    for name, topic in topics.items():
        spec = "".join(f"{ctype} {field};" for ctype, field in topic.fields)
        out += _ulog_message("F", f"{name}:{spec}".encode())
    items = []
    for msg_id, (name, topic) in enumerate(topics.items()):
        out += _ulog_message("A", struct.pack("<BH", 0, msg_id) + name.encode())
        codes = "<" + _ulog_codes(topic.fields)
        for k, row in enumerate(topic.rows):
            payload = struct.pack("<H", msg_id) + struct.pack(codes, *row)
            items.append((int(row[0]), msg_id, k, _ulog_message("D", payload)))
    for *_, message in sorted(items, key=lambda item: item[:3]):
        out += message
    return bytes(out)


def _fmt_record(type_id: int, name: str, fmt: str, columns: str) -> bytes:
    length = 3 + struct.calcsize("<" + "".join(DATAFLASH_TYPES[c] for c in fmt))
    body = struct.pack("<BB4s16s64s", type_id, length, name.encode(), fmt.encode(),
                       columns.encode())  # fmt: skip
    return DATAFLASH_HEAD + bytes([FMT_TYPE]) + body


def dataflash_bytes(messages: Mapping[str, tuple[str, str, Sequence[Sequence[Any]]]]) -> bytes:
    """A DataFlash log: ``{name: (format chars, "Col1,Col2,...", rows)}``.

    Values are stored as given (so ``L`` takes degrees times 1e7 as an integer, ``c``
    hundredths); the first column is ``TimeUS``, by which records of all messages are
    interleaved (ties: message order). Types are numbered from 129 in the order given.
    """
    out = bytearray(_fmt_record(FMT_TYPE, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns"))
    items = []
    for k, (name, (fmt, columns, rows)) in enumerate(messages.items()):
        type_id = FMT_TYPE + 1 + k
        out += _fmt_record(type_id, name, fmt, columns)
        codes = "<" + "".join(DATAFLASH_TYPES[c] for c in fmt)
        for j, row in enumerate(rows):
            record = DATAFLASH_HEAD + bytes([type_id]) + struct.pack(codes, *row)
            items.append((int(row[0]), k, j, record))
    for *_, record in sorted(items, key=lambda item: item[:3]):
        out += record
    return bytes(out)


def dataflash_text(messages: Mapping[str, tuple[str, str, Sequence[Sequence[Any]]]]) -> str:
    """The text form of a DataFlash log (Mission Planner's ``.log``), values as given.

    One line per record, fields separated by ``", "``: ``FMT`` lines (type, length, name,
    format, columns) then records in ``TimeUS`` order. Text values are in final units (so
    ``L`` columns in degrees), as text logs store them.
    """
    lines = ["FMT, 128, 89, FMT, BBnNZ, Type,Length,Name,Format,Columns"]
    items = []
    for k, (name, (fmt, columns, rows)) in enumerate(messages.items()):
        length = 3 + struct.calcsize("<" + "".join(DATAFLASH_TYPES[c] for c in fmt))
        lines.append(f"FMT, {FMT_TYPE + 1 + k}, {length}, {name}, {fmt}, {columns}")
        items += [
            (int(row[0]), k, j, ", ".join([name, *map(str, row)])) for j, row in enumerate(rows)
        ]
    lines += [line for *_, line in sorted(items, key=lambda item: item[:3])]
    return "\n".join(lines) + "\n"


def ros_pose(
    store: Any, kind: str, t_ns: int, p: Sequence[float] | NDArray[Any], q: Sequence[float]
) -> Any:
    """A ROS pose message of ``kind`` stamped ``t_ns``: position ``p``, quaternion ``q`` (wxyz)."""
    types = store.types
    header = ros_header(store, t_ns)
    point = types["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2])
    quat = types["geometry_msgs/msg/Quaternion"](x=q[1], y=q[2], z=q[3], w=q[0])
    pose = types["geometry_msgs/msg/Pose"](position=point, orientation=quat)
    if kind == "geometry_msgs/msg/PoseStamped":
        return types[kind](header=header, pose=pose)
    if kind == "geometry_msgs/msg/TransformStamped":
        vector = types["geometry_msgs/msg/Vector3"](x=p[0], y=p[1], z=p[2])
        transform = types["geometry_msgs/msg/Transform"](translation=vector, rotation=quat)
        return types[kind](header=header, child_frame_id="drone", transform=transform)
    covariance = np.zeros(36)
    with_cov = types["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=covariance)
    if kind == "geometry_msgs/msg/PoseWithCovarianceStamped":
        return types[kind](header=header, pose=with_cov)
    vector = types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    twist = types["geometry_msgs/msg/Twist"](linear=vector, angular=vector)
    twist_cov = types["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=covariance)
    return types[kind](header=header, child_frame_id="drone", pose=with_cov, twist=twist_cov)


def ros_header(store: Any, t_ns: int) -> Any:
    """A ``std_msgs/Header`` stamped ``t_ns`` (ROS 1 headers also carry ``seq``)."""
    stamp = store.types["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9)
    header_type = store.types["std_msgs/msg/Header"]
    if "seq" in header_type.__dataclass_fields__:
        return header_type(seq=0, stamp=stamp, frame_id="map")
    return header_type(stamp=stamp, frame_id="map")


def ros_temperature(store: Any, kind: str, t_ns: int, value: float) -> Any:
    """A temperature message of ``kind`` (``sensor_msgs/Temperature`` or a Float) of ``value``."""
    if kind == "sensor_msgs/msg/Temperature":
        return store.types[kind](header=ros_header(store, t_ns), temperature=value, variance=0.0)
    return store.types[kind](data=value)


def write_bag(
    path: Path,
    ros: int,
    topics: Mapping[str, tuple[str, Sequence[tuple[int, Any]]]],
    storage: str = "sqlite3",
    compression: bool = False,
) -> Path:
    """Write ``{topic: (msgtype, [(receive time ns, message), ...])}`` with rosbags' writers.

    ``ros`` is 1 (a ``.bag`` file, Noetic types) or 2 (a bag folder, Humble types, storage
    ``'sqlite3'`` or ``'mcap'``; ``compression``: zstd, per storage file's chunk for MCAP).
    """
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2

    store = typestore(ros)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    writer: Any = Writer1(path) if ros == 1 else Writer2(path, version=9, storage_plugin=plugin)
    if compression:
        from rosbags.rosbag2 import CompressionFormat, CompressionMode

        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    serialize = store.serialize_ros1 if ros == 1 else store.serialize_cdr
    with writer:
        items = []
        for k, (topic, (msgtype, messages)) in enumerate(topics.items()):
            connection = writer.add_connection(topic, msgtype, typestore=store)
            items += [(t, k, j, connection, m, msgtype) for j, (t, m) in enumerate(messages)]
        for t, _, _, connection, message, msgtype in sorted(items, key=lambda i: i[:3]):
            writer.write(connection, t, serialize(message, msgtype))
    return path


def typestore(ros: int) -> Any:
    """The ``rosbags`` typestore the bags of ``ros`` (1 or 2) are written with (one per ROS
    version, so types registered for a test, such as ROS 1's ``tf2_msgs``, are kept)."""
    from rosbags.typesys import Stores, get_typestore

    if ros not in _STORES:
        _STORES[ros] = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
    return _STORES[ros]


_STORES: dict[int, Any] = {}


def as_f32(values: NDArray[np.floating[Any]]) -> NDArray[np.float64]:
    """``values`` rounded to float32, as a log stores them, back in float64."""
    return np.asarray(values, dtype=np.float32).astype(np.float64)
