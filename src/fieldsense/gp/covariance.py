"""Homogeneous covariance models (DESIGN section 3).

Each model writes only its correlation ``rho(r)`` of the scaled distance ``r = d / range``;
the base class derives covariances, matrices, variograms and the two-dimensional spectral
density used by the spectral solver.

Convention. With sill ``sigma^2``, range ``a`` and nugget ``tau^2``::

    K(d) = sigma^2 rho(d / a) + tau^2 [d = 0]

and in particular the **Gaussian** model is ``K(d) = sigma^2 exp(-(d / a)^2)``. The paper's
"Gaussian model with a = 0.646 m" is ``range = 0.646`` here. Conversions for the same
Gaussian kernel elsewhere:

=========================  ===========================================
practical range (5 %)      ``sqrt(3) a``  (1.12 m for a = 0.646 m)
scikit-learn ``RBF``       ``length_scale = a / sqrt(2)``
GSTools ``Gaussian``       ``len_scale = a, rescale = 1.0`` (the default
                           rescale ``sqrt(pi) / 2`` means a 13 % longer range)
scikit-gstat               effective range ``2 a``
PyKrige                    ``range = 7 a / 4``
=========================  ===========================================

The Matérn models use ``rho(r) = (1 + sqrt(3) r) exp(-sqrt(3) r)`` (nu = 3/2) and
``(1 + sqrt(5) r + 5 r^2 / 3) exp(-sqrt(5) r)`` (nu = 5/2), i.e. scikit-learn's ``Matern``
with ``length_scale = a``; the exponential model is ``exp(-r)``; the spherical model is
``1 - 3 r / 2 + r^3 / 2`` for ``r < 1`` and zero beyond.

The nugget is white variation at scales below any footprint: it adds ``tau^2`` to the
variance of every grid cell and every reading (a reading sees it like sensor noise), and
the smooth part ``sigma^2 rho`` is what readings average and what the posterior maps.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike
from scipy import integrate, special
from scipy.spatial import distance

from fieldsense._typing import Array


@dataclass(frozen=True)
class CovarianceModel(ABC):
    """A stationary, isotropic covariance ``K(d) = sill rho(d / range) + nugget [d = 0]``.

    Parameters
    ----------
    sill
        Variance ``sigma^2`` of the smooth part, in (field unit)^2, e.g. degC^2.
    range
        Range ``a`` in metres (see the module docstring for the convention).
    nugget
        Variance ``tau^2`` of the white part, in (field unit)^2.
    """

    sill: float = 1.0
    range: float = 1.0
    nugget: float = 0.0

    name: ClassVar[str]
    smooth: ClassVar[bool] = False

    def __post_init__(self) -> None:
        if not (self.sill > 0 and math.isfinite(self.sill)):
            raise ValueError(f"sill must be a finite number > 0, got {self.sill}")
        if not (self.range > 0 and math.isfinite(self.range)):
            raise ValueError(f"range must be a finite number > 0 (m), got {self.range}")
        if not (self.nugget >= 0 and math.isfinite(self.nugget)):
            raise ValueError(f"nugget must be a finite number >= 0, got {self.nugget}")

    @abstractmethod
    def correlation(self, r: Array) -> Array:
        """Correlation ``rho`` of the scaled distance ``r = d / range`` (``rho(0) = 1``)."""

    def smooth_covariance(self, d: ArrayLike) -> Array:
        """``sill * rho(d / range)``: the covariance without the nugget."""
        return self.sill * self.correlation(np.asarray(d, dtype=float) / self.range)

    def __call__(self, d: ArrayLike) -> Array:
        """``K(d)`` including the nugget at ``d == 0``."""
        d = np.asarray(d, dtype=float)
        return np.asarray(self.smooth_covariance(d) + self.nugget * (d == 0), dtype=np.float64)

    def variogram(self, d: ArrayLike) -> Array:
        """Semivariogram ``gamma(d) = K(0) - K(d)``, zero at ``d = 0``."""
        d = np.asarray(d, dtype=float)
        return (self.sill + self.nugget) - self(d)

    def matrix(self, a: ArrayLike, b: ArrayLike | None = None, nugget: bool = True) -> Array:
        """Covariance matrix between point sets ``a (n, k)`` and ``b (m, k)``.

        With ``b`` omitted the matrix of ``a`` with itself, with the nugget on its diagonal
        when ``nugget`` is true.
        """
        pa = np.atleast_2d(np.asarray(a, dtype=float))
        pb = pa if b is None else np.atleast_2d(np.asarray(b, dtype=float))
        d = distance.cdist(pa, pb)
        k = self.smooth_covariance(d)
        if b is None and nugget and self.nugget > 0:
            k[np.diag_indices_from(k)] += self.nugget
        return k

    def spectral_density(self, omega: ArrayLike) -> Array:
        """Two-dimensional spectral density ``S(|omega|)`` of the smooth part.

        Convention ``S(w) = integral of K(x) exp(-i w.x) dx`` over the plane, so that
        ``K(0) = (2 pi)^-2 integral of S``; ``omega`` in rad/m. The default evaluates the
        Hankel transform ``2 pi integral of K(d) J0(w d) d dd`` numerically.
        """
        w = np.atleast_1d(np.asarray(omega, dtype=float))
        out = np.empty_like(w)
        for i, wi in enumerate(w.ravel()):
            out.flat[i] = self._hankel(float(wi))
        return out.reshape(np.shape(omega))

    def _hankel(self, w: float) -> float:
        upper = self.range * self._support()

        def f(d: float) -> float:
            return float(self.smooth_covariance(d) * special.j0(w * d) * d)

        value, _ = integrate.quad(f, 0.0, upper, limit=400)
        return float(2.0 * math.pi * value)

    def _support(self) -> float:
        """Scaled distance beyond which ``rho`` is negligible (1e-16)."""
        return 40.0

    def correlation_length(self, tol: float) -> float:
        """Smallest distance (m) beyond which ``|rho| <= tol``."""
        upper = self._support()
        while abs(float(self.correlation(np.asarray(upper)))) > tol and upper < 1e6:
            upper *= 2.0
        r = np.linspace(0.0, upper, 20001)
        above = np.nonzero(np.abs(self.correlation(r)) > tol)[0]
        return float(r[above[-1] + 1] * self.range) if above.size else 0.0


@dataclass(frozen=True)
class Gaussian(CovarianceModel):
    """``rho(r) = exp(-r^2)``; spectral density ``sill pi a^2 exp(-a^2 w^2 / 4)``."""

    name: ClassVar[str] = "gaussian"
    smooth: ClassVar[bool] = True

    def correlation(self, r: Array) -> Array:
        return np.asarray(np.exp(-np.square(r)), dtype=np.float64)

    def spectral_density(self, omega: ArrayLike) -> Array:
        w = np.asarray(omega, dtype=float)
        a = self.range
        return np.asarray(
            self.sill * math.pi * a * a * np.exp(-(a * a) * w * w / 4.0), dtype=np.float64
        )

    def _support(self) -> float:
        return 6.1


@dataclass(frozen=True)
class Exponential(CovarianceModel):
    """``rho(r) = exp(-r)`` (Matérn nu = 1/2)."""

    name: ClassVar[str] = "exponential"

    def correlation(self, r: Array) -> Array:
        return np.exp(-r)

    def spectral_density(self, omega: ArrayLike) -> Array:
        return _matern_density(self, 0.5, omega)


@dataclass(frozen=True)
class Matern32(CovarianceModel):
    """``rho(r) = (1 + sqrt(3) r) exp(-sqrt(3) r)``."""

    name: ClassVar[str] = "matern32"

    def correlation(self, r: Array) -> Array:
        s = math.sqrt(3.0) * r
        return np.asarray((1.0 + s) * np.exp(-s), dtype=np.float64)

    def spectral_density(self, omega: ArrayLike) -> Array:
        return _matern_density(self, 1.5, omega)


@dataclass(frozen=True)
class Matern52(CovarianceModel):
    """``rho(r) = (1 + sqrt(5) r + 5 r^2 / 3) exp(-sqrt(5) r)``."""

    name: ClassVar[str] = "matern52"
    smooth: ClassVar[bool] = True

    def correlation(self, r: Array) -> Array:
        s = math.sqrt(5.0) * r
        return np.asarray((1.0 + s + s * s / 3.0) * np.exp(-s), dtype=np.float64)

    def spectral_density(self, omega: ArrayLike) -> Array:
        return _matern_density(self, 2.5, omega)


@dataclass(frozen=True)
class Spherical(CovarianceModel):
    """``rho(r) = 1 - 3 r / 2 + r^3 / 2`` for ``r < 1``, else 0 (valid up to 3-D)."""

    name: ClassVar[str] = "spherical"

    def correlation(self, r: Array) -> Array:
        r = np.asarray(r, dtype=float)
        return np.where(r < 1.0, 1.0 - 1.5 * r + 0.5 * r**3, 0.0)

    def _support(self) -> float:
        return 1.0


def _matern_density(model: CovarianceModel, nu: float, omega: ArrayLike) -> Array:
    """2-D Matérn spectral density (Rasmussen & Williams 2006, Eq. 4.15, with D = 2)."""
    w = np.asarray(omega, dtype=float)
    a = model.range
    lam = 2.0 * nu / (a * a)
    # D = 2 in Eq. 4.15, in angular frequency: S(w) = sill 4 pi nu lam^nu (lam + w^2)^-(nu + 1)
    return np.asarray(
        model.sill * 4.0 * math.pi * nu * lam**nu * (lam + w * w) ** (-(nu + 1.0)), dtype=np.float64
    )


MODELS: dict[str, type[CovarianceModel]] = {
    cls.name: cls for cls in (Gaussian, Exponential, Matern32, Matern52, Spherical)
}


def make_model(name: str, sill: float, range: float, nugget: float = 0.0) -> CovarianceModel:
    """Build a covariance model by its configuration name (``gaussian``, ``matern32``, ...)."""
    try:
        cls = MODELS[name]
    except KeyError:
        raise ValueError(
            f"unknown covariance model {name!r}; choose from {sorted(MODELS)}"
        ) from None
    return cls(sill=sill, range=range, nugget=nugget)
