"""A reduced-rank basis for smooth stationary kernels (Solin & Särkkä, Stat. Comput. 2020).

On a box ``[c - L, c + L]`` the Laplacian's Dirichlet eigenfunctions are products of sines,

    phi_j(x, y) = L_x^-1/2 sin(pi j_x (x - c_x + L_x) / (2 L_x)) * (same in y),

and a stationary kernel is ``K(p, p') ~ sum_j S(|omega_j|) phi_j(p) phi_j(p')`` with
``omega_j = (pi j_x / 2 L_x, pi j_y / 2 L_y)`` and ``S`` the kernel's spectral density. The
error has two parts, both controlled here: the box's boundary (the approximation is the
kernel minus its mirror images, so the box extends a margin ``delta`` with
``K(2 delta) <= tol * sill`` beyond everything that is observed or predicted) and the
truncation of the spectrum (kept up to ``omega_max`` where the spectral tail is below
``tol``). The kernel error is then measured, not assumed: :meth:`SpectralBasis.fit` checks
the reconstruction against ``K`` and grows the basis until it is within ``tol * sill``.

Two facts make this fast. The basis is separable, ``phi_j = phi_jx(x) phi_jy(y)``, so maps on
a regular grid cost ``O(n_x J^3 + n_x n_y J^2)`` instead of ``O(cells M^2)``; and each
reading is one ``M``-vector whatever its quadrature, so updates cost ``O(M^2)`` per
reading, independent of how many readings came before.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import blas, lapack, solve_triangular

from fieldsense._typing import Array
from fieldsense.geometry.area import Area
from fieldsense.gp import nogil
from fieldsense.gp.covariance import CovarianceModel
from fieldsense.gp.numerics import (
    JITTER,
    SPECTRAL_FIX,
    SPECTRAL_FLOOR,
    NumericalError,
    check_weight_variances,
    cholesky,
    effective_noise,
    floor_note,
    spectral_reason,
)
from fieldsense.gp.posterior import Posterior, Summary, mean_shift
from fieldsense.sensing.readings import Readings
from fieldsense.sensing.sensors import Footprint

_FEATURE_ROWS = 256  # readings per block of :meth:`SpectralBasis.features` (1.5 MB at M = 729)
_AXIS_POINTS = 16384  # points per block of :meth:`SpectralBasis.axis` (4.7 MB at J = 36)


@dataclass(frozen=True)
class SpectralBasis:
    """Separable sine basis of ``J_x * J_y`` modes on a box, with whitening scales.

    Attributes
    ----------
    centre, half_width
        Box centre and half widths ``L`` (m).
    modes
        ``(J_x, J_y)``.
    scale
        ``(J_x * J_y,)`` square roots of the prior weight variances ``S(omega_j)``, so that
        features ``phi_j * scale_j`` have a standard-normal prior.
    kernel_error
        Largest measured ``|K~ - K|`` over the check pairs, in units of the sill.
    lower, upper
        Corners (m) of the region where that error holds: every quadrature node and every
        predicted point must lie inside.
    """

    centre: Array
    half_width: Array
    modes: tuple[int, int]
    scale: Array
    kernel_error: float
    lower: Array
    upper: Array

    @property
    def size(self) -> int:
        """Number of basis functions ``M``."""
        return self.modes[0] * self.modes[1]

    def axis(self, coord: Array, dim: int) -> Array:
        """One-dimensional factors ``(..., J_dim)`` at coordinates along axis ``dim``."""
        lw = float(self.half_width[dim])
        theta = np.pi * (np.asarray(coord, dtype=float) - self.centre[dim] + lw) / (2 * lw)
        flat, jn = theta.reshape(-1), self.modes[dim]
        out = np.empty((flat.size, jn))
        rows = np.empty((jn, min(flat.size, _AXIS_POINTS)))
        # sin(j theta) by the recurrence s_{j+1} = 2 cos(theta) s_j - s_{j-1}: two
        # transcendental calls per point instead of J (errors grow like j eps: 1e-14 at J = 60);
        # mode by mode over a block of points (contiguous rows), then transposed into place
        for i in range(0, flat.size, _AXIS_POINTS):
            t = flat[i : i + _AXIS_POINTS]
            r = rows[:, : t.size]
            r[0] = np.sin(t)
            if jn > 1:
                two_cos = 2.0 * np.cos(t)
                np.multiply(two_cos, r[0], out=r[1])
                for j in range(2, jn):
                    np.multiply(two_cos, r[j - 1], out=r[j])
                    r[j] -= r[j - 2]
            np.divide(r.T, math.sqrt(lw), out=out[i : i + t.size])
        return out.reshape(*theta.shape, jn)

    def check_inside(self, xy: Array) -> None:
        """Refuse points ``(..., 2)`` outside the region where the kernel error is bounded."""
        pts = np.asarray(xy).reshape(-1, 2)
        out = np.any((pts < self.lower - 1e-9) | (pts > self.upper + 1e-9), axis=1)
        if np.any(out):
            p = pts[np.flatnonzero(out)[0]]
            raise ValueError(
                f"point ({p[0]:.3f}, {p[1]:.3f}) m lies outside the spectral solver's region "
                f"[{self.lower[0]:.3f}, {self.upper[0]:.3f}] x [{self.lower[1]:.3f}, "
                f"{self.upper[1]:.3f}] m; build the prior over a larger extent"
            )

    def features(
        self, fp: Footprint, row_scale: Array | None = None, whiten: bool = True, extra: int = 0
    ) -> Array:
        """Whitened features ``(n, M)`` of readings: ``h_j = scale_j sum_q w_q phi_j(p_q)``,
        each row times ``row_scale`` (``(n,)``) if given; without the factors ``scale_j``
        when not ``whiten`` (the caller applies them to ``M``-sized results instead); and
        ``extra`` columns of zeros after them (``(n, M + extra)``), where a caller puts
        vectors that one pass over the rows should carry along.

        Written block by block into one array: the outer products and the whitening of a
        block are done while it is in cache, and no second ``(n, M)`` array is allocated (at
        ``n = 5,000``, ``M = 729`` its page faults alone cost 3 ms).
        """
        self.check_inside(fp.points[fp.weights > 0])
        jx, jy = self.modes
        n, m = len(fp), jx * jy
        w = fp.weights if row_scale is None else fp.weights * row_scale[:, None]
        fx = self.axis(fp.points[..., 0], 0) * w[..., None]  # (n, q, J_x)
        fy = self.axis(fp.points[..., 1], 1)  # (n, q, J_y)
        out = np.empty((n, m + extra))
        out[:, m:] = 0.0
        o3 = out[:, :m].reshape(n, jx, jy)  # a view: rows keep their stride, columns split
        s2 = self.scale.reshape(jx, jy)
        for i in range(0, n, _FEATURE_ROWS):
            j = min(n, i + _FEATURE_ROWS)
            if w.shape[1] == 1:  # one node: an outer product per reading
                np.einsum("na,nb->nab", fx[i:j, 0], fy[i:j, 0], out=o3[i:j])
            else:
                np.matmul(fx[i:j].transpose(0, 2, 1), fy[i:j], out=o3[i:j])
            if whiten:
                o3[i:j] *= s2
        return out

    @cached_property
    def scale_outer(self) -> Array:
        """``scale scale'`` ``(M, M)``, computed once per basis."""
        return np.asarray(np.outer(self.scale, self.scale), dtype=np.float64)

    def point_features(self, xy: Array) -> Array:
        """Whitened features ``(p, M)`` at ground points ``(p, 2)``."""
        self.check_inside(xy)
        fx = self.axis(xy[:, 0], 0)
        fy = self.axis(xy[:, 1], 1)
        return (fx[:, :, None] * fy[:, None, :]).reshape(xy.shape[0], -1) * self.scale

    def grid_means(self, coefs: Array, x: Array, y: Array) -> Array:
        """``sum_j phi_j(x, y) scale_j coefs_jr`` on the grid for each column ``r`` of
        ``coefs (M, r)``: ``(r, ny, nx)`` (separable: two small products per column)."""
        self.check_inside(np.array([[x.min(), y.min()], [x.max(), y.max()]]))
        c = (coefs * self.scale[:, None]).reshape(*self.modes, -1)  # (jx, jy, r)
        t = np.einsum("yb,abr->ray", self.axis(y, 1), c, optimize=True)  # (r, jx, ny)
        return np.asarray(
            np.einsum("ray,xa->ryx", t, self.axis(x, 0), optimize=True), dtype=np.float64
        )

    def grid_variance(self, cov: Array, x: Array, y: Array) -> Array:
        """``phi(p)^T diag(s) cov diag(s) phi(p)`` on the grid ``(ny, nx)`` (separable)."""
        self.check_inside(np.array([[x.min(), y.min()], [x.max(), y.max()]]))
        jx, jy = self.modes
        # S[a, c, b, d] = scale_ab cov[ab, cd] scale_cd, the x modes first (one strided pass)
        four = (jx, jy, jx, jy)
        s = np.empty((jx, jx, jy, jy))
        np.multiply(
            cov.reshape(four).transpose(0, 2, 1, 3),
            self.scale_outer.reshape(four).transpose(0, 2, 1, 3),
            out=s,
        )
        ax, ay = self.axis(x, 0), self.axis(y, 1)
        # V[x, b, d] = sum_ac ax[x, a] ax[x, c] S[a, c, b, d]: one (n_x, J_x^2) x (J_x^2, J_y^2)
        # product; then the quadratic form in ay for each (y, x)
        a2 = (ax[:, :, None] * ax[:, None, :]).reshape(x.size, jx * jx)
        v = (a2 @ s.reshape(jx * jx, jy * jy)).reshape(x.size, jy, jy)
        w = np.einsum("yb,xbd->yxd", ay, v, optimize=True)
        return np.asarray(np.einsum("yxd,yd->yx", w, ay, optimize=True), dtype=np.float64)

    def gram(self, area: Area, cells: NDArray[np.bool_] | None = None) -> Array:
        """``W = D Phi' Phi D`` over the grid's ``cells`` (all by default): ``(M, M)``.

        Over the whole grid ``Phi' Phi = G_x kron G_y`` with ``G = axis' axis`` (separable).
        """
        if cells is None or np.all(cells):
            ax, ay = self.axis(area.x, 0), self.axis(area.y, 1)
            return np.kron(ax.T @ ax, ay.T @ ay) * np.outer(self.scale, self.scale)
        phi = self.point_features(area.cells[np.asarray(cells).ravel()])
        return phi.T @ phi

    def kernel(self, a: Array, b: Array) -> Array:
        """Approximated smooth covariance between points ``(p, 2)`` and ``(r, 2)``."""
        return self.point_features(a) @ self.point_features(b).T

    @classmethod
    def fit(
        cls,
        model: CovarianceModel,
        lower: Array,
        upper: Array,
        tol: float = 1e-6,
        max_modes: int = 4096,
    ) -> SpectralBasis | None:
        """The smallest basis found whose kernel error over ``[lower, upper]`` is <= ``tol``.

        Returns ``None`` when that would need more than ``max_modes`` modes (the kernel's
        spectrum decays too slowly for the tolerance: use the dense solver).
        """
        lower, upper = np.asarray(lower, float), np.asarray(upper, float)
        centre = (lower + upper) / 2
        omega = _cutoff(model, tol)
        if omega is None:
            return None
        # up to four mirror images meet in a corner: keep each below tol / 4
        margin = model.correlation_length(tol / 4) / 2
        for _ in range(6):
            half = (upper - lower) / 2 + margin
            modes = np.ceil(omega * 2 * half / np.pi).astype(int) + 1
            if int(modes[0]) * int(modes[1]) > max_modes:
                return None
            basis = replace(
                cls._build(model, centre, half, (int(modes[0]), int(modes[1]))),
                lower=lower,
                upper=upper,
            )
            error = _kernel_error(basis, model, lower, upper)
            if error <= tol:
                return replace(basis, kernel_error=error)
            margin, omega = margin * 1.1, omega * 1.1
        return None

    @classmethod
    def _build(
        cls, model: CovarianceModel, centre: Array, half: Array, modes: tuple[int, int]
    ) -> SpectralBasis:
        wx = np.pi * np.arange(1, modes[0] + 1) / (2 * half[0])
        wy = np.pi * np.arange(1, modes[1] + 1) / (2 * half[1])
        w = np.sqrt(wx[:, None] ** 2 + wy[None, :] ** 2).ravel()
        density = np.maximum(model.spectral_density(w), 0.0)
        lower, upper = centre - half, centre + half
        return cls(centre, half, modes, np.sqrt(density), math.inf, lower, upper)


def _cutoff(model: CovarianceModel, tol: float) -> float | None:
    """Radial frequency (rad/m) beyond which the spectral mass is below ``tol`` of the sill."""
    w = np.geomspace(1e-3, 1e4, 4000) / model.range
    s = model.spectral_density(w) * w / (2 * math.pi) / model.sill
    # cumulative mass from the top, by the trapezoidal rule on the log grid
    seg = 0.5 * (s[1:] + s[:-1]) * np.diff(w)
    tail = np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])
    if tail[0] < 0.99:  # the density does not integrate to the sill on this range
        return None
    below = np.nonzero(tail <= tol / 4)[0]
    return float(w[below[0]]) if below.size else None


def _kernel_error(
    basis: SpectralBasis, model: CovarianceModel, lower: Array, upper: Array
) -> float:
    """Largest ``|K~ - K| / sill`` over lines through the region, corners and centre included."""
    t = np.linspace(0.0, 1.0, 41)
    diag = lower + t[:, None] * (upper - lower)
    anti = np.column_stack(
        [lower[0] + t * (upper[0] - lower[0]), upper[1] - t * (upper[1] - lower[1])]
    )
    edge = np.column_stack([lower[0] + t * (upper[0] - lower[0]), np.full_like(t, lower[1])])
    pts = np.concatenate([diag, anti, edge])
    approx = basis.kernel(pts, pts)
    exact = model.matrix(pts, nugget=False)
    return float(np.max(np.abs(approx - exact)) / model.sill)


def _cholesky(a: Array, what: str, lower_filled: bool = False) -> Array:
    """Lower Cholesky factor (LAPACK ``dpotrf``), refusing a matrix rounding left indefinite;
    only the lower triangle of ``a`` is read when ``lower_filled``."""
    c, info = lapack.dpotrf(a if lower_filled else np.asfortranarray(a), lower=1, clean=1)
    if info != 0:
        raise NumericalError(
            f"spectral solver: the {what} is not positive definite in double precision; "
            f"{SPECTRAL_FIX}"
        )
    return np.asarray(c, dtype=np.float64)


def _inverse(chol: Array, what: str) -> Array:
    """Symmetric inverse ``L^-T L^-1`` from a lower Cholesky factor ``L`` (``2 M^3 / 3``):
    the triangular inverse by :func:`_triangular_inverse`, then LAPACK ``dlauum``."""
    inv, info = lapack.dlauum(_triangular_inverse(chol, what), lower=1)
    if info != 0:
        raise NumericalError(f"spectral solver: the {what} could not be inverted; {SPECTRAL_FIX}")
    out = inv + inv.T  # dlauum leaves the upper triangle of the (lower) inverse: zeros
    out[np.diag_indices_from(out)] *= 0.5
    return np.asarray(out, dtype=np.float64)


def _triangular_inverse(low: Array, what: str) -> Array:
    """Inverse of the lower triangular ``low`` (Fortran order), zero above the diagonal.

    By halves, ``[[A, 0], [B, C]]^-1 = [[A^-1, 0], [-C^-1 B A^-1, C^-1]]`` with the two
    products as triangular matrix products (``dtrmm``), down to LAPACK ``dtrtri`` on blocks
    of at most ``_TRTRI_BLOCK``: 1.4x faster here than one single-threaded ``dtrtri`` at
    ``M = 729`` (``benchmarks/bench_spectral.py`` prints both), as fast at ``M = 1,296``,
    with the same ``M^3 / 3`` flops."""
    m = low.shape[0]
    if m <= _TRTRI_BLOCK:
        out, info = lapack.dtrtri(low, lower=1)
        if info != 0:
            raise NumericalError(
                f"spectral solver: the {what} is singular in double precision; {SPECTRAL_FIX}"
            )
        return np.asarray(out, dtype=np.float64)
    k = m // 2
    out = np.zeros((m, m), order="F")
    out[:k, :k] = a = _triangular_inverse(low[:k, :k], what)
    out[k:, k:] = c = _triangular_inverse(low[k:, k:], what)
    ba = blas.dtrmm(1.0, a, np.asfortranarray(low[k:, :k]), side=1, lower=1)  # B A^-1
    out[k:, :k] = blas.dtrmm(-1.0, c, ba, side=0, lower=1, overwrite_b=1)  # -C^-1 B A^-1
    return out


_TRTRI_BLOCK = 128


_CHECK_KAPPA = 1e6  # information matrices this ill-conditioned get their rounding checked
MAP_ROUNDING = 1e-6
"""Rounding of the spectral mean map accepted, relative to ``1 + |shift| + sqrt(sill)``
(degC): a hundredth of the solver's stated accuracy of 1e-4 of the data's scale."""


def _rows_times(at: Array, v: Array) -> Array:
    """``A[:, :M] v`` for the batch ``A = at'`` (``(k, M + c)``, Fortran ``at``) and ``v``
    ``(M, p)``: one pass over the rows (the ``c`` trailing columns meet zeros)."""
    pad = np.zeros((at.shape[0], v.shape[1]), order="F")
    pad[: v.shape[0]] = v
    return np.asarray(blas.dgemm(1.0, at, pad, trans_a=1), dtype=np.float64)


def _quads(at: Array, d: Array, res: Array, z: Array, old: Array | None) -> Array:
    """``e' S^-1 e'`` for the columns ``e`` of ``res`` (``(k, c)``, whitened residuals of a
    batch with features ``G = G0 diag(d)``, ``G0`` the leading columns of ``at'``), given
    ``z = P^-1 G' e``: ``(e - G z)'(e' - G z') + z' Sigma^-1 z'`` with ``Sigma = old old'``
    (``I`` when ``old`` is ``None``).

    The fit's residual plus its penalty: two non-negative parts, stationary in ``z`` (an
    error in ``z`` changes them at second order only), where ``e' R^-1 e - g' P^-1 g`` would
    subtract numbers as large as ``n / r`` (readings at the noise floor)."""
    fit = res - _rows_times(at, d[:, None] * z)
    pen = z if old is None else solve_triangular(old, z, lower=True, check_finite=False)
    return np.asarray(fit.T @ fit + pen.T @ pen, dtype=np.float64)


def flop_floor(n: int, m: int) -> float:
    """Floating-point operations an information-form update of ``n`` readings in ``m``
    modes cannot avoid: the rank-``n`` update ``n m^2``, one Cholesky ``m^3 / 3`` and the
    inverse from it ``2 m^3 / 3`` (the benchmark divides by the machine's measured dgemm
    rate to print the time floor beside the time)."""
    return float(n) * m * m + m**3 / 3 + 2 * m**3 / 3


@dataclass(frozen=True)
class Gain:
    """One batch's update of the weights' mean, for any values of its readings.

    With ``m`` the known-mean posterior mean of the weights before the batch (``m_u``)
    and ``u = v - mu_0`` the batch's residuals, ``m' = m + K (u - H m)`` (the Kalman form of
    Eq. 4), and ``1' C^-1 u`` grows by ``z1' (u - H m)``.

    Attributes
    ----------
    H
        ``(k, M)`` whitened features of the batch.
    K
        ``(M, k)`` gain ``Sigma H' S^-1``.
    z1
        ``(k,)`` ``S^-1 (1 - H m_1)``.
    """

    H: Array
    K: Array
    z1: Array


@dataclass(frozen=True)
class SpectralPosterior(Posterior):
    """Posterior of the basis weights ``z ~ N(0, I)``: covariance ``Sigma`` and the means
    ``m_u = Sigma H' R^-1 u`` and ``m_1 = Sigma H' R^-1 1`` of the weights given the residuals
    ``u = v - mu_0`` and given ones (so that ``k' C^-1 u = h' m_u``, ``k' C^-1 1 = h' m_1``).

    Each batch ``H`` (whitened features) updates ``Sigma`` by Woodbury,
    ``Sigma' = Sigma - B S^-1 B'`` with ``B = Sigma H'`` and ``S = H B + R``: ``O(M^2)`` per
    reading, and each mean by its Kalman step ``m' = m + K (e - H m)``. The means are kept,
    not the information vectors ``H' R^-1 u``: those grow like ``n / r`` and their
    difference, which the map needs, would be lost to rounding when the readings are nearly
    noiseless. Build the prior with :func:`SpectralPosterior.prior`.
    """

    model: CovarianceModel
    basis: SpectralBasis
    mean: float = 0.0
    mean_std: float = 0.0
    summary: Summary = field(default_factory=Summary)
    sigma: Array = field(default_factory=lambda: np.zeros((0, 0)))
    mu: Array = field(default_factory=lambda: np.zeros(0))
    m1: Array = field(default_factory=lambda: np.zeros(0))

    @classmethod
    def prior(
        cls,
        model: CovarianceModel,
        basis: SpectralBasis,
        mean: float = 0.0,
        mean_std: float = 0.0,
    ) -> SpectralPosterior:
        """The unconditioned GP in ``basis``."""
        m = basis.size
        return cls(model, basis, mean, mean_std, Summary(), np.eye(m), np.zeros(m), np.zeros(m))

    def noise_floor(self) -> float:
        """``SPECTRAL_FLOOR`` times the measured kernel error times the sill (at least the
        dense floor): far below it the basis' own error, not the readings, shapes the map."""
        return max(SPECTRAL_FLOOR * self.basis.kernel_error, JITTER) * self.model.sill

    def floor_note(self, noise_std: float) -> str | None:
        return floor_note(
            noise_std,
            self.model.nugget,
            self.noise_floor(),
            spectral_reason(self.basis.kernel_error),
        )

    def _fix(self) -> str:
        return SPECTRAL_FIX

    def condition(self, readings: Readings) -> SpectralPosterior:
        if len(readings) == 0:
            return self
        return self._condition(readings, gain=False)[0]

    def condition_with_gain(self, readings: Readings) -> tuple[SpectralPosterior, Gain]:
        """:meth:`condition`, also returning the batch's Kalman gain (always by Woodbury).

        With it, the posterior mean of any values of these readings follows without
        refactorising: ``m' = m + K (u - H m)`` (see :class:`Gain`).
        """
        if len(readings) == 0:
            m = self.basis.size
            return self, Gain(np.zeros((0, m)), np.zeros((m, 0)), np.zeros(0))
        post, gain = self._condition(readings, gain=True)
        assert gain is not None
        return post, gain

    def _condition(self, readings: Readings, gain: bool) -> tuple[SpectralPosterior, Gain | None]:
        r = effective_noise(readings.noise_var, self.model.nugget, self.noise_floor())
        u = self._residuals(readings)
        u = u if self.summary.has_values else None
        out: Gain | None = None
        if gain or len(readings) <= self.basis.size // 4:
            H = self.basis.features(readings.footprint)
            # a zero mean (the prior's) predicts zero: no pass over H needed
            e1 = 1.0 - H @ self.m1 if self.m1.any() else np.ones(len(r))
            eu = None
            if u is not None:
                eu = u - H @ self.mu if self.mu.any() else u
            sigma, summary, step1, stepu, out = self._woodbury(H, r, eu, e1, gain)
            m1 = self.m1 + step1  # the Kalman steps of the means
            mu = self.mu + stepu if eu is not None else self.mu
        else:
            sigma, summary, mu, m1 = self._information(readings.footprint, r, u)
        check_weight_variances(np.diag(sigma), "spectral solver")
        return replace(self, summary=summary, sigma=sigma, mu=mu, m1=m1), out

    def _woodbury(
        self, H: Array, r: Array, eu: Array | None, e1: Array, gain: bool
    ) -> tuple[Array, Summary, Array, Array, Gain | None]:
        """Small batches: ``Sigma - C' C`` with ``C = L^-1 B``, ``B = H Sigma`` and ``L`` the
        Cholesky factor of ``S = H Sigma H' + R``; returns ``Sigma'``, the summary, the
        means' Kalman steps ``K e1`` and ``K eu`` (``K = C' L^-1``, empty without values)
        and, if ``gain``, the batch's :class:`Gain`.

        The update is one matrix product written into a copy of ``Sigma`` (``dgemm``,
        ``beta = 1``; ``Sigma`` read column-major, which for a symmetric matrix is a plain
        copy): two passes over ``M x M`` memory, where forming ``K B'``, subtracting and
        symmetrising took six (1.7-3.3x faster for 64 to 1 readings at ``M = 784``,
        ``benchmarks/bench_spectral.py``). Entries ``(i, j)`` and ``(j, i)`` are the same
        sum of the same products, equal to rounding (BLAS' edge kernels may add them in
        another order; ``tests/test_posterior.py`` holds the asymmetry within 1e-13), and
        every reader of ``Sigma`` takes one triangle (Cholesky, ``eigh``) or a product
        with it. The transpose of BLAS' column-major result is returned: row-major, as
        ``Sigma`` was.
        """
        B = H @ self.sigma  # (k, M): Sigma is symmetric
        S = B @ H.T
        S[np.diag_indices_from(S)] += r
        L = cholesky(S, r, "solver", SPECTRAL_FIX)
        summary = self.summary.extend_factored(L, eu, e1)
        # the solves and the product through :mod:`.nogil`: scipy's own routines, with
        # the interpreter's lock released (the planners condition in threads)
        C = nogil.solve_triangular(L, B, lower=True)  # (k, M)
        sigma = nogil.minus_gram(C, self.sigma)
        w1 = nogil.solve_triangular(L, e1, lower=True)
        step1 = C.T @ w1
        stepu = np.zeros(0)
        if eu is not None:
            stepu = C.T @ nogil.solve_triangular(L, eu, lower=True)
        if not gain:
            return sigma, summary, step1, stepu, None
        K = nogil.solve_triangular(L, C, lower=True, trans=True).T  # B' S^-1
        z1 = nogil.solve_triangular(L, w1, lower=True, trans=True)  # S^-1 e1
        return sigma, summary, step1, stepu, Gain(H, np.ascontiguousarray(K), z1)

    def _information(
        self, fp: Footprint, r: Array, u: Array | None
    ) -> tuple[Array, Summary, Array, Array]:
        """Large batches, in ``M x M`` only: ``P = Sigma^-1 + H' R^-1 H``, ``Sigma' = P^-1``;
        returns ``Sigma'``, the summary and the weights' means ``m_u``, ``m_1``.

        The batch's ``S`` is never formed: ``log|S| = log|R| + log|P| + log|Sigma|`` (matrix
        determinant lemma), each mean takes the step ``z = P^-1 G' e`` and the quadratic forms
        ``e' S^-1 e'`` come from :func:`_quads`, where ``G = R^-1/2 H`` and ``e`` are the
        whitened residuals. The features are built already divided by ``sqrt(r)`` and not
        yet whitened (``G = G0 D``, ``D`` the basis' scales, applied to ``M``-sized results),
        so ``H' R^-1 H = D G0' G0 D`` is one symmetric rank-k update (``dsyrk``, ``k M^2``
        flops) and every vector of the update one pass over ``G0``; the inverses come from
        the Cholesky factors (:func:`_inverse`). Every product runs in scipy's BLAS, so the
        hot loop uses one BLAS runtime (see :func:`flop_floor`). A badly conditioned ``P``
        has its mean map checked (:meth:`_check_rounding`).
        """
        m = self.basis.size
        sr = np.sqrt(r)
        d = self.basis.scale
        # [G0 | e]: rows h_i / sqrt(r_i) before whitening (G = G0 D, D = diag(scale), applied
        # to the M-sized results) and the batch's whitened residuals, so that one rank-k
        # update gives G0' G0 and G0' e together: one pass over the batch
        c = 1 if u is None else 2
        aug = self.basis.features(fp, 1.0 / sr, whiten=False, extra=c)  # (k, M + c)
        at = aug.T  # (M + c, k), Fortran order: what dsyrk and dgemv read without a copy
        # whitened residuals R^-1/2 e under the weights' means before the batch: zero means
        # (the prior's) predict zero, so no pass over the features
        res = np.column_stack([1.0 / sr] if u is None else [1.0 / sr, u / sr])
        if self.m1.any() or (u is not None and self.mu.any()):
            res -= _rows_times(at, d[:, None] * np.column_stack([self.m1, self.mu][:c]))
        aug[:, m:] = res
        full = blas.dsyrk(1.0, at, trans=0, lower=1)  # [G0 | e]' [G0 | e], lower triangle
        prec = np.asfortranarray(full[:m, :m])
        prec *= self.basis.scale_outer  # G' G = D G0' G0 D
        prior = self.summary.n == 0  # Sigma = I: no factorisation needed
        if prior:
            prec[np.diag_indices(m)] += 1.0
            old_logdet = 0.0
        else:
            old = _cholesky(self.sigma, "posterior covariance")
            old_logdet = 2 * float(np.sum(np.log(np.diag(old))))
            prec += _inverse(old, "posterior covariance")
        new = _cholesky(prec, "information matrix", lower_filled=True)
        sigma = _inverse(new, "information matrix")
        logdet = float(np.sum(np.log(r))) + 2 * float(np.sum(np.log(np.diag(new)))) + old_logdet
        gq = d[:, None] * full[m:, :m].T  # G' e of each residual
        # the means' Kalman steps: m' = m + P^-1 G' R^-1/2 e
        z = lapack.dpotrs(new, gq, lower=1)[0]
        m1 = self.m1 + z[:, 0]
        mu = self.mu if u is None else self.mu + z[:, 1]
        chol_old = None if prior else old
        quad = _quads(at, d, res, z, chol_old)
        oo = float(quad[0, 0])
        if u is None:
            return sigma, self.summary.add(len(r), logdet, None, None, oo), mu, m1
        summary = self.summary.add(len(r), logdet, float(quad[1, 1]), float(quad[0, 1]), oo)
        kappa = float(np.max(np.diag(new)) / np.min(np.diag(new))) ** 2
        if kappa > _CHECK_KAPPA:
            # G' e again by another kernel: its rounding, amplified by the conditioning, is
            # what moves the means most; the two evaluations' maps must agree
            ga = np.column_stack([blas.dgemv(1.0, at, res[:, i])[:m] for i in range(c)])
            za = lapack.dpotrs(new, d[:, None] * ga, lower=1)[0]
            alt = _quads(at, d, res, za, chol_old)
            other = self.summary.add(
                len(r), logdet, float(alt[1, 1]), float(alt[0, 1]), float(alt[0, 0])
            )
            alt_means = (self.mu + za[:, -1], self.m1 + za[:, 0])
            self._check_rounding(summary, (mu, m1), other, alt_means, kappa)
        return sigma, summary, mu, m1

    def _check_rounding(
        self,
        summary: Summary,
        means: tuple[Array, Array],
        other: Summary,
        other_means: tuple[Array, Array],
        kappa: float,
    ) -> None:
        """Refuse a batch whose two evaluations put the mean map further apart anywhere than
        ``MAP_ROUNDING * (1 + |shift| + sqrt(sill))`` degC.

        The map is ``level + h' (m_u - shift m_1)`` with ``|h|^2 = K~(p, p) <= sill``
        (1 + the kernel error), so ``|shift_a - shift_b| + sqrt(sill) |(m_u - shift m_1)_a -
        (m_u - shift m_1)_b|`` bounds the two maps' difference at every point."""
        a = float(mean_shift(np.asarray(summary.u1), summary.oo, self.mean_std))
        b = float(mean_shift(np.asarray(other.u1), other.oo, self.mean_std))
        dev = (means[0] - a * means[1]) - (other_means[0] - b * other_means[1])
        sill = self.model.sill * (1.0 + self.basis.kernel_error)
        apart = abs(a - b) + math.sqrt(sill) * float(np.linalg.norm(dev))
        allowed = MAP_ROUNDING * (1.0 + abs(a) + math.sqrt(sill))
        if not apart <= allowed:
            raise NumericalError(
                f"spectral solver: rounding moves the mean map by up to {apart:.1g} degC, more "
                f"than the {allowed:.1g} degC accepted: two evaluations of the batch differ, "
                f"its information matrix having a condition number near {kappa:.0e}, as with "
                f"many near-noiseless readings at one spot; {SPECTRAL_FIX}"
            )

    def covariance(self, a: Footprint, b: Footprint | None = None) -> Array:
        ha = self.basis.features(a)
        hb = ha if b is None else self.basis.features(b)
        return ha @ self.sigma @ hb.T

    def variance(self, a: Footprint) -> Array:
        h = self.basis.features(a)
        return np.asarray(np.einsum("nm,nm->n", h @ self.sigma, h), dtype=np.float64)

    def _point_terms(self, xy: Array) -> tuple[Array, Array, Array]:
        h = self.basis.point_features(xy)
        return (
            h @ self.mu,
            h @ self.m1,
            np.einsum("nm,nm->n", h @ self.sigma, h),
        )

    def _grid_terms(self, area: Area) -> tuple[Array, Array, Array]:
        ku, k1 = self._grid_mean_terms(area)
        return ku, k1, self.basis.grid_variance(self.sigma, area.x, area.y)

    def _grid_mean_terms(self, area: Area) -> tuple[Array, Array]:
        coef = np.column_stack([self.mu, self.m1])
        ku, k1 = self.basis.grid_means(coef, area.x, area.y)
        return ku, k1

    def mean_variance(
        self, area: Area, cells: NDArray[np.bool_] | None = None, gram: Array | None = None
    ) -> float:
        """As :meth:`Posterior.mean_variance`, in ``O(M^2)`` given ``gram``: the average of
        ``phi' Sigma phi`` over the cells is ``vdot(Sigma, W) / cells``."""
        mask = np.ones(area.shape, dtype=bool) if cells is None else cells
        w = self.basis.gram(area, mask) if gram is None else gram
        var = float(np.vdot(self.sigma, w)) / int(mask.sum())
        level_std = self.level_std()
        if level_std > 0:  # the mean level's share of Eq. 5
            _, k1 = self._grid_mean_terms(area)
            var += level_std**2 * float(np.mean((1.0 - k1[mask]) ** 2))
        return var
