"""Learning the field's statistics during the flight, and replanning with them (issue 13).

With ``[planner] learn = true`` the statistics are refitted every ``learn_period_s`` seconds
of flight from everything read so far (:func:`learn`): warm-started at the last estimate,
one start, no standard errors, at most :data:`MAX_ITERATIONS` iterations, and always
under the weakly-informative prior on the range of :mod:`fieldsense.calibration.fit` (the
first seconds of a flight say little about the range, and a maximum-likelihood range that
wanders off to a few centimetres would make the next plan worse, not better). With the spectral
solver the readings' sums in the current basis are kept and only the new readings'
features computed (:class:`~fieldsense.calibration.likelihood.SpectralSums`), so a refit
costs the optimisation alone while the range stays inside the basis' window; leaving it
rebuilds the basis over every reading. The flight that replans with each new model is
:func:`fieldsense.study.learning.learning_flight` (this layer does not import the
planners).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from fieldsense._typing import Array
from fieldsense.calibration.fit import (
    PRIOR_RANGE_FACTOR,
    PRIOR_RANGE_FRACTION,
    Bounds,
    FitOptions,
    ModelFit,
    Problem,
    _minimise,
    _use_spectral,
    default_bounds,
    refit,
)
from fieldsense.calibration.likelihood import Grouped, SpectralLikelihood, fit_basis, group_repeats
from fieldsense.gp.covariance import CovarianceModel, make_model
from fieldsense.sensing.readings import Readings
from fieldsense.sensing.sensors import Footprint

MAX_ITERATIONS = 30
"""L-BFGS-B iterations per refit window: bounds the time a refit takes during a flight."""


def merge(batches: tuple[Grouped, ...]) -> Grouped:
    """Grouped readings of several batches (groups kept per batch: still exact)."""
    return Grouped(
        Footprint.concat([b.footprint for b in batches]),
        np.concatenate([b.values for b in batches]),
        np.concatenate([b.gamma for b in batches]),
        sum(b.n for b in batches),
        sum(b.within for b in batches),
        sum(b.log_gamma for b in batches),
    )


@dataclass(frozen=True)
class LearnerState:
    """The online learner: the readings so far, the current fit and (spectral) the sums.

    Build it with :func:`start`; :func:`learn` returns the next state.
    """

    name: str
    lower: Array
    upper: Array
    bounds: Bounds
    side: float
    opts: FitOptions
    batches: tuple[Grouped, ...]
    fit: ModelFit
    likelihood: SpectralLikelihood | None = None
    refits: int = 0


def start(
    model: CovarianceModel,
    noise_var: float,
    mean: float,
    lower: Array,
    upper: Array,
    bounds: Bounds,
    side: float,
    opts: FitOptions,
) -> LearnerState:
    """A learner whose first estimate is the prior model (e.g. the configuration's)."""
    nan = np.full(3, math.nan)
    white = model.nugget + noise_var
    first = ModelFit(
        model.name, model.sill, model.range, white, mean, math.nan, math.nan, math.nan, nan,
        (math.nan, math.nan), "none", (), 0, "prior",
    )  # fmt: skip
    return LearnerState(model.name, lower, upper, bounds, side, opts, (), first)


def learn(state: LearnerState, readings: Readings) -> LearnerState:
    """Add ``readings`` (with values) and refit, warm-started at the current estimate."""
    batch = group_repeats(readings)
    batches = (*state.batches, batch)
    data = merge(batches)
    problem = Problem(data, state.lower, state.upper, state.bounds, state.side)
    if not _use_spectral(state.name, problem, state.opts):
        fit = refit(problem, state.fit, state.opts, prior=True)
        return replace(state, batches=batches, fit=fit, likelihood=None, refits=state.refits + 1)
    x0 = np.clip(state.fit.x, *np.array(state.bounds.log()).T)
    lik = state.likelihood
    if lik is not None and _inside(lik, float(math.exp(x0[1]))):
        lik = lik.extended(batch)
    else:
        lik = _new_likelihood(state, data, float(math.exp(x0[1])))
        if lik is None:
            raise ValueError(f"{state.name}: no fitting basis near range {math.exp(x0[1]):.3g} m")
    bounds = state.bounds.log()
    bounds[1] = (math.log(lik.fb.window[0]), math.log(lik.fb.window[1]))
    x, _ = _minimise(lik, x0, bounds, state.side, MAX_ITERATIONS)
    a = float(math.exp(x[1]))
    if not _inside(lik, a, margin=1.001):  # left the window: rebuild around the new range
        moved = _new_likelihood(state, data, a)
        if moved is not None:  # else the range stays at the edge of what a basis serves
            lik = moved
            bounds[1] = (math.log(lik.fb.window[0]), math.log(lik.fb.window[1]))
            x, _ = _minimise(lik, x, bounds, state.side, MAX_ITERATIONS)
    e = lik(x)
    sill, range_m, white = (float(v) for v in np.exp(x))
    fit = replace(
        state.fit,
        sill=sill,
        range=range_m,
        white=white,
        mean=e.mean,
        mean_se=e.mean_se,
        log_likelihood=e.value,
        evaluations=lik.evaluations,
        solver=f"spectral ({lik.fb.basis.size} modes)",
        prior=f"lognormal(median {PRIOR_RANGE_FRACTION * state.side:.3g} m, "
        f"x{PRIOR_RANGE_FACTOR:g})",
    )
    return replace(state, batches=batches, fit=fit, likelihood=lik, refits=state.refits + 1)


def _inside(lik: SpectralLikelihood, a: float, margin: float = 1.0) -> bool:
    lo, hi = lik.fb.window
    return lo * margin <= a <= hi / margin


def _new_likelihood(state: LearnerState, data: Grouped, centre: float) -> SpectralLikelihood | None:
    w = state.opts.window
    lo_b, hi_b = state.bounds.range
    window = (max(lo_b, centre / w), min(hi_b, centre * w))
    fb = fit_basis(
        state.name, state.lower, state.upper, window, state.opts.tolerance, state.opts.max_modes
    )
    if fb is None:
        raise ValueError(
            f"{state.name}: no fitting basis for ranges {window[0]:.3g}-{window[1]:.3g} m"
        )
    return SpectralLikelihood(state.name, data, fb, state.opts.mean)


def fitted_model(state: LearnerState, noise_var: float) -> CovarianceModel:
    """The current estimate as a covariance model (nugget = white - noise variance, >= 0)."""
    f = state.fit
    return make_model(f.model, f.sill, f.range, max(f.white - noise_var, 0.0))


def fit_once(
    model: CovarianceModel,
    noise_var: float,
    mean: float,
    lower: Array,
    upper: Array,
    side: float,
    readings: Readings,
    known_mean: bool,
) -> LearnerState:
    """One refit of ``model`` from ``readings`` (with values), set up as the learning
    study's flights set up their learner (``fieldsense plan --from-log`` with ``learn =
    true``): started at ``model``, its sill within a factor 100 either way, the range within
    :func:`~fieldsense.calibration.fit.default_bounds` for the area's larger side ``side``
    (m), the likelihood over the rectangle ``[lower, upper]`` (m), the mean ``mean`` (degC)
    kept when ``known_mean``. :func:`fitted_model` gives the fitted model."""
    bounds = default_bounds(np.zeros(2), side, noise_var)
    bounds = replace(bounds, sill=(model.sill / 100, model.sill * 100))
    opts = FitOptions(restarts=1, errors=False, mean=mean if known_mean else None)
    state = start(model, noise_var, mean, lower, upper, bounds, side, opts)
    return learn(state, readings)
