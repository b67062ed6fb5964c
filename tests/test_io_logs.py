"""Flight logs into the readings table (DESIGN section 9, issue 4 item 5).

The logs are written by the formats' own tools: ROS 1 and ROS 2 bags by ``rosbags``' writers;
ULog and DataFlash by ``tests/logbuilders.py`` from the format specifications, checked here to
read back through ``pyulog`` and ``pymavlink`` first. The flight is known in closed form:

- poses at 64 Hz (1/64 s = 15625 us exactly) for 2 s, moving at constant velocity from
  ``P0`` with ``V``, so that every sample is a multiple of 1/1024 m: exact in float32 (ULog and
  DataFlash store float32) and float64; linear interpolation is then exact to float64 rounding;
- attitude turning at a constant rate ``OMEGA`` about the vertical, tilted by ``TILT``, which
  spherical interpolation reproduces exactly; the expected facing is the closed form;
- readings at the Phidgets 1045's 31 Hz, values 25 + 0.5 k degC (the paper's 25-65 degC).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from fieldsense.errors import InputError
from fieldsense.geometry.area import Area
from fieldsense.geometry.geodesy import GeodeticOrigin
from fieldsense.geometry.geodesy import geodetic_to_enu as _geodetic_to_enu
from fieldsense.geometry.poses import NADIR
from fieldsense.io.logs import LogOptions, log_format, read_log
from fieldsense.io.logs.align import coverage
from fieldsense.io.readings import ReadingsTable, write_readings

sys.path.insert(0, str(Path(__file__).resolve().parent))
import logbuilders as lb
from fieldsense._typing import Array

POSE_US = np.arange(129) * 15625  # 64 Hz for 2 s, integer microseconds
READ_US = np.round((np.arange(62) + 0.5) * 1e6 / 31).astype(np.int64)  # 31 Hz, inside 2 s
VALUES = 25.0 + 0.5 * np.arange(62)  # degC
P0 = np.array([1.0, 2.0, 1.75])  # m, east-north-up
V = np.array([0.25, -0.125, 0.0625])  # m/s: P0 + V k/64 is a multiple of 1/1024 m
OMEGA = 0.5  # rad/s about the vertical
TILT = 0.2  # rad of roll
BASE_NS = 1_700_000_000 * 10**9  # a Unix time in ns: bags carry absolute stamps
EXACT = 1e-12  # float64 rounding of an interpolation between exact samples
F32 = 1e-6  # attitudes stored as float32 quaternions or angles: ~6e-8 relative


def positions(us: NDArray[np.int64]) -> Array:
    return P0 + V * (us[:, None] / 1e6)


def enu_rotation(us: NDArray[np.int64]) -> Rotation:
    """Body FLU in world ENU: ``Rz(OMEGA t) Rx(TILT)``, a constant world-axis rate."""
    t = us / 1e6
    return Rotation.from_euler("z", OMEGA * t[:, None]) * Rotation.from_euler("x", TILT)


def enu_facing(us: NDArray[np.int64]) -> Array:
    """Closed form of ``Rz(a) Rx(TILT) (0, 0, -1)``: ``(-sin a sin T, cos a sin T, -cos T)``."""
    a = OMEGA * us / 1e6
    s, c = np.sin(TILT), np.cos(TILT)
    return np.column_stack([-np.sin(a) * s, np.cos(a) * s, np.full(a.size, -c)])


def wxyz(rotation: Rotation) -> Array:
    return np.asarray(rotation.as_quat())[:, [3, 0, 1, 2]]


def check_flight(table: ReadingsTable, atol_facing: float = EXACT) -> None:
    """The known flight came back: times, positions, facings and values."""
    assert np.array_equal(table.t, READ_US / 1e6)  # integer ticks / rate: exactly rounded
    np.testing.assert_allclose(table.position, positions(READ_US), rtol=0, atol=EXACT)
    np.testing.assert_allclose(table.facing, enu_facing(READ_US), rtol=0, atol=atol_facing)
    assert np.array_equal(table.value, lb.as_f32(VALUES))  # every value is float32-exact
    assert np.all(table.node == "")


# ---------------------------------------------------------------- ROS bags


def write_ros(path: Path, ros: int, pose: str, temp: str, **kw: Any) -> Path:
    store = lb.typestore(ros)
    q = wxyz(enu_rotation(POSE_US))
    p = positions(POSE_US)
    ns = BASE_NS + POSE_US * 1000
    poses = [(int(t), lb.ros_pose(store, pose, int(t), p[k], q[k])) for k, t in enumerate(ns)]
    rns = BASE_NS + READ_US * 1000
    temps = [
        (int(t), lb.ros_temperature(store, temp, int(t), float(v)))
        for t, v in zip(rns, VALUES, strict=True)
    ]
    topics = {"/mocap": (pose, poses), "/ir": (temp, temps), **kw.pop("extra", {})}
    return lb.write_bag(path, ros, topics, **kw)


@pytest.mark.parametrize(
    ("ros", "pose", "temp", "storage"),
    [
        (1, "geometry_msgs/msg/PoseStamped", "sensor_msgs/msg/Temperature", "sqlite3"),
        (1, "geometry_msgs/msg/PoseWithCovarianceStamped", "std_msgs/msg/Float32", "sqlite3"),
        (2, "nav_msgs/msg/Odometry", "std_msgs/msg/Float64", "sqlite3"),
        (2, "geometry_msgs/msg/TransformStamped", "sensor_msgs/msg/Temperature", "mcap"),
    ],
)
def test_ros_bag_gives_the_known_flight(
    tmp_path: Path, ros: int, pose: str, temp: str, storage: str
) -> None:
    path = write_ros(tmp_path / ("f.bag" if ros == 1 else "f"), ros, pose, temp, storage=storage)
    table, report = read_log(path)
    check_flight(table)
    assert report.format == f"rosbag{ros}"
    assert (report.read, report.kept, report.pose_samples) == (62, 62, 129)
    assert report.time_origin_s == BASE_NS / 1e9  # t = 0 at the first pose stamp


def test_ros2_storage_file_alone(tmp_path: Path) -> None:
    folder = write_ros(tmp_path / "f", 2, "geometry_msgs/msg/PoseStamped", "std_msgs/msg/Float64")
    (storage,) = folder.glob("*.db3")
    check_flight(read_log(storage)[0])


def test_ros_header_or_receive_time(tmp_path: Path) -> None:
    """Temperature stamped at the reading, received 5 ms later, or 45 ms for every other one
    (longer than the 32 ms between readings): the bag holds them out of stamp order."""
    store = lb.typestore(2)
    late = 5_000_000 + 40_000_000 * (np.arange(READ_US.size) % 2)  # ns
    kind = "sensor_msgs/msg/Temperature"
    stamps = BASE_NS + READ_US * 1000
    temps = [
        (int(s + d), lb.ros_temperature(store, kind, int(s), float(v)))
        for s, d, v in zip(stamps, late, VALUES, strict=True)
    ]
    path = write_ros(
        tmp_path / "f",
        2,
        "geometry_msgs/msg/PoseStamped",
        "std_msgs/msg/Float64",
        extra={"/ir": (kind, temps)},
    )
    check_flight(read_log(path)[0])  # header stamps by default, back in time order
    table, report = read_log(path, LogOptions(time_source="receive"))
    received = READ_US * 1000 + late
    order = np.argsort(received, kind="stable")
    order = order[received[order] <= POSE_US[-1] * 1000]  # the last one comes after the poses
    assert report.dropped_no_pose == 1
    assert np.array_equal(table.t, received[order] / 1e9)
    assert np.array_equal(table.value, lb.as_f32(VALUES[order]))


def test_ros_topics_chosen_or_refused(tmp_path: Path) -> None:
    store = lb.typestore(1)
    odom = [(int(BASE_NS), lb.ros_pose(store, "nav_msgs/msg/Odometry", BASE_NS, P0, [1, 0, 0, 0]))]
    path = write_ros(
        tmp_path / "f.bag",
        1,
        "geometry_msgs/msg/PoseStamped",
        "sensor_msgs/msg/Temperature",
        extra={"/odom": ("nav_msgs/msg/Odometry", odom)},
    )
    with pytest.raises(InputError, match=r"several pose topics.*/mocap.*/odom") as err:
        read_log(path)
    assert "\n" not in str(err.value)
    check_flight(read_log(path, LogOptions(pose_topic="/mocap"))[0])
    with pytest.raises(InputError, match=r"no pose topic '/vicon'.*topics: /ir .*/mocap .*/odom"):
        read_log(path, LogOptions(pose_topic="/vicon"))
    with pytest.raises(InputError, match=r"pose topic '/ir' has type sensor_msgs/msg/Temperature"):
        read_log(path, LogOptions(pose_topic="/ir"))
    with pytest.raises(
        InputError, match=r"no field 'temp' .*fields at 'temp': header, temperature"
    ):
        read_log(path, LogOptions(pose_topic="/mocap", temperature_field="temp"))
    with pytest.raises(InputError, match=r"attitude from the pose topic"):
        read_log(path, LogOptions(pose_topic="/mocap", attitude_topic="/imu"))


def test_ros_named_field_of_any_topic(tmp_path: Path) -> None:
    """With a field path, any topic serves: here the pose's height, read as a 'temperature'
    at each pose stamp."""
    path = write_ros(
        tmp_path / "f.bag", 1, "geometry_msgs/msg/PoseStamped", "sensor_msgs/msg/Temperature"
    )
    options = LogOptions(temperature_topic="/mocap", temperature_field="pose.position.z")
    table, report = read_log(path, options)
    assert np.array_equal(table.value, positions(POSE_US)[:, 2])
    assert np.array_equal(table.t, POSE_US / 1e6)
    assert "field 'pose.position.z'" in report.sources[2]
    with pytest.raises(InputError, match=r"no field 'pose.place' .*at 'place': position, orient"):
        read_log(path, LogOptions(temperature_topic="/mocap", temperature_field="pose.place"))


def test_ros_bag_without_a_temperature_topic(tmp_path: Path) -> None:
    store = lb.typestore(1)
    poses = [
        (
            int(BASE_NS),
            lb.ros_pose(store, "geometry_msgs/msg/PoseStamped", BASE_NS, P0, [1, 0, 0, 0]),
        )
    ]
    path = lb.write_bag(tmp_path / "f.bag", 1, {"/mocap": ("geometry_msgs/msg/PoseStamped", poses)})
    with pytest.raises(InputError, match=r"no temperature topic .*topics: /mocap"):
        read_log(path)


def test_ros_zero_header_stamps(tmp_path: Path) -> None:
    """A driver that leaves ``header.stamp`` at zero: refused, pointing at receive times."""
    store, kind = lb.typestore(2), "sensor_msgs/msg/Temperature"
    rns = BASE_NS + READ_US * 1000
    temps = [
        (int(t), lb.ros_temperature(store, kind, 0, float(v)))
        for t, v in zip(rns, VALUES, strict=True)
    ]
    path = write_ros(
        tmp_path / "f", 2, "geometry_msgs/msg/PoseStamped", kind, extra={"/ir": (kind, temps)}
    )
    with pytest.raises(InputError, match=r"'/ir' has only zero header stamps; use .*'receive'"):
        read_log(path)
    check_flight(read_log(path, LogOptions(time_source="receive"))[0])


@pytest.mark.parametrize("cut", [0.5, 0.98])
def test_truncated_bags_refused(tmp_path: Path, cut: float) -> None:
    """With the strict option; without it the whole records are read
    (tests/test_io_logs_bags_cut.py)."""
    path = write_ros(tmp_path / "f.bag", 1, "geometry_msgs/msg/PoseStamped", "std_msgs/msg/Float64")
    data = path.read_bytes()
    path.write_bytes(data[: int(cut * len(data))])
    with pytest.raises(InputError, match=r"f\.bag: ROS bag without a readable index") as err:
        read_log(path, LogOptions(strict=True))
    assert "\n" not in str(err.value)


def test_corrupt_db3_refused(tmp_path: Path) -> None:
    folder = write_ros(tmp_path / "f", 2, "geometry_msgs/msg/PoseStamped", "std_msgs/msg/Float64")
    (storage,) = folder.glob("*.db3")
    storage.write_bytes(b"\x00" * 4096)
    with pytest.raises(InputError, match=r"not a readable ROS bag"):
        read_log(folder)


# ---------------------------------------------------------------- PX4 ULog


def ned_facing(yaw: Array, pitch: Array, roll: Array) -> Array:
    """ENU facing of an FRD body at NED angles, by hand (one of roll or pitch zero).

    The body's down axis in NED is ``Rz(yaw) Ry(pitch) Rx(roll) (0, 0, 1)``; with roll 0 it is
    ``(sin p cos y, sin p sin y, cos p)``, with pitch 0 ``(sin r sin y, -sin r cos y, cos r)``;
    north-east-down ``(n, e, d)`` is east-north-up ``(e, n, -d)``.
    """
    assert np.all((pitch == 0) | (roll == 0))
    n = np.sin(pitch) * np.cos(yaw) + np.sin(roll) * np.sin(yaw)
    e = np.sin(pitch) * np.sin(yaw) - np.sin(roll) * np.cos(yaw)
    d = np.cos(pitch) * np.cos(roll)
    return np.column_stack([e, n, -d])


def ned_quaternions(yaw: Array, pitch: Array, roll: Array) -> Array:
    """``w, x, y, z`` of ``Rz(yaw) Ry(pitch) Rx(roll)`` (FRD body in NED), by scipy."""
    return wxyz(Rotation.from_euler("ZYX", np.column_stack([yaw, pitch, roll])))


def flight_angles(us: NDArray[np.int64]) -> tuple[Array, Array, Array]:
    """The flight's attitude in NED angles: ENU ``Rz(a) Rx(TILT)`` is NED yaw ``pi/2 - a``, roll
    ``TILT`` (a rotation about the vertical keeps its rate; a heading turns the other way)."""
    a = OMEGA * us / 1e6
    return np.asarray(np.pi / 2 - a, dtype=np.float64), np.zeros(a.size), np.full(a.size, TILT)


def ulog_topics(
    pose_us: NDArray[np.int64] = POSE_US,
    angles: tuple[Array, Array, Array] | None = None,
    valid: NDArray[np.bool_] | None = None,
) -> dict[str, lb.Topic]:
    """The flight as PX4 logs it: NED positions, FRD-in-NED quaternions, a thermometer topic."""
    enu = positions(pose_us)
    ned = np.column_stack([enu[:, 1], enu[:, 0], -enu[:, 2]])  # exact: a swap and a sign
    q = ned_quaternions(*(angles or flight_angles(pose_us)))
    ok = np.ones(pose_us.size, bool) if valid is None else valid
    position_fields = [
        ("uint64_t", "timestamp"),
        ("float", "x"),
        ("float", "y"),
        ("float", "z"),
        ("bool", "xy_valid"),
        ("bool", "z_valid"),
    ]
    return {
        "vehicle_local_position": lb.Topic(
            position_fields,
            [(int(t), *p, bool(v), True) for t, p, v in zip(pose_us, ned, ok, strict=True)],
        ),
        "vehicle_attitude": lb.Topic(
            [("uint64_t", "timestamp"), ("float[4]", "q")],
            [(int(t), *qq) for t, qq in zip(pose_us, q, strict=True)],
        ),
        "sensor_temperature": lb.Topic(
            [("uint64_t", "timestamp"), ("float", "temperature")],
            [(int(t), float(v)) for t, v in zip(READ_US, VALUES, strict=True)],
        ),
    }


def test_ulog_builder_reads_back_through_pyulog(tmp_path: Path) -> None:
    from pyulog import ULog

    path = tmp_path / "f.ulg"
    path.write_bytes(lb.ulog_bytes(ulog_topics(), start_us=123))
    ulog = ULog(str(path))
    assert not ulog.file_corruption
    assert ulog.start_timestamp == 123
    att = ulog.get_dataset("vehicle_attitude").data
    assert np.array_equal(att["timestamp"], POSE_US)
    q = ned_quaternions(*flight_angles(POSE_US))
    assert np.array_equal(np.column_stack([att[f"q[{k}]"] for k in range(4)]), lb.as_f32(q))
    pos = ulog.get_dataset("vehicle_local_position").data
    assert np.array_equal(pos["x"], positions(POSE_US)[:, 1])  # north, float32-exact
    assert np.array_equal(ulog.get_dataset("sensor_temperature").data["temperature"], VALUES)


def test_ulog_gives_the_known_flight(tmp_path: Path) -> None:
    path = tmp_path / "f.ulg"
    path.write_bytes(lb.ulog_bytes(ulog_topics()))
    table, report = read_log(path)
    check_flight(table, atol_facing=F32)
    assert (report.format, report.read, report.kept, report.time_origin_s) == ("ulog", 62, 62, 0.0)


@pytest.mark.parametrize(
    ("fmt", "yaw_deg", "pitch_deg", "roll_deg", "facing"),
    [
        ("ulog", 0.0, 0.0, 0.0, NADIR),  # level looks straight down
        ("ulog", 90.0, 10.0, 0.0, (np.sin(np.radians(10)), 0.0, -np.cos(np.radians(10)))),
        ("ulog", 0.0, 0.0, 20.0, (-np.sin(np.radians(20)), 0.0, -np.cos(np.radians(20)))),
        ("ulog", 90.0, 0.0, 20.0, (0.0, np.sin(np.radians(20)), -np.cos(np.radians(20)))),
        ("dataflash", 0.0, 0.0, 0.0, NADIR),
        ("dataflash", 90.0, 10.0, 0.0, (np.sin(np.radians(10)), 0.0, -np.cos(np.radians(10)))),
        ("dataflash", 0.0, 0.0, 20.0, (-np.sin(np.radians(20)), 0.0, -np.cos(np.radians(20)))),
        ("dataflash", 90.0, 0.0, 20.0, (0.0, np.sin(np.radians(20)), -np.cos(np.radians(20)))),
    ],
)
def test_autopilot_frames(
    tmp_path: Path, fmt: str, yaw_deg: float, pitch_deg: float, roll_deg: float, facing: Any
) -> None:
    """Heading east, nose up: the belly (the sensor) looks ahead, east. Rolled right (positive
    roll) heading north, it looks left, west; heading east, north. Oracle: the hand formula of
    :func:`ned_facing` and the picture."""
    n = POSE_US.size
    yaw, pitch, roll = (np.full(n, np.radians(a)) for a in (yaw_deg, pitch_deg, roll_deg))
    angles = (yaw, pitch, roll)
    path = tmp_path / ("f.ulg" if fmt == "ulog" else "f.bin")
    if fmt == "ulog":
        path.write_bytes(lb.ulog_bytes(ulog_topics(angles=angles)))
    else:
        path.write_bytes(lb.dataflash_bytes(dataflash_messages(angles=angles)))
    table, _ = read_log(path)
    expected = np.tile(facing, (len(table), 1))
    np.testing.assert_allclose(
        expected, ned_facing(*(a[:1] for a in angles)).repeat(len(table), 0), atol=EXACT
    )
    np.testing.assert_allclose(table.facing, expected, rtol=0, atol=F32)


def test_ulog_positions_are_ned(tmp_path: Path) -> None:
    """x = 1 north, y = 2 east, z = -1.5 (up 1.5 m) in PX4 is (2, 1, 1.5) east-north-up."""
    topics = ulog_topics()
    rows = [(int(t), 1.0, 2.0, -1.5, True, True) for t in POSE_US]
    topics["vehicle_local_position"] = lb.Topic(topics["vehicle_local_position"].fields, rows)
    path = tmp_path / "f.ulg"
    path.write_bytes(lb.ulog_bytes(topics))
    table, _ = read_log(path)
    assert np.array_equal(table.position, np.tile([2.0, 1.0, 1.5], (62, 1)))


def test_ulog_invalid_positions_make_a_gap(tmp_path: Path) -> None:
    """Samples 40..99 flagged xy_valid = 0: a 61/64 s hole, wider than max_pose_gap_s 0.5 s."""
    valid = (np.arange(POSE_US.size) < 40) | (np.arange(POSE_US.size) > 99)
    path = tmp_path / "f.ulg"
    path.write_bytes(lb.ulog_bytes(ulog_topics(valid=valid)))
    table, report = read_log(path)
    hole = (POSE_US[39] < READ_US) & (POSE_US[100] > READ_US)
    assert report.rejected_samples == 60
    assert report.dropped_pose_gap == int(hole.sum()) > 0
    assert np.array_equal(table.t, READ_US[~hole] / 1e6)


def test_ulog_topics_and_fields(tmp_path: Path) -> None:
    path = tmp_path / "f.ulg"
    path.write_bytes(lb.ulog_bytes(ulog_topics()))
    with pytest.raises(InputError, match=r"no topic 'ir_temp' in the log; topics: sensor_temp"):
        read_log(path, LogOptions(temperature_topic="ir_temp"))
    with pytest.raises(InputError, match=r"'sensor_temperature' has no field 'obj'; fields: tim"):
        read_log(path, LogOptions(temperature_field="obj"))
    with pytest.raises(InputError, match=r"no topic 'sensor_temperature' instance 1"):
        read_log(path, LogOptions(temperature_instance=1))
    table, _ = read_log(
        path, LogOptions(temperature_topic="vehicle_local_position", temperature_field="z")
    )
    assert np.array_equal(table.value, -positions(POSE_US)[:, 2])  # any field serves: z_ned


def ulog_boundaries(data: bytes) -> list[int]:
    """Where the messages of a ULog file start (after the 16-byte header)."""
    starts, at = [], 16
    while at < len(data):
        starts.append(at)
        at += 3 + int.from_bytes(data[at : at + 2], "little")
    return starts


def test_bad_ulogs_refused(tmp_path: Path) -> None:
    """With the strict option a cut-off or damaged file is refused, saying where; without it
    the whole messages are read (tests/test_io_logs_damage.py)."""
    data = lb.ulog_bytes(ulog_topics())
    path = tmp_path / "f.ulg"
    path.write_bytes(data[:-3])  # the last data message cut
    strict = LogOptions(strict=True)
    with pytest.raises(InputError, match=r"f\.ulg: truncated ULog file \(the last message is cut"):
        read_log(path, strict)
    assert read_log(path)[1].dropped_records == 1
    middle = ulog_boundaries(data)[len(ulog_boundaries(data)) // 2]
    path.write_bytes(data[:middle] + b"\xff" * 64 + data[middle:])  # a 65535-byte "message"
    with pytest.raises(InputError, match=r"corrupt ULog file \(\d+ of \d+ bytes .* at byte \d+"):
        read_log(path, strict)
    path.write_bytes(data[:middle] + b"\x10\x00\x00" + bytes(16) + data[middle:])  # type 0
    with pytest.raises(InputError, match=r"f\.ulg: corrupt ULog file") as err:
        read_log(path, strict)
    assert "\n" not in str(err.value)
    path.write_bytes(b"ULog" + data[7:])  # a broken magic: read by name, refused by pyulog
    with pytest.raises(InputError, match=r"not a readable ULog file \(Invalid file format"):
        read_log(path)


# ---------------------------------------------------------------- ArduPilot DataFlash

LAT0, LNG0 = 465_000_000, 65_000_000  # 46.5 N, 6.5 E in 1e-7 degrees (POS stores int32)
XKF1 = ("QBffffff", "TimeUS,C,Roll,Pitch,Yaw,PN,PE,PD")  # a reduced XKF1: core, angles, NED
ATT = ("Qffffff", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw")  # degrees
POS = ("QLLfff", "TimeUS,Lat,Lng,Alt,RelHomeAlt,RelOriginAlt")
TEMP = ("QBf", "TimeUS,Instance,Temp")  # AP_TemperatureSensor's TEMP message


def dataflash_messages(
    angles: tuple[Array, Array, Array] | None = None, pos_rows: list[tuple[Any, ...]] | None = None
) -> dict[str, tuple[str, str, list[tuple[Any, ...]]]]:
    """The flight as ArduPilot logs it. XKF1 core 1 and TEMP instance 1 carry other numbers
    (10 m off, 100 degC more), which the readers must ignore by default."""
    enu = positions(POSE_US)
    ned = np.column_stack([enu[:, 1], enu[:, 0], -enu[:, 2]])
    yaw, pitch, roll = (np.degrees(a) for a in (angles or flight_angles(POSE_US)))
    t = [int(u) for u in POSE_US]
    xkf1 = [
        (u, c, r, p, y, *(x + 10 * c))
        for c in (0, 1)
        for u, r, p, y, x in zip(t, roll, pitch, yaw, ned, strict=True)
    ]
    att = [(u, 0.0, r, 0.0, p, 0.0, y) for u, r, p, y in zip(t, roll, pitch, yaw, strict=True)]
    pos = pos_rows or [(u, LAT0, LNG0, 400.0, 1.75, 1.75) for u in t]
    temp = [
        (int(u), i, float(v) + 100 * i)
        for i in (0, 1)
        for u, v in zip(READ_US, VALUES, strict=True)
    ]
    return {"XKF1": (*XKF1, xkf1), "ATT": (*ATT, att), "POS": (*POS, pos), "TEMP": (*TEMP, temp)}


def test_dataflash_builder_and_decoder_agree_with_pymavlink(tmp_path: Path) -> None:
    """pymavlink's own message objects are the oracle for the file and for our numpy decoding
    (which uses pymavlink's index); ``ATTC`` stores centidegrees (``c``) to test multipliers."""
    from pymavlink.DFReader import DFReader_binary

    from fieldsense.io.logs.dataflash import read_records

    messages = dataflash_messages()
    messages["ATTC"] = (
        "Qccc",
        "TimeUS,Roll,Pitch,Yaw",
        [(int(u), -1750, 250, 9000) for u in POSE_US],
    )
    path = tmp_path / "f.bin"
    path.write_bytes(lb.dataflash_bytes(messages))
    ours, damage = read_records(path, list(messages))
    assert not damage
    reader = DFReader_binary(str(path))
    for name, (_, columns, rows) in messages.items():
        theirs = []
        while (m := reader.recv_match(type=name)) is not None:
            theirs.append([getattr(m, c) for c in columns.split(",")])
        reader.rewind()
        assert len(theirs) == len(rows)
        for k, column in enumerate(columns.split(",")):
            assert np.array_equal(ours[name][column], [row[k] for row in theirs]), (name, column)
    assert np.array_equal(ours["ATTC"]["Roll"], np.full(POSE_US.size, -17.5))  # -1750 hundredths
    assert ours["POS"]["Lat"][0] == pytest.approx(46.5, abs=1e-12)  # 465000000 x 1e-7 deg
    reader.close()


def test_dataflash_gives_the_known_flight(tmp_path: Path) -> None:
    path = tmp_path / "f.bin"
    path.write_bytes(lb.dataflash_bytes(dataflash_messages()))
    table, report = read_log(path, LogOptions(pose_topic="XKF1"))
    check_flight(table, atol_facing=F32)
    assert (report.format, report.read, report.kept) == ("dataflash", 62, 62)  # instance 0 only
    table1, _ = read_log(path, LogOptions(pose_topic="XKF1", temperature_instance=1))
    assert np.array_equal(table1.value, lb.as_f32(VALUES + 100))


def test_dataflash_text_log(tmp_path: Path) -> None:
    """The same flight as a text log (values float32-rounded, as the binary log has them)."""
    messages = dataflash_messages()
    text = {
        n: (
            f,
            c,
            [tuple(float(np.float32(v)) if isinstance(v, float) else v for v in r) for r in rows],
        )
        for n, (f, c, rows) in messages.items()
    }
    path = tmp_path / "f.log"
    path.write_text(lb.dataflash_text(text), encoding="ascii")
    table, _ = read_log(path, LogOptions(pose_topic="XKF1"))
    check_flight(table, atol_facing=F32)


def geodetic_to_enu(lat: Array, lon: Array, h: Array, origin: tuple[float, float, float]) -> Array:
    """The conversion the DataFlash reader uses, with the origin as a tuple."""
    return _geodetic_to_enu(lat, lon, h, GeodeticOrigin(*origin))


def test_geodetic_to_enu_closed_forms() -> None:
    """Oracles: a pure change of longitude moves a point on its parallel, a circle of radius
    r = (N + h) cos(lat) (N = a at the equator): east r sin(dlon), and r (cos(dlon) - 1)
    toward the axis, split as north -sin(lat) and up cos(lat). A pure change of height is up.
    A small change of latitude is the meridian arc (M + h) dlat, M = a (1 - e2) /
    (1 - e2 sin^2)^1.5 (to 1e-6 m over 11 m: the next term is a 1e-8 relative change of M)."""
    a, e2 = 6378137.0, 0.00669437999014  # WGS84 semi-major axis (m), eccentricity squared
    for lat, h in ((0.0, 0.0), (46.5, 400.0)):
        s = np.sin(np.radians(lat))
        r = (a / np.sqrt(1 - e2 * s * s) + h) * np.cos(np.radians(lat))
        dlon = np.array([1e-5, 1e-3, 1.0])  # degrees
        enu = geodetic_to_enu(np.full(3, lat), 6.5 + dlon, np.full(3, h), (lat, 6.5, h))
        d = r * (np.cos(np.radians(dlon)) - 1)
        expected = np.column_stack(
            [r * np.sin(np.radians(dlon)), -s * d, np.cos(np.radians(lat)) * d]
        )
        np.testing.assert_allclose(enu, expected, rtol=0, atol=1e-8)
    up = geodetic_to_enu(np.array([46.5]), np.array([6.5]), np.array([410.0]), (46.5, 6.5, 400.0))
    np.testing.assert_allclose(up, [[0.0, 0.0, 10.0]], rtol=0, atol=1e-8)
    s = np.sin(np.radians(46.5))
    m = a * (1 - e2) / (1 - e2 * s * s) ** 1.5
    north = geodetic_to_enu(
        np.array([46.5001]), np.array([6.5]), np.array([400.0]), (46.5, 6.5, 400.0)
    )
    assert north[0, 1] == pytest.approx((m + 400.0) * np.radians(1e-4), abs=1e-6)
    assert abs(north[0, 0]) < 1e-9


def test_dataflash_geodetic_positions(tmp_path: Path) -> None:
    """POS moving north by 1e-7 degree per sample, after three rows without a fix (0, 0):
    those are rejected, the first fix is the origin; with a given origin 1e-5 degree south,
    every north coordinate grows by that arc ((M + h) x 1e-5 degree, about 1.11 m; the 1.75 m
    between the heights changes it by 3e-7 m)."""
    a, e2 = 6378137.0, 0.00669437999014
    s = np.sin(np.radians(46.5))
    m = a * (1 - e2) / (1 - e2 * s * s) ** 1.5  # meridian radius of curvature at 46.5 N, m
    rows = [(int(u), 0, 0, 0.0, 0.0, 0.0) for u in POSE_US[:3]]
    rows += [(int(u), LAT0 + k, LNG0, 401.75, 1.75, 1.75) for k, u in enumerate(POSE_US[3:])]
    path = tmp_path / "f.bin"
    path.write_bytes(lb.dataflash_bytes(dataflash_messages(pos_rows=rows)))
    table, report = read_log(path)
    assert report.rejected_samples == 3
    k = (READ_US - POSE_US[3]) / 15625  # samples since the first fix, fractional
    inside = k >= 0
    np.testing.assert_allclose(table.t, (READ_US[inside] - POSE_US[3]) / 1e6, rtol=0, atol=1e-15)
    arc = (m + 401.75) * np.radians(1e-7)  # m per sample, at the flight's height
    np.testing.assert_allclose(table.position[:, 1], arc * k[inside], rtol=0, atol=1e-6)
    np.testing.assert_allclose(table.position[:, [0, 2]], 0.0, atol=1e-6)
    shifted, _ = read_log(path, LogOptions(geodetic_origin=(46.49999, 6.5, 400.0)))
    shift = (m + 401.75) * np.radians(1e-5)
    np.testing.assert_allclose(shifted.position[:, 1] - table.position[:, 1], shift, atol=1e-6)
    np.testing.assert_allclose(shifted.position[:, 2], 1.75, atol=1e-6)  # 401.75 m over 400 m


def test_dataflash_messages_and_columns(tmp_path: Path) -> None:
    path = tmp_path / "f.bin"
    path.write_bytes(lb.dataflash_bytes(dataflash_messages()))
    with pytest.raises(
        InputError, match=r"no message 'IRT' in the log; messages: ATT, POS, TEMP, XKF1$"
    ):
        read_log(path, LogOptions(temperature_topic="IRT"))
    with pytest.raises(InputError, match=r"'TEMP' has no column 'Obj'; columns: TimeUS, Inst"):
        read_log(path, LogOptions(temperature_field="Obj"))
    with pytest.raises(InputError, match=r"'TEMP' has neither Lat, Lng, Alt nor PN"):
        read_log(path, LogOptions(pose_topic="TEMP"))


def test_bad_dataflash_logs_refused(tmp_path: Path) -> None:
    data = lb.dataflash_bytes(dataflash_messages())
    path = tmp_path / "f.bin"
    path.write_bytes(data[:-5])
    strict = LogOptions(strict=True)
    with pytest.raises(InputError, match=r"f\.bin: truncated DataFlash log \(the last record"):
        read_log(path, strict)
    middle = len(data) // 2
    path.write_bytes(data[:middle] + b"\x00" * 700 + data[middle:])
    with pytest.raises(InputError, match=r"corrupt DataFlash log \(716 of 20931 bytes in no"):
        read_log(path, strict)  # the 700 bytes and the 16-byte record they cut into
    path.write_bytes(b"not a flight log\n" * 10)
    with pytest.raises(InputError, match=r"f\.bin: not a DataFlash log"):
        read_log(path)
    path.write_bytes(b"")
    with pytest.raises(InputError, match=r"f\.bin: not a DataFlash log"):
        read_log(path)


# ---------------------------------------------------------------- alignment, drops, dispatch


def test_coverage_of_sample_times() -> None:
    """Samples at 0, 1 and 3 s with gaps allowed up to 1.5 s: the 1..3 s interval is a gap,
    but a reading at a sample's own time (1 s, 3 s) has that sample."""
    ts = np.array([0.0, 1.0, 3.0])
    t = np.array([-0.1, 0.0, 0.5, 1.0, 2.0, 3.0, 3.1])
    assert coverage(ts, t, 1.5).tolist() == [1, 0, 0, 0, 2, 0, 1]  # OUTSIDE 1, OK 0, GAP 2


@pytest.mark.parametrize("offset", [0.25, -0.1])
def test_clock_offset(tmp_path: Path, offset: float) -> None:
    """Readings move by the offset on the pose clock; those pushed past the poses drop."""
    path = tmp_path / "f.ulg"
    path.write_bytes(lb.ulog_bytes(ulog_topics()))
    table, report = read_log(path, LogOptions(clock_offset_s=offset))
    shifted = READ_US / 1e6 + offset
    inside = (shifted >= 0) & (shifted <= POSE_US[-1] / 1e6)
    assert report.dropped_no_pose == int((~inside).sum()) > 0
    np.testing.assert_allclose(table.t, shifted[inside], rtol=0, atol=EXACT)
    np.testing.assert_allclose(table.position, P0 + V * shifted[inside, None], rtol=0, atol=EXACT)
    assert np.array_equal(table.value, VALUES[inside])


def test_drops_are_counted(tmp_path: Path) -> None:
    """Poses only from 0.5 s to 1.75 s (samples 32..112), samples 60..79 missing (a 21/64 s
    hole, over a 0.25 s allowed gap), sample 50 logged twice; a NaN and two values beyond the
    Phidgets 1045's -70..380 degC (the limits themselves are valid); an area 1.25 m wide
    (x = 1 + 0.25 t leaves it after t = 1 s)."""
    keep = (
        (np.arange(129) >= 32)
        & (np.arange(129) <= 112)
        & ~((np.arange(129) >= 60) & (np.arange(129) < 80))
    )
    pose_us = np.sort(np.concatenate([POSE_US[keep], POSE_US[[50]]]))
    topics = ulog_topics(pose_us=pose_us)
    values = VALUES.copy()
    values[[3, 30, 31, 20, 21]] = [np.nan, -80.0, 400.0, -70.0, 380.0]  # 20, 21: kept, 0.67 s
    rows = [(int(t), float(v)) for t, v in zip(READ_US, values, strict=True)]
    topics["sensor_temperature"] = lb.Topic(topics["sensor_temperature"].fields, rows)
    path = tmp_path / "f.ulg"
    path.write_bytes(lb.ulog_bytes(topics))
    options = LogOptions(max_pose_gap_s=0.25)
    table, report = read_log(path, options, area=Area(size=(1.25, 4.0)))
    t = READ_US / 1e6
    bad = np.isin(np.arange(62), [3, 30, 31])
    outside = (t < 0.5) | (t > 1.75)
    hole = (t > 59 / 64) & (t < 80 / 64)
    far = t > 1.0
    assert report.rejected_samples == 2  # the repeated sample, once for position and attitude
    assert report.dropped_value == 3
    assert report.dropped_no_pose == int((~bad & outside).sum())
    assert report.dropped_pose_gap == int((~bad & ~outside & hole).sum())
    assert report.dropped_outside_area == int((~bad & ~outside & ~hole & far).sum())
    kept = ~bad & ~outside & ~hole & ~far
    assert report.kept == len(table) == int(kept.sum()) > 0
    drops = (report.dropped_value, report.dropped_no_pose, report.dropped_pose_gap)
    assert report.read == 62 == report.kept + sum(drops) + report.dropped_outside_area
    assert np.array_equal(table.t, (READ_US[kept] - POSE_US[32]) / 1e6)  # t = 0: first pose
    assert np.array_equal(table.value, lb.as_f32(values[kept]))
    assert {-70.0, 380.0} <= set(table.value)
    with pytest.raises(InputError, match=r"no readings left: 62 read, 0 missing, 3 outside"):
        read_log(path, options, area=Area(size=(0.5, 0.5)))


def test_readings_csv_through_read_log(tmp_path: Path) -> None:
    table = ReadingsTable.from_arrays([0.0, 1.0, 2.0], [[1, 1, 1.8]] * 3, [30.0, 500.0, -70.0])
    path = tmp_path / "r.csv"
    write_readings(path, table)
    back, report = read_log(path)
    assert back == table.take(np.array([0, 2]))  # 500 degC is beyond the 1045's 380 degC
    assert (report.format, report.read, report.kept, report.dropped_value) == ("csv", 3, 2, 1)
    with pytest.raises(InputError, match=r"r\.csv: .*log option clock_offset_s do not apply"):
        read_log(path, LogOptions(clock_offset_s=1.0))


def test_log_format_refusals(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"no such file or folder"):
        log_format(tmp_path / "missing.ulg")
    with pytest.raises(InputError, match=r"a folder but not a ROS 2 bag"):
        log_format(tmp_path)
    (tmp_path / "notes.txt").write_text("flight notes\n")
    with pytest.raises(InputError, match=r"notes\.txt: not a recognised flight log"):
        log_format(tmp_path / "notes.txt")
    bag = write_ros(tmp_path / "f.bag", 1, "geometry_msgs/msg/PoseStamped", "std_msgs/msg/Float64")
    renamed = bag.rename(tmp_path / "f.db3")
    with pytest.raises(InputError, match=r"rosbag1 storage file must be named \*\.bag"):
        read_log(renamed)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"min_c": 10.0, "max_c": 5.0}, "min_c < max_c"),
        ({"max_pose_gap_s": 0.0}, "max_pose_gap_s must be > 0"),
        ({"time_source": "bag"}, "time_source must be 'header' or 'receive'"),
        ({"geodetic_origin": (95.0, 0.0, 0.0)}, "latitude"),
        ({"local_origin": (0.0, float("nan"), 0.0)}, "local_origin must be three finite"),
        ({"temperature_instance": -1}, "temperature_instance must be >= 0"),
    ],
)
def test_bad_options_refused(kwargs: dict[str, Any], message: str) -> None:
    with pytest.raises(InputError, match=message):
        LogOptions(**kwargs)


def test_local_origin_is_subtracted(tmp_path: Path) -> None:
    """The area's origin at (0.5, 1.0, 0.25) in the log's frame: every position moves back."""
    path = tmp_path / "f.ulg"
    path.write_bytes(lb.ulog_bytes(ulog_topics()))
    table, _ = read_log(path, LogOptions(local_origin=(0.5, 1.0, 0.25)))
    np.testing.assert_allclose(table.position, positions(READ_US) - [0.5, 1.0, 0.25], atol=EXACT)
