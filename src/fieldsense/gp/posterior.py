"""Gaussian-process posterior given integral readings (DESIGN section 5, Eqs. 4-7).

``posterior = prior.condition(readings)`` returns a new posterior; nothing is mutated.
Two solvers implement the same interface:

* :class:`~fieldsense.gp.dense.DensePosterior` evaluates Eqs. 4-7 from the kernel at the
  readings' quadrature nodes and keeps a Cholesky factor of the readings' covariance,
  extended block by block. Exact; ``O(n^2)`` memory for ``n`` readings. For small problems
  and as the oracle of the fast solver.
* :class:`~fieldsense.gp.spectral.SpectralPosterior` works in a reduced-rank basis whose
  kernel error is measured and bounded (default 1e-6 of the sill); ``O(M^2)`` per reading
  whatever ``n``, and separable grid maps. The default for smooth kernels.

Both keep the same sufficient scalars of the readings (:class:`Summary`), from which the
estimate of the constant mean and the log marginal likelihood follow exactly, whatever the
solver. The constant mean has the Gaussian prior ``N(mu_0, tau^2)`` (``mean_std = tau``,
DESIGN section 3): ``tau = 0`` is a known mean (the paper's Eq. 4), ``tau = inf`` the
generalised-least-squares (ordinary kriging) estimate. With ``u = v - mu_0``, ``1`` the
vector of ones and the mean's posterior precision ``P = 1' C^-1 1 + tau^-2``, the
posterior is that of the kernel ``K + tau^2`` (the mean integrated out):

    mu_hat = mu_0 + 1' C^-1 u / P,    Var(mu_hat) = 1 / P
    E[X(p) | v] = mu_hat + k(p)' C^-1 (v - mu_hat 1)                               (4)
    Var[X(p) | v] = K(0) - k(p)' C^-1 k(p) + (1 - k(p)' C^-1 1)^2 / P             (5)

with ``C = Cov(v) + sigma_n^2 I`` (Eq. 7 plus noise) and ``k(p) = Cov(v, X(p))`` (Eq. 6);
``tau = 0`` drops the last term and keeps ``mu_hat = mu_0``. The information criteria and
the planners use the known-mean covariance (the last term dropped): the prior variance of
an unknown mean is unbounded and would make every first decision infinite; the term only
widens the reported ``std``.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fieldsense._typing import Array
from fieldsense.geometry.area import Area
from fieldsense.gp import nogil
from fieldsense.gp.covariance import CovarianceModel
from fieldsense.gp.numerics import (
    FIX,
    check_level,
    check_terms,
    cholesky,
    dense_reason,
    effective_noise,
    floor_note,
    noise_floor,
)
from fieldsense.sensing.readings import Readings
from fieldsense.sensing.sensors import Footprint


@dataclass(frozen=True)
class Estimate:
    """Posterior maps on a grid.

    Attributes
    ----------
    mean, std
        ``(ny, nx)`` posterior mean and standard deviation of the smooth field (degC).
    level
        The constant mean used: estimated by GLS, or the known prior mean (degC).
    level_std
        Standard error of ``level`` (degC); 0 when the mean is known.
    """

    mean: Array
    std: Array
    level: float
    level_std: float


@dataclass(frozen=True)
class Summary:
    """Sufficient scalars of the readings so far (block-Cholesky chain rule).

    ``uu = u' C^-1 u``, ``u1 = 1' C^-1 u``, ``oo = 1' C^-1 1`` and ``logdet = log |C|``,
    accumulated batch by batch from each batch's innovations ``e`` and conditional
    covariance ``S``: ``uu += e_u' S^-1 e_u`` and so on, ``logdet += log |S|``.
    """

    n: int = 0
    logdet: float = 0.0
    uu: float = 0.0
    u1: float = 0.0
    oo: float = 0.0
    has_values: bool = True

    def extend(self, S: Array, e_u: Array | None, e_1: Array, r: Array, fix: str = FIX) -> Summary:
        """The summary after a batch with conditional covariance ``S`` and innovations;
        ``r`` are the batch's noise variances, which bound the pivots from below (a
        refusal suggests ``fix``)."""
        return self.extend_factored(cholesky(S, r, "solver", fix), e_u, e_1)

    def extend_factored(self, L: Array, e_u: Array | None, e_1: Array) -> Summary:
        """:meth:`extend` from the checked lower Cholesky factor ``L`` of ``S``."""
        z1 = nogil.solve_triangular(L, e_1, lower=True)
        logdet = 2.0 * float(np.sum(np.log(np.diag(L))))
        if e_u is None:
            return self.add(L.shape[0], logdet, None, None, float(z1 @ z1))
        zu = nogil.solve_triangular(L, e_u, lower=True)
        return self.add(L.shape[0], logdet, float(zu @ zu), float(z1 @ zu), float(z1 @ z1))

    def add(self, n: int, logdet: float, uu: float | None, u1: float | None, oo: float) -> Summary:
        """The summary after a batch of ``n`` readings with the given increments."""
        if uu is None or u1 is None or not self.has_values:
            return Summary(
                self.n + n, self.logdet + logdet, math.nan, math.nan, self.oo + oo, False
            )
        return Summary(
            self.n + n, self.logdet + logdet, self.uu + uu, self.u1 + u1, self.oo + oo, True
        )


def _mask(area: Area, cells: NDArray[np.bool_] | None) -> NDArray[np.bool_]:
    return np.ones(area.shape, dtype=bool) if cells is None else np.asarray(cells, dtype=bool)


def mean_precision(oo: float | Array, mean_std: float) -> float | Array:
    """Posterior precision ``1' C^-1 1 + tau^-2`` (degC^-2) of the constant mean with prior
    std ``tau = mean_std`` (``inf``: GLS, no prior term); ``tau = 0`` (known) is infinite."""
    if mean_std == 0:
        return np.inf * np.ones_like(oo) if isinstance(oo, np.ndarray) else math.inf
    return oo + (0.0 if math.isinf(mean_std) else mean_std**-2)


def mean_shift(u1: Array, oo: float | Array, mean_std: float) -> Array:
    """``mu_hat - mu_0 = 1' C^-1 u / P`` (degC) of :func:`mean_precision`'s ``P``; zero for a
    known mean, and for GLS before any reading (``P = 0``: the prior mean is kept)."""
    prec = np.asarray(mean_precision(oo, mean_std), dtype=float)
    safe = np.where(np.isfinite(prec) & (prec > 0), prec, 1.0)
    return np.asarray(np.where(np.isfinite(prec) & (prec > 0), u1 / safe, 0.0), dtype=float)


class Posterior(ABC):
    """A GP over the plane conditioned on readings; the solvers implement the primitives."""

    model: CovarianceModel
    mean: float
    mean_std: float
    summary: Summary

    def __post_init__(self) -> None:
        # mean_std replaced a boolean estimate_mean: refuse a flag rather than read True as 1 degC
        if isinstance(self.mean_std, bool) or not self.mean_std >= 0:
            raise TypeError(
                f"mean_std is the prior std of the constant mean (degC; 0 known, inf GLS), "
                f"got {self.mean_std!r}"
            )

    @property
    def stationary(self) -> bool:
        """Whether the prior covariance is ``model``'s stationary kernel (so it may be
        computed from the kernel alone, e.g. on a lattice)."""
        return True

    @property
    def estimate_mean(self) -> bool:
        """Whether the constant mean is estimated (``mean_std > 0``)."""
        return self.mean_std > 0

    # -- primitives -------------------------------------------------------------------------
    @abstractmethod
    def condition(self, readings: Readings) -> Posterior:
        """The posterior after also conditioning on ``readings`` (incremental)."""

    @abstractmethod
    def covariance(self, a: Footprint, b: Footprint | None = None) -> Array:
        """Posterior covariance of the noise-free readings ``a`` and ``b`` (Eqs. 5-7)."""

    @abstractmethod
    def variance(self, a: Footprint) -> Array:
        """Diagonal of :meth:`covariance` of ``a`` with itself, ``(n,)``."""

    @abstractmethod
    def _grid_terms(self, area: Area) -> tuple[Array, Array, Array]:
        """``k' C^-1 u``, ``k' C^-1 1`` and the known-mean variance on the grid."""

    @abstractmethod
    def _point_terms(self, xy: Array) -> tuple[Array, Array, Array]:
        """The same three terms at ground points ``(p, 2)``."""

    # -- derived ----------------------------------------------------------------------------
    def __len__(self) -> int:
        return self.summary.n

    def reading_variance(self, a: Footprint, noise_var: float | Array) -> Array:
        """Variance of new noisy readings ``a`` given the readings so far (incl. nugget)."""
        return self.variance(a) + effective_noise(
            np.asarray(noise_var, dtype=float), self.model.nugget, self.noise_floor()
        )

    def noise_floor(self) -> float:
        """Smallest noise variance (degC^2) a reading is fused with (see gp.numerics)."""
        return noise_floor(self.model.sill)

    def floor_note(self, noise_std: float) -> str | None:
        """The line to print when readings of ``noise_std`` (degC) are fused at the floor."""
        return floor_note(noise_std, self.model.nugget, self.noise_floor(), dense_reason())

    def level(self) -> tuple[float, float]:
        """The mean used and its standard error (degC): the posterior of the constant mean
        under its ``N(mean, mean_std^2)`` prior (GLS for ``inf``; the known mean for 0)."""
        s = self.summary
        prec = float(mean_precision(s.oo, self.mean_std))
        if not math.isfinite(prec) or prec <= 0:
            return self.mean, 0.0
        if s.n == 0:
            return self.mean, 1.0 / math.sqrt(prec)
        self._require_values()
        if s.oo > 0:  # |u1 / prec| <= |u1 / oo|: the GLS bound holds under any prior
            check_level(s.uu, s.u1, s.oo, self._fix())
        return self.mean + s.u1 / prec, 1.0 / math.sqrt(prec)

    def level_std(self) -> float:
        """Standard error (degC) of :meth:`level`; it does not depend on the values (0 for a
        known mean, and for GLS before any reading, when the prior mean is kept)."""
        prec = float(mean_precision(self.summary.oo, self.mean_std))
        return 1.0 / math.sqrt(prec) if math.isfinite(prec) and prec > 0 else 0.0

    def predict(self, area: Area) -> Estimate:
        """Posterior mean and standard deviation maps on ``area``'s grid (Eqs. 4-5)."""
        ku, k1, var = self._grid_terms(area)
        return self._combine(ku, k1, var)

    def prior_std(self, area: Area) -> Array:
        """Posterior std map ``(ny, nx)`` with the mean treated as known (Eq. 5 alone).

        Defined before any values are read (it depends on the readings' poses only), so it
        is what plans are judged by: e.g. the static network's uncertainty map.
        """
        _, _, var = self._grid_terms(area)
        return np.asarray(np.sqrt(np.maximum(var, 0.0)), dtype=np.float64)

    def _grid_mean_terms(self, area: Area) -> tuple[Array, Array]:
        """``k' C^-1 u`` and ``k' C^-1 1`` on the grid (solvers may skip the variance)."""
        ku, k1, _ = self._grid_terms(area)
        return ku, k1

    def predict_mean(self, area: Area) -> Array:
        """Posterior mean map ``(ny, nx)`` alone (Eq. 4), cheaper than :meth:`predict`."""
        self._require_values()
        ku, k1 = self._grid_mean_terms(area)
        self._check(ku, k1, None)
        return self._mean(ku, k1)

    def mean_variance(
        self, area: Area, cells: NDArray[np.bool_] | None = None, gram: Array | None = None
    ) -> float:
        """Posterior variance (Eq. 5, with the mean's share) averaged over ``cells`` of the
        grid (all by default), degC^2. ``gram`` is the spectral solver's precomputed
        :meth:`~fieldsense.gp.spectral.SpectralBasis.gram`; other solvers ignore it."""
        _, k1, var = self._grid_terms(area)
        level_std = self.level_std()
        if level_std > 0:
            var = var + (1.0 - k1) ** 2 * level_std**2
        return float(np.mean(var[_mask(area, cells)]))

    def _mean(self, ku: Array, k1: Array) -> Array:
        level, _ = self.level()
        return level + ku - (level - self.mean) * k1

    def predict_points(self, xy: Array) -> Estimate:
        """Posterior mean and standard deviation at ground points ``(p, 2)``."""
        ku, k1, var = self._point_terms(np.atleast_2d(np.asarray(xy, dtype=float)))
        return self._combine(ku, k1, var)

    def _check(self, ku: Array, k1: Array, var: Array | None) -> None:
        """Refuse terms breaking the bounds of :func:`~fieldsense.gp.numerics.check_terms`."""
        check_terms(ku, k1, var, self.model.sill, self.summary.uu, self.summary.oo, self._fix())

    def _fix(self) -> str:
        """What a refusal of this solver's answer suggests changing."""
        return FIX

    def _combine(self, ku: Array, k1: Array, var: Array) -> Estimate:
        self._require_values()
        self._check(ku, k1, var)
        level, level_std = self.level()
        mean = self._mean(ku, k1)
        if level_std > 0:
            var = var + (1.0 - k1) ** 2 * level_std**2
        return Estimate(mean, np.sqrt(np.maximum(var, 0.0)), level, level_std)

    def log_marginal_likelihood(self) -> float:
        """``log p(v)`` of the readings (nats): with the mean's prior integrated out for a
        finite ``mean_std`` (``log |C + tau^2 1 1'| = log |C| + log(1 + tau^2 1' C^-1 1)``),
        at ``mu_hat`` for GLS, at the known mean for 0."""
        self._require_values()
        s = self.summary
        quad, logdet = s.uu, s.logdet
        tau = self.mean_std
        if math.isinf(tau) and s.oo > 0:
            quad -= s.u1**2 / s.oo
        elif 0 < tau < math.inf:
            quad -= s.u1**2 / (s.oo + tau**-2)
            logdet += math.log1p(tau**2 * s.oo)
        return -0.5 * (quad + logdet + s.n * math.log(2 * math.pi))

    def _require_values(self) -> None:
        if not self.summary.has_values:
            raise ValueError("some readings have no values: only covariances are defined")

    def _residuals(self, readings: Readings) -> Array | None:
        if readings.values is None:
            return None
        return readings.values - self.mean
