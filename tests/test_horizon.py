"""Receding-horizon MI (a candidate of the horizon planner): the greedy-MI special case,
determinism; every horizon-planner candidate's limits; the study's paired margin to the best
other planner."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fieldsense.config import Config
from fieldsense.geometry.poses import Poses
from fieldsense.gp.prior import area_from_config, prior_from_config
from fieldsense.planning.mission import problem
from fieldsense.planning.planners.base import Plan, Problem
from fieldsense.planning.planners.greedy import GreedyPlanner
from fieldsense.planning.planners.hedge import HedgePlanner
from fieldsense.planning.planners.horizon import HorizonPlanner, segment_rates
from fieldsense.sensing.readings import observe
from fieldsense.study.dominance import margins, verdict
from fieldsense.study.report import Results

# The small setting of tests/test_planners.py (2 x 2 m, 5 Hz), the defaults' physics.
SMALL = Config().with_values(
    area={"size": (2.0, 2.0), "resolution": 0.1, "flight_region": ((0.3, 0.3), (1.7, 1.7))},
    platform={"start": (1.0, 1.0), "budget_s": 6.0},
    sensor={"rate_hz": 5.0},
    static={"candidate_spacing": 0.25},
)


def _problem(cfg: Config, static: int = 0) -> Problem:
    prior = prior_from_config(cfg)
    if static:
        rng = np.random.default_rng(7)
        lo, hi = np.array(cfg.area.flight_region[0]), np.array(cfg.area.flight_region[1])
        nodes = Poses.nadir(rng.uniform(lo, hi, (static, 2)), cfg.static.height)
        prior = prior.condition(observe(problem(cfg, prior).sensor, nodes))
    return problem(cfg, prior)


def _check_limits(cfg: Config, prob: Problem, plan: Plan) -> None:
    """Start, budget, speed and flight region, waypoints and every reading."""
    p = cfg.platform
    np.testing.assert_allclose(plan.path[0, :2], p.start)
    assert plan.t[0] == 0.0
    assert np.all(np.diff(plan.t) > 0)
    assert plan.t[-1] <= p.budget_s + 1e-9
    speed = np.linalg.norm(np.diff(plan.path[:, :2], axis=0), axis=1) / np.diff(plan.t)
    assert np.all(speed <= p.speed * (1 + 1e-9))
    area = area_from_config(cfg)
    assert np.all(area.contains(plan.path[:, :2], region=True))
    _, readings = plan.readings(prob.sensor, prob.rate)
    assert np.all(area.contains(readings.footprint.centres(), region=True))


@pytest.mark.parametrize("static", [0, 3])
def test_horizon_one_is_greedy_mi_decision_for_decision(static: int) -> None:
    prob = _problem(SMALL.with_values(planner={"rings": 2}), static)
    mi = GreedyPlanner("mi").plan(prob)
    one = HorizonPlanner(1).plan(prob)
    np.testing.assert_array_equal(one.t, mi.t)
    np.testing.assert_array_equal(one.path, mi.path)
    np.testing.assert_array_equal(one.gains, mi.gains)


def test_longer_horizon_plans_another_path() -> None:
    # the test above would pass for a planner ignoring its horizon; this one would not
    prob = _problem(SMALL)
    assert not np.array_equal(HorizonPlanner(1).plan(prob).path, HorizonPlanner(4).plan(prob).path)


def test_the_configured_horizon_is_used_and_the_same_problem_gives_the_same_plan() -> None:
    cfg = SMALL.with_values(planner={"horizon": 3})
    prob = _problem(cfg)
    a, b = HorizonPlanner().plan(prob), HorizonPlanner(3).plan(prob)
    np.testing.assert_array_equal(a.path, b.path)
    np.testing.assert_array_equal(a.t, b.t)


@settings(
    max_examples=10,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(
    speed=st.floats(0.1, 2.0),
    budget=st.floats(0.3, 4.0),
    period=st.floats(0.25, 2.0),
    corner=st.tuples(st.floats(0.0, 0.8), st.floats(0.0, 0.8)),
    extent=st.tuples(st.floats(0.1, 1.2), st.floats(0.1, 1.2)),
    where=st.tuples(st.floats(0.0, 1.0), st.floats(0.0, 1.0)),
    horizon=st.integers(1, 4),
    candidates=st.integers(1, 12),
    rings=st.integers(1, 3),
)
def test_budget_speed_and_region_are_never_exceeded(
    speed: float,
    budget: float,
    period: float,
    corner: tuple[float, float],
    extent: tuple[float, float],
    where: tuple[float, float],
    horizon: int,
    candidates: int,
    rings: int,
) -> None:
    lo = np.array(corner)
    hi = np.minimum(lo + np.array(extent), 2.0)
    start = lo + np.array(where) * (hi - lo)
    cfg = SMALL.with_values(
        area={"flight_region": (tuple(lo), tuple(hi))},
        platform={
            "speed": speed,
            "budget_s": budget,
            "decision_period_s": period,
            "start": tuple(start),
        },
        planner={"candidates": candidates, "rings": rings},
    )
    prob = _problem(cfg)
    # every candidate of the horizon planner: the rivals, receding-horizon MI (horizon > 1),
    # every splice, screened or confirmed, and the relays (horizon > 1)
    cands = HedgePlanner(horizon).candidates(prob)
    assert any(c.label.startswith("receding") for c in cands) == (horizon > 1)
    for c in cands:
        _check_limits(cfg, prob, c.plan)


def test_segments_stop_at_the_region_edge_and_keep_the_first_move() -> None:
    prob = _problem(SMALL)
    here = np.array([1.25, 1.0])
    cand = np.array([[1.375, 1.0], [1.125, 1.0], [1.75, 1.0]])  # east, west, east outside
    pts, owner = HorizonPlanner.segments(prob, here, cand, 4)
    # the region is x in [0.3, 1.7]: east keeps 1.375, 1.5, 1.625 (1.75 is out), west all
    # four, and the third, outside already, only itself
    np.testing.assert_array_equal(owner, [0, 0, 0, 1, 1, 1, 1, 2])
    np.testing.assert_array_equal(pts[:, 0], [1.375, 1.5, 1.625, 1.125, 1.0, 0.875, 0.75, 1.75])


def test_segment_rates_are_the_best_prefix_means() -> None:
    rng = np.random.default_rng(3)
    lengths = [1, 4, 2, 5]
    owner = np.repeat(np.arange(len(lengths)), lengths)
    gain = rng.uniform(0.0, 2.0, owner.size)
    got = segment_rates(gain, owner)
    at = np.cumsum([0, *lengths])
    # from the definition: every prefix's mean, by explicit loops
    want = [
        max(sum(gain[at[i] : at[i] + k]) / k for k in range(1, lengths[i] + 1))
        for i in range(len(lengths))
    ]
    np.testing.assert_allclose(got, want, rtol=1e-15)


def _results(rmse: np.ndarray) -> Results:
    statics, planners = (0,), ("grid", "mi", "horizon")
    return Results(
        statics,
        planners,
        np.arange(rmse.shape[-1], dtype=float),
        rmse,
        {},
        {},
        {},
        {},
        np.zeros(rmse.shape[2], dtype=np.int64),
        np.zeros((1, 3, 1, 2)),
    )


def test_margin_is_the_paired_difference_to_the_best_other_planner() -> None:
    rng = np.random.default_rng(11)
    runs = 50
    base = rng.normal(2.0, 0.5, (runs, 3))
    grid = base + np.array([0.0, 0.5, -0.3])  # best other at t = 0, then mi, then grid
    mi = base + np.array([0.4, 0.0, 0.3])
    mine = base + np.array([0.0, -0.2, 0.0]) + rng.normal(0, 0.05, (runs, 3))
    rmse = np.stack([grid, mi, mine])[None]  # (static, planner, run, time)
    rows = margins(_results(rmse), "horizon")
    assert [r["best_other"] for r in rows] == ["grid", "mi", "grid"]
    for k, rival in enumerate((grid, mi, grid)):
        d = mine[:, k] - rival[:, k]
        assert rows[k]["difference_degC"] == pytest.approx(d.mean(), rel=1e-12)
        assert rows[k]["se_degC"] == pytest.approx(d.std(ddof=1) / np.sqrt(runs), rel=1e-12)
    assert rows[1]["verdict"] == "ahead"


def test_verdicts_need_two_standard_errors() -> None:
    assert verdict(-0.21, 0.1) == "ahead"
    assert verdict(0.21, 0.1) == "behind"
    assert verdict(-0.19, 0.1) == verdict(0.19, 0.1) == "level"
