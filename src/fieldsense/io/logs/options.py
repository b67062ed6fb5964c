"""Options of the flight-log readers: which topics and fields, clocks, valid values, frames.

Every option has a default that suits the paper's testbed; ``None`` for a topic or a field
means "the format's default" (listed in :class:`LogOptions`), so one set of options serves
every format.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fieldsense.errors import InputError

PHIDGETS_1045_RANGE_C = (-70.0, 380.0)
"""Object-temperature range of the Phidgets 1045 infrared thermometer, degC (the paper's
sensor; product page of the 1045_1, "Object Temperature Min -70 °C / Max 380 °C")."""

TIME_SOURCES = ("header", "receive")


@dataclass(frozen=True)
class LogOptions:
    """How to turn a flight log into readings.

    Parameters
    ----------
    pose_topic
        Where positions come from. ROS bags: a topic of type ``geometry_msgs/PoseStamped``,
        ``PoseWithCovarianceStamped``, ``TransformStamped`` or ``nav_msgs/Odometry`` (default:
        the only such topic). PX4 ULog: a topic with fields ``x, y, z`` in metres, north-east-
        down (default ``vehicle_local_position``). ArduPilot DataFlash: a message with
        ``Lat, Lng, Alt`` (default ``POS``), or a local north-east-down one with ``PN, PE, PD``
        (``XKF1``) or ``PX, PY, PZ`` (``VISP``).
    attitude_topic
        Where attitudes come from. ROS: the pose topic itself (an attitude topic is refused).
        ULog: a topic with a quaternion ``q[0..3]`` (w, x, y, z) rotating the front-right-down
        body into north-east-down (default ``vehicle_attitude``). DataFlash: a message with
        ``Roll, Pitch, Yaw`` in degrees (default ``ATT``).
    temperature_topic
        Where readings come from. ROS: a ``sensor_msgs/Temperature``, ``std_msgs/Float32`` or
        ``std_msgs/Float64`` topic (default: the only such topic), or any topic when
        ``temperature_field`` is given. ULog: default ``sensor_temperature`` (PX4 has no
        standard topic for an external thermometer; name the one your payload publishes).
        DataFlash: default ``TEMP``, ArduPilot's temperature-sensor message.
    temperature_field
        The field holding the reading in degC. ROS: a dotted attribute path (default
        ``temperature`` or ``data`` by type). ULog: default ``temperature``. DataFlash:
        default ``Temp``.
    temperature_instance
        Which instance of the temperature stream: the ULog multi-instance id, or the value
        of the DataFlash ``Instance``/``I`` column when the message has one. Default 0.
    clock_offset_s
        Seconds added to the temperature stream's times to put them on the pose clock
        (positive when the thermometer's stamps run early). Default 0.
    min_c, max_c
        Valid readings lie in ``[min_c, max_c]`` degC; others (and NaN) are dropped and
        counted. Default: the Phidgets 1045's object range, -70 to 380 degC.
    max_pose_gap_s
        A reading between two pose samples (or two attitude samples) more than this many
        seconds apart has no pose: it is dropped and counted. Default 0.5 s (five samples
        of PX4's 10 Hz local position; 50 samples of a 100 Hz motion-capture stream).
    time_source
        ROS only: ``'header'`` stamps messages by their ``header.stamp`` (messages without a
        header, such as ``Float64``, by the bag's receive time), ``'receive'`` by the bag's
        receive time for every message. Default ``'header'``.
    geodetic_origin
        ``(latitude deg, longitude deg, altitude m)`` of the local frame's origin for
        geodetic positions (DataFlash ``POS``); default: the first position fix. The
        altitude is in the log's datum (ArduPilot ``POS.Alt``: above mean sea level).
    local_origin
        ``(x, y, z)`` in metres of the area's origin in the log's local east-north-up frame;
        subtracted from every position. Default ``(0, 0, 0)``: the log's frame is the area's.
    strict
        Refuse a log with a cut-off tail or a damaged stretch instead of reading its whole
        records and counting what was left out. Default False.
    pose_frame
        ROS ``/tf`` poses: ``(parent, child)`` frame ids; the pose is the child's frame in the
        parent's, chained through ``/tf`` and ``/tf_static``. Default None (a pose topic).
    """

    pose_topic: str | None = None
    attitude_topic: str | None = None
    temperature_topic: str | None = None
    temperature_field: str | None = None
    temperature_instance: int = 0
    clock_offset_s: float = 0.0
    min_c: float = PHIDGETS_1045_RANGE_C[0]
    max_c: float = PHIDGETS_1045_RANGE_C[1]
    max_pose_gap_s: float = 0.5
    time_source: str = "header"
    geodetic_origin: tuple[float, float, float] | None = None
    local_origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    strict: bool = False
    pose_frame: tuple[str, str] | None = None

    def __post_init__(self) -> None:
        if not math.isfinite(self.clock_offset_s):
            raise InputError(f"log option clock_offset_s must be finite, got {self.clock_offset_s}")
        if not (
            math.isfinite(self.min_c) and math.isfinite(self.max_c) and self.min_c < self.max_c
        ):
            raise InputError(
                f"log options min_c < max_c must be finite degC, got {self.min_c}, {self.max_c}"
            )
        if not self.max_pose_gap_s > 0:
            raise InputError(f"log option max_pose_gap_s must be > 0 s, got {self.max_pose_gap_s}")
        if self.time_source not in TIME_SOURCES:
            raise InputError(
                f"log option time_source must be 'header' or 'receive', got {self.time_source!r}"
            )
        if self.temperature_instance < 0:
            raise InputError(
                f"log option temperature_instance must be >= 0, got {self.temperature_instance}"
            )
        _check_triple("local_origin", self.local_origin)
        if self.pose_frame is not None and (
            len(self.pose_frame) != 2 or not all(self.pose_frame) or len(set(self.pose_frame)) < 2
        ):
            raise InputError(
                f"log option pose_frame must be two different frame ids PARENT:CHILD, "
                f"got {self.pose_frame!r}"
            )
        if self.geodetic_origin is not None:
            _check_triple("geodetic_origin", self.geodetic_origin)
            lat, lon, _ = self.geodetic_origin
            if abs(lat) > 90 or abs(lon) > 180:
                raise InputError(
                    f"log option geodetic_origin needs |latitude| <= 90 and |longitude| <= 180 "
                    f"degrees, got {lat}, {lon}"
                )


def _check_triple(name: str, value: tuple[float, float, float]) -> None:
    if len(value) != 3 or not all(math.isfinite(v) for v in value):
        raise InputError(f"log option {name} must be three finite numbers, got {value!r}")
