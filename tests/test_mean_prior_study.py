"""The study draws each field's mean from the estimator's prior (DESIGN section 3, issue 10):
the estimate is then the Bayes estimator of the simulation, and its expected error never
rises with more readings."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fieldsense.config import Config
from fieldsense.gp.prior import area_from_config
from fieldsense.study.cells import (
    _filtered,
    config_text,
    prepare,
    run_fields,
    run_means,
    run_noise,
)
from fieldsense.study.plots import std_limits

# The small study of tests/test_study.py (2 x 2 m, 10 s at 5 Hz, the paper's physics).
SMALL = Config().with_values(
    area={"size": (2.0, 2.0), "resolution": 0.1, "flight_region": ((0.3, 0.3), (1.7, 1.7))},
    platform={"start": (1.0, 1.0), "budget_s": 10.0},
    sensor={"rate_hz": 5.0},
    static={"candidate_spacing": 0.25},
    study={"runs": 1, "static_counts": [0]},
)
RUNS = np.arange(400)


def _mse(cfg: Config, planner: str) -> np.ndarray:
    """Per-run MSE (degC^2) over the scored cells at every step, ``(runs, T)``."""
    text = config_text(cfg)
    cell = prepare(text, 0, planner)
    fields = run_fields(text, RUNS)
    values = cell.sampling @ fields.reshape(len(RUNS), -1).T + run_noise(cfg, cell, RUNS)
    rmse, _ = _filtered(cfg, cell, area_from_config(cfg), fields, values)
    return rmse**2


@pytest.mark.parametrize("planner", ["grid", "entropy"])
def test_consistent_prior_expected_error_never_rises(planner: str) -> None:
    """With the mean drawn from N(30, 3^2) and the estimator's prior the same, the
    expected MSE over the region is the posterior variance averaged over it, which more
    readings never raise: (1) the exact expected MSE (Eq. 5 with the mean's share) is
    non-increasing to 1e-9 degC^2; (2) over 400 runs on common fields, no step's paired
    MSE increase is above 3 standard errors (one-sided, 0.13 % per step if the true
    increase were 0; the true increases are negative). Contrast: GLS (mean_std = inf) on
    the same fields raises the Monte-Carlo MSE after the first second by more than 3 SE
    (the spike of issue 10), so the check can fail."""
    cfg = SMALL.with_values(field={"mean_std": 3.0})
    cell = prepare(config_text(cfg), 0, planner)
    area = area_from_config(cfg)
    exact, post, done = [], cell.prior, 0
    for upto in cell.bounds:
        post = post.condition(cell.readings[done:upto])
        done = int(upto)
        exact.append(post.mean_variance(area))
    assert np.all(np.diff(exact) <= 1e-9)
    mse = _mse(cfg, planner)
    inc = np.diff(mse, axis=1)
    se = inc.std(axis=0, ddof=1) / math.sqrt(len(RUNS))
    assert np.all(inc.mean(axis=0) <= 3 * se)
    gls = _mse(SMALL.with_values(field={"mean_std": math.inf}), planner)
    jump = gls[:, 1] - gls[:, 0]
    assert jump.mean() > 3 * jump.std(ddof=1) / math.sqrt(len(RUNS))


def test_field_means_follow_the_prior() -> None:
    """Oracle: the drawn means are N(mean, tau^2) (sample mean within 3 SE, sample
    variance within 3 SE of the chi-square's, 2000 draws); tau = 0 and inf keep `mean`."""
    runs = np.arange(2000)
    tau = 6.0
    z = (run_means(SMALL.with_values(field={"mean_std": tau}), runs) - 30.0) / tau
    assert abs(z.mean()) < 3 / math.sqrt(len(runs))
    assert abs(z.var(ddof=1) - 1) < 3 * math.sqrt(2 / (len(runs) - 1))
    for known in (0.0, math.inf):
        assert np.all(run_means(SMALL.with_values(field={"mean_std": known}), runs) == 30.0)


def test_a_constant_std_map_gets_a_fixed_colour_scale() -> None:
    """A constant map (no static nodes: the prior std everywhere, up to rounding) is shown
    on 0 .. its value, not auto-scaled around its rounding noise; others auto-scale."""
    flat = np.full((4, 4), 6.0) + 1e-9 * np.arange(16).reshape(4, 4)
    lo, hi = std_limits(flat)
    assert lo == 0.0
    assert hi == pytest.approx(6.0)
    assert std_limits(np.linspace(1.0, 6.0, 16).reshape(4, 4)) == (None, None)
