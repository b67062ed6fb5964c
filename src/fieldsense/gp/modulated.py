"""A nonstationary GP by an input-dependent amplitude: ``f(x) = mu + s(x) g(x)``.

Heater fields (paper, Section VII) have flat regions near ambient and hot lobes: a
stationary model fits one sill to both, so it is over-confident in the lobes and
under-confident on the flat floor. Here ``g`` is a stationary GP of unit variance with the
correlation ``rho(d / range)`` of one of the covariance models, and the amplitude
``s(x) = exp(h(x))`` is smooth and positive, with ``h`` interpolated bilinearly between
control values on a ``(ky, kx)`` grid laid over a box (:class:`Amplitude`). The covariance is

    K(x, x') = s(x) s(x') rho(|x - x'| / range) + nugget [x = x']

(a valid covariance: the product of a positive-definite kernel with ``s(x) s(x')``;
Rasmussen & Williams 2006, Section 4.2.4). A ``1 x 1`` grid is the stationary model with
``sill = s^2``.

The exact posterior is the dense solver's (:class:`~fieldsense.gp.dense.DensePosterior`)
for ``g' = s_max g``, a stationary field of sill ``s_max^2``, read through footprints whose
quadrature weights are ``w s(p) / s_max`` (Eqs. 6-7: a reading ``sum_q w_q f(p_q)`` is
``mu + sum_q (w_q s(p_q) / s_max) g'(p_q)`` because the weights sum to 1). The map is
``mu + (s(x) / s_max) g'(x)``: the three grid terms of the stationary solver are scaled by
``s / s_max`` (the variance by its square). Since ``s / s_max <= 1`` the exact-arithmetic
bounds of :mod:`fieldsense.gp.numerics` for sill ``s_max^2`` hold for the scaled terms too,
and the noise floor is that of the largest variance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike

from fieldsense._typing import Array
from fieldsense.geometry.area import Area
from fieldsense.gp.covariance import CovarianceModel, make_model
from fieldsense.gp.dense import DensePosterior
from fieldsense.gp.posterior import Posterior, Summary
from fieldsense.sensing.readings import Readings
from fieldsense.sensing.sensors import Footprint


@dataclass(frozen=True)
class Amplitude:
    """A smooth positive amplitude ``s(x) = exp(h(x))`` (field unit, e.g. degC).

    Parameters
    ----------
    lower, upper
        Corners ``(x, y)`` (m) of the box the control grid spans; points outside take the
        value at the nearest point of the box.
    log_values
        ``(ky, kx)`` control values of ``h = log s`` (log degC), at the box's corners and
        evenly between them (a ``1 x 1`` grid is a constant amplitude).
    """

    lower: tuple[float, float]
    upper: tuple[float, float]
    log_values: Array

    def __post_init__(self) -> None:
        h = np.atleast_2d(np.asarray(self.log_values, dtype=float))
        if h.ndim != 2 or h.size == 0 or not np.all(np.isfinite(h)):
            raise ValueError(f"log_values must be a finite (ky, kx) grid, got {h!r}")
        if not all(hi > lo for lo, hi in zip(self.lower, self.upper, strict=True)):
            raise ValueError(f"the amplitude box {self.lower}..{self.upper} is empty")
        object.__setattr__(self, "log_values", h)

    @classmethod
    def constant(cls, sill: float, lower: ArrayLike, upper: ArrayLike) -> Amplitude:
        """The stationary case: ``s = sqrt(sill)`` everywhere."""
        lo, hi = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
        return cls((lo[0], lo[1]), (hi[0], hi[1]), np.full((1, 1), 0.5 * math.log(sill)))

    @property
    def shape(self) -> tuple[int, int]:
        """``(ky, kx)`` of the control grid."""
        ky, kx = self.log_values.shape
        return int(ky), int(kx)

    @property
    def maximum(self) -> float:
        """``max s``: bilinear interpolation takes its extremes at control points."""
        return float(np.exp(np.max(self.log_values)))

    def basis(self, xy: ArrayLike) -> Array:
        """``(n, ky kx)`` bilinear weights of the control values at points ``(n, 2)``:
        non-negative, each row sums to 1, ``h(x) = basis(x) @ log_values.ravel()``."""
        p = np.atleast_2d(np.asarray(xy, dtype=float))
        ky, kx = self.shape
        wx = _hat(p[:, 0], self.lower[0], self.upper[0], kx)
        wy = _hat(p[:, 1], self.lower[1], self.upper[1], ky)
        return np.asarray((wy[:, :, None] * wx[:, None, :]).reshape(p.shape[0], ky * kx))

    def log(self, xy: ArrayLike) -> Array:
        """``h(x) = log s(x)`` at points ``(n, 2)``."""
        return np.asarray(self.basis(xy) @ self.log_values.ravel(), dtype=np.float64)

    def __call__(self, xy: ArrayLike) -> Array:
        """``s(x)`` at points ``(n, 2)`` (field unit)."""
        return np.exp(self.log(xy))


def _hat(x: Array, lo: float, hi: float, k: int) -> Array:
    """``(n, k)`` piecewise-linear hat functions at ``k`` knots evenly over ``[lo, hi]``."""
    if k == 1:
        return np.ones((x.shape[0], 1))
    t = np.clip((x - lo) / (hi - lo), 0.0, 1.0) * (k - 1)
    knots = np.arange(k, dtype=float)
    return np.asarray(np.maximum(0.0, 1.0 - np.abs(t[:, None] - knots[None, :])))


def modulate(fp: Footprint, amplitude: Amplitude) -> Footprint:
    """Footprints whose weights carry ``s(p) / s_max`` (module docstring)."""
    s = amplitude(fp.points.reshape(-1, 2)).reshape(fp.weights.shape) / amplitude.maximum
    return Footprint(fp.points, fp.weights * s)


@dataclass(frozen=True)
class ModulatedPosterior(Posterior):
    """The exact posterior of the amplitude-modulated model (module docstring).

    Build the prior with :meth:`prior`; ``model`` is the stationary model of ``g'`` (sill
    ``s_max^2``), which sets the noise floor and the bounds of the numerical checks.
    """

    model: CovarianceModel
    mean: float
    mean_std: float
    summary: Summary
    amplitude: Amplitude
    inner: DensePosterior = field(repr=False)

    @classmethod
    def prior(
        cls,
        name: str,
        range_m: float,
        amplitude: Amplitude,
        nugget: float = 0.0,
        mean: float = 0.0,
        mean_std: float = 0.0,
    ) -> ModulatedPosterior:
        """The prior: correlation model ``name`` with range ``range_m`` (m), the amplitude,
        a white ``nugget`` (degC^2) and the constant mean's prior (degC)."""
        model = make_model(name, amplitude.maximum**2, range_m, nugget)
        inner = DensePosterior(model, mean, mean_std)
        return cls(model, mean, mean_std, inner.summary, amplitude, inner)

    @property
    def stationary(self) -> bool:
        return False

    def condition(self, readings: Readings) -> ModulatedPosterior:
        moved = Readings(
            modulate(readings.footprint, self.amplitude), readings.noise_var, readings.values
        )
        inner = self.inner.condition(moved)
        return replace(self, inner=inner, summary=inner.summary)

    def covariance(self, a: Footprint, b: Footprint | None = None) -> Array:
        ma = modulate(a, self.amplitude)
        return self.inner.covariance(ma, ma if b is None else modulate(b, self.amplitude))

    def variance(self, a: Footprint) -> Array:
        return self.inner.variance(modulate(a, self.amplitude))

    def _point_terms(self, xy: Array) -> tuple[Array, Array, Array]:
        ku, k1, var = self.inner._point_terms(xy)
        t = self.amplitude(xy) / self.amplitude.maximum
        return t * ku, t * k1, t * t * var

    def _grid_terms(self, area: Area) -> tuple[Array, Array, Array]:
        terms = self._point_terms(area.cells)
        ku, k1, var = (np.asarray(v).reshape(area.shape) for v in terms)
        return ku, k1, var
