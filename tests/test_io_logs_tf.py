"""Poses from ``/tf`` and ``/tf_static`` (issue 9, item 3), in bags written by ``rosbags``.

The tree: ``map -> odom`` (static: 10 m east, 5 m south, turned 90 degrees about the
vertical), ``odom -> base_link`` (moving: the known flight of ``test_io_logs``),
``base_link -> ir_sensor`` (static: 0.1 m forward, 0.05 m down, pitched 0.1 rad), and a
``base_link -> camera`` branch. The oracle is the definition of a chain of rigid transforms,
``x_map = R_mo (R_ob (R_bi x + d_bi) + p_ob) + d_mo``, with the rotations built by scipy
from their axis angles. Readings are stamped at pose times, so no interpolation enters.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fieldsense.errors import InputError
from fieldsense.io.logs import LogOptions, read_log

sys.path.insert(0, str(Path(__file__).resolve().parent))
import logbuilders as lb
import test_io_logs as flight

D_MO = np.array([10.0, -5.0, 0.0])
R_MO = Rotation.from_euler("z", np.pi / 2)
D_BI = np.array([0.1, 0.0, -0.05])
R_BI = Rotation.from_euler("y", 0.1)
READ_AT = flight.POSE_US[::2]  # readings at every other pose time
EXACT = 1e-12


def transform(store: Any, t_ns: int, parent: str, child: str, d: Any, r: Rotation) -> Any:
    types = store.types
    q = r.as_quat()  # x, y, z, w
    header = lb.ros_header(store, t_ns)
    header.frame_id = parent
    return types["geometry_msgs/msg/TransformStamped"](
        header=header,
        child_frame_id=child,
        transform=types["geometry_msgs/msg/Transform"](
            translation=types["geometry_msgs/msg/Vector3"](x=d[0], y=d[1], z=d[2]),
            rotation=types["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        ),
    )


def tf_bag(path: Path, ros: int, leading_slash: bool = False) -> Path:
    store = lb.typestore(ros)
    if ros == 1:  # Noetic's store lacks tf2_msgs: its definition (tf2_msgs/TFMessage.msg)
        from rosbags.typesys import get_types_from_msg

        text = "geometry_msgs/TransformStamped[] transforms"
        store.register(get_types_from_msg(text, "tf2_msgs/msg/TFMessage"))
    tfm = store.types["tf2_msgs/msg/TFMessage"]
    s = "/" if leading_slash else ""
    t0 = flight.BASE_NS
    static = tfm(transforms=[
        transform(store, t0, f"{s}map", f"{s}odom", D_MO, R_MO),
        transform(store, t0, f"{s}base_link", f"{s}ir_sensor", D_BI, R_BI),
        transform(store, t0, f"{s}base_link", f"{s}camera", np.zeros(3), Rotation.identity()),
    ])  # fmt: skip
    p = flight.positions(flight.POSE_US)
    rot = flight.enu_rotation(flight.POSE_US)
    moving = [
        (int(t0 + u * 1000), tfm(transforms=[
            transform(store, int(t0 + u * 1000), f"{s}odom", f"{s}base_link", p[k], rot[k])
        ]))
        for k, u in enumerate(flight.POSE_US)
    ]  # fmt: skip
    temps = [
        (int(t0 + u * 1000), lb.ros_temperature(store, "sensor_msgs/msg/Temperature",
                                                int(t0 + u * 1000), 25.0 + k))
        for k, u in enumerate(READ_AT)
    ]  # fmt: skip
    return lb.write_bag(path, ros, {
        "/tf_static": ("tf2_msgs/msg/TFMessage", [(t0, static)]),
        "/tf": ("tf2_msgs/msg/TFMessage", moving),
        "/ir": ("sensor_msgs/msg/Temperature", temps),
    })  # fmt: skip


def expected(us: Any) -> tuple[Any, Any]:
    """Position and facing of ir_sensor in map at ``us`` by the chain's definition."""
    r_ob = flight.enu_rotation(us)
    p_ob = flight.positions(us)
    position = R_MO.apply(r_ob.apply(D_BI) + p_ob) + D_MO
    facing = (R_MO * r_ob * R_BI).apply([0.0, 0.0, -1.0])
    return position, facing


@pytest.mark.parametrize(("ros", "name", "slash"), [(1, "f.bag", True), (2, "f", False)])
def test_tf_chain_gives_the_sensor_pose(tmp_path: Path, ros: int, name: str, slash: bool) -> None:
    path = tf_bag(tmp_path / name, ros, leading_slash=slash)
    table, report = read_log(path, LogOptions(pose_frame=("map", "ir_sensor")))
    assert report.kept == READ_AT.size
    position, facing = expected(READ_AT)
    np.testing.assert_allclose(table.t, READ_AT / 1e6, rtol=0, atol=EXACT)
    np.testing.assert_allclose(table.position, position, rtol=0, atol=1e-9)  # m
    np.testing.assert_allclose(table.facing, facing, rtol=0, atol=1e-9)
    assert "frame 'ir_sensor' in 'map' chained through /tf, /tf_static" in report.lines()[1]


def test_tf_chain_through_a_common_ancestor(tmp_path: Path) -> None:
    """camera -> ir_sensor goes up to base_link and down again: a fixed transform of
    ``R_BI``, ``D_BI`` (the camera frame is base_link's), still on the moving edge's clock."""
    path = tf_bag(tmp_path / "f.bag", 1)
    with pytest.raises(InputError, match=r"only static transforms"):
        read_log(path, LogOptions(pose_frame=("camera", "ir_sensor")))
    table, _ = read_log(path, LogOptions(pose_frame=("ir_sensor", "odom"), max_pose_gap_s=1))
    r_ob = flight.enu_rotation(READ_AT)
    # odom in ir_sensor: the inverse of T_ob T_bi
    inverse = (r_ob * R_BI).inv()
    want = -inverse.apply(r_ob.apply(D_BI) + flight.positions(READ_AT))
    np.testing.assert_allclose(table.position, want, rtol=0, atol=1e-9)


def test_tf_refusals(tmp_path: Path) -> None:
    path = tf_bag(tmp_path / "f.bag", 1)
    with pytest.raises(InputError, match=r"no frame 'lidar' in /tf or /tf_static; frames: base_"):
        read_log(path, LogOptions(pose_frame=("map", "lidar")))
    with pytest.raises(InputError, match=r"--pose-frame takes the poses from /tf"):
        read_log(path, LogOptions(pose_frame=("map", "ir_sensor"), pose_topic="/tf"))
    plain = flight.write_ros(tmp_path / "p.bag", 1, "geometry_msgs/msg/PoseStamped",
                             "std_msgs/msg/Float64")  # fmt: skip
    with pytest.raises(InputError, match=r"no /tf topic \(tf2_msgs/TFMessage\) in the bag"):
        read_log(plain, LogOptions(pose_frame=("map", "drone")))
    with pytest.raises(InputError, match=r"pose_frame must be two different frame ids"):
        LogOptions(pose_frame=("map", "map"))
