"""``fieldsense plan --from-log``: the rest of a flight from what a log says was flown."""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from fieldsense._typing import Array
from fieldsense.cli.main import main
from fieldsense.config import Config, from_mapping
from fieldsense.io.readings import ReadingsTable, write_readings
from fieldsense.io.tables import read_waypoints
from fieldsense.planning.mission import plan_mission

sys.path.insert(0, str(Path(__file__).resolve().parent))
import logbuilders as lb

TOML = """
[area]
size = [2.0, 2.0]
resolution = 0.1
flight_region = [[0.2, 0.2], [1.8, 1.8]]
[platform]
start = [1.0, 1.0]
budget_s = 6.0
[sensor]
rate_hz = 4.0
[static]
candidate_spacing = 0.25
"""
CUT_S = 3.0  # the logged flight stops here, half-way through the budget
F32 = 1e-6  # m: ULog stores positions as float32 (relative error 6e-8 over 2 m, then planned)


def _config(tmp_path: Path, extra: str = "", platform: str = "") -> tuple[Path, Config]:
    text = TOML.replace("[platform]\n", "[platform]\n" + platform) + extra
    path = tmp_path / "c.toml"
    path.write_text(text, encoding="utf-8")
    return path, from_mapping(tomllib.loads(text))


def _ulog(times: Array, enu: Array, values: Array) -> bytes:
    """A PX4 log of the flight: NED positions (a pose at t = 0 and at every reading), level
    attitude (FRD body in NED, q = 1: the sensor looks straight down), the thermometer."""
    pose_t = np.concatenate([[0.0], times])
    pose_enu = np.vstack([enu[:1], enu])
    us = np.round(pose_t * 1e6).astype(np.int64)
    ned = np.column_stack([pose_enu[:, 1], pose_enu[:, 0], -pose_enu[:, 2]])
    topics = {
        "vehicle_local_position": lb.Topic(
            [("uint64_t", "timestamp"), ("float", "x"), ("float", "y"), ("float", "z"),
             ("bool", "xy_valid"), ("bool", "z_valid")],
            [(int(t), *p, True, True) for t, p in zip(us, ned, strict=True)],
        ),
        "vehicle_attitude": lb.Topic(
            [("uint64_t", "timestamp"), ("float[4]", "q")],
            [(int(t), 1.0, 0.0, 0.0, 0.0) for t in us],
        ),
        "sensor_temperature": lb.Topic(
            [("uint64_t", "timestamp"), ("float", "temperature")],
            [(int(t), float(v)) for t, v in zip(us[1:], values, strict=True)],
        ),
    }  # fmt: skip
    return lb.ulog_bytes(topics)


def _flown(cfg: Config, values: Array | None = None) -> tuple[object, Array, Array, Array]:
    """The MI mission of ``cfg`` and its first ``CUT_S`` seconds: reading times, positions
    and values (default: a smooth field's)."""
    m = plan_mission(cfg, "mi")
    times = m.times[m.times <= CUT_S + 1e-9]
    xyz = m.plan.positions(times)
    if values is None:
        values = 30.0 + 5.0 * np.sin(2.0 * xyz[:, 0]) * np.cos(1.5 * xyz[:, 1])
    return m, times, xyz, values


def _plan(tmp_path: Path, config: Path, log: Path, name: str, *extra: str) -> int:
    return main(["plan", str(config), "--planner", "mi", "--quiet", "--from-log", str(log),
                 "--out", str(tmp_path / name), *extra])  # fmt: skip


def test_from_log_continues_the_interrupted_plan(tmp_path: Path) -> None:
    # With fixed statistics the greedy plan from the logged state is the rest of the plan
    # the flight was flying: same posterior (the logged readings are the planned ones), same
    # position, same remaining budget -> the same decisions (oracle: the original plan).
    config, cfg = _config(tmp_path)
    m, times, xyz, values = _flown(cfg)
    log = tmp_path / "f.ulg"
    log.write_bytes(_ulog(times, xyz, values))
    assert _plan(tmp_path, config, log, "rest.csv") == 0
    t, path = read_waypoints(tmp_path / "rest.csv")
    plan = m.plan  # type: ignore[attr-defined]
    keep = plan.t >= CUT_S - 1e-9
    np.testing.assert_allclose(t, plan.t[keep] - CUT_S, atol=1e-9)
    np.testing.assert_allclose(path, plan.path[keep], atol=F32)


def test_fixed_statistics_ignore_the_values_and_learning_uses_them(tmp_path: Path) -> None:
    # DESIGN section 5: the posterior covariance, hence a fixed-statistics plan, does not
    # depend on the readings' values; refitted statistics ([planner] learn = true) do.
    for learn in (False, True):
        config, cfg = _config(tmp_path, f"[planner]\nlearn = {str(learn).lower()}\n")
        _, times, xyz, smooth = _flown(cfg)
        rough = 30.0 + 8.0 * np.sin(9.0 * xyz[:, 0] + 7.0 * xyz[:, 1])  # a much shorter range
        paths = []
        for k, values in enumerate((smooth, rough)):
            log = tmp_path / f"{learn}{k}.csv"
            write_readings(log, ReadingsTable.from_arrays(times, xyz, values))
            assert _plan(tmp_path, config, log, f"{learn}{k}.csv") == 0
            paths.append(read_waypoints(tmp_path / f"{learn}{k}.csv")[1])
        same = paths[0].shape == paths[1].shape and np.array_equal(paths[0], paths[1])
        assert same != learn, learn


def test_a_last_pose_outside_the_region_is_moved_in_and_its_transit_deducted(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config, cfg = _config(tmp_path)
    times = np.arange(1, 9) / 4.0  # 2 s flown, ending at x = 0.1 m (the region starts at 0.2)
    xyz = np.column_stack([np.linspace(0.8, 0.1, 8), np.full(8, 1.0), np.full(8, 1.8)])
    log = tmp_path / "off.csv"
    write_readings(log, ReadingsTable.from_arrays(times, xyz, np.full(8, 30.0)))
    assert _plan(tmp_path, config, log, "rest.csv") == 0
    assert "deducted" in capsys.readouterr().err
    t, path = read_waypoints(tmp_path / "rest.csv")
    np.testing.assert_allclose(path[0, :2], [0.2, 1.0])
    transit = 0.1 / cfg.platform.speed  # 0.1 m back into the region at the maximum speed
    assert t[-1] == pytest.approx(cfg.platform.budget_s - 2.0 - transit, abs=1e-9)


@pytest.mark.parametrize(
    ("content", "words"),
    [
        (b"ULog\x01\x12\x35\x01" + b"\x00" * 20, "f.ulg"),  # a header and nothing else
        (None, "leave nothing"),  # 8 s logged of a 6 s budget
        (b"t,x,y,z,value\n0.5,2.5,1.0,1.8,30.0\n", "outside the area"),
    ],
)
def test_bad_logs_are_refused_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: bytes | None, words: str
) -> None:
    config, _ = _config(tmp_path)
    log = tmp_path / ("f.ulg" if content and content.startswith(b"ULog") else "f.csv")
    if content is None:
        times = np.arange(1, 33) / 4.0
        xyz = np.column_stack([np.full(32, 1.0), np.full(32, 1.0), np.full(32, 1.8)])
        write_readings(log, ReadingsTable.from_arrays(times, xyz, np.full(32, 30.0)))
    else:
        log.write_bytes(content)
    assert _plan(tmp_path, config, log, "rest.csv") == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert words in err, err
    assert not (tmp_path / "rest.csv").exists()


def test_from_log_refuses_a_fleet(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config, _ = _config(tmp_path, platform="count = 2\n")
    log = tmp_path / "f.csv"
    write_readings(log, ReadingsTable.from_arrays([0.25], [[1.0, 1.0, 1.8]], [30.0]))
    assert _plan(tmp_path, config, log, "rest.csv") == 2
    assert "count is 2" in capsys.readouterr().err


def test_log_options_without_a_log_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config, _ = _config(tmp_path)
    out = tmp_path / "p.csv"
    assert main(["plan", str(config), "--out", str(out), "--pose-topic", "/pose"]) == 2
    assert "--from-log" in capsys.readouterr().err
    assert not out.exists()
