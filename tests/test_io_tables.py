"""Waypoint and static-node CSV tables, atomic writes and the facing-quaternion round trip."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fieldsense.errors import InputError, OutputError
from fieldsense.geometry.area import Area
from fieldsense.geometry.poses import NADIR, Poses, facing_from_attitude, quaternion_to_matrix
from fieldsense.io.tables import (
    atomic_path,
    atomic_write_text,
    facing_to_quaternion,
    read_nodes,
    read_waypoints,
    write_nodes,
    write_waypoints,
)


def write(path: Path, *lines: str) -> Path:
    path.write_text("".join(line + "\n" for line in lines), encoding="utf-8")
    return path


def test_waypoints_round_trip_exactly(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.0, 1.0, 30))
    xyz = np.column_stack([rng.uniform(0, 4, (30, 2)), np.full(30, 1.8)])
    path = tmp_path / "plan.csv"
    write_waypoints(path, t, xyz)
    assert path.read_text().splitlines()[0] == "t,x,y,z"
    t2, xyz2 = read_waypoints(path)
    np.testing.assert_array_equal(t2, t)  # repr text: the same floats, not just close ones
    np.testing.assert_array_equal(xyz2, xyz)


@pytest.mark.parametrize(
    ("lines", "message"),
    [
        (["t,x,y", "0,1,1"], ": missing required column 'z'"),
        (["t,x,y,z", "0,1,1,1.8", "1,1,,1.8"], " line 3: column 'y' is empty or NaN"),
        (["t,x,y,z", "0,1,1,1.8", "1,1,one,1.8"], " line 3: column 'y' is not a number ('one')"),
        (
            ["t,x,y,z", "1,1,1,1.8", "0,1,1,1.8"],
            " line 3: time 0.0 s is earlier than 1.0 s on line 2; times must not decrease",
        ),
        (["t,x,y,z", "0,1,1,-1"], " line 2: column 'z' is -1.0 m, below the ground"),
        ([], ": the file is empty"),
    ],
)
def test_waypoint_refusals(tmp_path: Path, lines: list[str], message: str) -> None:
    path = write(tmp_path / "plan.csv", *lines)
    with pytest.raises(InputError) as info:
        read_waypoints(path)
    assert str(info.value).startswith(str(path) + message), str(info.value)


def test_nodes_round_trip_nadir_with_gains(tmp_path: Path) -> None:
    poses = Poses.nadir([[0.5, 0.5], [2.0, 3.25], [3.9, 0.1]], 1.8)
    gains = [2.19, 1.54, 0.25]  # nats; any numbers do: they are written, not interpreted
    path = tmp_path / "nodes.csv"
    write_nodes(path, ["s0", "s1", "s2"], poses, gains)
    lines = path.read_text().splitlines()
    assert lines[0] == "node,x,y,z,mi_gain"
    assert lines[2] == "s1,2.0,3.25,1.8,1.54"
    ids, back = read_nodes(path, Area())
    assert ids == ["s0", "s1", "s2"]
    np.testing.assert_array_equal(back.position, poses.position)
    np.testing.assert_array_equal(back.facing, np.tile(NADIR, (3, 1)))


def test_nodes_round_trip_tilted(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    facing = np.tile(NADIR, (6, 1)) + rng.normal(0.0, 0.2, (6, 3))
    poses = Poses(np.column_stack([rng.uniform(0, 4, (6, 2)), np.ones(6)]), facing)
    path = tmp_path / "nodes.csv"
    write_nodes(path, [f"n{i}" for i in range(6)], poses)
    assert path.read_text().splitlines()[0] == "node,x,y,z,qw,qx,qy,qz"
    _, back = read_nodes(path)
    np.testing.assert_allclose(back.facing, poses.facing, atol=1e-12)


@pytest.mark.parametrize(
    ("lines", "message"),
    [
        (["node,x,y", "a,1,1"], ": missing required column 'z'"),
        (
            ["node,x,y,z", "a,1,1,1.8", "b,5,1,1.8"],
            " line 3: node 'b' at (x, y) = (5.0, 1.0) m lies outside the area",
        ),
        (["node,x,y,z", "a,1,1,1.8", "a,2,1,1.8"], " line 3: node id 'a' appears twice"),
        (["node,x,y,z", ",1,1,1.8"], " line 2: column 'node' is empty"),
        (["node,x,y,z", "a,1,nan,1.8"], " line 2: column 'y' is empty or NaN"),
        (["node,x,y,z,roll,yaw", "a,1,1,1.8,0,0"], ": attitude columns roll, yaw without pitch"),
        (["node,x,y,z,qw,qx,qy,qz", "a,1,1,1.8,1,0,,0"], " line 2: column 'qy' is empty or NaN"),
    ],
)
def test_node_refusals(tmp_path: Path, lines: list[str], message: str) -> None:
    path = write(tmp_path / "nodes.csv", *lines)
    with pytest.raises(InputError) as info:
        read_nodes(path, Area())  # 4 m x 4 m
    assert str(info.value).startswith(str(path) + message), str(info.value)


def test_write_nodes_refuses_duplicate_ids(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="distinct"):
        write_nodes(tmp_path / "nodes.csv", ["a", "a"], Poses.nadir([[1, 1], [2, 2]], 1.8))
    assert not (tmp_path / "nodes.csv").exists()


def test_facing_to_quaternion_turns_down_onto_facing() -> None:
    rng = np.random.default_rng(2)
    facing = rng.normal(size=(200, 3))
    # the poles and near-poles, where the rotation axis is ill-defined
    facing = np.vstack([facing, NADIR, -NADIR, [1e-12, 0, 1], [0, -1e-12, -1], [1, 0, 0]])
    facing /= np.linalg.norm(facing, axis=1, keepdims=True)
    q = facing_to_quaternion(facing)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15)
    back = facing_from_attitude(quaternion_to_matrix(q))
    np.testing.assert_allclose(back, facing, atol=1e-15)


def test_atomic_path_keeps_the_old_file_on_failure(tmp_path: Path) -> None:
    target = write(tmp_path / "out.csv", "old")

    def failing_write() -> None:
        with atomic_path(target) as tmp:
            tmp.write_text("half a fi")
            raise RuntimeError("disk full")  # stands for any failure in the middle of a write

    with pytest.raises(RuntimeError, match="disk full"):
        failing_write()
    assert target.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["out.csv"]  # no temporary file left


def test_unwritable_target_is_refused(tmp_path: Path) -> None:
    with pytest.raises(OutputError, match=r"nodir/plan\.csv: cannot be written"):
        write_waypoints(tmp_path / "nodir" / "plan.csv", [0.0], [[1.0, 1.0, 1.8]])


def test_io_modules_do_not_import_xarray() -> None:
    code = (
        "import sys, fieldsense.io.readings, fieldsense.io.rasters, fieldsense.io.tables; "
        "sys.exit('xarray' in sys.modules)"
    )
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


def test_atomic_write_text_replaces_the_file(tmp_path: Path) -> None:
    target = write(tmp_path / "config.toml", "old")
    atomic_write_text(target, "[area]\nsize = [4.0, 4.0]\n")
    assert target.read_text() == "[area]\nsize = [4.0, 4.0]\n"
    assert [p.name for p in tmp_path.iterdir()] == ["config.toml"]
