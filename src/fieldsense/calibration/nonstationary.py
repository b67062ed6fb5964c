"""Fitting the amplitude-modulated (nonstationary) model, and choosing it where the data say so.

The model is :mod:`fieldsense.gp.modulated`'s ``f = mu + s(x) g(x)`` with ``log s``
bilinear on a ``(ky, kx)`` control grid. For grouped readings (repeats merged,
:func:`~fieldsense.calibration.likelihood.group_repeats`) the covariance is

    C = A R A' + w Gamma,   (A R A')_lm = sum_q sum_r a_lq w_lq rho(|p_lq - p_mr| / range) w_mr a_mr

with ``a = s(p)`` at the quadrature nodes. In the parameters
``x = (log range, log white, h_1 ... h_K)`` (``h`` the control values of ``log s``) the
log marginal likelihood's gradient (Rasmussen & Williams 2006, Eq. 5.9) has, besides the
range and white terms of :class:`~fieldsense.calibration.likelihood.DenseLikelihood`, for
each control value (``b_k`` its bilinear weight at the nodes, ``G_k = (A o B_k) R A'``)

    dl/dh_k = alpha' G_k alpha - tr(C^-1 G_k),   alpha = C^-1 u,

evaluated from node-level sums without forming ``G_k``. The ``1 x 1`` grid is the
stationary model with ``sill = s^2``; :func:`compare` fits both on the same readings by the
same code and picks the nonstationary model only when its BIC is lower
(``BIC = -2 l + p log n``), so the choice is the data's.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import linalg, optimize

from fieldsense._typing import Array
from fieldsense.calibration.likelihood import (
    MAX_DENSE_NODE_PAIRS,
    Evaluation,
    Grouped,
    _finish,
    correlation_slope,
    gaussian_terms,
)
from fieldsense.gp.covariance import make_model
from fieldsense.gp.modulated import Amplitude


class ModulatedLikelihood:
    """Exact ``l(x)`` and its gradient for the modulated model (module docstring).

    Parameters
    ----------
    name
        Correlation model (``gaussian``, ``matern32``, ...).
    data
        Grouped readings.
    lower, upper
        Corners (m) of the amplitude's control box.
    shape
        ``(ky, kx)`` of the control grid.
    mean
        Known mean (degC), or ``None`` to profile it out (GLS).
    """

    def __init__(
        self,
        name: str,
        data: Grouped,
        lower: tuple[float, float],
        upper: tuple[float, float],
        shape: tuple[int, int],
        mean: float | None = None,
    ) -> None:
        fp = data.footprint
        m, q = fp.weights.shape
        if (m * q) ** 2 > MAX_DENSE_NODE_PAIRS:
            raise ValueError(
                f"{m} distinct readings x {q} quadrature nodes are too many for the "
                f"nonstationary fit ({MAX_DENSE_NODE_PAIRS:.0e} node pairs); fit on a subset"
            )
        self.name, self.data, self.known_mean = name, data, mean
        self.lower, self.upper, self.shape = lower, upper, shape
        pts = fp.points.reshape(-1, 2)
        diff = pts[:, None, :] - pts[None, :, :]
        self._dist = np.sqrt(np.sum(diff * diff, axis=-1)).reshape(m, q, m, q)
        self._weights = fp.weights
        probe = Amplitude(lower, upper, np.zeros(shape))
        self._basis = probe.basis(pts).reshape(m, q, -1)
        self.evaluations = 0

    @property
    def size(self) -> int:
        """Number of parameters: range, white and the control values."""
        return 2 + self.shape[0] * self.shape[1]

    def amplitude(self, x: Array) -> Amplitude:
        """The amplitude of the parameters ``x``."""
        return Amplitude(self.lower, self.upper, np.asarray(x[2:]).reshape(self.shape))

    def __call__(self, x: Array) -> Evaluation:
        """``l`` and its gradient at ``x = (log range, log white, h_1 ... h_K)``."""
        self.evaluations += 1
        rng, white = math.exp(x[0]), math.exp(x[1])
        d = self.data
        a = self._weights * np.exp(self._basis @ np.asarray(x[2:]))  # (m, q): w s(p)
        r = self._dist / rng
        rho = make_model(self.name, 1.0, rng).correlation(r)
        p = np.einsum("iqjr,jr->iqj", rho, a, optimize=True)  # R A'
        cov = np.einsum("iq,iqj->ij", a, p, optimize=True)
        slope = np.einsum("iq,iqjr,jr->ij", a, correlation_slope(self.name, r), a, optimize=True)
        cov[np.diag_indices_from(cov)] += white * d.gamma
        g = gaussian_terms(cov, d, white, self.known_mean)
        alpha = g.alpha
        t1 = a * alpha[:, None] * np.einsum("iqj,j->iq", p, alpha)
        t2 = a * np.einsum("iqj,ji->iq", p, g.inv)
        g_h = np.einsum("iqk,iq->k", self._basis, t1 - t2)
        grad = np.concatenate([[g.grad(slope), g.grad_white], g_h])
        return _finish(d.n, g.quad, g.logdet, grad, g.mean, g.mean_se)


@dataclass(frozen=True)
class AmplitudeFit:
    """A maximum-likelihood fit of the modulated model (a ``1 x 1`` grid: stationary).

    Attributes
    ----------
    name
        Correlation model.
    amplitude
        The fitted amplitude ``s(x)`` (degC).
    range, white
        Fitted range (m) and white variance (degC^2: nugget plus noise).
    mean, mean_se
        The mean (degC) used, and its standard error (0 when known).
    loglik
        Maximised log marginal likelihood (nats).
    params
        Number of fitted parameters (the mean counted when it is estimated).
    n
        Number of readings.
    x, se
        The optimum in ``(log range, log white, h...)`` and its standard errors from the
        inverse of the numerically differentiated analytic Hessian (``nan`` where the
        curvature is not positive).
    """

    name: str
    amplitude: Amplitude
    range: float
    white: float
    mean: float
    mean_se: float
    loglik: float
    params: int
    n: int
    x: Array
    se: Array

    @property
    def bic(self) -> float:
        """Bayesian information criterion ``-2 l + p log n``."""
        return -2.0 * self.loglik + self.params * math.log(self.n)


def fit_amplitude(
    lik: ModulatedLikelihood,
    bounds: list[tuple[float, float]],
    starts: list[Array],
) -> AmplitudeFit:
    """Maximise ``lik`` by L-BFGS-B from each start within ``bounds`` (on ``x``)."""
    best: optimize.OptimizeResult | None = None
    for x0 in starts:
        res = optimize.minimize(
            _negated(lik), np.clip(x0, *np.array(bounds).T), jac=True, method="L-BFGS-B",
            bounds=bounds, options={"maxiter": 300},
        )  # fmt: skip
        if np.isfinite(res.fun) and (best is None or res.fun < best.fun):
            best = res
    if best is None:
        raise ValueError("the nonstationary fit found no finite likelihood from any start")
    x = np.asarray(best.x, dtype=float)
    top = lik(x)
    return AmplitudeFit(
        lik.name,
        lik.amplitude(x),
        math.exp(x[0]),
        math.exp(x[1]),
        top.mean,
        top.mean_se,
        top.value,
        lik.size + (1 if lik.known_mean is None else 0),
        lik.data.n,
        x,
        _standard_errors(lik, x),
    )


def _negated(lik: ModulatedLikelihood) -> Callable[[Array], tuple[float, Array]]:
    def f(x: Array) -> tuple[float, Array]:
        try:
            e = lik(x)
        except (linalg.LinAlgError, ValueError):
            return math.inf, np.zeros_like(x)
        return -e.value, -e.grad

    return f


def _standard_errors(lik: ModulatedLikelihood, x: Array, step: float = 1e-4) -> Array:
    """Standard errors of ``x`` from the Hessian by central differences of the gradient."""
    k = x.size
    hess = np.empty((k, k))
    for i in range(k):
        e = np.zeros(k)
        e[i] = step
        hess[i] = (lik(x + e).grad - lik(x - e).grad) / (2 * step)
    hess = 0.5 * (hess + hess.T)
    try:
        cov = np.linalg.inv(-hess)
    except np.linalg.LinAlgError:
        return np.full(k, np.nan)
    diag = np.diag(cov)
    return np.asarray(np.where(diag > 0, np.sqrt(np.abs(diag)), np.nan))


@dataclass(frozen=True)
class Comparison:
    """The stationary and the nonstationary fit of the same readings, side by side.

    Attributes
    ----------
    stationary, nonstationary
        The ``1 x 1`` and the ``(ky, kx)`` fits.
    used, total
        Readings the fits used and readings given (a random subset when the dense fit's
        node pairs would exceed its memory cap).
    """

    stationary: AmplitudeFit
    nonstationary: AmplitudeFit
    used: int
    total: int

    @property
    def delta_bic(self) -> float:
        """BIC of the nonstationary fit minus the stationary one's (negative favours it)."""
        return self.nonstationary.bic - self.stationary.bic

    @property
    def chosen(self) -> AmplitudeFit:
        """The fit of lower BIC (the stationary one on a tie)."""
        return self.nonstationary if self.delta_bic < 0 else self.stationary


def subset_size(q: int) -> int:
    """Most distinct readings of ``q`` quadrature nodes the dense fit takes."""
    return max(1, int(math.isqrt(MAX_DENSE_NODE_PAIRS) // max(1, q)))


def compare(
    name: str,
    data: Grouped,
    lower: tuple[float, float],
    upper: tuple[float, float],
    shape: tuple[int, int] = (3, 3),
    mean: float | None = None,
    noise_var: float = 0.0,
    seed: int = 0,
) -> Comparison:
    """Fit the stationary and the ``shape`` amplitude model to ``data`` and compare them.

    ``noise_var`` (degC^2) is the sensor's variance, the lower end of the white variance's
    search (as in :func:`~fieldsense.calibration.fit.default_bounds`). When the readings
    have more quadrature-node pairs than the dense fit keeps, both fits use the same random
    subset (``seed``), of :func:`subset_size` readings.
    """
    total = len(data.values)
    keep = subset_size(data.footprint.weights.shape[1])
    if total > keep:
        idx = np.sort(np.random.default_rng(seed).choice(total, keep, replace=False))
        data = _subset(data, idx)
    var = max(float(np.var(data.values)), noise_var, 1e-12)
    side = max(u - lo for lo, u in zip(lower, upper, strict=True))
    base = [(math.log(0.02 * side), math.log(2.0 * side))]
    base.append((math.log(max(0.01 * noise_var, 1e-6 * var)), math.log(100 * var)))
    h_bounds = (0.5 * math.log(1e-3 * var), 0.5 * math.log(1e2 * var))
    white0 = math.log(max(noise_var, 0.05 * var))
    one = ModulatedLikelihood(name, data, lower, upper, (1, 1), mean)
    starts = [
        np.array([math.log(f * side), white0, 0.5 * math.log(var)]) for f in (0.05, 0.15, 0.4)
    ]
    stat = fit_amplitude(one, [*base, h_bounds], starts)
    many = ModulatedLikelihood(name, data, lower, upper, shape, mean)
    k = shape[0] * shape[1]
    flat = np.concatenate([stat.x[:2], np.full(k, stat.x[2])])
    local = np.concatenate([stat.x[:2], _local_log_std(data, many, var)])
    nonstat = fit_amplitude(many, [*base, *([h_bounds] * k)], [flat, local])
    return Comparison(stat, nonstat, len(data.values), total)


def _subset(data: Grouped, idx: NDArray[np.intp]) -> Grouped:
    """The group means ``idx`` alone, each as one reading of relative variance ``gamma``
    (the within-group scatter is left out, so the likelihood is that of the means)."""
    g = data.gamma[idx]
    return Grouped(
        data.footprint[idx], data.values[idx], g, len(idx), 0.0, float(np.sum(np.log(g)))
    )


def _local_log_std(data: Grouped, lik: ModulatedLikelihood, var: float) -> Array:
    """A start for ``h``: log of the values' std near each control point (basis-weighted)."""
    b = lik._basis.mean(axis=1)  # (m, K): each reading's share of each control value
    wsum = b.sum(axis=0)
    mu = (b * data.values[:, None]).sum(axis=0) / np.maximum(wsum, 1e-12)
    local = (b * (data.values[:, None] - mu) ** 2).sum(axis=0) / np.maximum(wsum, 1e-12)
    local = np.where(wsum > 1e-6, np.maximum(local, 1e-3 * var), var)
    return np.asarray(0.5 * np.log(local))
