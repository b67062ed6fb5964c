"""The command line on field files (issue 9, items 1, 5, 7, 8, 9): flight logs as they come.

Each test runs ``fieldsense`` end to end on a log written by the format's own writer (a
ROS 1 bag by ``rosbags``, DataFlash by ``tests/logbuilders.py``): the below-ground refusal,
the damaged-log report and ``--strict-log``, ``--values`` and ``--origin`` together, the
progress callbacks and bars, and ``python -m fieldsense``.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from fieldsense.cli.main import main

sys.path.insert(0, str(Path(__file__).resolve().parent))
import logbuilders as lb
import test_io_logs as flight

SRC = Path(__file__).resolve().parents[1] / "src"
CONFIG = """\
[area]
size = [3.0, 3.0]
resolution = 0.25
flight_region = [[0.5, 0.5], [2.5, 2.5]]

[platform]
start = [1.5, 1.5]
budget_s = 4.0
decision_period_s = 1.0

[static]
count = 3
candidate_spacing = 0.5
"""
POSE = "geometry_msgs/msg/PoseStamped"


@pytest.fixture
def config(tmp_path: Path) -> Path:
    path = tmp_path / "c.toml"
    path.write_text(CONFIG, encoding="utf-8")
    return path


def run(capsys: pytest.CaptureFixture[str], *argv: object) -> tuple[int, str, str]:
    status = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return status, out, err


def test_python_m_fieldsense() -> None:
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    done = subprocess.run(
        [sys.executable, "-m", "fieldsense", "estimate", "--help"],
        capture_output=True, text=True, env=env, check=False, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "--strict-log" in done.stdout
    assert "--pose-frame" in done.stdout


def test_below_ground_names_the_reading(
    capsys: pytest.CaptureFixture[str], config: Path, tmp_path: Path
) -> None:
    """The flight is 1.75 m up at t = 0 rising 0.0625 m/s; a local origin 5 m up puts the
    first reading (t = 0.5/31 s) at 1.75 + 0.0625 * 0.5/31 - 5 = -3.249 m."""
    bag = flight.write_ros(tmp_path / "f.bag", 1, POSE, "std_msgs/msg/Float64")
    out = tmp_path / "e.nc"
    status, _, err = run(
        capsys, "estimate", config, "--readings", bag, "--out", out, "--local-origin", 0, 0, 5
    )
    assert status == 2
    assert not out.exists()
    assert err.count("\n") == 1
    assert "reading 0 (t = 0.016 s) has the sensor at z = -3.249 m, not above the ground" in err
    assert "62 of 62 mobile readings are not" in err
    assert "--local-origin X Y Z" in err


def test_damaged_log_is_read_and_reported(
    capsys: pytest.CaptureFixture[str], config: Path, tmp_path: Path
) -> None:
    log = tmp_path / "f.bin"
    log.write_bytes(lb.dataflash_bytes(flight.dataflash_messages())[:-5])
    out = tmp_path / "e.nc"
    args = ("estimate", config, "--readings", log, "--out", out, "--pose-topic", "XKF1")
    status, printed, _ = run(capsys, *args)
    assert status == 0
    assert "  left out of the file: 26 bytes, 1 record (--strict-log refuses such a file)" in (
        printed.splitlines()
    )
    assert out.exists()
    out.unlink()
    status, _, err = run(capsys, *args, "--strict-log")
    assert status == 2
    assert "f.bin: truncated DataFlash log (the last record is cut off: 26 bytes at byte" in err
    assert not out.exists()


def test_values_and_origin(
    capsys: pytest.CaptureFixture[str], config: Path, tmp_path: Path
) -> None:
    """Poses from a bag, readings from a thermometer CSV, and a CRS in the NetCDF."""
    bag = flight.write_ros(tmp_path / "f.bag", 1, POSE, "std_msgs/msg/Float64")
    t_s = (flight.BASE_NS + flight.READ_US * 1000) / 1e9
    csv = tmp_path / "ir.csv"
    rows = "".join(f"{float(t)!r},{float(v)!r}\n" for t, v in zip(t_s, flight.VALUES, strict=True))
    csv.write_text("t,value\n" + rows, encoding="utf-8")
    out = tmp_path / "e.nc"
    status, printed, err = run(
        capsys, "estimate", config, "--readings", bag, "--values", csv, "--out", out,
        "--origin", "46.5,6.5,400",
    )  # fmt: skip
    assert status == 0, err
    assert f"  temperature: {csv} (values CSV), column 'value'" in printed.splitlines()
    with xr.open_dataset(out) as ds:
        assert ds.attrs["Conventions"] == "CF-1.8"
        assert ds["mean"].attrs["grid_mapping"] == "crs"
        assert ds["crs"].attrs["longitude_of_central_meridian"] == 6.5
        assert int(ds.attrs["readings_used"]) == flight.VALUES.size


def test_progress_callbacks_count_to_the_end() -> None:
    """Each long computation reports ``(done, total)`` rising to ``(total, total)``."""
    import tomllib

    from fieldsense.config import from_mapping
    from fieldsense.planning.mission import plan_mission

    cfg = from_mapping(tomllib.loads(CONFIG))
    calls: list[tuple[int, int]] = []
    plan_mission(cfg, "mi", progress=lambda d, t: calls.append((d, t)))
    # 3 nodes, then budget 4 s / 1 s decisions: 7 steps
    assert calls == [(k, 7) for k in range(1, 8)]
    calls.clear()
    plan_mission(cfg, "grid", progress=lambda d, t: calls.append((d, t)))
    assert calls[:3] == [(1, 7), (2, 7), (3, 7)]  # the grid planner makes no decisions


def test_chunked_conditioning_reports_readings(monkeypatch: pytest.MonkeyPatch) -> None:
    import tomllib

    from fieldsense.config import from_mapping
    from fieldsense.geometry.poses import Poses
    from fieldsense.gp import fusion
    from fieldsense.gp.prior import prior_from_config

    cfg = from_mapping(tomllib.loads(CONFIG))
    rng = np.random.default_rng(5)
    poses = Poses.nadir(rng.uniform(0.5, 2.5, (25, 2)), 1.5)
    obs = fusion.observations(poses, rng.normal(30.0, 1.0, 25), cfg, "test")
    monkeypatch.setattr(fusion, "CHUNK", 10)
    calls: list[tuple[int, int]] = []
    fusion.condition_in_chunks(prior_from_config(cfg), obs, lambda d, t: calls.append((d, t)))
    assert calls == [(10, 25), (20, 25), (25, 25)]


def test_progress_bar_only_on_a_terminal(
    capsys: pytest.CaptureFixture[str],
    config: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    out = tmp_path / "n.csv"
    status, _, err = run(capsys, "place", config, "--out", out)
    assert status == 0
    assert "place: nodes" not in err  # standard error is not a terminal here
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    status, _, err = run(capsys, "place", config, "--out", out)
    assert status == 0
    assert "place: nodes" in err
    assert "3/3" in err
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    status, _, err = run(capsys, "place", config, "--out", out, "--quiet")
    assert "place: nodes" not in err
