"""Scoring a flight: read a 15-minute 31 Hz readings CSV and score it against an 80 x 80 truth.

Run: ``.venv/bin/python benchmarks/bench_scoring.py [--repeats N]``. Target (issue 4): at most
10 s for reading the readings CSV (27,900 rows) and the truth NetCDF and scoring them with
:func:`fieldsense.evaluation.scoring.score_flight` (RMSE every ``platform.decision_period_s`` = 1 s,
i.e. 901 evaluations, the final maps and all five output files, figures included). The files
are written first, untimed, by fieldsense's own writers. Prints each run, the median of the
runs and PASS/FAIL, plus where the time goes in one extra run. With ``--bag`` the same
flight is also logged as a ROS 1 bag (written untimed with rosbags' own writer: poses at
100 Hz as ``geometry_msgs/PoseStamped``, readings at 31 Hz as ``sensor_msgs/Temperature``)
and read back through :func:`fieldsense.io.logs.read_log`, then scored the same way.

The flight is a lawnmower over the default flight region at the default speed (0.3 m/s),
1.8 m high, looping for 900 s; the truth is a field drawn from the default model (Gaussian,
a = 0.646 m) with a fixed seed. The checks after the runs confirm the benchmark measures what
it says: 27,900 mobile readings read and conditioned on, an 80 x 80 grid, 901 RMSE values.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from fieldsense.config import Config
from fieldsense.evaluation.scoring import evaluate_flight, score_flight, write_score
from fieldsense.geometry.area import Area
from fieldsense.geometry.poses import Poses
from fieldsense.gp.fields import GridSampler
from fieldsense.gp.prior import area_from_config, model_from_config, sensor_from_config
from fieldsense.io.logs import read_log
from fieldsense.io.rasters import read_field, write_fields
from fieldsense.io.readings import ReadingsTable, write_readings
from fieldsense.sensing.readings import observe, simulate

DURATION_S = 900.0
TARGET_S = 10.0


def lawnmower(area: Area, speed: float, times: np.ndarray, spacing: float = 0.25) -> np.ndarray:
    """Positions ``(n, 2)`` (m) flying a boustrophedon over the flight region back and forth."""
    (x0, y0), (x1, y1) = area.flight_region
    ys = np.arange(y0, y1 + 1e-9, spacing)
    corners = []
    for k, y in enumerate(ys):
        xs = (x0, x1) if k % 2 == 0 else (x1, x0)
        corners += [(xs[0], y), (xs[1], y)]
    pts = np.array(corners)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    s = (speed * times) % (2 * arc[-1])
    s = np.where(s > arc[-1], 2 * arc[-1] - s, s)  # fly the pattern back, then again
    return np.column_stack([np.interp(s, arc, pts[:, 0]), np.interp(s, arc, pts[:, 1])])


def make_files(cfg: Config, folder: Path, bag: bool = False) -> tuple[Path, Path]:
    """Write the readings CSV (or ROS 1 bag) and the truth NetCDF of the benchmark flight."""
    area = area_from_config(cfg)
    rng = np.random.default_rng(2024)
    truth = GridSampler.build(model_from_config(cfg), area).sample(rng, 1, cfg.field.mean)[0]
    n = round(DURATION_S * cfg.sensor.rate_hz)
    t = np.arange(1, n + 1) / cfg.sensor.rate_hz
    xy = lawnmower(area, cfg.platform.speed, t)
    poses = Poses.nadir(xy, cfg.platform.height)
    values = simulate(truth, area, observe(sensor_from_config(cfg), poses), rng).values
    assert values is not None
    readings, truth_nc = folder / "flight.csv", folder / "truth.nc"
    if bag:
        readings = folder / "flight.bag"
        write_bag(readings, cfg, t, values)
    else:
        write_readings(readings, ReadingsTable.from_arrays(t, poses.position, values))
    write_fields(truth_nc, area, {"truth": truth})
    return readings, truth_nc


def write_bag(path: Path, cfg: Config, t: np.ndarray, values: np.ndarray) -> None:
    """The flight as a ROS 1 bag: poses at 100 Hz, readings at the sensor rate."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    types = store.types
    pose_t = np.arange(0.0, DURATION_S + 0.5, 0.01)
    xy = lawnmower(area_from_config(cfg), cfg.platform.speed, pose_t)

    def header(ns: int) -> Any:
        stamp = types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        return types["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id="map")

    level = types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)  # nadir
    pose_type, temp_type = "geometry_msgs/msg/PoseStamped", "sensor_msgs/msg/Temperature"
    messages = []
    for ts, (x, y) in zip(pose_t, xy, strict=True):
        ns = int(np.round(ts * 1e9))
        point = types["geometry_msgs/msg/Point"](x=x, y=y, z=cfg.platform.height)
        pose = types["geometry_msgs/msg/Pose"](position=point, orientation=level)
        messages.append((ns, 0, types[pose_type](header=header(ns), pose=pose)))
    for ts, v in zip(t, values, strict=True):
        ns = int(np.round(ts * 1e9))
        messages.append(
            (ns, 1, types[temp_type](header=header(ns), temperature=float(v), variance=0.0))
        )
    with Writer(path) as writer:
        conns = [
            writer.add_connection("/mocap", pose_type, typestore=store),
            writer.add_connection("/ir", temp_type, typestore=store),
        ]
        for ns, k, msg in sorted(messages, key=lambda m: (m[0], m[1])):
            writer.write(conns[k], ns, store.serialize_ros1(msg, (pose_type, temp_type)[k]))


def run_once(cfg: Config, readings: Path, truth_nc: Path, out: Path) -> tuple[float, int, int]:
    """One timed run: read both files and score; returns (seconds, readings, evaluations)."""
    start = time.perf_counter()
    area = area_from_config(cfg)
    table, _ = read_log(readings, area=area)
    truth = read_field(truth_nc, area=area)[0]
    score = score_flight(cfg, table, truth, out)
    elapsed = time.perf_counter() - start
    return elapsed, int(score.mobile_readings[-1]), len(score.t)


def breakdown(cfg: Config, readings: Path, truth_nc: Path, out: Path) -> None:
    """Where the time goes: reading, evaluating, writing (one extra run)."""
    area = area_from_config(cfg)
    t0 = time.perf_counter()
    table, _ = read_log(readings, area=area)
    truth = read_field(truth_nc, area=area)[0]
    t1 = time.perf_counter()
    score = evaluate_flight(cfg, table, truth)
    t2 = time.perf_counter()
    write_score(out, cfg, score)
    t3 = time.perf_counter()
    print(
        f"  breakdown: read {t1 - t0:.2f} s, condition and evaluate {t2 - t1:.2f} s, "
        f"write files and figures {t3 - t2:.2f} s"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="timed runs (default 3)")
    parser.add_argument("--bag", action="store_true", help="the flight as a ROS 1 bag")
    args = parser.parse_args()
    cfg = Config()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        readings, truth_nc = make_files(cfg, folder, args.bag)
        times = []
        for k in range(args.repeats):
            elapsed, used, steps = run_once(cfg, readings, truth_nc, folder / f"out{k}")
            times.append(elapsed)
            print(f"  run {k + 1}: {elapsed:.2f} s ({used} readings, {steps} evaluations)")
        assert used == round(DURATION_S * cfg.sensor.rate_hz), used
        assert steps == round(DURATION_S / cfg.platform.decision_period_s) + 1, steps
        assert area_from_config(cfg).shape == (80, 80)
        breakdown(cfg, readings, truth_nc, folder / "breakdown")
    median = statistics.median(times)
    verdict = "PASS" if median <= TARGET_S else "FAIL"
    print(
        f"read + score a {DURATION_S / 60:.0f}-minute {cfg.sensor.rate_hz:g} Hz flight "
        f"{'ROS 1 bag' if args.bag else 'readings CSV'} "
        f"({used} readings) against an 80 x 80 truth: median {median:.2f} s of "
        f"{len(times)} runs (target <= {TARGET_S:g} s: {verdict})"
    )


if __name__ == "__main__":
    main()
