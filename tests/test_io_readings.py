"""Readings CSV (DESIGN section 9): round trips, attitude conventions, drops and refusals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fieldsense.errors import InputError
from fieldsense.geometry.area import Area
from fieldsense.geometry.poses import NADIR
from fieldsense.io.readings import FACING_ATOL, ReadingsTable, read_readings, write_readings

HEADER = "t,x,y,z,value"


def write(path: Path, *lines: str) -> Path:
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def numbers(values: np.ndarray) -> str:
    return ",".join(repr(float(v)) for v in values)


def random_table(rng: np.random.Generator, n: int, tilted: bool) -> ReadingsTable:
    """Readings over a 4 m x 4 m area at 1.8 m (DESIGN section 9 defaults), some static."""
    t = np.cumsum(rng.uniform(0.0, 0.1, n))
    position = np.column_stack([rng.uniform(0, 4, (n, 2)), np.full(n, 1.8)])
    facing = np.tile(NADIR, (n, 1))
    if tilted:
        facing = facing + rng.normal(0.0, 0.1, (n, 3))  # tilts of a few degrees
    node = np.where(np.arange(n) % 5 == 0, "n1", "")
    return ReadingsTable(t, position, facing, rng.normal(30.0, 6.0, n), node)


def test_round_trip_without_attitude(tmp_path: Path) -> None:
    table = random_table(np.random.default_rng(0), 40, tilted=False)
    path = tmp_path / "readings.csv"
    write_readings(path, table)
    assert path.read_text().splitlines()[0] == "t,x,y,z,value,node"  # no attitude columns
    back, report = read_readings(path)
    assert back == table
    assert np.array_equal(back.t, table.t)  # repr text reads back to the same floats
    assert (report.read, report.kept, report.attitude) == (40, 40, "none")


def test_round_trip_with_attitude(tmp_path: Path) -> None:
    table = random_table(np.random.default_rng(1), 40, tilted=True)
    path = tmp_path / "readings.csv"
    write_readings(path, table)
    assert path.read_text().splitlines()[0] == "t,x,y,z,value,qw,qx,qy,qz,node"
    back, report = read_readings(path)
    assert back == table
    assert report.attitude == "quaternion"
    assert np.max(np.abs(back.facing - table.facing)) <= FACING_ATOL


def test_mobile_only_table_has_no_node_column(tmp_path: Path) -> None:
    table = ReadingsTable.from_arrays([0.0, 1.0], [[1, 1, 1.8], [2, 2, 1.8]], [30.0, 31.0])
    path = tmp_path / "readings.csv"
    write_readings(path, table)
    assert path.read_text().splitlines()[0] == HEADER
    assert read_readings(path)[0] == table


def test_euler_gives_the_facing_of_scipys_zyx_quaternion(tmp_path: Path) -> None:
    """Convention check: roll, pitch, yaw are R = Rz(yaw) Ry(pitch) Rx(roll), which is scipy's
    intrinsic 'ZYX' sequence given (yaw, pitch, roll); the facing is R @ (0, 0, -1)."""
    rng = np.random.default_rng(2)
    n = 25
    roll, pitch = rng.uniform(-0.5, 0.5, (2, n))
    yaw = rng.uniform(-np.pi, np.pi, n)
    rotation = Rotation.from_euler("ZYX", np.column_stack([yaw, pitch, roll]))
    q = rotation.as_quat(scalar_first=True)
    rows = [f"{i * 0.1!r},2.0,2.0,1.8,30.0" for i in range(n)]
    angles = np.column_stack([roll, pitch, yaw])
    euler = write(
        tmp_path / "euler.csv",
        HEADER + ",roll,pitch,yaw",
        *(r + "," + numbers(a) for r, a in zip(rows, angles, strict=True)),
    )
    quat = write(
        tmp_path / "quat.csv",
        HEADER + ",qw,qx,qy,qz",
        *(r + "," + numbers(qi) for r, qi in zip(rows, q, strict=True)),
    )
    from_euler, report = read_readings(euler)
    from_quat, _ = read_readings(quat)
    assert report.attitude == "euler"
    np.testing.assert_allclose(from_euler.facing, from_quat.facing, atol=1e-12)
    np.testing.assert_allclose(from_euler.facing, rotation.apply(NADIR), atol=1e-12)


@pytest.mark.parametrize(
    ("angles", "facing"),
    [
        # Worked by hand from R = Rz(yaw) Ry(pitch) Rx(roll) applied to the down axis (0, 0, -1)
        # in the body frame x forward, y left, z up.
        ("0,0,0", (0, 0, -1)),
        ("1.5707963267948966,0,0", (0, 1, 0)),  # roll +90 deg: belly to the left (+y)
        ("0,1.5707963267948966,0", (-1, 0, 0)),  # pitch +90 deg about y-left: belly to -x
        ("0,1.5707963267948966,1.5707963267948966", (0, -1, 0)),  # then yaw +90: -x -> -y
    ],
)
def test_euler_hand_cases(tmp_path: Path, angles: str, facing: tuple[int, int, int]) -> None:
    path = write(tmp_path / "r.csv", HEADER + ",roll,pitch,yaw", f"0,1,1,1.8,30,{angles}")
    np.testing.assert_allclose(read_readings(path)[0].facing[0], facing, atol=1e-15)


def test_nan_and_outside_rows_are_dropped_and_counted(tmp_path: Path) -> None:
    area = Area()  # 4 m x 4 m
    path = write(
        tmp_path / "readings.csv",
        HEADER + ",qw,qx,qy,qz",
        "0,1,1,1.8,30,1,0,0,0",  # kept
        "1,1,1,1.8,,1,0,0,0",  # empty value: missing
        "2,nan,1,1.8,30,1,0,0,0",  # NaN x: missing
        "3,1,1,1.8,30,1,0,,0",  # empty attitude cell: missing
        "4,-0.1,1,1.8,30,1,0,0,0",  # x < 0: outside
        "5,1,4.5,1.8,30,1,0,0,0",  # y > 4 m: outside
        "6,4.0001,1,1.8,30,1,0,0,0",  # just beyond x = 4 m: outside
        "7,-5,1,1.8,NaN,1,0,0,0",  # outside and missing: counted as missing only
        "8,4,0,1.8,30,1,0,0,0",  # on the corner (4, 0): inside
        ",1,1,1.8,30,1,0,0,0",  # no time: missing
        "10,2,2,1.8,30,1,0,0,0",  # kept
    )
    table, report = read_readings(path, area)
    assert (report.read, report.kept, report.dropped_missing, report.dropped_outside) == (
        11,
        3,
        5,
        3,
    )
    assert table.t.tolist() == [0.0, 8.0, 10.0]
    assert f"{path}: 11 rows read, 3 kept" in report.lines()
    _, report = read_readings(path)
    assert (report.kept, report.dropped_outside) == (6, 0)


def test_mobile_static_and_poses(tmp_path: Path) -> None:
    path = write(
        tmp_path / "r.csv",
        HEADER + ",node",
        "0,1,1,1.8,30,",
        "0,2,2,1.0,31,A",
        "1,1.5,1,1.8,32,",
        "0.5,3,3,1.0,33,B",
    )
    table, _ = read_readings(path)
    assert len(table) == 4
    assert table.mobile().value.tolist() == [30.0, 32.0]
    assert table.static().node.tolist() == ["A", "B"]
    poses = table.poses()
    np.testing.assert_array_equal(poses.position, table.position)
    np.testing.assert_array_equal(poses.facing, np.tile(NADIR, (4, 1)))
    with pytest.raises(ValueError, match="read-only"):
        table.value[0] = 0.0


def test_time_may_interleave_across_nodes(tmp_path: Path) -> None:
    path = write(
        tmp_path / "r.csv",
        HEADER + ",node",
        "5,1,1,1.8,30,",
        "0,2,2,1,31,A",
        "6,1,1,1.8,30,",
        "1,2,2,1,31,A",
        "nan,1,1,1.8,30,",
        "6,1,1,1.8,30,",
    )
    table, report = read_readings(path)
    assert (len(table), report.dropped_missing) == (5, 1)


REFUSALS = [
    # (file lines after writing, the message expected after "<path>")
    ((["t,x,y,z", "0,1,1,1.8"]), ": missing required column 'value' (header: t, x, y, z)"),
    (([HEADER + ",qw,qx,qy", "0,1,1,1.8,30,1,0,0"]), ": attitude columns qw, qx, qy without qz"),
    (([HEADER + ",pitch", "0,1,1,1.8,30,0"]), ": attitude column pitch without roll, yaw"),
    (
        ([HEADER + ",qw,qx,qy,qz,roll,pitch,yaw", "0,1,1,1.8,30,1,0,0,0,0,0,0"]),
        ": both qw,qx,qy,qz and roll,pitch,yaw are given",
    ),
    (([HEADER, "0,1,1,1.8,30", "1,abc,1,1.8,30"]), " line 3: column 'x' is not a number ('abc')"),
    (([HEADER, "0,1,1,1.8,inf"]), " line 2: column 'value' is not a finite number ('inf')"),
    (
        ([HEADER, "0,1,1,1.8,30", "", "1,1,1,-0.5,30"]),  # the blank line still counts
        " line 4: column 'z' is -0.5 m, below the ground",
    ),
    (
        ([HEADER + ",node", "0,1,1,1.8,30,", "2,1,1,1.8,30,", "1,1,1,1.0,30,A", "1.5,1,1,1.8,30,"]),
        " line 5: time 1.5 s is earlier than 2.0 s on line 3 (mobile node)",
    ),
    (
        ([HEADER + ",node", "0,1,1,1.8,30,", "2,1,1,1.0,30,A", "1,1,1,1.8,30,", "1,1,1,1.0,30,A"]),
        " line 5: time 1.0 s is earlier than 2.0 s on line 3 (node 'A')",
    ),
    (([]), ": the file is empty"),
    (([HEADER]), ": no data rows after the header"),
    (([HEADER, "0,1,1,1.8"]), " line 2: 4 cells, but the header has 5"),
    (([HEADER + ",x", "0,1,1,1.8,30,1"]), " line 1: column 'x' appears twice in the header"),
    (
        ([HEADER + ",qw,qx,qy,qz", "0,1,1,1.8,30,0,0,0,0"]),
        " line 2: quaternion qw, qx, qy, qz is zero",
    ),
    (
        ([HEADER + ",roll,pitch,yaw", "0,1,1,1.8,30,10,0,0"]),
        " line 2: roll 10.0 is beyond pi in magnitude",
    ),
    (([HEADER, "0,1,1,1.8,"]), ": no readings left: 1 rows read, 1 with a missing value"),
]


@pytest.mark.parametrize(("lines", "message"), REFUSALS)
def test_refusals_name_the_file_and_place(tmp_path: Path, lines: list[str], message: str) -> None:
    path = tmp_path / "readings.csv"
    path.write_text("".join(line + "\n" for line in lines), encoding="utf-8")
    with pytest.raises(InputError) as info:
        read_readings(path)
    text = str(info.value)
    assert text.startswith(str(path) + message), text
    assert "\n" not in text


def test_missing_file_is_refused(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"nothere\.csv: no such file"):
        read_readings(tmp_path / "nothere.csv")


def test_all_rows_outside_the_area_is_refused(tmp_path: Path) -> None:
    path = write(tmp_path / "r.csv", HEADER, "0,40,40,1.8,30")  # 40 m: outside 4 m x 4 m
    with pytest.raises(InputError, match="1 outside the area"):
        read_readings(path, Area())


def test_table_refuses_mismatched_shapes() -> None:
    with pytest.raises(ValueError, match=r"got t \(2,\), position \(2, 2\)"):
        ReadingsTable.from_arrays([0.0, 1.0], [[1, 1], [2, 2]], [30.0, 31.0])
