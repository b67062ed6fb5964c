"""ROS 1 and ROS 2 bags, through the pure-Python ``rosbags`` library (``AnyReader``).

ROS 1 ``.bag`` files, ROS 2 bag folders (``metadata.yaml`` and their storage files) and
single ROS 2 storage files (``.db3``, ``.mcap``) are read alike. ROS uses the frames of this
package (REP 103: world east-north-up, body forward-left-up), so poses are taken as they are.

- Pose: ``geometry_msgs/PoseStamped``, ``PoseWithCovarianceStamped``, ``TransformStamped``
  or ``nav_msgs/Odometry``; position and orientation from the same message.
- Temperature: ``sensor_msgs/Temperature`` (field ``temperature``), ``std_msgs/Float32`` or
  ``Float64`` (field ``data``); a named topic of any message type when a field path is
  given too.
- Topics: the option names one, or else the only topic of a supported type is used; none,
  several, or an unknown name are refused with the candidates or the topics present.
- Or, with ``pose_frame``, the pose of a frame chained through ``/tf`` and ``/tf_static``
  (``tf2_msgs/TFMessage``; :mod:`fieldsense.io.logs.tf`).
- Time: ``header.stamp`` (option ``time_source='header'``, the default) or the bag's receive
  time (``'receive'``); messages without a header always use the receive time. Ticks are
  nanoseconds.
"""

from __future__ import annotations

import sqlite3
import struct
from collections.abc import Callable, Mapping
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fieldsense.errors import InputError
from fieldsense.io.logs.align import LogStreams, Stream, no_stream
from fieldsense.io.logs.options import LogOptions

NS_PER_S = 1_000_000_000


def _pose(m: Any) -> Any:
    return m.pose


def _pose_pose(m: Any) -> Any:
    return m.pose.pose


def _transform(m: Any) -> Any:
    transform = m.transform
    return _Pose(transform.translation, transform.rotation)


class _Pose:
    """A ``TransformStamped`` seen as a pose (translation as position, rotation as orientation)."""

    def __init__(self, position: Any, orientation: Any) -> None:
        self.position = position
        self.orientation = orientation


POSE_TYPES: Mapping[str, Callable[[Any], Any]] = {
    "geometry_msgs/msg/PoseStamped": _pose,
    "geometry_msgs/msg/PoseWithCovarianceStamped": _pose_pose,
    "geometry_msgs/msg/TransformStamped": _transform,
    "nav_msgs/msg/Odometry": _pose_pose,
}
"""Supported pose message types and how to get their ``position``/``orientation`` pose."""

TEMPERATURE_TYPES: Mapping[str, str] = {
    "sensor_msgs/msg/Temperature": "temperature",
    "std_msgs/msg/Float32": "data",
    "std_msgs/msg/Float64": "data",
}
"""Supported temperature message types and their degC field."""


def read_bag(path: Path, options: LogOptions, temperature: bool = True) -> LogStreams:
    """The pose and temperature streams of a ROS 1 or ROS 2 bag (rules in the module docstring).

    Raises
    ------
    InputError
        For an unreadable or corrupt bag, an unknown or ambiguous topic, an unsupported
        message type, or a missing field.
    """
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.rosbag1 import ReaderError as Reader1Error
    from rosbags.rosbag2 import ReaderError as Reader2Error
    from rosbags.serde import SerdeError
    from rosbags.typesys import Stores, get_typestore

    if options.attitude_topic is not None:
        raise InputError(
            f"{path}: ROS bags take the attitude from the pose topic; "
            f"the attitude topic option ({options.attitude_topic!r}) does not apply"
        )
    ros1 = path.suffix == ".bag"
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    errors: tuple[type[Exception], ...] = (
        AnyReaderError,
        Reader1Error,
        Reader2Error,
        SerdeError,
        sqlite3.Error,
        struct.error,
        EOFError,
        UnicodeDecodeError,
        KeyError,
        IndexError,
        ValueError,
    )
    try:
        with AnyReader([path], default_typestore=store) as reader:
            return _read(reader, path, options, "rosbag1" if ros1 else "rosbag2", temperature)
    except InputError:
        raise
    except (Reader1Error, AnyReaderError) as exc:
        if not path.is_file():
            raise _unreadable(path, exc) from None
        if not ros1:
            return _salvage2(path, options, store, temperature, exc)
        return _salvage(path, options, store, temperature, exc)
    except (*errors, *_apsw_errors()) as exc:
        if not ros1 and path.is_file():
            return _salvage2(path, options, store, temperature, exc)
        raise _unreadable(path, exc) from None


def _apsw_errors() -> tuple[type[Exception], ...]:
    """``apsw.Error``: ``rosbags`` reads SQLite storage through ``apsw`` when installed."""
    try:
        import apsw
    except ImportError:
        return ()
    return (apsw.Error,)


def _unreadable(path: Path, exc: Exception) -> InputError:
    text = str(exc).strip().splitlines()
    return InputError(f"{path}: not a readable ROS bag ({text[0] if text else type(exc).__name__})")


def _salvage(
    path: Path, options: LogOptions, store: Any, temperature: bool, exc: Exception
) -> LogStreams:
    """A ROS 1 bag ``rosbags`` refused: its whole records (:mod:`.rosbag1_salvage`)."""
    from dataclasses import replace

    from rosbags.serde import SerdeError

    from fieldsense.io.logs.rosbag1_salvage import MAGIC, Salvage, SalvageReader

    data = path.read_bytes()
    if not data.startswith(MAGIC):
        raise _unreadable(path, exc)
    salvage = Salvage(data)
    if not salvage.connections:
        raise _unreadable(path, exc)
    if options.strict:
        problem = str(exc).strip().splitlines()
        raise InputError(
            f"{path}: ROS bag without a readable index ({problem[0] if problem else 'damaged'}; "
            f"{salvage.damage.where[0] if salvage.damage else 'no damage found'}); without "
            "--strict-log its whole records are read"
        )
    try:
        streams = _read(SalvageReader(salvage, store), path, options, "rosbag1", temperature)
    except (SerdeError, struct.error, KeyError, IndexError, ValueError) as err:
        raise _unreadable(path, err) from None
    return replace(streams, damage=salvage.damage)


def _salvage2(
    path: Path, options: LogOptions, store: Any, temperature: bool, exc: Exception
) -> LogStreams:
    """A ROS 2 storage file ``rosbags`` refused: its whole records (:mod:`.mcap_salvage`,
    :mod:`.db3_salvage`); refused as before when nothing in it is found damaged."""
    from dataclasses import replace

    from fieldsense.io.logs.mcap_salvage import Ros2SalvageReader

    salvage: Any
    if path.suffix == ".mcap":
        from fieldsense.io.logs.mcap_salvage import MAGIC, Salvage

        data = path.read_bytes()
        if not data.startswith(MAGIC):
            raise _unreadable(path, exc)
        salvage = Salvage(data)
    else:
        from fieldsense.io.logs.db3_salvage import DbSalvage

        salvage = DbSalvage(path)
    problem = str(exc).strip().splitlines()
    if not salvage.connections:
        damage = f"; {salvage.damage.where[0]}" if salvage.damage.where else ""
        first = problem[0] if problem else type(exc).__name__
        raise InputError(f"{path}: not a readable ROS bag ({first}{damage})")
    refusal = InputError(
        f"{path}: damaged ROS 2 storage file ({problem[0] if problem else 'unreadable'}; "
        f"{salvage.damage.where[0] if salvage.damage.where else 'damaged messages'}); "
        "without --strict-log its whole records are read"
    )
    if options.strict and salvage.damage.where:
        raise refusal
    streams = _read(Ros2SalvageReader(salvage, store), path, options, "rosbag2", temperature)
    if not salvage.damage.where:
        raise _unreadable(path, exc)
    if options.strict:
        raise refusal
    return replace(streams, damage=salvage.damage)


def _read(reader: Any, path: Path, options: LogOptions, kind: str, temperature: bool) -> LogStreams:
    """Read the chosen topics of an open ``AnyReader`` (no readings unless ``temperature``)."""
    topics = {name: str(info.msgtype) for name, info in reader.topics.items()}
    if options.pose_frame is not None:
        return _read_tf(reader, path, options, kind, topics, temperature)
    pose_topic = _choose(path, topics, options.pose_topic, POSE_TYPES, "pose")
    temp_topic, field = _temperature_topic(path, topics, options, temperature)
    get_pose = POSE_TYPES[topics[pose_topic]]
    header = options.time_source == "header"
    pose_t: list[int] = []
    pose_v: list[tuple[float, ...]] = []
    temp_t: list[int] = []
    temp_v: list[float] = []
    wanted = [c for c in reader.connections if c.topic in (pose_topic, temp_topic)]
    for connection, received, raw in reader.messages(connections=wanted):
        msg = reader.deserialize(raw, connection.msgtype)
        stamp = _stamp(msg, received) if header else received
        if connection.topic == pose_topic:
            pose = get_pose(msg)
            p, q = pose.position, pose.orientation
            pose_t.append(stamp)
            pose_v.append((p.x, p.y, p.z, q.w, q.x, q.y, q.z))
        if temp_topic is not None and connection.topic == temp_topic:
            temp_t.append(stamp)
            temp_v.append(_field(path, temp_topic, topics[temp_topic], msg, field))
    for topic, stamps in ((pose_topic, pose_t), (temp_topic, temp_t)):
        if topic is None:
            continue
        if not stamps:
            raise InputError(f"{path}: topic {topic!r} has no messages")
        if header and not any(stamps):
            raise InputError(
                f"{path}: topic {topic!r} has only zero header stamps; "
                "use the bag's receive times (time source 'receive')"
            )
    poses = np.asarray(pose_v, dtype=float)
    ticks = np.asarray(pose_t, dtype=np.int64)
    pose_source = f"{pose_topic} ({topics[pose_topic]})"
    return LogStreams(
        format=kind,
        ticks_per_s=NS_PER_S,
        position=Stream(ticks, poses[:, :3], pose_source),
        attitude=Stream(ticks, poses[:, 3:], pose_source),
        temperature=_temperature_stream(temp_topic, topics, field, temp_t, temp_v),
    )


def _read_tf(
    reader: Any,
    path: Path,
    options: LogOptions,
    kind: str,
    topics: Mapping[str, str],
    temperature: bool,
) -> LogStreams:
    """The pose of ``options.pose_frame`` chained through the bag's ``TFMessage`` topics."""
    from fieldsense.io.logs.tf import TF_TYPE, TfTree, chained_pose, is_static_topic

    assert options.pose_frame is not None
    if options.pose_topic is not None:
        raise InputError(
            f"{path}: --pose-frame takes the poses from /tf; the pose topic option "
            f"({options.pose_topic!r}) does not apply"
        )
    tf_topics = sorted(t for t, m in topics.items() if m == TF_TYPE)
    if not tf_topics:
        present = ", ".join(f"{t} ({m})" for t, m in sorted(topics.items())) or "none"
        raise InputError(f"{path}: no /tf topic (tf2_msgs/TFMessage) in the bag; topics: {present}")
    temp_topic, field = _temperature_topic(path, topics, options, temperature)
    header = options.time_source == "header"
    tree = TfTree()
    temp_t: list[int] = []
    temp_v: list[float] = []
    wanted = [c for c in reader.connections if c.topic in (*tf_topics, temp_topic)]
    for connection, received, raw in reader.messages(connections=wanted):
        msg = reader.deserialize(raw, connection.msgtype)
        if temp_topic is not None and connection.topic == temp_topic:
            temp_t.append(_stamp(msg, received) if header else received)
            temp_v.append(_field(path, temp_topic, topics[temp_topic], msg, field))
        else:
            tree.add(msg, received, is_static_topic(connection.topic), header)
    if temp_topic is not None and not temp_t:
        raise InputError(f"{path}: topic {temp_topic!r} has no messages")
    ticks, position, quat = chained_pose(path, tree, options.pose_frame)
    parent, child = options.pose_frame
    source = f"frame {child!r} in {parent!r} chained through {', '.join(tf_topics)}"
    return LogStreams(
        format=kind,
        ticks_per_s=NS_PER_S,
        position=Stream(ticks, position, source),
        attitude=Stream(ticks, quat, source),
        temperature=_temperature_stream(temp_topic, topics, field, temp_t, temp_v),
    )


def _temperature_topic(
    path: Path, topics: Mapping[str, str], options: LogOptions, temperature: bool
) -> tuple[str | None, str]:
    """The readings' topic and field (None: the readings come from a separate file)."""
    if not temperature:
        return None, ""
    any_type = options.temperature_field is not None
    topic = _choose(
        path, topics, options.temperature_topic, TEMPERATURE_TYPES, "temperature", any_type
    )
    return topic, options.temperature_field or TEMPERATURE_TYPES[topics[topic]]


def _temperature_stream(
    topic: str | None, topics: Mapping[str, str], field: str, ticks: list[int], values: list[float]
) -> Stream:
    if topic is None:
        return no_stream()
    return Stream(
        np.asarray(ticks, dtype=np.int64),
        np.asarray(values, dtype=float),
        f"{topic} ({topics[topic]}), field {field!r}",
    )


def _stamp(msg: Any, received: int) -> int:
    """``header.stamp`` in nanoseconds, or the receive time for a message without a header."""
    header = getattr(msg, "header", None)
    if header is None:
        return received
    return int(header.stamp.sec) * NS_PER_S + int(header.stamp.nanosec)


def _choose(
    path: Path,
    topics: Mapping[str, str],
    name: str | None,
    types: Mapping[str, object],
    what: str,
    any_type: bool = False,
) -> str:
    """The topic named by the user, or the only one of a supported type (``types``).

    ``any_type``: a named topic may have any type (its field is named too).
    """
    present = ", ".join(f"{t} ({m})" for t, m in sorted(topics.items())) or "none"
    if name is not None:
        if name not in topics:
            raise InputError(f"{path}: no {what} topic {name!r} in the bag; topics: {present}")
        if not any_type and topics[name] not in types:
            raise InputError(
                f"{path}: {what} topic {name!r} has type {topics[name]}, "
                f"not one of {', '.join(_short(t) for t in types)}"
            )
        return name
    candidates = sorted(t for t, m in topics.items() if m in types)
    if len(candidates) == 1:
        return candidates[0]
    if not candidates:
        raise InputError(
            f"{path}: no {what} topic ({', '.join(_short(t) for t in types)}) in the bag; "
            f"topics: {present}"
        )
    listed = ", ".join(f"{t} ({topics[t]})" for t in candidates)
    raise InputError(f"{path}: several {what} topics, name one of them: {listed}")


def _short(msgtype: str) -> str:
    """``geometry_msgs/msg/PoseStamped`` -> ``geometry_msgs/PoseStamped``."""
    return msgtype.replace("/msg/", "/")


def _field(path: Path, topic: str, msgtype: str, msg: Any, field: str) -> float:
    """The number at dotted ``field`` of ``msg``."""
    value = msg
    for part in field.split("."):
        if not is_dataclass(value) or not hasattr(value, part):
            names = ", ".join(f.name for f in fields(value)) if is_dataclass(value) else "none"
            raise InputError(
                f"{path}: topic {topic!r} ({msgtype}) has no field {field!r} "
                f"(fields at {part!r}: {names})"
            )
        value = getattr(value, part)
    try:
        return float(value)
    except (TypeError, ValueError):
        raise InputError(
            f"{path}: field {field!r} of topic {topic!r} is not a number ({type(value).__name__})"
        ) from None
