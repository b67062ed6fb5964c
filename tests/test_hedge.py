"""The whole-flight hedging planner (``--planner horizon``): its expected-RMSE curves against
a dense posterior built from the definition, its choice, its splices and its rivals."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from fieldsense.config import Config
from fieldsense.gp.prior import area_from_config, prior_from_config
from fieldsense.planning.mission import make_planner, problem
from fieldsense.planning.planners.base import Plan, Problem
from fieldsense.planning.planners.greedy import GreedyPlanner
from fieldsense.planning.planners.grid import GridPlanner
from fieldsense.planning.planners.hedge import (
    RELAY_ROUND,
    RELAYS,
    STARTS,
    TIE,
    Candidate,
    Expected,
    HedgePlanner,
    _Recorder,
    _relay,
    _relay_times,
    continuation,
    decision_times,
    means_best,
    spoken,
    trial_rounds,
    worst_ratio,
)
from fieldsense.planning.planners.horizon import HorizonPlanner
from fieldsense.planning.planners.refine import MeanRMSE

# The small setting of tests/test_horizon.py (2 x 2 m, 5 Hz), the defaults' physics.
SMALL = Config().with_values(
    area={"size": (2.0, 2.0), "resolution": 0.1, "flight_region": ((0.3, 0.3), (1.7, 1.7))},
    platform={"start": (1.0, 1.0), "budget_s": 6.0},
    sensor={"rate_hz": 5.0},
    static={"candidate_spacing": 0.25},
    planner={"horizon": 1},
)


def _problem(cfg: Config) -> Problem:
    return problem(cfg, prior_from_config(cfg))


def _dense_curve(cfg: Config, plan: Plan, mask: np.ndarray) -> np.ndarray:
    """Oracle: the dense GP (covariances from the kernel, no basis) conditioned from the
    prior on the plan's readings up to each decision time, averaged over ``mask``."""
    dense = prior_from_config(cfg.with_values(solver={"method": "dense"}))
    prob = problem(cfg, dense)
    area = area_from_config(cfg)
    times, readings = plan.readings(prob.sensor, prob.rate)
    out = []
    for t in decision_times(cfg.platform.budget_s, cfg.platform.decision_period_s):
        k = int(np.searchsorted(times, t + 1e-9, side="right"))
        out.append(math.sqrt(dense.condition(readings[:k]).mean_variance(area, mask)))
    return np.array(out)


# long and fast enough for the grid to cover something after a switch
SPLICED = SMALL.with_values(
    platform={"budget_s": 8.0, "speed": 0.5}, study={"score_region": [[0.2, 0.4], [1.9, 1.6]]}
)


@pytest.fixture(scope="module")
def small() -> tuple[Problem, list[Candidate]]:
    prob = _problem(SPLICED)
    return prob, HedgePlanner().candidates(prob)


def test_exact_curves_match_a_dense_posterior_from_the_definition(
    small: tuple[Problem, list[Candidate]],
) -> None:
    prob, cands = small
    cfg = SPLICED
    mask = Expected(prob).mask
    assert 0 < mask.sum() < mask.size  # the score region is a strict subset of the area
    exact = [c for c in cands if c.exact]
    assert {c.label for c in exact} >= {"mi", "entropy", "grid"}
    assert any(c.switch is not None for c in exact)  # at least one confirmed splice
    splice = next(c for c in exact if c.switch is not None)
    for c in (exact[0], next(c for c in exact if c.label == "grid"), splice):
        # tolerance: the spectral basis' kernel error is 1e-6 of the sill (solver.tolerance)
        np.testing.assert_allclose(c.curve, _dense_curve(cfg, c.plan, mask), rtol=1e-4)


def test_the_flown_plan_has_the_smallest_worst_ratio_to_the_rivals_best(
    small: tuple[Problem, list[Candidate]],
) -> None:
    _, cands = small
    rivals = [c for c in cands if c.label in ("mi", "entropy", "grid")]
    best = np.min([c.curve for c in rivals], axis=0)
    for c in cands:
        if c.exact:  # from the definition, by an explicit loop over the times t > 0
            assert c.score == pytest.approx(max(c.curve[k] / best[k] for k in range(1, len(best))))
        else:
            assert c.score == math.inf  # screened only: never flown
    assert all(r.score >= 1.0 - 1e-12 for r in rivals)
    # [planner] horizon = 1 (SMALL's): no receding candidate (it would be greedy MI again)
    assert not any(c.label.startswith("receding") for c in cands)
    least, rival = min(c.rank for c in cands), min(r.rank for r in rivals)
    assert least <= cands[0].rank <= min(least + TIE, rival)
    assert worst_ratio(best, best) == 1.0


def test_exact_candidates_are_ranked_by_the_mean_rmse_over_fields(
    small: tuple[Problem, list[Candidate]],
) -> None:
    prob, cands = small
    times = decision_times(SPLICED.platform.budget_s, SPLICED.platform.decision_period_s)
    metric = MeanRMSE.of(prob, Expected(prob), times)
    assert metric is not None  # a spectral prior of known mean
    rivals = [c for c in cands if c.label in ("mi", "entropy", "grid")]
    for c in cands:
        if c.exact and math.isfinite(c.score):
            assert c.mean is not None
            # the metric's curve of the candidate's own plan, against the rivals' best
            np.testing.assert_allclose(c.mean, metric.curves(c.plan)[1], rtol=1e-12)
            best = np.min([r.mean for r in rivals if r.mean is not None], axis=0)
            assert c.rank == c.mean_score == pytest.approx(worst_ratio(c.mean, best), rel=1e-12)
        else:
            assert c.mean is None
            assert c.rank == c.score == math.inf
    assert all(r.rank >= 1.0 - 1e-12 for r in rivals)
    assert [c.rank for c in cands[1:]] == sorted(c.rank for c in cands[1:])


def test_splices_follow_their_rival_then_cover_within_the_budget(
    small: tuple[Problem, list[Candidate]],
) -> None:
    prob, cands = small
    p = prob.platform
    area = prob.area
    by_label = {c.label: c for c in cands}
    splices = [c for c in cands if c.switch is not None]
    assert splices
    for c in splices:
        base = by_label[c.label.split(" to ")[0]].plan
        s = c.switch
        assert s is not None
        before = np.linspace(0.0, s, 23)
        np.testing.assert_allclose(c.plan.positions(before), base.positions(before), atol=1e-12)
        assert c.plan.t[-1] <= p.budget_s + 1e-9
        speed = np.linalg.norm(np.diff(c.plan.path[:, :2], axis=0), axis=1) / np.diff(c.plan.t)
        assert np.all(speed <= p.speed * (1 + 1e-9))
        assert np.all(area.contains(c.plan.path[:, :2], region=True))
        assert not np.array_equal(c.plan.path, base.path)


def test_the_rivals_are_the_other_planners_plans() -> None:
    cfg = SMALL.with_values(planner={"horizon": 3, "candidates": 8}, platform={"budget_s": 3.0})
    prob = _problem(cfg)
    cands = HedgePlanner().candidates(prob)
    chosen = make_planner("horizon").plan(prob)  # the configured planner, planned again
    np.testing.assert_array_equal(chosen.path, cands[0].plan.path)
    np.testing.assert_array_equal(chosen.t, cands[0].plan.t)
    assert chosen.planner == "horizon"
    # the spectral prior of known mean: scored by the study's metric, the mean RMSE over fields
    assert cands[0].mean is not None
    assert chosen.note.startswith(f"flies {spoken(cands[0].label)}: mean RMSE over fields at most ")
    assert f"{cands[0].rank:.3f} x the best of greedy MI, entropy and the grid" in chosen.note
    by_label = {c.label: c.plan for c in cands}
    for label, plan in (
        ("mi", GreedyPlanner("mi").plan(prob)),
        ("entropy", GreedyPlanner("entropy").plan(prob)),
        ("grid", GridPlanner().plan(prob)),
        ("receding MI (H = 3)", HorizonPlanner(3).plan(prob)),
    ):
        np.testing.assert_array_equal(by_label[label].path, plan.path)
        np.testing.assert_array_equal(by_label[label].t, plan.t)


def test_a_horizon_below_one_is_refused() -> None:
    with pytest.raises(ValueError, match="horizon must be >= 1"):
        HedgePlanner(0)


def test_the_plan_is_the_same_in_one_thread_as_in_several(
    small: tuple[Problem, list[Candidate]],
) -> None:
    prob, cands = small  # planned with the default threads (one per core, at most four)
    assert HedgePlanner().thread_count(prob) == min(4, os.cpu_count() or 1)
    alone = HedgePlanner(threads=1).candidates(prob)
    three = HedgePlanner(threads=3).candidates(prob)
    for other in (alone, three):
        assert [c.label for c in other] == [c.label for c in cands]
        for a, b in zip(other, cands, strict=True):
            assert a.score == b.score
            assert a.exact == b.exact
            np.testing.assert_array_equal(a.plan.path, b.plan.path)
            np.testing.assert_array_equal(a.curve, b.curve)


def test_other_solvers_plan_in_one_thread() -> None:
    dense = SMALL.with_values(solver={"method": "dense"})
    prob = problem(dense, prior_from_config(dense))
    assert HedgePlanner(threads=4).thread_count(prob) == 1
    with pytest.raises(ValueError, match="threads must be >= 1"):
        HedgePlanner(threads=0)


# SPLICED with receding-horizon MI (H = 2), 12 s: the relays are candidates, one is flown
# and the others are abandoned
RELAYED = SPLICED.with_values(planner={"horizon": 2}, platform={"budget_s": 12.0})


@pytest.fixture(scope="module")
def relayed() -> tuple[Problem, list[Candidate]]:
    prob = _problem(RELAYED)
    return prob, HedgePlanner().candidates(prob)


def _relays(cands: list[Candidate]) -> list[Candidate]:
    return [c for c in cands if c.relay is not None]


def _unpruned(prob: Problem, cands: list[Candidate], t1: float, t2: float) -> Candidate:
    """The relay ``(t1, t2)`` planned whole, never abandoned."""
    mi = next(c for c in cands if c.label == "mi")
    expected = Expected(prob)
    times = decision_times(prob.platform.budget_s, prob.platform.decision_period_s)
    rec = _Recorder(expected, (t1,), list(mi.curve))
    times_mi, readings = mi.plan.readings(prob.sensor, prob.rate)
    rec.states[t1] = prob.prior.condition(readings[: int(np.searchsorted(times_mi, t1 + 1e-9))])
    best = np.min([c.curve for c in cands if c.label in ("mi", "entropy", "grid")], axis=0)
    last = (HorizonPlanner(2), "receding MI (H = 2)")
    out = _relay(prob, expected, times, best, math.inf, (mi.plan, rec), t1, t2, last, _no_tick)
    assert out is not None
    return out


def _no_tick(_: int, __: int) -> None:
    pass


def test_relays_fly_greedy_mi_then_entropy_then_receding_mi(
    relayed: tuple[Problem, list[Candidate]],
) -> None:
    prob, cands = relayed
    times = decision_times(prob.platform.budget_s, prob.platform.decision_period_s)
    # 12 s budget, 1 s decisions, each time the decision nearest RELAYS' fractions, the
    # earlier of two as near: (1/3, 1/12) -> 4 s, 5 s; (1/3, 0) -> 4 s; (7/24, 1/12) ->
    # 3 s (3.5), 4 s (4.5); (1/4, 0) -> 3 s
    flown = {c.relay: c for c in _relays(cands)}
    pairs = _relay_times(times, RELAYS)
    assert pairs == [(4.0, 5.0), (4.0, 4.0), (3.0, 4.0), (3.0, 3.0)]
    assert any(p in flown for p in pairs)
    assert not all(p in flown for p in pairs)
    mi = next(c.plan for c in cands if c.label == "mi")
    bound = min(c.score for c in cands if c.relay is None and c.exact and not c.refined)
    for r, (t1, t2) in enumerate(pairs):
        c = _unpruned(prob, cands, t1, t2)
        leg = f", entropy to {t2:g} s" if t2 > t1 else ""
        assert c.label == f"mi to {t1:g} s{leg}, then receding MI (H = 2)"
        before = np.linspace(0.0, t1, 17)
        np.testing.assert_allclose(c.plan.positions(before), mi.positions(before), atol=1e-12)
        # from t1, greedy entropy planned from the posterior given MI's readings up to t1
        times_mi, readings = mi.readings(prob.sensor, prob.rate)
        post = prob.prior.condition(readings[: int(np.searchsorted(times_mi, t1 + 1e-9))])
        if t2 > t1:
            ent = continuation(prob, mi, t1, post, GreedyPlanner("entropy"))
            assert ent is not None
            within = np.linspace(t1, t2, 9)
            np.testing.assert_allclose(c.plan.positions(within), ent.positions(within), atol=1e-9)
        # from t2, receding-horizon MI from the posterior given the readings up to t2
        rt, rr = c.plan.readings(prob.sensor, prob.rate)
        post2 = prob.prior.condition(rr[: int(np.searchsorted(rt, t2 + 1e-9))])
        rmi = continuation(prob, c.plan, t2, post2, HorizonPlanner(2))
        assert rmi is not None
        after = np.linspace(t2, prob.platform.budget_s, 13)
        np.testing.assert_allclose(c.plan.positions(after), rmi.positions(after), atol=1e-9)
        # a relay is among the candidates unless it is behind the best of the rivals, the
        # splices and the rounds before its own
        if (t1, t2) in flown:
            np.testing.assert_array_equal(flown[(t1, t2)].plan.path, c.plan.path)
            # the same path; its posterior at t1 here is conditioned in one batch, the
            # planner's decision by decision: rounding apart
            assert flown[(t1, t2)].score == pytest.approx(c.score, rel=1e-12)
        else:
            assert c.score > bound
        if r % RELAY_ROUND == RELAY_ROUND - 1:
            done = [flown[p].score for p in pairs[r + 1 - RELAY_ROUND : r + 1] if p in flown]
            bound = min([bound, *done])


def test_relay_curves_are_exact(relayed: tuple[Problem, list[Candidate]]) -> None:
    prob, cands = relayed
    expected = Expected(prob)
    times = decision_times(RELAYED.platform.budget_s, RELAYED.platform.decision_period_s)
    rivals = [c for c in cands if c.label in ("mi", "entropy", "grid")]
    best = np.min([c.curve for c in rivals], axis=0)
    for t1, t2 in _relay_times(times, RELAYS):
        c = _unpruned(prob, cands, t1, t2)
        # the legs' posteriors as they were planned, against the plan's readings
        # conditioned from the prior, and against the dense oracle from the definition
        direct = expected.curve(c.plan, times, prob.prior, 0.0)
        np.testing.assert_allclose(c.curve, direct, rtol=1e-9)
        dense = _dense_curve(RELAYED, c.plan, expected.mask)
        np.testing.assert_allclose(c.curve, dense, rtol=1e-4)
        assert c.score == pytest.approx(worst_ratio(c.curve, best))
    assert cands[0].rank <= min(c.rank for c in cands) + TIE


def test_relays_off_and_out_of_range() -> None:
    prob = _problem(RELAYED)
    assert not _relays(HedgePlanner(relays=0).candidates(prob))
    off = _problem(RELAYED.with_values(planner={"relays": 0}))
    assert not _relays(HedgePlanner().candidates(off))
    assert Config().planner.relays == len(RELAYS)  # the default: every relay
    with pytest.raises(ValueError, match="relays must be in"):
        HedgePlanner(relays=len(RELAYS) + 1)


def test_labels_are_spoken_for_users() -> None:
    assert spoken("mi") == "greedy MI"
    assert spoken("entropy to 84 s, then cover f = 0") == "greedy entropy to 84 s, then cover f = 0"
    assert spoken("mi to 40 s, entropy to 50 s, then receding MI (H = 4)") == (
        "greedy MI to 40 s, entropy to 50 s, then receding MI (H = 4)"
    )
    assert spoken("grid") == "the grid"
    assert spoken("entropy, refined (41 of 600 rounds kept)") == (
        "greedy entropy, refined (41 of 600 rounds kept)"
    )
    assert spoken("receding MI (H = 4)") == "receding MI (H = 4)"


def test_the_refined_candidates_are_the_best_others_after_local_search(
    relayed: tuple[Problem, list[Candidate]],
) -> None:
    prob, cands = relayed
    refined = [c for c in cands if c.refined]
    others = sorted([c for c in cands if not c.refined], key=lambda c: c.rank)
    tops = [c for c in others if math.isfinite(c.rank)][:STARTS]
    assert len(refined) == len(tops) == STARTS
    rounds = RELAYED.planner.refine
    expected = Expected(prob)
    times = decision_times(RELAYED.platform.budget_s, RELAYED.platform.decision_period_s)
    best = np.min([c.curve for c in cands if c.label in ("mi", "entropy", "grid")], axis=0)
    by_label = [sorted(cs, key=lambda c: c.label) for cs in (refined, tops)]
    # every start for the trial's rounds, then one of them (the search's leader) to the end
    trial = trial_rounds(rounds, STARTS)
    assert 0 < trial < rounds
    ran = sorted(int(c.label.rsplit(" of ", 1)[1].split()[0]) for c in refined)
    assert ran == [trial] * (STARTS - 1) + [rounds]
    for r, top in zip(*by_label, strict=True):
        assert r.label.startswith(f"{top.label}, refined (")
        # its curve is exact: the plan's readings from the prior, and the dense oracle
        np.testing.assert_allclose(r.curve, expected.curve(r.plan, times, prob.prior, 0.0))
        np.testing.assert_allclose(r.curve, _dense_curve(RELAYED, r.plan, expected.mask), rtol=1e-4)
        assert r.score == pytest.approx(worst_ratio(r.curve, best), rel=1e-12)
        assert r.mean is not None  # ranked by the mean RMSE over fields, as the others
        assert r.mean_score == pytest.approx(worst_ratio(r.mean, means_best(cands)), rel=1e-12)
        np.testing.assert_array_equal(r.plan.path[0], top.plan.path[0])  # the same start
    # flown: of the ranks within TIE of the smallest (and not above the best rival's), the
    # smallest mean ratio to the rivals' best mean RMSE
    least = min(c.rank for c in cands)
    rival = min(c.rank for c in cands if c.label in ("mi", "entropy", "grid"))
    near = [c for c in cands if c.rank <= min(least + TIE, rival)]
    mean_best = means_best(cands)
    ratio = [float(np.mean(c.mean[1:] / mean_best[1:])) for c in near if c.mean is not None]
    assert len(ratio) == len(near)
    assert cands[0] is near[int(np.argmin(ratio))]
    assert [c.rank for c in cands[1:]] == sorted(c.rank for c in cands[1:])


def test_refinement_off_and_out_of_range() -> None:
    prob = _problem(SPLICED.with_values(planner={"refine": 0}))
    assert not [c for c in HedgePlanner().candidates(prob) if c.refined]
    assert not [c for c in HedgePlanner(refine=0).candidates(_problem(SPLICED)) if c.refined]
    with pytest.raises(ValueError, match="refine must be >= 0"):
        HedgePlanner(refine=-1)
    with pytest.raises(ValueError, match="seed must be >= 0"):
        HedgePlanner(seed=-1)


def test_the_refinement_seed_comes_from_the_configuration() -> None:
    seeded = _problem(SPLICED.with_values(planner={"refine_seed": 1}))
    by_key = [c.plan.path for c in HedgePlanner().candidates(seeded) if c.refined]
    plain = _problem(SPLICED)
    by_argument = [c.plan.path for c in HedgePlanner(seed=1).candidates(plain) if c.refined]
    default = [c.plan.path for c in HedgePlanner().candidates(plain) if c.refined]
    assert len(by_key) == STARTS
    for a, b in zip(by_key, by_argument, strict=True):
        np.testing.assert_array_equal(a, b)
    assert any(not np.array_equal(a, b) for a, b in zip(by_key, default, strict=True))
