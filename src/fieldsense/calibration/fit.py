"""Type-II maximum likelihood of the field's statistics from integral readings (issue 13).

For each covariance model, the sill, range and white variance (nugget plus sensor noise,
which readings cannot tell apart: see :mod:`fieldsense.calibration.likelihood`) maximise
the log marginal likelihood, with the constant mean profiled out at its GLS estimate (or
known). The search is L-BFGS-B in the log parameters with the analytic gradient, from
several starting ranges spread over the bounds (physical units, :class:`Bounds`); the best
optimum is kept. Standard errors come from the observed information (the Hessian of
``-l`` by central differences of the analytic gradient) in the log parameters, so the
range's Wald interval is ``range * exp(+-1.96 se)``; with the dense solver the range's
profile likelihood gives the 95 % interval ``{a : 2 (l_max - l_prof(a)) <= 3.84}``.

The spectral solver fits in a basis with fixed frequencies valid over a *window* of ranges
(kernel error measured at both ends, :func:`~fieldsense.calibration.likelihood.fit_basis`);
when the optimum reaches the window's edge the window moves there and the search goes on.

Weak information (a few static nodes): when the profile interval reaches a bound of the
range, the range is not identified by the readings and the fit falls back to the
maximum a posteriori under a weakly-informative prior on the range, log-normal with median
:data:`PRIOR_RANGE_FRACTION` of the area's larger side and a factor :data:`PRIOR_RANGE_FACTOR`
as its standard deviation, and says so (:attr:`ModelFit.prior`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from scipy import optimize

from fieldsense._typing import Array
from fieldsense.calibration.likelihood import (
    MATERN_NU,
    MAX_DENSE_NODE_PAIRS,
    DenseLikelihood,
    Evaluation,
    Grouped,
    SpectralLikelihood,
    fit_basis,
)

PRIOR_RANGE_FRACTION = 1.0 / 6.0
"""Median of the fallback prior on the range, as a fraction of the area's larger side."""
PRIOR_RANGE_FACTOR = 3.0
"""The fallback prior's multiplicative standard deviation (log-normal, ``sigma = log 3``)."""
Z95 = 1.959963984540054  # scipy.stats.norm.ppf(0.975)
CHI2_95 = 3.841458820694124  # scipy.stats.chi2.ppf(0.95, 1)
NAMES = ("sill", "range", "white")


@dataclass(frozen=True)
class Bounds:
    """Search bounds in physical units: ``(low, high)`` for each parameter.

    ``sill`` and ``white`` in degC^2, ``range`` in m.
    """

    sill: tuple[float, float]
    range: tuple[float, float]
    white: tuple[float, float]

    def log(self) -> list[tuple[float, float]]:
        """The bounds of ``(log sill, log range, log white)``."""
        return [(math.log(lo), math.log(hi)) for lo, hi in (self.sill, self.range, self.white)]


def default_bounds(values: Array, side: float, noise_var: float) -> Bounds:
    """Bounds from the readings' spread and the area: sill within ``[1e-3, 1e2]`` of the
    values' variance, range within ``[0.02, 2]`` of the area's larger side ``side`` (m),
    white variance within ``[0.01, 100]`` of the configured noise variance (and up to the
    values' variance)."""
    var = float(np.var(values)) if len(values) > 1 else 0.0
    var = max(var, noise_var)
    return Bounds((1e-3 * var, 1e2 * var), (0.02 * side, 2.0 * side), (0.01 * noise_var, 100 * var))


@dataclass(frozen=True)
class FitOptions:
    """How to search.

    Attributes
    ----------
    restarts
        Starting ranges, spread log-evenly over the range bounds.
    solver
        ``auto`` (dense up to :data:`DENSE_READINGS` distinct readings and
        :data:`~fieldsense.calibration.likelihood.MAX_DENSE_NODE_PAIRS` quadrature-node
        pairs, else spectral when the model has a closed-form density), ``dense`` or ``spectral``.
    tolerance
        Kernel error of the fitting basis, in units of the sill.
    max_modes
        Largest basis.
    window
        The spectral basis serves ranges within ``[a / window, a * window]``.
    mean
        Known mean (degC), or ``None`` to profile it out.
    profile_points
        Points of the range's profile likelihood (dense solver; 0 to skip).
    errors
        Compute standard errors and the range interval (six more gradient evaluations,
        and the profile); off for quick refits during a flight.
    """

    restarts: int = 4
    solver: str = "auto"
    tolerance: float = 1e-4
    max_modes: int = 2500
    window: float = 1.2
    mean: float | None = None
    profile_points: int = 25
    errors: bool = True


@dataclass(frozen=True)
class ModelFit:
    """The fit of one covariance model.

    Attributes
    ----------
    model
        Model name.
    sill, range, white
        Estimates (degC^2, m, degC^2).
    mean, mean_se
        The mean's GLS estimate and standard error (degC), or the known mean and 0.
    log_likelihood
        ``l`` at the estimate (nats; without the prior's term).
    bic
        ``-2 l + k log n``, ``k`` the free parameters (the mean counted when profiled).
    se
        Standard errors of ``(log sill, log range, log white)``; NaN at a bound or when the
        information is singular.
    range_interval
        95 % interval of the range (m): the profile likelihood's when computed, else Wald.
    interval_kind
        ``profile`` or ``wald`` (or ``none`` when neither is defined).
    at_bound
        Parameters ending at a bound of the search.
    evaluations
        Likelihood evaluations spent (gradient included in each).
    solver
        ``dense`` or ``spectral (M modes)``.
    prior
        ``None``, or the fallback prior used, e.g. ``lognormal(median 0.667 m, x3)``.
    profile
        ``(ranges, l_prof)`` of the profile likelihood, when computed.
    """

    model: str
    sill: float
    range: float
    white: float
    mean: float
    mean_se: float
    log_likelihood: float
    bic: float
    se: Array
    range_interval: tuple[float, float]
    interval_kind: str
    at_bound: tuple[str, ...]
    evaluations: int
    solver: str
    prior: str | None = None
    profile: tuple[Array, Array] | None = None

    @property
    def x(self) -> Array:
        """Log parameters ``(log sill, log range, log white)``."""
        return np.log([self.sill, self.range, self.white])


Objective = Callable[[Array], Evaluation]


@dataclass(frozen=True)
class Problem:
    """What every model's fit shares: the grouped readings, the extent and the bounds.

    ``lower``, ``upper`` are the corners (m) of the ground every reading sees; ``side``
    the area's larger side (m), the prior's unit.
    """

    data: Grouped
    lower: Array
    upper: Array
    bounds: Bounds
    side: float


def _prior_term(x: Array, side: float) -> tuple[float, Array]:
    """Log density (up to a constant) of the fallback prior on ``log range`` and its gradient."""
    s = math.log(PRIOR_RANGE_FACTOR)
    z = (x[1] - math.log(PRIOR_RANGE_FRACTION * side)) / s
    return -0.5 * z * z, np.array([0.0, -z / s, 0.0])


def _minimise(
    f: Objective,
    x0: Array,
    bounds: list[tuple[float, float]],
    prior_side: float | None,
    maxiter: int = 15000,
) -> tuple[Array, float]:
    def neg(x: Array) -> tuple[float, Array]:
        try:
            e = f(x)
        except np.linalg.LinAlgError:
            return 1e300, np.zeros_like(x)
        value, grad = e.value, e.grad
        if prior_side is not None:
            pv, pg = _prior_term(x, prior_side)
            value, grad = value + pv, grad + pg
        return -value, -grad

    res = optimize.minimize(
        neg, x0, jac=True, method="L-BFGS-B", bounds=bounds, options={"maxiter": maxiter}
    )
    return np.asarray(res.x, dtype=np.float64), -float(res.fun)


def _starts(problem: Problem, restarts: int, warm: Array | None) -> list[Array]:
    """Starting points: the warm start, else ranges log-evenly inside the bounds."""
    if warm is not None:
        return [np.clip(warm, *np.array(problem.bounds.log()).T)]
    b = problem.bounds
    var = max(float(np.var(problem.data.values)), b.sill[0])
    sill0 = min(max(var, b.sill[0]), b.sill[1])
    white0 = min(max(0.1 * var, b.white[0]), b.white[1])
    lo, hi = (math.log(v) for v in b.range)
    ranges = [lo + (k + 0.5) / restarts * (hi - lo) for k in range(restarts)]
    return [np.array([math.log(sill0), r, math.log(white0)]) for r in ranges]


DENSE_READINGS = 1500
"""``auto`` takes the dense solver up to this many distinct readings (``n^3`` then costs
about what a basis of that many modes does)."""


def _use_spectral(name: str, problem: Problem, opts: FitOptions) -> bool:
    if opts.solver == "dense":
        return False
    closed_form = name == "gaussian" or name in MATERN_NU
    if opts.solver == "spectral":
        if not closed_form:
            raise ValueError(f"the spectral fit needs a closed-form spectral density ({name})")
        return True
    m, q = problem.data.footprint.weights.shape
    dense_ok = m <= DENSE_READINGS and (m * q) ** 2 <= MAX_DENSE_NODE_PAIRS
    return closed_form and not dense_ok


class _Spectral:
    """The spectral objective over moving windows of ranges (see the module docstring)."""

    def __init__(self, name: str, problem: Problem, opts: FitOptions) -> None:
        self.name, self.problem, self.opts = name, problem, opts
        self.evaluations = 0

    def objective(self, centre: float) -> tuple[SpectralLikelihood, tuple[float, float]]:
        lo_b, hi_b = self.problem.bounds.range
        window = (max(lo_b, centre / self.opts.window), min(hi_b, centre * self.opts.window))
        fb = fit_basis(
            self.name,
            self.problem.lower,
            self.problem.upper,
            window,
            self.opts.tolerance,
            self.opts.max_modes,
        )
        if fb is None:
            raise ValueError(
                f"no spectral basis within {self.opts.tolerance:g} of the sill "
                f"in {self.opts.max_modes} modes for ranges {window[0]:.3g}-{window[1]:.3g} m"
            )
        lik = SpectralLikelihood(self.name, self.problem.data, fb, self.opts.mean)
        return lik, window

    def search(self, x0: Array, prior_side: float | None) -> tuple[Array, float]:
        x = x0.copy()
        value = -math.inf
        for _ in range(8):
            lik, window = self.objective(math.exp(float(x[1])))
            bounds = self.problem.bounds.log()
            bounds[1] = (math.log(window[0]), math.log(window[1]))
            x, value = _minimise(lik, x, bounds, prior_side)
            self.evaluations += lik.evaluations
            a = math.exp(float(x[1]))
            inner = self.problem.bounds.range
            low_edge = a <= window[0] * 1.001 and window[0] > inner[0] * 1.001
            high_edge = a >= window[1] / 1.001 and window[1] < inner[1] / 1.001
            if not (low_edge or high_edge):
                break
        return x, value


def fit_model(name: str, problem: Problem, opts: FitOptions, warm: Array | None = None) -> ModelFit:
    """Fit one covariance model; ``warm`` (log parameters) replaces the restarts."""
    prior_side: float | None = None
    fit = _fit_once(name, problem, opts, warm, prior_side)
    if fit.interval_kind == "profile" and _reaches_bound(fit, problem.bounds):
        fit = _fit_once(name, problem, opts, fit.x, problem.side)
    return fit


def _reaches_bound(fit: ModelFit, bounds: Bounds) -> bool:
    lo, hi = fit.range_interval
    return lo <= bounds.range[0] * 1.0001 or hi >= bounds.range[1] / 1.0001


def _fit_once(
    name: str, problem: Problem, opts: FitOptions, warm: Array | None, prior_side: float | None
) -> ModelFit:
    spectral = _use_spectral(name, problem, opts)
    best: tuple[Array, float] | None = None
    evaluations = 0
    lik: DenseLikelihood | SpectralLikelihood
    if spectral:
        engine = _Spectral(name, problem, opts)
        skipped: list[str] = []
        for x0 in _starts(problem, opts.restarts, warm):
            try:
                x, value = engine.search(x0, prior_side)
            except ValueError as exc:  # this start's ranges need too large a basis
                skipped.append(str(exc))
                continue
            if best is None or value > best[1]:
                best = (x, value)
        evaluations = engine.evaluations
        if best is None:
            raise ValueError("; ".join(dict.fromkeys(skipped)))
        # the final basis must serve the optimum: its window is centred on it
        final, _ = engine.objective(math.exp(float(best[0][1])))
        lik = final
        solver = f"spectral ({final.fb.basis.size} modes, kernel error {final.fb.kernel_error:.1e})"
    else:
        dense = DenseLikelihood(name, problem.data, opts.mean)
        for x0 in _starts(problem, opts.restarts, warm):
            x, value = _minimise(dense, x0, problem.bounds.log(), prior_side)
            if best is None or value > best[1]:
                best = (x, value)
        lik, solver = dense, "dense"
    assert best is not None
    x = best[0]
    at = _at_bound(x, problem.bounds)
    e = lik(x)
    se = standard_errors(lik, x, at, prior_side) if opts.errors else np.full(3, math.nan)
    profile = None
    if not spectral and opts.profile_points > 0 and opts.errors:
        profile = profile_range(lik, x, problem.bounds, opts.profile_points)
    interval, kind = range_interval(x, se, e.value, profile)
    counted = evaluations + lik.evaluations
    k = 3 + (1 if opts.mean is None else 0)
    sill, range_m, white = (float(v) for v in np.exp(x))
    prior = None
    if prior_side is not None:
        median = PRIOR_RANGE_FRACTION * prior_side
        prior = f"lognormal(median {median:.3g} m, x{PRIOR_RANGE_FACTOR:g})"
    return ModelFit(
        model=name,
        sill=sill,
        range=range_m,
        white=white,
        mean=e.mean,
        mean_se=e.mean_se,
        log_likelihood=e.value,
        bic=-2.0 * e.value + k * math.log(problem.data.n),
        se=se,
        range_interval=interval,
        interval_kind=kind,
        at_bound=at,
        evaluations=counted,
        solver=solver,
        prior=prior,
        profile=profile,
    )


def _at_bound(x: Array, bounds: Bounds) -> tuple[str, ...]:
    out = []
    for name, v, (lo, hi) in zip(NAMES, x, bounds.log(), strict=True):
        if v <= lo + 1e-6 or v >= hi - 1e-6:
            out.append(name)
    return tuple(out)


def standard_errors(
    f: Objective, x: Array, at: tuple[str, ...], prior_side: float | None = None, h: float = 1e-4
) -> Array:
    """Standard errors of the log parameters from the observed information.

    The Hessian of ``-l`` (plus the prior's, when used) by central differences of the
    analytic gradient, over the parameters not at a bound; NaN where undefined.
    """
    free = [i for i, n in enumerate(NAMES) if n not in at]
    hess = np.zeros((len(free), len(free)))
    for col, i in enumerate(free):
        step = np.zeros(3)
        step[i] = h
        gp, gm = f(x + step).grad, f(x - step).grad
        if prior_side is not None:
            gp = gp + _prior_term(x + step, prior_side)[1]
            gm = gm + _prior_term(x - step, prior_side)[1]
        hess[:, col] = -(gp - gm)[free] / (2 * h)
    hess = 0.5 * (hess + hess.T)
    se = np.full(3, math.nan)
    try:
        cov = np.linalg.inv(hess)
    except np.linalg.LinAlgError:
        return se
    diag = np.diag(cov)
    if np.all(np.linalg.eigvalsh(hess) > 0):
        se[free] = np.sqrt(diag)
    return se


def profile_range(f: Objective, x: Array, bounds: Bounds, points: int) -> tuple[Array, Array]:
    """Profile log likelihood of the range over a log grid of the bounds (sill, white
    maximised at each point, warm-started from the neighbour)."""
    lo, hi = bounds.log()[1]
    grid = np.linspace(lo, hi, points)
    values = np.empty(points)
    other = [bounds.log()[0], bounds.log()[2]]
    split = int(np.searchsorted(grid, x[1]))
    for side in (range(split, points), range(split - 1, -1, -1)):  # outward from the optimum
        start = np.array([x[0], x[2]])
        for idx in side:

            def g(y: Array, a: float = float(grid[idx])) -> Evaluation:
                e = f(np.array([y[0], a, y[1]]))
                return replace(e, grad=e.grad[[0, 2]])

            start, values[idx] = _minimise(g, start, other, None)
    return np.exp(grid), values


def range_interval(
    x: Array, se: Array, lmax: float, profile: tuple[Array, Array] | None
) -> tuple[tuple[float, float], str]:
    """95 % interval of the range: from the profile when given, else Wald."""
    if profile is not None:
        ranges, values = profile
        lmax = max(lmax, float(values.max()))
        inside = np.flatnonzero(2.0 * (lmax - values) <= CHI2_95)
        if inside.size:
            lo_i, hi_i = int(inside[0]), int(inside[-1])
            return (
                _crossing(ranges, values, lmax, lo_i, lo_i - 1),
                _crossing(ranges, values, lmax, hi_i, hi_i + 1),
            ), "profile"
    if math.isfinite(float(se[1])):
        a = math.exp(float(x[1]))
        return (a * math.exp(-Z95 * se[1]), a * math.exp(Z95 * se[1])), "wald"
    return (math.nan, math.nan), "none"


def _crossing(ranges: Array, values: Array, lmax: float, i: int, j: int) -> float:
    """Where ``2 (lmax - l)`` crosses the threshold between grid points ``i`` and ``j``
    (log-linear interpolation); the grid's end when ``j`` is off the grid."""
    if j < 0 or j >= ranges.size:
        return float(ranges[i])
    di, dj = 2 * (lmax - values[i]) - CHI2_95, 2 * (lmax - values[j]) - CHI2_95
    t = di / (di - dj) if dj != di else 0.0
    return float(math.exp(math.log(ranges[i]) + t * (math.log(ranges[j]) - math.log(ranges[i]))))


def refit(
    problem: Problem, previous: ModelFit, opts: FitOptions, prior: bool | None = None
) -> ModelFit:
    """A quick refit warm-started at ``previous`` (one start, no standard errors). The
    range prior is used when ``prior`` is true, or (``None``) when ``previous`` used it."""
    quick = replace(opts, errors=False)
    use = previous.prior is not None if prior is None else prior
    return _fit_once(previous.model, problem, quick, previous.x, problem.side if use else None)
