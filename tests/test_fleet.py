"""Several mobile nodes ([platform] count; docs/fleet.md): limits, separation, k = 1."""

from __future__ import annotations

import csv
import itertools
from pathlib import Path
from typing import Literal

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fieldsense import budgets
from fieldsense.cli.main import main
from fieldsense.config import Config, ConfigError, fleet_starts, load
from fieldsense.errors import InputError
from fieldsense.geometry.poses import Poses
from fieldsense.gp.prior import area_from_config, prior_from_config
from fieldsense.io.missions import drone_path, write_fleet
from fieldsense.io.tables import read_waypoints
from fieldsense.planning.information import mi_gain
from fieldsense.planning.mission import plan_fleet, plan_mission, problem
from fieldsense.planning.planners.base import Plan, Planner, Problem
from fieldsense.planning.planners.fleet import (
    FleetGreedy,
    FleetGrid,
    closest_approach,
    min_separation,
)
from fieldsense.planning.planners.greedy import GreedyPlanner, _segment_readings
from fieldsense.planning.planners.grid import GridPlanner
from fieldsense.sensing.readings import observe
from fieldsense.study.cells import config_text, simulate_chunk
from fieldsense.study.fleet import fleet_points

# A small setting (2 x 2 m, 4 Hz) with the default physics, as in test_planners.
SMALL = Config().with_values(
    area={"size": (2.0, 2.0), "resolution": 0.1, "flight_region": ((0.2, 0.2), (1.8, 1.8))},
    platform={"start": (1.0, 1.0), "budget_s": 4.0, "separation": 0.4},
    sensor={"rate_hz": 4.0},
    static={"candidate_spacing": 0.25},
)
NO_NODES = Poses.nadir(np.zeros((0, 2)), 1.8)


def _problem(cfg: Config) -> Problem:
    return problem(cfg, prior_from_config(cfg))


# --- the exact closest approach --------------------------------------------------------


def test_closest_approach_matches_dense_sampling() -> None:
    # Oracle: the minimum over 20001 evenly spaced instants of the interval, which is at
    # most the exact minimum plus |relative velocity| x half the sampling step.
    rng = np.random.default_rng(3)
    a0, a1, b0, b1 = (rng.uniform(0, 2, (200, 2)) for _ in range(4))
    exact = closest_approach(a0, a1, b0, b1)
    s = np.linspace(0, 1, 20001)[:, None, None]
    sampled = np.linalg.norm((a0 + s * (a1 - a0)) - (b0 + s * (b1 - b0)), axis=2).min(axis=0)
    rel = np.linalg.norm((a1 - a0) - (b1 - b0), axis=1)
    assert np.all(exact <= sampled + 1e-12)
    assert np.all(sampled - exact <= rel * 0.5 / 20000 + 1e-12)


def test_closest_approach_of_a_crossing_and_of_parallel_moves() -> None:
    # Two drones swapping places along x through the same point meet (distance 0 at s = 1/2);
    # two moving in parallel keep their offset.
    z = closest_approach(np.array([0.0, 0]), np.array([2.0, 0]), np.array([2.0, 0]), np.zeros(2))
    assert z == 0.0
    par = closest_approach(
        np.array([0.0, 0]), np.array([1.0, 0]), np.array([0.0, 0.7]), np.array([1, 0.7])
    )
    assert par == pytest.approx(0.7, abs=1e-15)


def test_min_separation_finds_a_meeting_between_waypoints() -> None:
    # Waypoints 1 s apart; the paths cross at t = 0.5 s where no waypoint lies.
    a = Plan(np.array([0.0, 1.0]), np.array([[0.0, 0, 1], [2, 0, 1]]), np.zeros(1), "x")
    b = Plan(np.array([0.0, 1.0]), np.array([[2.0, 0, 1], [0, 0, 1]]), np.zeros(1), "x")
    d, i, j, _ = min_separation((a, b))
    assert (d, i, j) == (0.0, 0, 1)


# --- k = 1 is today's planner, bitwise -------------------------------------------------


@pytest.mark.parametrize("criterion", ["entropy", "mi"])
def test_joint_planner_with_one_drone_is_the_greedy_planner_bitwise(
    criterion: Literal["entropy", "mi"],
) -> None:
    # The joint code path itself (not the count = 1 dispatch) reproduces GreedyPlanner.
    prob = _problem(SMALL)
    single = GreedyPlanner(criterion).plan(prob)
    joint = FleetGreedy(criterion).plan(prob, (SMALL.platform.start,), 0.4)
    (plan,) = joint.plans
    for got, want in ((plan.t, single.t), (plan.path, single.path), (plan.gains, single.gains)):
        assert np.array_equal(got, want)
    assert joint.holds == 0


@pytest.mark.parametrize("name", ["grid", "entropy", "mi"])
def test_count_one_mission_is_the_single_drone_mission(name: str) -> None:
    m = plan_mission(SMALL, name, nodes=NO_NODES)
    prob = _problem(SMALL)
    planners: dict[str, Planner] = {
        "grid": GridPlanner(),
        "entropy": GreedyPlanner("entropy"),
        "mi": GreedyPlanner("mi"),
    }
    single = planners[name]
    plan = single.plan(prob)
    assert np.array_equal(m.plan.path, plan.path)
    assert np.array_equal(m.plan.t, plan.t)
    times, readings = plan.readings(prob.sensor, prob.rate)
    assert np.array_equal(m.times, times)
    assert np.array_equal(m.mobile.footprint.points, readings.footprint.points)
    assert m.plans == (m.plan,)
    assert m.drone is not None
    assert not m.drone.any()


# --- budget, speed, region and separation for k drones ---------------------------------


@settings(
    max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    k=st.integers(2, 3),
    name=st.sampled_from(["entropy", "mi", "grid"]),
    budget=st.floats(1.0, 4.0),
    speed=st.floats(0.1, 0.6),
    period=st.sampled_from([0.5, 1.0]),
    separation=st.floats(0.0, 0.5),
    seed=st.integers(0, 10_000),
)
def test_fleet_plans_keep_budget_speed_region_and_separation(
    k: int, name: str, budget: float, speed: float, period: float, separation: float, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    starts: list[list[float]] = []
    while len(starts) < k:  # random starts in the region, pairwise separation apart
        p = rng.uniform(0.2, 1.8, 2)
        if all(np.linalg.norm(p - q) >= separation for q in starts):
            starts.append([float(v) for v in p])
    platform = {"count": k, "starts": starts, "budget_s": budget, "speed": speed,
                "decision_period_s": period, "separation": separation}  # fmt: skip
    cfg = SMALL.with_values(platform=platform)
    prob = _problem(cfg)
    if name == "grid":  # the grid's strips may be refused, and only as breaking the separation
        try:
            fleet = plan_fleet(cfg, prob, name)
        except InputError as exc:
            refused = str(exc)
            assert "separation" in refused, refused
            return
    else:
        fleet = plan_fleet(cfg, prob, name)
    area = area_from_config(cfg)
    assert len(fleet.plans) == k
    for plan, start in zip(fleet.plans, starts, strict=True):
        np.testing.assert_array_equal(plan.path[0, :2], start)
        assert plan.t[0] == 0.0
        assert plan.t[-1] <= budget + 1e-9
        v = np.linalg.norm(np.diff(plan.path, axis=0), axis=1) / np.diff(plan.t)
        assert np.all(v <= speed * (1 + 1e-9))
        assert np.all(area.contains(plan.path[:, :2], region=True))
    assert min_separation(fleet.plans)[0] >= separation - 1e-9


def test_crowded_drones_hold_rather_than_come_closer() -> None:
    # Two drones 0.6 m apart with separation 0.6 m in a 1.6 m region: every candidate move
    # toward each other is refused; the plan keeps 0.6 m exactly or more.
    platform = {"count": 2, "starts": [[0.7, 1.0], [1.3, 1.0]], "separation": 0.6,
                "speed": 0.6, "budget_s": 4.0}  # fmt: skip
    cfg = SMALL.with_values(platform=platform)
    fleet = plan_fleet(cfg, _problem(cfg), "mi")
    assert min_separation(fleet.plans)[0] >= 0.6 - 1e-9


def test_the_second_drone_conditions_on_the_first_drones_readings() -> None:
    # Drone 2's first gain is the MI gain of its move given drone 1's first-period readings.
    cfg = SMALL.with_values(platform={"count": 2, "budget_s": 1.0})
    prob = _problem(cfg)
    fleet = FleetGreedy("mi").plan(prob, fleet_starts(cfg), 0.4)
    one, two = fleet.plans
    flown = _segment_readings(prob, one.path[0, :2], one.path[1, :2], 0.0, 1.0)
    lattice = prob.lattice
    assert lattice is not None
    post = prob.prior.condition(flown)
    post_all = prob.prior.condition(lattice.readings).condition(flown)
    probe = observe(prob.sensor, Poses.nadir(two.path[1:2, :2], cfg.platform.height))
    expected = mi_gain(post, post_all, probe, lattice)[0]
    assert two.gains[0] == pytest.approx(expected, abs=1e-9)
    alone = mi_gain(prob.prior, prob.prior.condition(lattice.readings), probe, lattice)[0]
    assert abs(alone - expected) > 1e-6  # the conditioning made a difference


def test_a_grid_that_breaks_the_separation_is_refused() -> None:
    # Starts in the strips' far corners make the two lawnmowers' transits cross.
    platform = {"count": 2, "starts": [[1.8, 0.2], [0.2, 0.2]], "separation": 0.5, "budget_s": 20.0}
    cfg = SMALL.with_values(platform=platform)
    with pytest.raises(InputError, match=r"drones 1 and 2 come .* \[platform\]\.separation"):
        FleetGrid().plan(_problem(cfg), fleet_starts(cfg), 0.5)


def test_default_starts_spread_across_the_region_and_respect_the_separation() -> None:
    cfg = SMALL.with_values(platform={"count": 3})
    starts = np.array(fleet_starts(cfg))
    # strip centres of the region [0.2, 1.8] along x: 0.2 + (i + 1/2) 1.6 / 3, at start's y
    np.testing.assert_allclose(starts[:, 0], 0.2 + (np.arange(3) + 0.5) * 1.6 / 3)
    np.testing.assert_array_equal(starts[:, 1], 1.0)
    with pytest.raises(ConfigError, match=r"\[platform\]\.count .* closer than"):
        SMALL.with_values(platform={"count": 5})  # 0.32 m apart < 0.4 m


def test_unknown_fleet_planner_is_refused() -> None:
    cfg = SMALL.with_values(platform={"count": 2})
    with pytest.raises(ValueError, match="unknown planner"):
        plan_fleet(cfg, _problem(cfg), "astar")


# --- the mission export ----------------------------------------------------------------


def test_fleet_mission_writes_one_file_per_drone(tmp_path: Path) -> None:
    cfg = SMALL.with_values(platform={"count": 3})
    m = plan_mission(cfg, "entropy", nodes=NO_NODES)
    paths = write_fleet(tmp_path / "p.csv", m.plans)
    assert [p.name for p in paths] == ["p.drone1.csv", "p.drone2.csv", "p.drone3.csv"]
    for plan, path in zip(m.plans, paths, strict=True):
        t, xyz = read_waypoints(path)
        np.testing.assert_array_equal(t, plan.t)
        np.testing.assert_array_equal(xyz, plan.path)
    assert drone_path(tmp_path / "p.plan", 0, 1) == tmp_path / "p.plan"
    # every drone's readings, merged in time order, are the mission's
    assert np.all(np.diff(m.times) >= 0)
    assert m.drone is not None
    assert [int(np.sum(m.drone == i)) for i in range(3)] == [
        len(p.sample_times(4.0)) for p in m.plans
    ]


def test_fleet_export_checks_every_drone_before_writing(tmp_path: Path) -> None:
    ok = Plan(np.array([0.0, 1.0]), np.array([[0.0, 0, 1], [1, 0, 1]]), np.zeros(1), "x")
    bad = Plan(np.array([0.0, 1.0]), np.array([[0.0, 0, 1], [1, 0, -1]]), np.zeros(1), "x")
    with pytest.raises(InputError):
        write_fleet(tmp_path / "m.csv", [ok, bad])
    assert not list(tmp_path.iterdir())


def test_pairs_of_strips_cover_the_scored_region() -> None:
    # The grid's k strips partition the scored box: each drone's lattice lies in its strip
    # (clamped into the flight region), so together they span the region once.
    cfg = SMALL.with_values(platform={"count": 2, "budget_s": 30.0, "separation": 0.0})
    fleet = FleetGrid().plan(_problem(cfg), fleet_starts(cfg), 0.0)
    for i, plan in enumerate(fleet.plans):
        x = plan.path[1:, 0]  # the lattice points (the first is the start)
        assert np.all(x >= i * 1.0 - 1e-9)
        assert np.all(x <= (i + 1) * 1.0 + 1e-9)
    for a, b in itertools.pairwise(fleet.plans):
        assert a.path[1:, 0].max() < b.path[1:, 0].min()


# --- the fleet study and the commands that fly one drone -------------------------------

STUDY_TOML = """
[area]
size = [2.0, 2.0]
resolution = 0.1
flight_region = [[0.2, 0.2], [1.8, 1.8]]
[platform]
start = [1.0, 1.0]
budget_s = 4.0
separation = 0.4
[sensor]
rate_hz = 4.0
[static]
candidate_spacing = 0.25
[study]
runs = 3
planners = ["grid"]
static_counts = [0]
"""


def test_fleet_study_table_is_the_runs_paired_at_equal_flight_time(tmp_path: Path) -> None:
    # Oracle: each fleet's runs computed directly (study.cells) at the mission time where
    # k drones have flown the table's drone-seconds, and their paired difference.
    config = tmp_path / "c.toml"
    config.write_text(STUDY_TOML, encoding="utf-8")
    out = tmp_path / "st"
    status = main(["simulate", str(config), "--drones", "1,2", "--out", str(out), "--quiet",
                   "--workers", "1"])  # fmt: skip
    assert status == 0
    with (out / "fleet.csv").open(encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    cfg = load(config)
    rmse = {}
    for k, pcfg in fleet_points(cfg, (1, 2)):
        assert pcfg.platform.count == k
        assert pcfg.platform.budget_s == 4.0 / k
        rmse[k] = simulate_chunk(config_text(pcfg), 0, "grid", np.arange(3))[0]
    row = next(r for r in rows if r["drones"] == "2" and float(r["flight_time_s"]) == 4.0)
    assert float(row["mission_time_s"]) == 2.0
    two, one = rmse[2][:, 2], rmse[1][:, 4]  # mission time 2 s and 4 s (1 s decisions)
    assert float(row["rmse_mean"]) == pytest.approx(two.mean(), abs=1e-4)
    d = two - one
    assert float(row["minus_one_drone"]) == pytest.approx(d.mean(), abs=1e-4)
    assert float(row["minus_one_drone_se"]) == pytest.approx(d.std(ddof=1) / np.sqrt(3), abs=1e-4)
    assert (out / "fleet.png").stat().st_size > 0


@pytest.mark.parametrize(
    "argv",
    [
        ["--world", "testbed", "--drones", "1,2"],
        ["--drones", "1,0"],
        ["--drones", "1,2", "--sweep", "platform.speed=0.3,0.5"],
    ],
)
def test_fleet_options_that_cannot_apply_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str]
) -> None:
    config = tmp_path / "c.toml"
    config.write_text(STUDY_TOML, encoding="utf-8")
    assert main(["simulate", str(config), "--out", str(tmp_path / "o"), *argv]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert "--drones" in err, err
    assert not (tmp_path / "o").exists()


def test_budgets_count_every_drones_readings_and_decisions() -> None:
    # Two drones of 4 s read and decide as much as one drone of 8 s (same rate, period).
    one = SMALL.with_values(platform={"budget_s": 8.0})
    two = SMALL.with_values(platform={"count": 2, "budget_s": 4.0})
    for needs in (budgets.memory_needs, budgets.step_needs):
        assert [n.amount for n in needs(one, "plan")] == [n.amount for n in needs(two, "plan")]
