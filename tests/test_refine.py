"""Local search on the horizon planner's best candidate (``planning/planners/refine.py``):
its screened curves against conditioning from the definition, its paths against the
platform's limits, and its search against its own objective."""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from fieldsense.config import Config
from fieldsense.gp.prior import prior_from_config
from fieldsense.gp.spectral import SpectralPosterior
from fieldsense.planning.mission import problem
from fieldsense.planning.planners.base import Problem
from fieldsense.planning.planners.greedy import GreedyPlanner
from fieldsense.planning.planners.hedge import Expected, decision_times
from fieldsense.planning.planners.refine import _flown, _low_rank, _Search, refine

# tests/test_hedge.py's SPLICED setting: 2 x 2 m, 5 Hz, 8 s at 0.5 m/s, a strict score region
CFG = Config().with_values(
    area={"size": (2.0, 2.0), "resolution": 0.1, "flight_region": ((0.3, 0.3), (1.7, 1.7))},
    platform={"start": (1.0, 1.0), "budget_s": 8.0, "speed": 0.5},
    sensor={"rate_hz": 5.0},
    static={"candidate_spacing": 0.25},
    planner={"horizon": 1},
    study={"score_region": [[0.2, 0.4], [1.9, 1.6]]},
)


def _search(cfg: Config = CFG) -> tuple[Problem, Expected, _Search, np.ndarray]:
    prob = problem(cfg, prior_from_config(cfg))
    expected = Expected(prob)
    times = decision_times(cfg.platform.budget_s, cfg.platform.decision_period_s)
    best = np.full(len(times), expected.rmse(prob.prior))  # any positive curve to beat
    return prob, expected, _Search(prob, expected, times, best), times


def test_low_rank_curve_equals_conditioning_from_the_definition() -> None:
    prob, expected, search, times = _search()
    plan = search.flown(GreedyPlanner("mi").plan(prob).path[:, :2], "mi")
    t, r = search.readings(plan)
    ends = np.searchsorted(t, times[1:] + 1e-9)
    assert isinstance(prob.prior, SpectralPosterior)
    assert search.gram is not None
    fast = np.array(list(_low_rank(prob.prior, search.gram, search.cells, r, 0, ends)))
    # oracle: the solver's own update, batch by batch, and the mean variance over the cells
    post, start, slow = prob.prior, 0, []
    for end in ends:
        post, start = post.condition(r[start:end]), int(end)
        slow.append(math.sqrt(post.mean_variance(prob.area, expected.mask)))
    np.testing.assert_allclose(fast, slow, rtol=1e-10)
    # the screened readings: every SCREEN-th of the plan's, noise variance / SCREEN
    full_t, full_r = plan.readings(prob.sensor, prob.rate)
    np.testing.assert_array_equal(t, full_t[::8])
    np.testing.assert_array_equal(r.footprint.centres(), full_r[::8].footprint.centres())
    np.testing.assert_allclose(r.noise_var, full_r.noise_var[::8] / 8)


def test_a_move_scores_the_same_without_the_low_rank_evaluation() -> None:
    prob, expected, search, _ = _search()
    plan = search.flown(GreedyPlanner("entropy").plan(prob).path[:, :2], "entropy")
    cache, curve = search.states(plan)
    generic = _Search(prob, expected, search.times, search.best)
    generic.gram = None  # condition as the other solvers do
    g_cache, g_curve = generic.states(plan)
    np.testing.assert_allclose(curve, g_curve, rtol=1e-10)
    move = (3.0, 2.0, np.array([0.2, -0.1]))
    a = search.bent(plan, cache, curve, math.inf, move)
    b = generic.bent(plan, g_cache, g_curve, math.inf, move)
    assert a is not None
    assert b is not None
    assert a[0] == pytest.approx(b[0], rel=1e-10)
    np.testing.assert_array_equal(a[1].path, b[1].path)
    # the curve from the move's cached posterior on equals the bent path's from the prior
    _, whole = search.states(a[1])
    assert a[0] == pytest.approx(search.objective(whole), rel=1e-10)
    # a move is abandoned once its curve is over the objective it has to beat
    assert search.bent(plan, cache, curve, 1e-6, move) is None


@pytest.mark.parametrize("seed", range(20))
def test_flown_paths_keep_the_speed_the_budget_the_region_and_the_start(seed: int) -> None:
    rng = np.random.default_rng(seed)
    lo, hi = np.array([0.3, 0.3]), np.array([1.7, 1.7])
    points = np.vstack([[1.0, 1.0], rng.uniform(-0.5, 2.5, (rng.integers(2, 30), 2))])
    speed, budget = float(rng.uniform(0.1, 2.0)), float(rng.uniform(1.0, 60.0))
    plan = _flown(points, lo, hi, speed, budget, 1.8, "x")
    legs = np.linalg.norm(np.diff(plan.path[:, :2], axis=0), axis=1)
    np.testing.assert_allclose(legs / np.diff(plan.t), speed, rtol=1e-9)  # flown at speed
    assert plan.t[0] == 0.0
    assert plan.t[-1] <= budget + 1e-9
    assert np.all(plan.path[:, :2] >= lo - 1e-12)
    assert np.all(plan.path[:, :2] <= hi + 1e-12)
    np.testing.assert_array_equal(plan.path[0, :2], [1.0, 1.0])
    np.testing.assert_array_equal(plan.path[:, 2], 1.8)
    # the whole budget is flown, unless the path ran into a corner of the region
    end = plan.path[-1, :2]
    corner = np.all((np.abs(end - lo) < 1e-9) | (np.abs(end - hi) < 1e-9))
    assert plan.t[-1] == pytest.approx(budget, abs=1e-9) or corner


def test_refinement_only_lowers_its_objective_and_keeps_the_start() -> None:
    prob, expected, search, times = _search()
    start = GreedyPlanner("mi").plan(prob)
    mi = search.flown(start.path[:, :2], "mi")
    _, curve = search.states(mi)
    best = curve * 0.97  # a rival 3 % ahead everywhere: there is something to gain
    best[0] = curve[0]
    with ThreadPoolExecutor(2) as pool:
        out = refine(prob, expected, times, best, start, 40, pool)
        again = refine(prob, expected, times, best, start, 40, pool)
        other = refine(prob, expected, times, best, start, 40, pool, seed=1)
    assert out.kept > 0
    assert out.end < out.start
    np.testing.assert_array_equal(out.plan.path, again.plan.path)  # seeded: reproducible
    assert other.end < other.start
    assert not np.array_equal(other.plan.path, out.plan.path)  # another seed, other moves
    np.testing.assert_array_equal(out.plan.path[0], start.path[0])
    scorer = _Search(prob, expected, times, best)
    _, final = scorer.states(out.plan)
    assert out.end == pytest.approx(scorer.objective(final), rel=1e-12)
