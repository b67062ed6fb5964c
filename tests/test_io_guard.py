"""The guard around third-party readers (issue 8, item 3): one line, bounded time, quaternions."""

from __future__ import annotations

import struct
import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fieldsense.errors import InputError
from fieldsense.io.guard import guarded, unit_quaternions
from fieldsense.io.logs import read_log
from fieldsense.io.logs.align import ned_frd_to_enu_flu

sys.path.insert(0, str(Path(__file__).resolve().parent))
import logbuilders as lb
import test_io_logs as logs


def test_any_library_exception_becomes_one_line_naming_the_file(tmp_path: Path) -> None:
    path = tmp_path / "f.bin"
    for exc in (ZeroDivisionError("float division"), AssertionError(), MemoryError()):
        with pytest.raises(InputError) as err, guarded(path, "DataFlash log", seconds=0):
            raise exc
        text = str(err.value)
        assert text.startswith(f"{path}: not a readable DataFlash log ({type(exc).__name__}")
        assert "\n" not in text
    with pytest.raises(InputError, match=r"^own words$"), guarded(path, "log", seconds=0):
        raise InputError("own words")  # the project's own errors pass unchanged
    with pytest.raises(KeyboardInterrupt), guarded(path, "log", seconds=0):
        raise KeyboardInterrupt  # not an Exception: the command line's to handle


def test_a_name_with_a_newline_read_from_the_file_stays_on_one_line(tmp_path: Path) -> None:
    """Found by the fuzzing campaign: a DataFlash message name holding a newline."""
    with pytest.raises(InputError) as err, guarded(tmp_path / "f.log", "log", seconds=0):
        raise InputError("f.log: no message 'XKF1' in the log; messages: ns\nF")
    assert str(err.value) == "f.log: no message 'XKF1' in the log; messages: ns\\nF"


def test_a_message_of_many_lines_is_cut_to_its_first(tmp_path: Path) -> None:
    with pytest.raises(InputError) as err, guarded(tmp_path / "f", "bag", seconds=0):
        raise ValueError("first line\n  second\n" + "x" * 500)
    assert str(err.value).endswith("(ValueError: first line)")


def test_watchdog_stops_a_reader_that_loops(tmp_path: Path) -> None:
    path = tmp_path / "f.ulg"
    with (  # noqa: PT012 - the loop is the reader
        pytest.raises(InputError, match=r"f\.ulg: reading this ULog file did not finish"),
        guarded(path, "ULog file", seconds=0.2),
    ):
        while True:
            pass


def test_unit_quaternions_survive_overflow_and_underflow() -> None:
    """Oracle: the exact unit quaternion of each row, by hand (1/sqrt 2 and 1/2 entries)."""
    q = np.array(
        [
            [1e215, 0.0, 0.0, 1e215],  # its square overflows: norm() is inf
            [1e-200, 1e-200, 1e-200, 1e-200],  # its square underflows: norm() is 0
            [0.0, 0.0, 0.0, 0.0],  # no rotation
            [np.nan, 0.0, 0.0, 1.0],
            [np.inf, 0.0, 0.0, 0.0],
            [0.0, 2.0, 0.0, 0.0],
        ]
    )
    good, unit = unit_quaternions(q)
    assert good.tolist() == [True, True, False, False, False, True]
    h = np.sqrt(0.5)
    np.testing.assert_allclose(unit[good], [[h, 0, 0, h], [0.5] * 4, [0, 1, 0, 0]], atol=1e-15)
    assert np.isnan(unit[~good]).all()


def _bag_with_quaternions(path: Path, scale: np.ndarray) -> Path:
    store = lb.typestore(1)
    kind = "geometry_msgs/msg/PoseStamped"
    q = logs.wxyz(logs.enu_rotation(logs.POSE_US)) * scale[:, None]
    p = logs.positions(logs.POSE_US)
    ns = logs.BASE_NS + logs.POSE_US * 1000
    poses = [(int(t), lb.ros_pose(store, kind, int(t), p[k], q[k])) for k, t in enumerate(ns)]
    rns = logs.BASE_NS + logs.READ_US * 1000
    temps: list[tuple[int, Any]] = [
        (int(t), lb.ros_temperature(store, "sensor_msgs/msg/Temperature", int(t), float(v)))
        for t, v in zip(rns, logs.VALUES, strict=True)
    ]
    topics = {"/mocap": (kind, poses), "/ir": ("sensor_msgs/msg/Temperature", temps)}
    return lb.write_bag(path, 1, topics)


def test_bag_quaternions_of_1e215_are_read_and_zero_ones_rejected(tmp_path: Path) -> None:
    """Every pose quaternion scaled by 1e215 gives the known flight (a rotation does not
    depend on the scale); a zero quaternion is a rejected sample, not a scipy error."""
    scale = np.full(logs.POSE_US.size, 1e215)
    table, _ = read_log(_bag_with_quaternions(tmp_path / "big.bag", scale))
    logs.check_flight(table)
    scale[5] = 0.0
    table, report = read_log(_bag_with_quaternions(tmp_path / "zero.bag", scale))
    assert report.rejected_samples == 1
    assert report.attitude_samples == logs.POSE_US.size - 1


def _ulog_definition_loop() -> bytes:
    """A ULog whose definitions end in a message of unknown type 0 declaring 60,000 bytes
    with only 100 left: pyulog's definition loop seeks back further than it read."""
    data = lb.ulog_bytes(logs.ulog_topics())
    first_a = _first_message(data, ord("A"))
    return data[:first_a] + struct.pack("<HB", 60000, 0) + bytes(100)


def _first_message(data: bytes, kind: int) -> int:
    at = 16
    while data[at + 2] != kind:
        at += 3 + struct.unpack_from("<H", data, at)[0]
    return at


def test_ulog_definition_loop_is_refused_at_once(tmp_path: Path) -> None:
    path = tmp_path / "loop.ulg"
    path.write_bytes(_ulog_definition_loop())
    with pytest.raises(InputError, match=r"loop\.ulg: corrupt ULog file \(definition message at"):
        read_log(path)


def test_the_ulog_loop_input_does_hang_pyulog(tmp_path: Path) -> None:
    """The oracle for the test above: pyulog, given the file's bytes as the reader gives
    them (a ``BytesIO``), does not return (3 s)."""
    path = tmp_path / "loop.ulg"
    path.write_bytes(_ulog_definition_loop())
    code = f"import io; from pyulog import ULog; ULog(io.BytesIO(open({str(path)!r}, 'rb').read()))"
    with pytest.raises(subprocess.TimeoutExpired):
        subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=3)


def test_ulog_attitudes_are_made_unit_without_overflow() -> None:
    """Oracle: the same conversion of the same rotation given as a unit quaternion; before,
    the norm of a 1e215 row overflowed (a RuntimeWarning) and the row was lost."""
    h = np.sqrt(0.5)
    q = np.array([[1e215, 0.0, 0.0, 1e215], [0.0, 0.0, 0.0, 0.0], [np.inf, 0.0, 0.0, 0.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = ned_frd_to_enu_flu(q)
    np.testing.assert_allclose(out[0], ned_frd_to_enu_flu(np.array([[h, 0.0, 0.0, h]]))[0])
    assert np.isnan(out[1:]).all()


def test_dataflash_samples_with_a_damaged_time_are_rejected_not_placed() -> None:
    """Oracle: the times by hand. NaN, infinite, negative or beyond 2**62 us times (a
    damaged record) are flagged -1 and their samples made NaN (rejected and counted
    downstream), instead of cast to int64's minimum or wrapped by the unit's factor."""
    from fieldsense.io.logs.align import MAX_TIME_US, checked_ticks
    from fieldsense.io.logs.dataflash import _ticks, _timed

    rec = {"TimeUS": np.array([1.0, np.nan, np.inf, -3.0, 1e30, 7.0])}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ticks, values = _timed(Path("x.bin"), "POS", rec, np.arange(6, dtype=np.float64))
    assert ticks.tolist() == [1, -1, -1, -1, -1, 7]
    assert np.isnan(values[1:5]).all()
    assert values[[0, 5]].tolist() == [0.0, 5.0]
    ms: dict[str, Any] = {"TimeMS": np.array([MAX_TIME_US // 1000 + 1, 10], dtype=np.uint64)}
    assert _ticks(Path("x.bin"), "ATT", ms).tolist() == [-1, 10_000]
    # ULog's timestamps are uint64: 2**64 - 1 must not wrap to -1 us (or to any time)
    stamps = np.array([2**64 - 1, 2**63, 5], dtype=np.uint64)
    assert checked_ticks(stamps).tolist() == [-1, -1, 5]
