"""A thermometer logged apart from the poses (issue 9, item 4): ``estimate --values``.

The poses are the known flight of ``test_io_logs`` in a ROS 1 bag written by ``rosbags``
(and a ULog file); the readings are a ``t,value`` CSV on the bag's clock (Unix seconds),
optionally on another clock put right with the clock offset. The oracle is the flight's
closed form at the readings' times.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from fieldsense.errors import InputError
from fieldsense.io.logs import LogOptions, read_log

sys.path.insert(0, str(Path(__file__).resolve().parent))
import logbuilders as lb
import test_io_logs as flight

POSE = "geometry_msgs/msg/PoseStamped"


def values_csv(path: Path, t_s: np.ndarray, values: np.ndarray, extra: str = "") -> Path:
    rows = [f"{float(t)!r},{float(v)!r}" for t, v in zip(t_s, values, strict=True)]
    path.write_text("t,value\n" + "\n".join(rows) + "\n" + extra, encoding="utf-8")
    return path


def test_thermometer_csv_joined_to_a_bag(tmp_path: Path) -> None:
    bag = flight.write_ros(tmp_path / "f.bag", 1, POSE, "std_msgs/msg/Float64")
    t_us = flight.READ_US
    t_s = (flight.BASE_NS + t_us * 1000) / 1e9  # Unix seconds, as a logger writes them
    csv = values_csv(tmp_path / "ir.csv", t_s, flight.VALUES, extra=",99.0\n")  # no time
    table, report = read_log(bag, values=csv)
    assert report.kept == flight.READ_US.size
    assert report.dropped_missing == 1
    assert f"  temperature: {csv} (values CSV), column 'value'" in report.lines()
    # Unix seconds in float64 resolve ~0.24 us; rounded to ns ticks: times within 1 us
    np.testing.assert_allclose(table.t, t_us / 1e6, rtol=0, atol=1e-6)
    want = flight.positions(t_us)
    np.testing.assert_allclose(table.position, want, rtol=0, atol=1e-6 * np.abs(flight.V).max())
    assert np.array_equal(table.value, flight.VALUES)


@pytest.mark.parametrize("offset", [0.5, -0.25])
def test_thermometer_on_its_own_clock(tmp_path: Path, offset: float) -> None:
    """A logger counting seconds from its own start: the offset puts it on the pose clock;
    readings pushed outside the poses are dropped and counted."""
    log = tmp_path / "f.ulg"
    log.write_bytes(lb.ulog_bytes(flight.ulog_topics()))
    t_own = flight.READ_US / 1e6  # the ULog clock starts at 0 us, so the same numbers
    csv = values_csv(tmp_path / "ir.csv", t_own, flight.VALUES)
    table, report = read_log(log, LogOptions(clock_offset_s=offset), values=csv)
    shifted = t_own + offset
    inside = (shifted >= 0) & (shifted <= flight.POSE_US[-1] / 1e6)
    assert report.dropped_no_pose == int((~inside).sum()) > 0
    np.testing.assert_allclose(table.t, shifted[inside], rtol=0, atol=flight.EXACT)
    assert np.array_equal(table.value, flight.VALUES[inside])


def test_values_file_refusals(tmp_path: Path) -> None:
    bag = flight.write_ros(tmp_path / "f.bag", 1, POSE, "std_msgs/msg/Float64")
    bad = tmp_path / "bad.csv"
    bad.write_text("time,temp\n1,2\n", encoding="utf-8")
    with pytest.raises(InputError, match=r"bad\.csv: missing required columns 't', 'value'"):
        read_log(bag, values=bad)
    bad.write_text("t,value\nx,2\n", encoding="utf-8")
    with pytest.raises(InputError, match=r"bad\.csv line 2: column 't' is not a number"):
        read_log(bag, values=bad)
    readings = tmp_path / "r.csv"
    readings.write_text("t,x,y,z,value\n0,1,1,1,20\n", encoding="utf-8")
    with pytest.raises(InputError, match=r"--values needs a flight log"):
        read_log(readings, values=bad)
