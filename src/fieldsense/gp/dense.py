"""The exact solver: Eqs. 4-7 from the kernel at the readings' quadrature nodes.

``Cov(v_l, v_m) = sum_q sum_r w_lq w_mr K(p_lq, p_mr)`` (Eq. 7 with quadrature weights) and
``Cov(v_l, X(p)) = sum_q w_lq K(p_lq, p)`` (Eq. 6). The Cholesky factor ``L`` of
``C = Cov(v) + diag(sigma_n^2 + tau^2)`` grows by one block per batch,

    L = [[L11, 0], [L21, L22]],  L21 = (L11^-1 C12)',  L22 = chol(C22 - L21 L21'),

so earlier readings are never refactorised; ``L^-1 u`` and ``L^-1 1`` grow the same way.
Each batch is factorised once (``L22``, then triangular solves only); every reading's noise
variance is at least the stated floor of :mod:`fieldsense.gp.numerics`, and the pivots are
checked against it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import solve_triangular

from fieldsense._typing import Array
from fieldsense.geometry.area import Area
from fieldsense.gp.covariance import CovarianceModel
from fieldsense.gp.numerics import cholesky, effective_noise
from fieldsense.gp.posterior import Posterior, Summary
from fieldsense.sensing.readings import Readings
from fieldsense.sensing.sensors import Footprint

_CHUNK = 4_000_000  # kernel entries per block (32 MB)


def footprint_covariance(model: CovarianceModel, a: Footprint, b: Footprint) -> Array:
    """Prior covariance of noise-free readings, Eq. 7: ``(len(a), len(b))``."""
    qa, qb = a.weights.shape[1], b.weights.shape[1]
    pb = b.points.reshape(-1, 2)
    rows = max(1, _CHUNK // max(1, pb.shape[0] * qa))
    out = np.empty((len(a), len(b)))
    for s in range(0, len(a), rows):
        pa = a.points[s : s + rows].reshape(-1, 2)
        k = model.matrix(pa, pb).reshape(-1, qa, len(b), qb)
        out[s : s + rows] = np.einsum(
            "nq,nqmr,mr->nm", a.weights[s : s + rows], k, b.weights, optimize=True
        )
    return out


def point_covariance(model: CovarianceModel, xy: Array, b: Footprint) -> Array:
    """Prior covariance between the field at points ``(p, 2)`` and readings, Eq. 6."""
    qb = b.weights.shape[1]
    pb = b.points.reshape(-1, 2)
    rows = max(1, _CHUNK // max(1, pb.shape[0]))
    out = np.empty((xy.shape[0], len(b)))
    for s in range(0, xy.shape[0], rows):
        k = model.matrix(xy[s : s + rows], pb).reshape(-1, len(b), qb)
        out[s : s + rows] = np.einsum("pmr,mr->pm", k, b.weights, optimize=True)
    return out


@dataclass(frozen=True)
class DensePosterior(Posterior):
    """Exact posterior; see the module docstring.

    Build the prior with ``DensePosterior(model, mean, mean_std)``.
    """

    model: CovarianceModel
    mean: float = 0.0
    mean_std: float = 0.0
    summary: Summary = field(default_factory=Summary)
    footprint: Footprint = field(default_factory=lambda: Footprint.concat([]))
    chol: Array = field(default_factory=lambda: np.zeros((0, 0)))
    zu: Array = field(default_factory=lambda: np.zeros(0))
    z1: Array = field(default_factory=lambda: np.zeros(0))

    def condition(self, readings: Readings) -> DensePosterior:
        if len(readings) == 0:
            return self
        fp = readings.footprint
        u = self._residuals(readings)
        r = effective_noise(readings.noise_var, self.model.nugget, self.noise_floor())
        c22 = footprint_covariance(self.model, fp, fp)
        c22[np.diag_indices_from(c22)] += r
        n = self.chol.shape[0]
        if n:
            c12 = footprint_covariance(self.model, self.footprint, fp)
            l21 = solve_triangular(self.chol, c12, lower=True, check_finite=False).T
            c22 -= l21 @ l21.T
        else:
            l21 = np.zeros((len(fp), 0))
        # one factorisation per batch: L22 gives log|S| and both whitened innovations
        l22 = cholesky(c22, r, "dense solver")
        z1 = solve_triangular(l22, 1.0 - l21 @ self.z1, lower=True, check_finite=False)
        logdet = 2.0 * float(np.sum(np.log(np.diag(l22))))
        if u is None or not self.summary.has_values:
            zu = np.zeros(0)
            summary = self.summary.add(len(fp), logdet, None, None, float(z1 @ z1))
        else:
            zu = solve_triangular(l22, u - l21 @ self.zu, lower=True, check_finite=False)
            summary = self.summary.add(
                len(fp), logdet, float(zu @ zu), float(z1 @ zu), float(z1 @ z1)
            )
        chol = np.block([[self.chol, np.zeros((n, len(fp)))], [l21, l22]])
        return DensePosterior(
            self.model,
            self.mean,
            self.mean_std,
            summary,
            Footprint.concat([self.footprint, fp]),
            chol,
            np.concatenate([self.zu, zu]) if zu.size else np.zeros(0),
            np.concatenate([self.z1, z1]),
        )

    def _whiten(self, k: Array) -> Array:
        """``L^-1 k`` for cross-covariances ``k (n, m)`` with the readings."""
        w: Array = solve_triangular(self.chol, k, lower=True, check_finite=False)
        return w

    def covariance(self, a: Footprint, b: Footprint | None = None) -> Array:
        b = a if b is None else b
        prior = footprint_covariance(self.model, a, b)
        if not self.chol.shape[0]:
            return prior
        wa = self._whiten(footprint_covariance(self.model, self.footprint, a))
        wb = wa if b is a else self._whiten(footprint_covariance(self.model, self.footprint, b))
        return prior - wa.T @ wb

    def variance(self, a: Footprint) -> Array:
        prior = np.array(
            [
                footprint_covariance(self.model, a[i : i + 1], a[i : i + 1])[0, 0]
                for i in range(len(a))
            ]
        )
        if not self.chol.shape[0]:
            return prior
        wa = self._whiten(footprint_covariance(self.model, self.footprint, a))
        out: Array = prior - np.sum(wa * wa, axis=0)
        return out

    def _point_terms(self, xy: Array) -> tuple[Array, Array, Array]:
        prior = np.full(xy.shape[0], self.model.sill)
        if not self.chol.shape[0]:
            zero = np.zeros(xy.shape[0])
            return zero, zero, prior
        w = self._whiten(point_covariance(self.model, xy, self.footprint).T)
        ku = w.T @ self.zu if self.summary.has_values else np.full(xy.shape[0], np.nan)
        return ku, w.T @ self.z1, prior - np.sum(w * w, axis=0)

    def _grid_terms(self, area: Area) -> tuple[Array, Array, Array]:
        terms = self._point_terms(area.cells)
        ku, k1, var = (t.reshape(area.shape) for t in terms)
        return ku, k1, var
