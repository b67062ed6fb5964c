"""Local search on the horizon planner's best candidate (``planning/planners/refine.py``):
its screened curves against conditioning from the definition, its paths against the
platform's limits, and its search against its own objective."""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import numpy as np
import pytest

from fieldsense.config import Config
from fieldsense.geometry.poses import NADIR, Poses
from fieldsense.gp.prior import prior_from_config
from fieldsense.gp.spectral import SpectralPosterior
from fieldsense.planning.mission import problem
from fieldsense.planning.planners.base import Plan, Problem
from fieldsense.planning.planners.greedy import GreedyPlanner
from fieldsense.planning.planners.hedge import Expected, decision_times
from fieldsense.planning.planners.refine import (
    DRAWS,
    EXCESS,
    KEEP,
    MARGIN,
    SCREEN,
    MeanRMSE,
    Refinement,
    _Centres,
    _Exact,
    _flown,
    _low_rank,
    _Search,
    _Weights,
    refine,
)
from fieldsense.sensing.readings import Readings, observe
from fieldsense.sensing.sensors import Footprint, InfraredSensor

# tests/test_hedge.py's SPLICED setting: 2 x 2 m, 5 Hz, 8 s at 0.5 m/s, a strict score region
CFG = Config().with_values(
    area={"size": (2.0, 2.0), "resolution": 0.1, "flight_region": ((0.3, 0.3), (1.7, 1.7))},
    platform={"start": (1.0, 1.0), "budget_s": 8.0, "speed": 0.5},
    sensor={"rate_hz": 5.0},
    static={"candidate_spacing": 0.25},
    planner={"horizon": 1},
    study={"score_region": [[0.2, 0.4], [1.9, 1.6]]},
)


DEFAULT = Config()
"""The default study's arena, sensor and 120 s flight, without static nodes."""


def _search(cfg: Config = CFG) -> tuple[Problem, Expected, _Search, np.ndarray]:
    prob = problem(cfg, prior_from_config(cfg))
    expected = Expected(prob)
    times = decision_times(cfg.platform.budget_s, cfg.platform.decision_period_s)
    best = np.full(len(times), expected.rmse(prob.prior))  # any positive curve to beat
    return prob, expected, _Search(prob, expected, times, best), times


def _readings(search: _Search, plan: Plan) -> tuple[np.ndarray, Readings]:
    """The screened readings of ``plan`` with their footprints (what the template stands
    for)."""
    t, r = plan.readings(search.problem.sensor, search.problem.rate, SCREEN)
    return t, replace(r, noise_var=r.noise_var / SCREEN)


def test_template_features_equal_the_basis_features_of_the_footprints() -> None:
    prob, _, search, _ = _search()
    assert search.template is not None
    rng = np.random.default_rng(3)
    centres = rng.uniform(0.3, 1.7, (50, 2))
    poses = Poses(np.column_stack([centres, np.full(50, 1.8)]), np.tile(NADIR, (50, 1)))
    fp = observe(prob.sensor, poses).footprint
    assert isinstance(prob.prior, SpectralPosterior)
    basis = prob.prior.basis
    # oracle: the basis' own features, summed over each footprint's quadrature points
    np.testing.assert_allclose(
        search.template.features(basis, centres), basis.features(fp), rtol=0, atol=1e-12
    )
    assert search.template.features(basis, np.zeros((0, 2))).shape == (0, basis.size)


class _Tilted(InfraredSensor):
    """An infrared sensor whose quadrature weights lean with x: no footprint template."""

    def footprint(self, poses: Poses) -> Footprint:
        fp = super().footprint(poses)
        w = fp.weights * (1.0 + 0.1 * fp.points[..., 0])
        return Footprint(fp.points, w / w.sum(axis=1, keepdims=True))


def test_a_footprint_that_is_not_one_pattern_moved_is_read_whole() -> None:
    prob, expected, search, times = _search()
    tilted = replace(prob, sensor=_Tilted())
    other = _Search(tilted, expected, times, search.best)
    assert other.template is None
    plan = other.flown(GreedyPlanner("mi").plan(prob).path[:, :2], "mi")
    _, r = other.readings(plan)
    assert isinstance(r, Readings)
    # and its curve is the directions' curve of those footprints (the tilted weights)
    _, curve = other.states(plan)
    t, whole = plan.readings(tilted.sensor, tilted.rate, SCREEN)
    whole = replace(whole, noise_var=whole.noise_var / SCREEN)
    ends = np.searchsorted(t, times[1:] + 1e-9)
    root = other.root
    assert isinstance(root, _Weights)
    np.testing.assert_allclose(curve[1:], [p.rmse() for p in root.walk(whole, ends)], rtol=1e-12)


def test_screened_readings_are_every_eighth_with_an_eighth_of_the_noise() -> None:
    prob, _, search, _ = _search()
    plan = search.flown(GreedyPlanner("mi").plan(prob).path[:, :2], "mi")
    t, r = search.readings(plan)
    assert isinstance(r, _Centres)
    full_t, full_r = plan.readings(prob.sensor, prob.rate)
    np.testing.assert_array_equal(t, full_t[::8])
    np.testing.assert_allclose(r.centres, full_r[::8].footprint.centres(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.noise_var, full_r.noise_var[::8] / 8)
    after, rest = search.readings(plan, 3.0)
    assert isinstance(rest, _Centres)
    np.testing.assert_array_equal(after, t[t > 3.0])
    np.testing.assert_array_equal(rest.centres, r.centres[t > 3.0])


def test_low_rank_curve_equals_the_posterior_in_the_directions_from_the_definition() -> None:
    prob, _, search, times = _search()
    plan = search.flown(GreedyPlanner("mi").plan(prob).path[:, :2], "mi")
    t, r = search.readings(plan)
    ends = np.searchsorted(t, times[1:] + 1e-9)
    root = search.root
    assert isinstance(root, _Weights)
    fast = np.array(list(_low_rank(root, r, ends)))
    walked = np.array([p.rmse() for p in root.walk(r, ends)])
    # oracle: the information form in the directions, z ~ N(0, I) a priori, for each prefix
    h, noise = root.d.features(r), root.d.noise(r)
    slow = []
    for end in ends:
        g = h[:end]
        cov = np.linalg.inv(np.eye(len(root.sigma)) + g.T @ (g / noise[:end, None]))
        slow.append(math.sqrt(root.d.lam @ np.diag(cov) + root.d.tail))
    np.testing.assert_allclose(fast, slow, rtol=1e-10)
    np.testing.assert_allclose(walked, slow, rtol=1e-10)


def test_scored_directions_give_the_solvers_curve_to_their_truncation() -> None:
    prob, expected, search, times = _search(DEFAULT)
    root = search.root
    assert isinstance(root, _Weights)
    # the dropped directions carry at most KEEP of the prior's scored mean variance
    prior_var = expected.rmse(prob.prior) ** 2
    assert root.d.tail <= KEEP * prior_var * (1 + 1e-9)
    assert root.rmse() == pytest.approx(expected.rmse(prob.prior), rel=1e-12)
    plan = search.flown(GreedyPlanner("entropy").plan(prob).path[:, :2], "entropy")
    _, curve = search.states(plan)
    # oracle: the solver's own update, batch by batch, and the mean variance over the cells
    t, r = _readings(search, plan)
    ends = np.searchsorted(t, times[1:] + 1e-9)
    post, start, slow = prob.prior, 0, []
    for end in ends:
        post, start = post.condition(r[start:end]), int(end)
        slow.append(math.sqrt(post.mean_variance(prob.area, expected.mask, expected.gram)))
    # measured 3.5e-5 at the end of the default 120 s flight (KEEP = 1e-7)
    np.testing.assert_allclose(curve[1:], slow, rtol=2e-4)


def test_a_move_scores_the_same_from_its_cache_as_from_the_prior() -> None:
    prob, expected, search, _ = _search()
    plan = search.flown(GreedyPlanner("entropy").plan(prob).path[:, :2], "entropy")
    cache, curve = search.states(plan)
    move = (3.0, 2.0, np.array([0.2, -0.1]))
    a = search.bent(plan, cache, curve, math.inf, move)
    assert a is not None
    _, whole = search.states(a[1])
    assert a[0] == pytest.approx(search.objective(whole), rel=1e-10)
    # any solver: conditioning on the footprints, the same move and path, the same score
    generic = _Search(prob, expected, search.times, search.best)
    generic.root, generic.template = _Exact(prob.prior, expected), None
    g_cache, g_curve = generic.states(plan)
    b = generic.bent(plan, g_cache, g_curve, math.inf, move)
    assert b is not None
    np.testing.assert_array_equal(a[1].path, b[1].path)
    _, g_whole = generic.states(b[1])
    assert b[0] == pytest.approx(generic.objective(g_whole), rel=1e-10)
    assert a[0] == pytest.approx(b[0], rel=1e-4)  # the directions' truncation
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


def test_the_objective_charges_the_times_within_the_margin() -> None:
    """``J = max r + EXCESS mean max(r - (1 - MARGIN), 0)`` from its definition: a time
    level with the rivals' best costs, one more than ``MARGIN`` ahead does not."""
    prob, expected, _, times = _search()
    best = np.linspace(1.0, 2.0, len(times))
    search = _Search(prob, expected, times, best)
    r = np.full(len(times) - 1, 0.9)
    r[3], r[7] = 1.0, 1.02  # one time level, one 2 % behind
    curve = np.concatenate([[best[0]], r * best[1:]])
    n = len(r)
    want = 1.02 + EXCESS * (MARGIN + (0.02 + MARGIN)) / n
    assert search.objective(curve) == pytest.approx(want, rel=1e-12)
    assert 0 < MARGIN < 0.1


def test_a_refinement_run_in_parts_is_the_refinement_run_at_once() -> None:
    """Rounds run in several calls draw the same moves (one generator), and a new curve to
    beat rescores the current path against it."""
    prob, expected, search, times = _search()
    start = GreedyPlanner("mi").plan(prob)
    _, curve = search.states(search.flown(start.path[:, :2], "mi"))
    best = curve * 0.97
    best[0] = curve[0]
    with ThreadPoolExecutor(2) as pool:
        whole = refine(prob, expected, times, best, start, 40, pool)
        parts = Refinement(prob, expected, times, best, start, pool)
        parts.run(15)
        parts.run(25)
        assert parts.rounds == 40
        np.testing.assert_array_equal(parts.result().plan.path, whole.plan.path)
        assert parts.result().end == whole.end
        other = best * 1.01
        parts.retarget(other)
        _, final = _Search(prob, expected, times, other).states(parts.result().plan)
        want = _Search(prob, expected, times, other).objective(final)
        assert parts.current == pytest.approx(want, rel=1e-12)
        assert parts.current < whole.end  # 1 % more room: a lower objective


def test_mean_rmse_over_fields_matches_fields_drawn_from_a_dense_posterior() -> None:
    prob, expected, _, times = _search()
    metric = MeanRMSE.of(prob, expected, times)
    assert metric is not None
    plan = GreedyPlanner("entropy").plan(prob)
    mean_sq, mean = metric.curves(plan)
    # the scored directions' truncation (as in the test above: measured 1.2e-4 here)
    np.testing.assert_allclose(mean_sq, expected.curve(plan, times, prob.prior, 0.0), rtol=2e-4)
    assert np.all(mean < mean_sq)  # Jensen: E[sqrt(MSE)] < sqrt(E[MSE])
    # oracle: the dense GP (covariances from the kernel, no basis) conditioned on the plan's
    # readings; the squared error over the scored cells of fields drawn from it, by its
    # eigenvalues, over 200,000 draws
    dense = prior_from_config(CFG.with_values(solver={"method": "dense"}))
    cells = prob.area.cells[expected.mask.ravel()]
    fp = Footprint(cells[:, None, :], np.ones((len(cells), 1)))
    t, readings = plan.readings(prob.sensor, prob.rate)
    rng = np.random.default_rng(7)
    for k in (len(times) // 2, len(times) - 1):
        post = dense.condition(readings[: int(np.searchsorted(t, times[k] + 1e-9))])
        ev = np.clip(np.linalg.eigvalsh(post.covariance(fp) / len(cells)), 0.0, None)
        rmse = np.sqrt(rng.standard_normal((200_000, len(ev))) ** 2 @ ev)
        # the metric's own error: its 4,000 draws, the truncation and the basis' kernel
        # error (2e-4 and 1e-4 of the curve, the tests above and tests/test_hedge.py)
        se = float(np.std(rmse)) * math.sqrt(1 / 200_000 + 1 / DRAWS)
        assert abs(mean[k] - rmse.mean()) <= 4 * se + 3e-4 * rmse.mean()
