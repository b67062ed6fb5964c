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

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import blas, lapack

from fieldsense._typing import Array
from fieldsense.geometry.area import Area
from fieldsense.gp.covariance import CovarianceModel
from fieldsense.gp.numerics import (
    JITTER,
    SPECTRAL_FIX,
    SPECTRAL_FLOOR,
    NumericalError,
    check_weight_variances,
    effective_noise,
    floor_note,
    spectral_reason,
)
from fieldsense.gp.posterior import Posterior, Summary
from fieldsense.sensing.readings import Readings
from fieldsense.sensing.sensors import Footprint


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
        out = np.empty((*theta.shape, self.modes[dim]))
        # sin(j theta) by the recurrence s_{j+1} = 2 cos(theta) s_j - s_{j-1}: two
        # transcendental calls per point instead of J (errors grow like j eps: 1e-14 at J = 60)
        out[..., 0] = np.sin(theta)
        if self.modes[dim] > 1:
            two_cos = 2.0 * np.cos(theta)
            out[..., 1] = two_cos * out[..., 0]
            for j in range(2, self.modes[dim]):
                out[..., j] = two_cos * out[..., j - 1] - out[..., j - 2]
        return out / math.sqrt(lw)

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

    def features(self, fp: Footprint) -> Array:
        """Whitened features ``(n, M)`` of readings: ``h_j = scale_j sum_q w_q phi_j(p_q)``."""
        self.check_inside(fp.points[fp.weights > 0])
        fx = self.axis(fp.points[..., 0], 0)
        fy = self.axis(fp.points[..., 1], 1)
        if fp.weights.shape[1] == 1:  # one node: an outer product per reading
            h = (fx[:, 0, :] * fp.weights)[:, :, None] * fy[:, 0, None, :]
        else:
            h = np.matmul((fx * fp.weights[..., None]).transpose(0, 2, 1), fy)  # (n, J_x, J_y)
        return np.asarray(h.reshape(len(fp), -1) * self.scale, dtype=np.float64)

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
        s = cov * np.outer(self.scale, self.scale)
        ax, ay = self.axis(x, 0), self.axis(y, 1)
        # U[x, b, c, d] = sum_a ax[x, a] S[a, b, c, d]; then contract c with ax again.
        u = (ax @ s.reshape(jx, -1)).reshape(x.size, jy, jx, jy)
        v = np.einsum("xbcd,xc->xbd", u, ax, optimize=True)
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
    """Symmetric inverse from a lower Cholesky factor (LAPACK ``dpotri``, ``2 M^3 / 3``)."""
    inv, info = lapack.dpotri(chol, lower=1)
    if info != 0:
        raise NumericalError(
            f"spectral solver: the {what} is singular in double precision; {SPECTRAL_FIX}"
        )
    out = inv + inv.T  # dpotri leaves the upper triangle of the (clean) factor: zeros
    out[np.diag_indices_from(out)] *= 0.5
    return np.asarray(out, dtype=np.float64)


def flop_floor(n: int, m: int) -> float:
    """Floating-point operations an information-form update of ``n`` readings in ``m``
    modes cannot avoid: the rank-``n`` update ``n m^2``, one Cholesky ``m^3 / 3`` and the
    inverse from it ``2 m^3 / 3`` (the benchmark divides by the machine's measured dgemm
    rate to print the time floor beside the time)."""
    return float(n) * m * m + m**3 / 3 + 2 * m**3 / 3


@dataclass(frozen=True)
class Gain:
    """One batch's update of the weights' mean, for any values of its readings.

    With ``m`` the known-mean posterior mean of the weights before the batch (``Sigma b_u``)
    and ``u = v - mu_0`` the batch's residuals, ``m' = m + K (u - H m)`` (the Kalman form of
    Eq. 4), and ``1' C^-1 u`` grows by ``z1' (u - H m)``.

    Attributes
    ----------
    H
        ``(k, M)`` whitened features of the batch.
    K
        ``(M, k)`` gain ``Sigma H' S^-1``.
    z1
        ``(k,)`` ``S^-1 (1 - H Sigma b_1)``.
    """

    H: Array
    K: Array
    z1: Array


@dataclass(frozen=True)
class SpectralPosterior(Posterior):
    """Posterior of the basis weights ``z ~ N(0, I)``: covariance ``Sigma``, information
    vectors ``b_u = H' R^-1 u`` and ``b_1 = H' R^-1 1`` (so that ``k' C^-1 u = h' Sigma b_u``).

    Each batch ``H`` (whitened features) updates ``Sigma`` by Woodbury,
    ``Sigma' = Sigma - B S^-1 B'`` with ``B = Sigma H'`` and ``S = H B + R``: ``O(M^2)`` per
    reading. Build the prior with :func:`SpectralPosterior.prior`.
    """

    model: CovarianceModel
    basis: SpectralBasis
    mean: float = 0.0
    mean_std: float = 0.0
    summary: Summary = field(default_factory=Summary)
    sigma: Array = field(default_factory=lambda: np.zeros((0, 0)))
    bu: Array = field(default_factory=lambda: np.zeros(0))
    b1: Array = field(default_factory=lambda: np.zeros(0))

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
        H = self.basis.features(readings.footprint)
        r = effective_noise(readings.noise_var, self.model.nugget, self.noise_floor())
        u = self._residuals(readings)
        e1 = 1.0 - H @ (self.sigma @ self.b1)
        eu = None if u is None or not self.summary.has_values else u - H @ (self.sigma @ self.bu)
        out: Gain | None = None
        if gain or len(readings) <= self.basis.size // 4:
            sigma, summary, out = self._woodbury(H, r, eu, e1)
        else:
            sigma, summary = self._information(H, r, eu, e1)
        b1 = self.b1 + H.T @ (1.0 / r)
        bu = self.bu + H.T @ (u / r) if eu is not None and u is not None else self.bu
        check_weight_variances(np.diag(sigma), "spectral solver")
        return replace(self, summary=summary, sigma=sigma, bu=bu, b1=b1), out

    def _woodbury(
        self, H: Array, r: Array, eu: Array | None, e1: Array
    ) -> tuple[Array, Summary, Gain]:
        """Small batches: ``Sigma - K B'``, ``B = Sigma H'``, ``K = B S^-1``,
        ``S = H Sigma H' + R``."""
        B = self.sigma @ H.T
        S = H @ B
        S[np.diag_indices_from(S)] += r
        summary = self.summary.extend(S, eu, e1, r, SPECTRAL_FIX)
        K = np.asarray(np.linalg.solve(S, B.T).T, dtype=np.float64)
        sigma = self.sigma - K @ B.T
        z1 = np.asarray(np.linalg.solve(S, e1), dtype=np.float64)
        return 0.5 * (sigma + sigma.T), summary, Gain(H, K, z1)

    def _information(
        self, H: Array, r: Array, eu: Array | None, e1: Array
    ) -> tuple[Array, Summary]:
        """Large batches, in ``M x M`` only: ``P = Sigma^-1 + H' R^-1 H``, ``Sigma' = P^-1``.

        The batch's ``S`` is never formed: ``log|S| = log|R| + log|P| + log|Sigma|`` (matrix
        determinant lemma) and ``e' S^-1 e = e' R^-1 e - g' P^-1 g`` with ``g = H' R^-1 e``.
        ``H' R^-1 H`` is one symmetric rank-k update (``dsyrk``, ``k M^2`` flops) and the
        inverses come from the Cholesky factors (``dpotri``); every product of the update runs
        in scipy's BLAS, so the hot loop uses one BLAS runtime (see :func:`flop_floor`).
        """
        m = self.basis.size
        prior = self.summary.n == 0  # Sigma = I: no factorisation needed
        if prior:
            prec, old_logdet = np.eye(m, order="F"), 0.0
        else:
            old = _cholesky(self.sigma, "posterior covariance")
            old_logdet = 2 * float(np.sum(np.log(np.diag(old))))
            prec = _inverse(old, "posterior covariance")
        hs = np.asfortranarray((H / np.sqrt(r)[:, None]).T)  # (M, k), columns h_i / sqrt(r_i)
        prec = blas.dsyrk(1.0, hs, beta=1.0, c=prec, trans=0, lower=1, overwrite_c=1)
        new = _cholesky(prec, "information matrix", lower_filled=True)
        sigma = _inverse(new, "information matrix")
        logdet = float(np.sum(np.log(r))) + 2 * float(np.sum(np.log(np.diag(new)))) + old_logdet

        def quad(a: Array, b: Array) -> float:
            ga = blas.dgemv(1.0, hs, a / np.sqrt(r))
            gb = ga if b is a else blas.dgemv(1.0, hs, b / np.sqrt(r))
            pa = lapack.dpotrs(new, gb, lower=1)[0]
            return float(a @ (b / r) - ga @ pa)

        oo = quad(e1, e1)
        if eu is None:
            return sigma, self.summary.add(len(r), logdet, None, None, oo)
        return sigma, self.summary.add(len(r), logdet, quad(eu, eu), quad(e1, eu), oo)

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
            h @ (self.sigma @ self.bu),
            h @ (self.sigma @ self.b1),
            np.einsum("nm,nm->n", h @ self.sigma, h),
        )

    def _grid_terms(self, area: Area) -> tuple[Array, Array, Array]:
        ku, k1 = self._grid_mean_terms(area)
        return ku, k1, self.basis.grid_variance(self.sigma, area.x, area.y)

    def _grid_mean_terms(self, area: Area) -> tuple[Array, Array]:
        coef = self.sigma @ np.column_stack([self.bu, self.b1])  # one pass over Sigma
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
