"""The log marginal likelihood of integral readings and its analytic gradient (both solvers).

For readings ``v`` (Eq. 3) of a field with covariance model ``sill rho(d / range)`` and
constant mean ``mu``, the readings' covariance is (Eqs. 6-7)

    C = sill R(range) + w Gamma,   R_lm = sum_q sum_r w_lq w_mr rho(|p_lq - p_mr| / range)

where ``w`` is the white variance of one reading (the nugget plus the sensor's noise
variance: a reading sees both alike, so only their sum is identified by readings) and
``Gamma`` a known diagonal (relative noise of each reading; ``1 / k`` for the mean of ``k``
repeated readings, see :func:`group_repeats`). The log marginal likelihood
(Rasmussen & Williams 2006, Eq. 5.8) is

    l = -1/2 (u' C^-1 u + log |C| + n log 2 pi),   u = v - mu 1

with ``mu`` either known or profiled out at its generalised-least-squares estimate
``mu_hat = 1' C^-1 v / 1' C^-1 1`` (the same convention as
:meth:`fieldsense.gp.posterior.Posterior.log_marginal_likelihood`). Its gradient in the
log parameters ``x = (log sill, log range, log w)`` is (R & W Eq. 5.9; the profiled mean
adds nothing, by the envelope theorem)

    dl/dx_k = 1/2 alpha' dC_k alpha - 1/2 tr(C^-1 dC_k),   alpha = C^-1 u.

Two solvers evaluate it:

* :class:`DenseLikelihood`: ``C`` from the kernel at the readings' quadrature nodes, a
  Cholesky factor per evaluation; exact, ``O(n^3)``.
* :class:`SpectralLikelihood`: the reduced-rank kernel of
  :mod:`fieldsense.gp.spectral` with *fixed* frequencies ``omega_j`` and the spectral
  density ``S(omega_j; sill, range)`` as the weights' variances ``D``. The features
  ``Phi`` do not depend on the parameters, so ``A = Phi' Gamma^-1 Phi`` is formed once and
  each evaluation costs ``O(M^3)`` whatever ``n``. With ``B = I + D^1/2 A D^1/2 / w`` and
  ``g = D^1/2 Phi' Gamma^-1 u``, ``beta = B^-1 g`` (Woodbury and the determinant lemma):

      u' C^-1 u = (u' Gamma^-1 u - g' beta / w) / w
      log |C| = n log w + sum log Gamma + log |B|
      dl/dlog theta = 1/2 sum_j l_j (beta_j / w)^2 - 1/2 sum_j l_j (1 - [B^-1]_jj)
      dl/dlog w = 1/2 (u' Gamma^-1 u - g' beta / w - beta' beta / w) / w - 1/2 (n - M + tr B^-1)

  with ``l_j = d log S(omega_j) / d log theta`` (1 for the sill). This is the gradient of
  the reduced-rank model's likelihood through its basis, exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import linalg

from fieldsense._typing import Array
from fieldsense.gp.covariance import make_model
from fieldsense.gp.spectral import SpectralBasis
from fieldsense.sensing.readings import Readings
from fieldsense.sensing.sensors import Footprint

MAX_DENSE_NODE_PAIRS = 20_000_000
"""Largest ``(n q)^2`` quadrature-node pairs the dense likelihood keeps (160 MB)."""

LOG2PI = math.log(2.0 * math.pi)


@dataclass(frozen=True)
class Evaluation:
    """One evaluation of the log marginal likelihood.

    Attributes
    ----------
    value
        ``l`` in nats.
    grad
        ``(3,)`` gradient in ``(log sill, log range, log white)``.
    mean, mean_se
        The mean used (degC) and its standard error ``1 / sqrt(1' C^-1 1)``; 0 when known.
    """

    value: float
    grad: Array
    mean: float
    mean_se: float


@dataclass(frozen=True)
class Grouped:
    """Readings with repeats merged: one row per distinct footprint.

    Attributes
    ----------
    footprint
        Distinct footprints, ``m`` of them.
    values
        ``(m,)`` mean value of each group (degC).
    gamma
        ``(m,)`` relative white variance of each group's mean: ``c / k``.
    n
        Number of original readings.
    within
        ``sum (v - group mean)^2 / c`` over the readings (degC^2): the scatter inside groups.
    log_gamma
        ``sum log c`` over the readings (the relative variances' share of ``log |C|``).
    """

    footprint: Footprint
    values: Array
    gamma: Array
    n: int
    within: float
    log_gamma: float


def group_repeats(readings: Readings) -> Grouped:
    """Merge readings with identical footprints (a static node read many times).

    With ``k`` readings ``v_i = f + e_i``, ``e_i ~ N(0, w c)`` of the same footprint the
    likelihood factorises exactly into that of the mean (noise ``w c / k``) and the
    within-group scatter, ``-1/2 [(k - 1) log(2 pi w c) + sum (v_i - mean)^2 / (w c)]``.
    The relative variances ``c`` are the readings' noise variances over their median.
    """
    if readings.values is None:
        raise ValueError("the readings have no values: nothing to fit")
    fp = readings.footprint
    c = readings.noise_var / float(np.median(readings.noise_var))
    key = np.column_stack([np.round(fp.points.reshape(len(fp), -1), 9), np.round(fp.weights, 12)])
    key = np.column_stack([key, c])
    _, first, inverse, counts = np.unique(
        key, axis=0, return_index=True, return_inverse=True, return_counts=True
    )
    inverse = inverse.ravel()
    sums = np.bincount(inverse, weights=readings.values)
    means = sums / counts
    dev = readings.values - means[inverse]
    cg = c[first]
    return Grouped(
        fp[first],
        means,
        cg / counts,
        len(readings),
        float(np.sum(dev * dev / c)),
        float(np.sum(np.log(c))),
    )


def correlation_slope(name: str, r: Array) -> Array:
    """``d rho(d / a) / d log a = -r rho'(r)`` for the named model at scaled distances ``r``."""
    if name == "gaussian":
        out = 2.0 * r * r * np.exp(-r * r)
    elif name == "exponential":
        out = r * np.exp(-r)
    elif name == "matern32":
        out = 3.0 * r * r * np.exp(-math.sqrt(3.0) * r)
    elif name == "matern52":
        s = math.sqrt(5.0) * r
        out = (5.0 / 3.0) * r * r * (1.0 + s) * np.exp(-s)
    elif name == "spherical":
        out = np.where(r < 1.0, 1.5 * r - 1.5 * r**3, 0.0)
    else:
        raise ValueError(f"unknown covariance model {name!r}")
    return np.asarray(out, dtype=np.float64)


MATERN_NU = {"exponential": 0.5, "matern32": 1.5, "matern52": 2.5}


def density_slope(name: str, range_m: float, omega: Array) -> Array:
    """``d log S(omega) / d log range`` of the 2-D spectral density (covariance module).

    Gaussian ``S ~ a^2 exp(-a^2 w^2 / 4)``: ``2 - a^2 w^2 / 2``; Matérn (R & W Eq. 4.15,
    ``lam = 2 nu / a^2``): ``-2 nu + 2 (nu + 1) lam / (lam + w^2)``.
    """
    if name == "gaussian":
        return 2.0 - 0.5 * (range_m * omega) ** 2
    if name in MATERN_NU:
        nu = MATERN_NU[name]
        lam = 2.0 * nu / range_m**2
        return -2.0 * nu + 2.0 * (nu + 1.0) * lam / (lam + omega * omega)
    raise ValueError(f"the {name} model has no closed-form spectral density here")


def _finish(
    n: int, quad: float, logdet: float, grad: Array, mean: float, mean_se: float
) -> Evaluation:
    value = -0.5 * (quad + logdet + n * LOG2PI)
    return Evaluation(value, grad, mean, mean_se)


class DenseLikelihood:
    """Exact ``l(x)`` from the kernel at the quadrature nodes (see the module docstring).

    Parameters
    ----------
    name
        Covariance model name.
    data
        Grouped readings (:func:`group_repeats`).
    mean
        Known mean (degC), or ``None`` to profile it out (GLS).
    """

    def __init__(self, name: str, data: Grouped, mean: float | None = None) -> None:
        fp = data.footprint
        m, q = fp.weights.shape
        if (m * q) ** 2 > MAX_DENSE_NODE_PAIRS:
            raise ValueError(
                f"{m} distinct readings x {q} quadrature nodes are too many for the dense "
                f"likelihood ({MAX_DENSE_NODE_PAIRS:.0e} node pairs); the spectral fit serves "
                "models with a closed-form spectral density (gaussian, exponential, matern32, "
                "matern52) when a basis fits"
            )
        self.name, self.data, self.known_mean = name, data, mean
        pts = fp.points.reshape(-1, 2)
        diff = pts[:, None, :] - pts[None, :, :]
        self._dist = np.sqrt(np.sum(diff * diff, axis=-1)).reshape(m, q, m, q)
        self._weights = fp.weights
        self.evaluations = 0

    def _contract(self, k: Array) -> Array:
        w = self._weights
        return np.asarray(np.einsum("iq,iqjr,jr->ij", w, k, w, optimize=True), dtype=np.float64)

    def __call__(self, x: Array) -> Evaluation:
        """``l`` and its gradient at ``x = (log sill, log range, log white)``."""
        self.evaluations += 1
        sill, rng, white = np.exp(x)
        r = self._dist / rng
        model = make_model(self.name, 1.0, float(rng))
        corr = self._contract(model.correlation(r))
        slope = self._contract(correlation_slope(self.name, r))
        d = self.data
        cov = sill * corr + np.diag(white * d.gamma)
        g = gaussian_terms(cov, d, white, self.known_mean)
        grads = [g.grad(dc) for dc in (sill * corr, sill * slope)] + [g.grad_white]
        return _finish(d.n, g.quad, g.logdet, np.array(grads), g.mean, g.mean_se)


@dataclass(frozen=True)
class GaussianTerms:
    """The pieces of ``l`` and its gradient shared by the dense likelihoods (R & W Eq. 5.9).

    Attributes
    ----------
    mean, mean_se
        The mean used (degC; GLS when not known) and its standard error.
    alpha, inv
        ``C^-1 u`` and ``C^-1`` of the group means.
    quad, logdet
        ``u' C^-1 u`` and ``log |C|`` with the within-group readings included.
    grad_white
        ``dl / dlog white``.
    """

    mean: float
    mean_se: float
    alpha: Array
    inv: Array
    quad: float
    logdet: float
    grad_white: float

    def grad(self, dc: Array) -> float:
        """``dl/dx = 1/2 alpha' dC alpha - 1/2 tr(C^-1 dC)`` for ``dC = dC/dx``."""
        return 0.5 * float(self.alpha @ dc @ self.alpha) - 0.5 * float(np.sum(self.inv * dc))


def gaussian_terms(cov: Array, d: Grouped, white: float, known_mean: float | None) -> GaussianTerms:
    """Factorise ``cov`` (the group means' covariance, ``white gamma`` on its diagonal) once
    and derive what both dense likelihoods need; the mean is profiled when not known."""
    chol = linalg.cho_factor(cov, lower=True)
    ones = np.ones(len(d.values))
    c1 = linalg.cho_solve(chol, ones)
    oo = float(ones @ c1)
    if known_mean is None:
        mean, mean_se = float(c1 @ d.values) / oo, 1.0 / math.sqrt(oo)
    else:
        mean, mean_se = known_mean, 0.0
    u = d.values - mean
    alpha = linalg.cho_solve(chol, u)
    inv = linalg.cho_solve(chol, np.eye(len(u)))
    quad = float(u @ alpha) + d.within / white
    logdet = 2.0 * float(np.sum(np.log(np.diag(chol[0])))) + _within_logdet(d, white)
    dw = white * d.gamma
    grad_white = (
        0.5 * float(np.sum(alpha * alpha * dw))
        - 0.5 * float(np.sum(np.diag(inv) * dw))
        + 0.5 * d.within / white
        - 0.5 * (d.n - len(u))  # the within-group readings: white variance only
    )
    return GaussianTerms(mean, mean_se, alpha, inv, quad, logdet, grad_white)


def _within_logdet(d: Grouped, white: float) -> float:
    """``log |C|`` of the readings minus that of the group means' covariance.

    Per group of ``k`` readings of relative variance ``c``: ``(k - 1) log(w c) + log k``
    (the readings' block ``F + w c I`` against the mean's ``F + w c / k``).
    """
    # sum_g [(k - 1) log c_g + log k_g] = sum over readings of log c - sum_g log(c_g / k_g)
    extra = d.n - len(d.values)
    return extra * math.log(white) + d.log_gamma - float(np.sum(np.log(d.gamma)))


@dataclass(frozen=True)
class FitBasis:
    """A sine basis with fixed frequencies for a window of ranges.

    Attributes
    ----------
    basis
        The basis (``scale`` all ones: the raw eigenfunctions).
    omega
        ``(M,)`` radial frequency of each mode (rad/m).
    window
        ``(low, high)`` ranges (m) over which its kernel error was measured.
    kernel_error
        Largest measured ``|K~ - K| / sill`` at the window's two ends.
    """

    basis: SpectralBasis
    omega: Array
    window: tuple[float, float]
    kernel_error: float


def fit_basis(
    name: str,
    lower: Array,
    upper: Array,
    window: tuple[float, float],
    tol: float,
    max_modes: int,
) -> FitBasis | None:
    """A basis whose kernel error is ``<= tol`` for every range in ``window``.

    The frequencies must reach the smallest range's spectral cutoff and the box must hold
    the largest range's margin, so the two ends are fitted with
    :meth:`SpectralBasis.fit` and combined; the error is then measured at both ends (it is
    largest there: shorter ranges lose spectral tail, longer ones meet the mirror images).
    ``None`` when that needs more than ``max_modes`` modes.
    """
    lo = SpectralBasis.fit(make_model(name, 1.0, window[0]), lower, upper, tol, max_modes)
    hi = SpectralBasis.fit(make_model(name, 1.0, window[1]), lower, upper, tol, max_modes)
    if lo is None or hi is None:
        return None
    half = np.maximum(hi.half_width, lo.half_width)
    grow = 1.0
    for _ in range(4):
        modes = np.ceil(np.asarray(lo.modes) * half / lo.half_width * grow).astype(int)
        if int(modes[0] * modes[1]) > max_modes:
            return None
        mx, my = int(modes[0]), int(modes[1])
        basis = SpectralBasis(hi.centre, half, (mx, my), np.ones(mx * my), math.nan, lower, upper)
        wx = np.pi * np.arange(1, mx + 1) / (2 * half[0])
        wy = np.pi * np.arange(1, my + 1) / (2 * half[1])
        omega = np.sqrt(wx[:, None] ** 2 + wy[None, :] ** 2).ravel()
        error = max(_window_error(basis, omega, name, a, lower, upper) for a in window)
        if error <= tol:
            return FitBasis(basis, omega, window, error)
        grow *= 1.15
    return None


def _window_error(
    basis: SpectralBasis, omega: Array, name: str, range_m: float, lower: Array, upper: Array
) -> float:
    """Largest ``|K~ - K| / sill`` along the diagonal and an edge of ``[lower, upper]``."""
    model = make_model(name, 1.0, range_m)
    t = np.linspace(0.0, 1.0, 41)
    diag = lower + t[:, None] * (upper - lower)
    edge = np.column_stack([lower[0] + t * (upper[0] - lower[0]), np.full_like(t, lower[1])])
    pts = np.concatenate([diag, edge])
    phi = basis.point_features(pts)
    approx = (phi * np.maximum(model.spectral_density(omega), 0.0)) @ phi.T
    return float(np.max(np.abs(approx - model.matrix(pts, nugget=False))))


@dataclass(frozen=True)
class SpectralSums:
    """What the spectral likelihood keeps of the readings: sums that add over batches.

    ``a = Phi' Gamma^-1 Phi``, ``pv = Phi' Gamma^-1 v``, ``p1 = Phi' Gamma^-1 1``, the scalars
    ``vv = v' Gamma^-1 v + within``, ``v1``, ``oo``, ``n`` readings and ``log_gamma`` =
    ``sum log c``. Readings of one footprint in different batches are separate groups,
    which is still exact (the factorisation of :func:`group_repeats` holds per group).
    """

    a: Array
    pv: Array
    p1: Array
    vv: float
    v1: float
    oo: float
    n: int
    log_gamma: float

    @classmethod
    def of(cls, data: Grouped, fb: FitBasis) -> SpectralSums:
        """The sums of grouped readings in basis ``fb``."""
        phi = fb.basis.features(data.footprint)  # raw eigenfunctions: scale is one
        wphi = phi / data.gamma[:, None]
        return cls(
            phi.T @ wphi,
            wphi.T @ data.values,
            wphi.T @ np.ones(len(data.values)),
            float(data.values @ (data.values / data.gamma)) + data.within,
            float(np.sum(data.values / data.gamma)),
            float(np.sum(1.0 / data.gamma)),
            data.n,
            data.log_gamma,
        )

    def __add__(self, other: SpectralSums) -> SpectralSums:
        return SpectralSums(
            self.a + other.a,
            self.pv + other.pv,
            self.p1 + other.p1,
            self.vv + other.vv,
            self.v1 + other.v1,
            self.oo + other.oo,
            self.n + other.n,
            self.log_gamma + other.log_gamma,
        )


class SpectralLikelihood:
    """``l(x)`` of the reduced-rank model in a fixed basis (see the module docstring).

    Build it from grouped readings, or from :class:`SpectralSums` (``sums``) to extend a
    previous one with new readings without recomputing the old ones' features.
    """

    def __init__(
        self,
        name: str,
        data: Grouped | None,
        fb: FitBasis,
        mean: float | None = None,
        sums: SpectralSums | None = None,
    ) -> None:
        self.name, self.fb, self.known_mean = name, fb, mean
        if sums is None:
            if data is None:
                raise ValueError("give the readings or their sums")
            sums = SpectralSums.of(data, fb)
        self.sums = sums
        self.evaluations = 0

    def extended(self, data: Grouped) -> SpectralLikelihood:
        """The likelihood of these readings and ``data`` (only ``data``'s features computed)."""
        return SpectralLikelihood(
            self.name, None, self.fb, self.known_mean, self.sums + SpectralSums.of(data, self.fb)
        )

    def __call__(self, x: Array) -> Evaluation:
        """``l`` and its gradient at ``x = (log sill, log range, log white)``."""
        self.evaluations += 1
        sill, rng, white = (float(v) for v in np.exp(x))
        d = self.sums
        density = np.maximum(make_model(self.name, sill, rng).spectral_density(self.fb.omega), 0)
        sd = np.sqrt(density)
        m = sd.size
        b = d.a * np.outer(sd, sd) / white
        b[np.diag_indices(m)] += 1.0
        chol, info = linalg.lapack.dpotrf(b, lower=1)
        if info != 0:
            raise np.linalg.LinAlgError("B is not positive definite")
        g1, gv = sd * d.p1, sd * d.pv
        sol = linalg.cho_solve((chol, True), np.column_stack([g1, gv]))
        oo = (d.oo - float(g1 @ sol[:, 0]) / white) / white
        if self.known_mean is None:
            ov = (d.v1 - float(g1 @ sol[:, 1]) / white) / white
            mean, mean_se = ov / oo, 1.0 / math.sqrt(oo)
        else:
            mean, mean_se = self.known_mean, 0.0
        g = gv - mean * g1
        beta = sol[:, 1] - mean * sol[:, 0]
        uu = d.vv - 2 * mean * d.v1 + mean * mean * d.oo
        gb = float(g @ beta)
        quad = (uu - gb / white) / white
        # log|C| = n log w + sum log c + log|B| (group factors and within-group parts cancel)
        logdet = d.n * math.log(white) + d.log_gamma + 2.0 * float(np.sum(np.log(np.diag(chol))))
        inv, info = linalg.lapack.dpotri(chol, lower=1)
        binv_diag = np.diag(inv).copy()
        fit_term = (beta / white) ** 2
        trace_term = 1.0 - binv_diag
        slope = density_slope(self.name, rng, self.fb.omega)
        grad = np.array(
            [
                0.5 * float(np.sum(fit_term)) - 0.5 * float(np.sum(trace_term)),
                0.5 * float(slope @ fit_term) - 0.5 * float(slope @ trace_term),
                0.5 * (uu - gb / white - float(beta @ beta) / white) / white
                - 0.5 * (d.n - m + float(np.sum(binv_diag))),
            ]
        )
        return _finish(d.n, quad, logdet, grad, mean, mean_se)
