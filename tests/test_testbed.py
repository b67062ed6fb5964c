"""The testbed in software (issue 12): heater floors, the quadrotor, the non-idealities,
the flight log, and the testbed study end to end."""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import integrate

from fieldsense.cli.main import main
from fieldsense.config import Config, ConfigError, load
from fieldsense.geometry.area import Area
from fieldsense.geometry.poses import NADIR, Poses
from fieldsense.gp.prior import area_from_config, sensor_from_config
from fieldsense.io.readings import read_readings, write_readings
from fieldsense.planning.mission import Mission, plan_mission
from fieldsense.planning.planners.base import Plan
from fieldsense.sensing.readings import simulate
from fieldsense.study.testbed_report import log_table
from fieldsense.testbed import (
    NAMES,
    Heater,
    HeaterModel,
    Nonidealities,
    Vehicle,
    draw_fields,
    fly,
    fly_and_read,
)
from fieldsense.testbed.flight import G

AREA = Area((4.0, 4.0), 0.05)
SMALL = """
[area]
size = [2.0, 2.0]
resolution = 0.1
flight_region = [[0.0, 0.0], [2.0, 2.0]]
[platform]
start = [1.0, 1.0]
budget_s = 10.0
[sensor]
rate_hz = 5.0
[static]
candidate_spacing = 0.4
count = 2
[study]
static_counts = [0, 2]
planners = ["mi"]
[testbed]
heaters = 2
calibration_fields = 3
runs = 2
"""


def _excess_centroid(model: HeaterModel, heater: Heater, area: Area = AREA) -> np.ndarray:
    rise = model.field([heater], area) - model.ambient_c
    gx, gy = np.meshgrid(area.x, area.y)
    return np.array([np.sum(rise * gx), np.sum(rise * gy)]) / np.sum(rise)


def test_untilted_heater_gives_a_symmetric_patch() -> None:
    # Pointing straight down (tilt 90° below the horizontal) at the centre of a grid whose
    # cell centres mirror about x = y = 2 m: the patch must be invariant under both mirrors
    # and the transposition (floating-point tolerance only).
    model = HeaterModel(tilt_deg=90.0)
    field = model.field([Heater(2.0, 2.0, 0.7)], AREA)
    for mirrored in (field[::-1, :], field[:, ::-1], field.T):
        np.testing.assert_allclose(mirrored, field, rtol=0, atol=1e-9)
    np.testing.assert_allclose(
        _excess_centroid(model, Heater(2.0, 2.0, 0.7)), [2.0, 2.0], atol=1e-9
    )
    # Irradiance from the definition: cos(alpha) = cos(beta) = z / d, so E = z^(n+1) / d^(n+3).
    x, y = np.array([2.0, 2.3, 3.1]), np.array([2.0, 1.6, 2.5])
    d = np.sqrt((x - 2) ** 2 + (y - 2) ** 2 + 0.35**2)
    np.testing.assert_allclose(
        model.irradiance(Heater(2.0, 2.0, 0.7), x, y), 0.35**7 / d**9, rtol=1e-12
    )


@pytest.mark.parametrize("heading", [0.0, 0.9, 2.5, 4.4])
def test_tilted_heater_shifts_its_patch_toward_its_heading(heading: float) -> None:
    # an 8 x 8 m floor holds the whole patch: the area's edge does not clip it
    shifts, big = [], Area((8.0, 8.0), 0.05)
    for tilt in (60.0, 30.0, 10.0):
        model = HeaterModel(tilt_deg=tilt)
        shift = _excess_centroid(model, Heater(4.0, 4.0, heading), big) - 4.0
        along = shift @ [math.cos(heading), math.sin(heading)]
        across = shift @ [-math.sin(heading), math.cos(heading)]
        assert along > 0.05  # m; toward the heading
        assert abs(across) < 0.02 * along + 1e-9  # symmetric about the axis, up to the grid
        shifts.append(along)
    assert shifts[0] < shifts[1] < shifts[2]  # a lower axis throws the patch further


def test_temperature_range_holds_over_many_draws() -> None:
    cfg = Config().with_values(area={"resolution": 0.1})
    floors, heaters = draw_fields(cfg, np.arange(300), 99)
    assert all(len(h) == 4 for h in heaters)
    assert floors.min() >= 25.0 - 1e-9
    np.testing.assert_allclose(floors.max(axis=(1, 2)), 65.0, rtol=0, atol=1e-9)
    # sparse hot lobes, large flat areas (paper Section VII): most of the floor within 2 °C
    # of ambient in every draw
    assert np.all(np.mean(floors < 27.0, axis=(1, 2)) > 0.3)
    empty = Config().with_values(testbed={"heaters": 0})
    assert np.all(draw_fields(empty, np.arange(2), 99)[0] == 25.0)


def test_hottest_must_exceed_ambient() -> None:
    with pytest.raises(ConfigError, match=r"\[testbed\]\.hottest_c"):
        Config().with_values(testbed={"hottest_c": 25.0})


def _zigzag() -> Plan:
    """Waypoints at 0.8 m/s with right-angle turns: faster than the vehicle may fly."""
    t = np.arange(6, dtype=np.float64)
    xy = np.array([[0.5, 0.5], [1.3, 0.5], [1.3, 1.3], [0.5, 1.3], [0.5, 2.1], [1.3, 2.1]])
    return Plan(t, np.column_stack([xy, np.full(6, 1.8)]), np.full(5, np.nan), "test")


def test_flight_never_exceeds_its_limits() -> None:
    vehicle = Vehicle(max_speed=0.5, max_accel=1.0, bandwidth=6.0, disturbance=0.5)
    traj = fly(_zigzag(), vehicle, 31.0, np.random.default_rng(3))
    speed = np.linalg.norm(traj.velocity, axis=1)
    accel = np.linalg.norm(traj.acceleration, axis=1)
    assert speed.max() <= 0.5 * (1 + 1e-12)
    assert accel.max() <= 1.0 * (1 + 1e-12)
    assert speed.max() > 0.499  # both limits are reached here
    assert accel.max() > 0.999
    # the realised acceleration is the velocity's finite difference
    dv = (
        np.diff(np.vstack([np.zeros(3), traj.velocity]), axis=0)
        / np.diff(np.append(0, traj.t))[:, None]
    )
    np.testing.assert_allclose(dv, traj.acceleration, atol=1e-9)
    tilt = np.arccos(-traj.facing[:, 2])
    assert tilt.max() <= math.atan(1.0 / G) + 1e-12
    # a quadrotor accelerating along +x tilts its down-looking sensor toward -x
    np.testing.assert_allclose(traj.facing[:, 0] * G, -traj.acceleration[:, 0] * -traj.facing[:, 2])


def test_tracking_error_follows_the_closed_loop_response() -> None:
    # Straight line at 0.2 m/s from rest, limits out of reach, no disturbance: with velocity
    # feed-forward the error obeys e'' + 2 w e' + w^2 e = 0, e(0) = 0, e'(0) = v, so
    # e(t) = v t exp(-w t) (critically damped); semi-implicit Euler at 310 Hz is O(dt).
    plan = Plan(
        np.array([0.0, 10.0]),
        np.array([[0.5, 1.0, 1.8], [2.5, 1.0, 1.8]]),
        np.full(1, np.nan),
        "line",
    )
    errors = []
    for substeps in (10, 40):
        vehicle = Vehicle(5.0, 50.0, bandwidth=2.0, disturbance=0.0, substeps=substeps)
        traj = fly(plan, vehicle, 31.0, np.random.default_rng(0))
        error = plan.positions(traj.t)[:, 0] - traj.position[:, 0]
        expected = 0.2 * traj.t * np.exp(-2.0 * traj.t)
        errors.append(np.max(np.abs(error - expected)) / expected.max())
    # first order: 2 % of the peak error at 310 Hz, and four times finer steps cut the
    # discrepancy about fourfold (0.3 allows for the higher-order terms)
    assert errors[0] < 0.02
    assert errors[1] < 0.3 * errors[0]


@functools.cache
def _mission() -> tuple[Config, Mission]:
    cfg = load(None).with_values(
        area={"size": [2.0, 2.0], "resolution": 0.1, "flight_region": [[0.0, 0.0], [2.0, 2.0]]},
        platform={"start": [1.0, 1.0], "budget_s": 20.0},
        sensor={"rate_hz": 5.0},
        static={"candidate_spacing": 0.4},
        testbed={"heaters": 2},
    )
    return cfg, plan_mission(cfg, "mi")


def test_every_nonideality_off_reproduces_the_ideal_readings_exactly() -> None:
    cfg, mission = _mission()
    area, sensor = area_from_config(cfg), sensor_from_config(cfg)
    floor = draw_fields(cfg, np.arange(1), 5)[0][0]
    effects = Nonidealities.from_config(cfg)
    args = (mission.plan, floor, area, sensor, 5.0, Vehicle.from_config(cfg))
    log = fly_and_read(*args, effects.only(), 25.0, np.random.default_rng(7))
    ideal = simulate(floor, area, mission.mobile, np.random.default_rng(7))
    assert ideal.values is not None
    assert np.array_equal(log.t, mission.times)
    assert np.array_equal(log.value, ideal.values)
    assert np.array_equal(log.position, mission.plan.positions(mission.times))
    assert np.all(log.facing == NADIR)
    # each switch alone changes what it must, and pose noise only the logged pose
    for name in NAMES:
        one = fly_and_read(*args, effects.only(name), 25.0, np.random.default_rng(7))
        assert (name == "pose_noise") == np.array_equal(one.value, ideal.values), name
        assert (name in ("dynamics", "pose_noise")) != np.array_equal(one.position, log.position)


def test_self_heating_and_downwash_match_their_definitions() -> None:
    cfg, mission = _mission()
    area, sensor = area_from_config(cfg), sensor_from_config(cfg)
    effects = Nonidealities.from_config(cfg)
    args = (mission.plan, np.full(area.shape, 45.0), area, sensor, 5.0, Vehicle.from_config(cfg))
    ideal = fly_and_read(*args, effects.only(), 25.0, np.random.default_rng(1))
    heated = fly_and_read(*args, effects.only("self_heating"), 25.0, np.random.default_rng(1))
    np.testing.assert_allclose(
        heated.value - ideal.value, 1.5 * (1 - np.exp(-ideal.t / 60.0)), atol=1e-12
    )
    # Downwash over a uniform 45 °C floor, nadir: the reading loses c (45 - 25) times the
    # PSF-weighted mean of g over the cone, integrated here from the definition (scipy quad
    # over the polar angle, DESIGN section 4's measure sin(theta) dtheta).
    cooled = fly_and_read(*args, effects.only("downwash"), 25.0, np.random.default_rng(1))
    s, h, r = math.radians(2.5), 1.8, 0.3

    def psf(th: float) -> float:
        return math.exp(-0.5 * (th / s) ** 2) * math.sin(th)

    num = integrate.quad(
        lambda th: psf(th) * math.exp(-((h * math.tan(th)) ** 2) / (2 * r * r)), 0, math.radians(5)
    )[0]
    mean_g = num / integrate.quad(psf, 0, math.radians(5))[0]
    np.testing.assert_allclose(ideal.value - cooled.value, 0.15 * 20.0 * mean_g, rtol=1e-7)


def test_the_flight_log_reads_back_unchanged(tmp_path: Path) -> None:
    cfg, mission = _mission()
    area, sensor = area_from_config(cfg), sensor_from_config(cfg)
    floor = draw_fields(cfg, np.arange(1), 5)[0][0]
    log = fly_and_read(
        mission.plan,
        floor,
        area,
        sensor,
        5.0,
        Vehicle.from_config(cfg),
        Nonidealities.from_config(cfg),
        25.0,
        np.random.default_rng(2),
    )
    nodes = Poses.nadir([[0.4, 0.4], [1.6, 1.2]], 1.8)
    table = log_table(nodes, np.array([31.5, 27.25]), log)
    path = tmp_path / "flight.csv"
    write_readings(path, table)
    back, report = read_readings(path, area)
    assert back == table
    assert report.kept == len(table)
    assert report.attitude == "quaternion"


def test_testbed_study_end_to_end_small(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import xarray as xr

    config = tmp_path / "small.toml"
    config.write_text(SMALL)
    out = tmp_path / "out"
    argv = [
        "simulate",
        str(config),
        "--world",
        "testbed",
        "--out",
        str(out),
        "--quiet",
        "--workers",
        "1",
    ]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "gap" in printed
    assert "non-ideality" in printed
    for name in (
        "gaps.csv",
        "summary.csv",
        "nonidealities.csv",
        "rmse.png",
        "variogram.png",
        "final_run0.png",
        "trajectories_static2.png",
    ):
        assert (out / name).is_file(), name
    with xr.open_dataset(out / "results.nc") as ds:
        rmse = ds["rmse"].sel(variant="real", static=2, planner="mi", run=0).values
        assert ds["rmse"].shape == (8, 2, 1, 2, 11)  # gaussian + 7 flights; 0..10 s
    # the log it wrote is what `fieldsense estimate` takes, and the estimate's RMSE is the
    # study's final one (to 1e-3 degC: the study rounds its prior's extent to 0.05 m, which
    # changes the spectral basis within its 1e-6 tolerance)
    est = tmp_path / "est.nc"
    status = main(
        [
            "estimate",
            str(out / "fitted.toml"),
            "--readings",
            str(out / "logs" / "flight_static2_mi.csv"),
            "--truth",
            str(out / "logs" / "truth_run0.nc"),
            "--out",
            str(est),
        ]
    )
    assert status == 0
    line = next(
        x for x in capsys.readouterr().out.splitlines() if x.startswith("RMSE against truth")
    )
    assert abs(float(line.split(":")[1].split()[0]) - rmse[-1]) < 1e-3
    # a bad input is one line and exit status 2
    assert main(["testbed", "--fields", "0", "--out", str(tmp_path / "x")]) == 2


def test_flights_on_the_plan_score_as_the_direct_computation(tmp_path: Path) -> None:
    # The fast path (the cell's Kalman gains, planning extent) and the direct one (condition
    # on the logged readings, prior over the footprints' extent) differ only by the spectral
    # basis, built to 1e-6 of the sill: the RMSE curves agree far below 1e-4 degC.
    from fieldsense.study import testbed as tb
    from fieldsense.study.cells import config_text, prepare, steps_of

    config = tmp_path / "small.toml"
    config.write_text(SMALL)
    fitted = tb.calibrate(load(config)).config
    cell = prepare(config_text(fitted), 2, "mi")
    floor = draw_fields(fitted, np.arange(1), tb.FIELD_STREAM)[0][0]
    static = tb.static_readings(fitted, cell, floor, 0)
    for variant in ("ideal", "only_vibration", "only_downwash"):
        log = tb.fly(fitted, cell, floor, tb.effects_of(fitted, variant), np.random.default_rng(0))
        assert tb._on_plan(cell, log)
        fast = tb.score_on_plan(fitted, cell, static, log, floor)[0]
        direct = tb.score(fitted, static, log, floor, steps_of(fitted))[0]
        np.testing.assert_allclose(fast, direct, rtol=0, atol=1e-4)
    real = tb.fly(fitted, cell, floor, tb.effects_of(fitted, "real"), np.random.default_rng(0))
    assert not tb._on_plan(cell, real)
