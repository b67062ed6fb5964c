"""Online learning during the flight (fieldsense.calibration.online, [planner] learn).

Oracles: the spectral likelihood built from all readings at once (its sums must add over
batches exactly); the greedy planner's own plan (a flight without learning must fly the
same path); and a field drawn from known statistics, on which learning from a range twice
the true one must move toward the truth.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from fieldsense.calibration.fit import FitOptions, default_bounds
from fieldsense.calibration.likelihood import SpectralLikelihood, fit_basis, group_repeats
from fieldsense.calibration.online import start
from fieldsense.cli.main import main
from fieldsense.config import Config, from_mapping
from fieldsense.geometry.poses import Poses
from fieldsense.gp.covariance import CovarianceModel
from fieldsense.gp.fields import GridSampler
from fieldsense.gp.posterior import Posterior
from fieldsense.gp.prior import (
    area_from_config,
    make_prior,
    model_from_config,
    planning_extent,
    prior_from_config,
)
from fieldsense.planning.mission import problem
from fieldsense.planning.planners.greedy import GreedyPlanner
from fieldsense.sensing.readings import Readings, observe, simulate
from fieldsense.sensing.sensors import InfraredSensor
from fieldsense.study.learning import learning_flight

TINY = from_mapping(
    tomllib.loads(
        """
[area]
size = [2.0, 2.0]
resolution = 0.1
flight_region = [[0.2, 0.2], [1.8, 1.8]]
[field]
range = 0.4
sill = 4.0
[sensor]
rate_hz = 10.0
[platform]
start = [1.0, 1.0]
budget_s = 8.0
[planner]
learn = true
learn_period_s = 4.0
"""
    )
)


def test_config_keys_and_defaults() -> None:
    assert Config().planner.learn is False
    assert Config().planner.learn_period_s == 10.0  # the documented default
    assert TINY.planner.learn_period_s == 4.0


def test_spectral_sums_add_over_batches() -> None:
    rng = np.random.default_rng(0)
    xy = rng.uniform(0.2, 1.8, (120, 2))
    r = observe(InfraredSensor(), Poses.nadir(xy, 1.8), rng.normal(30.0, 2.0, 120))
    r = Readings.concat([r, r[:20].with_values(rng.normal(30.0, 2.0, 20))])  # repeats
    lower, upper = np.array([-0.2, -0.2]), np.array([2.2, 2.2])
    fb = fit_basis("gaussian", lower, upper, (0.35, 0.5), 1e-4, 2500)
    assert fb is not None
    x = np.log([4.0, 0.4, 0.3])
    whole = SpectralLikelihood("gaussian", group_repeats(r), fb)(x)
    split = SpectralLikelihood("gaussian", group_repeats(r[:70]), fb)
    parts = split.extended(group_repeats(r[70:]))(x)
    assert parts.value == pytest.approx(whole.value, rel=1e-11)
    assert parts.grad == pytest.approx(whole.grad, rel=1e-9)


def _prior_of(cfg: Config) -> Callable[[CovarianceModel, float], Posterior]:
    lower, upper = planning_extent(cfg)

    def prior(model: CovarianceModel, mean: float) -> Posterior:
        return make_prior(model, lower, upper, mean=mean, mean_std=math.inf)

    return prior


def test_without_learning_the_flight_is_the_greedy_plan() -> None:
    prob = problem(TINY, prior_from_config(TINY))
    area = area_from_config(TINY)
    field = np.zeros(area.shape)
    rng = np.random.default_rng(1)
    trace = learning_flight(
        prob,
        GreedyPlanner("entropy"),
        lambda rd: simulate(field, area, rd, rng),
        _prior_of(TINY),
        None,
        TINY.planner.learn_period_s,
        0.25,
    )
    plan = GreedyPlanner("entropy").plan(prob)
    assert trace.path == pytest.approx(plan.path[:, :2], abs=1e-12)
    assert trace.times == pytest.approx(plan.t)


def test_learning_from_twice_the_range_moves_toward_the_truth() -> None:
    truth = model_from_config(TINY)
    area = area_from_config(TINY)
    field = GridSampler.build(truth, area).sample(np.random.default_rng(3), 1, 30.0)[0]
    wrong = truth.__class__(sill=truth.sill, range=2 * truth.range)
    lower, upper = planning_extent(TINY)
    bounds = default_bounds(np.zeros(2), 2.0, 0.25)
    opts = FitOptions(restarts=1, errors=False)
    learner = start(wrong, 0.25, 30.0, lower, upper, bounds, 2.0, opts)
    prob = problem(TINY, _prior_of(TINY)(wrong, 30.0))
    rng = np.random.default_rng(4)
    trace = learning_flight(
        prob,
        GreedyPlanner("entropy"),
        lambda rd: simulate(field, area, rd, rng),
        _prior_of(TINY),
        learner,
        TINY.planner.learn_period_s,
        0.25,
    )
    assert trace.ranges[0] == pytest.approx(0.8)
    # two refits (every 4 s of an 8 s flight); the last range is closer to the truth in log
    assert len(set(trace.ranges.tolist())) > 1
    assert abs(np.log(trace.ranges[-1] / 0.4)) < abs(np.log(2.0))
    steps = np.linalg.norm(np.diff(trace.path, axis=0), axis=1)
    assert np.all(steps <= TINY.platform.speed * TINY.platform.decision_period_s + 1e-9)


def test_simulate_with_learn_runs_the_learned_statistics_study(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "c.toml"
    text = "\n".join(
        [
            "[area]\nsize = [2.0, 2.0]\nresolution = 0.1",
            "flight_region = [[0.2, 0.2], [1.8, 1.8]]",
            "[field]\nrange = 0.4\nsill = 4.0\n[sensor]\nrate_hz = 5.0",
            "[platform]\nstart = [1.0, 1.0]\nbudget_s = 4.0",
            "[planner]\nlearn = true\nlearn_period_s = 2.0",
            '[study]\nruns = 1\nplanners = ["entropy"]\n',
        ]
    )
    cfg.write_text(text, encoding="utf-8")
    out = tmp_path / "study"
    assert main(["simulate", str(cfg), "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    for label in ("known", "fixed x0.5", "fixed x2", "learned from x0.5", "learned from x2"):
        assert f" {label} " in printed
    assert (out / "learning.png").stat().st_size > 0
    assert "95 % interval holds" in (out / "learning.txt").read_text(encoding="utf-8")
