"""The infrared sensor's point-spread function from a sweep over a small heat source.

Paper Section III-B and Fig. 2: the sensor, looking down, is swept over a small heat source
and its response is recorded against the angle ``theta`` between the sensor's axis and the
direction of the source. The fitted Gaussian's standard deviation is ``sigma_s`` of Eq. 1.

Why the sweep measures the PSF. The reading is the PSF-weighted mean of the scene over the
directions of the cone (DESIGN section 4),

    v = int w(omega) x(omega) d omega / int w(omega) d omega,   w = N(theta(omega); 0, sigma_s).

A source of temperature excess ``dT`` over a uniform background ``T_b`` that subtends a
solid angle ``dOmega`` much smaller than the PSF's width, in direction ``alpha`` from the
axis, adds ``dT w(alpha) dOmega / int w d omega`` to ``T_b``: the response is the
background plus a constant times the PSF at the source's angle. Sweeping the sensor traces
``w`` itself, so

    response(theta) = background + amplitude exp(-(theta - theta0)^2 / (2 sigma_s^2)),

with ``amplitude`` absorbing ``dT dOmega / int w d omega`` (the response may be in degC or
normalised; ``amplitude`` and ``background`` are in its unit). Two small effects are left
out of the model and stated here: a source of angular radius ``rho`` widens the profile by
convolution, ``sigma^2 + rho^2 / 4`` (0.06 % in ``sigma`` for a 5 mm disc seen from
1.62 m at ``sigma_s = 2.5 deg``); and in a *translation* sweep (the sensor moved sideways at
a fixed height, as on the paper's 3-axis robot) the source's solid angle shrinks as
``cos^3 alpha``, which narrows the profile by ``(1 + 3 sigma^2)^(-1/2)`` with ``sigma`` in
radians (0.29 % at 2.5 deg). A *rotation* sweep has neither the cosine factor nor a change of
distance. tests/test_psf.py checks both figures on a simulated translation sweep.

Decisions. ``theta0``, the angle at which the source is centred, is fitted by default: a
sensor is rarely mounted exactly on the axis one thinks, and an unmodelled offset would
widen ``sigma_s``; ``fit_centre=False`` fixes it at 0. A ``background`` per sample (the
reading at the same pose without the source) may be given; it is then subtracted and not
fitted. The fit is ``scipy.optimize.least_squares`` (trust-region reflective, analytic
Jacobian) with ``sigma_s`` bounded to ``[step / 10, span]`` (``step`` the smallest spacing
of distinct angles, ``span`` the swept range) and ``theta0`` to the swept range; a fitted
``sigma_s`` below the median step between distinct angles is refused (the peak would fall
between samples). Standard errors are ``sqrt(diag(s^2 (J^T J)^-1))`` with
``s^2 = RSS / (n - p)``: calibrated for independent noise of one variance. The datasheet
half-FOV ``theta_s`` is kept; the fit reports the PSF mass inside it (:func:`mass_inside`,
over solid angle as in Eq. 1's integral form) and the half-angle holding 95 % of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy import integrate, optimize

from fieldsense._typing import Array

DETECTION = 5.0
"""A peak must have ``|amplitude| >= DETECTION`` standard errors to count as found."""
MIN_POINTS_PER_PARAMETER = 2
"""A sweep needs at least this many samples (and distinct angles) per fitted parameter."""
SIGMA_LOWER = 0.1
"""Lower bound of ``sigma_s`` as a fraction of the smallest step between distinct angles."""
BOUND_TOL = 1e-6
"""A parameter within this fraction of its bound interval from a bound is at the bound."""


@dataclass(frozen=True)
class PsfFit:
    """A Gaussian PSF fitted to a sweep.

    Attributes
    ----------
    sigma_deg, sigma_se
        ``sigma_s`` of Eq. 1 and its standard error (deg).
    centre_deg, centre_se
        ``theta0``, the angle of the peak, and its standard error (deg); ``0, 0`` when fixed.
    amplitude, amplitude_se
        Peak height above the background (the response's unit; negative for a cold source).
    background, background_se
        Fitted constant background (response unit); ``None`` when a per-sample background
        was given and subtracted.
    residual_rms
        ``sqrt(RSS / n)`` of the fit (response unit).
    n
        Number of samples.
    """

    sigma_deg: float
    sigma_se: float
    centre_deg: float
    centre_se: float
    amplitude: float
    amplitude_se: float
    background: float | None
    background_se: float | None
    residual_rms: float
    n: int

    def profile(self, angle_deg: ArrayLike) -> Array:
        """The fitted response at ``angle_deg`` (deg), with the fitted background (or 0)."""
        t = np.asarray(angle_deg, dtype=float)
        g = np.exp(-0.5 * ((t - self.centre_deg) / self.sigma_deg) ** 2)
        return (self.background or 0.0) + self.amplitude * g

    def mass_inside(self, half_angle_deg: float) -> float:
        """Fraction of the PSF's mass inside the cone ``theta <= half_angle_deg``."""
        return mass_inside(self.sigma_deg, half_angle_deg)

    def half_angle_holding(self, fraction: float = 0.95) -> float:
        """Half-angle (deg) of the cone holding ``fraction`` of the PSF's mass."""
        return half_angle_holding(self.sigma_deg, fraction)


def mass_inside(sigma_deg: float, half_angle_deg: float) -> float:
    """Fraction of a Gaussian PSF's mass inside a cone, over solid angle.

    ``int_0^t N(theta; 0, sigma) sin(theta) dtheta / int_0^pi (same)`` (the measure of
    DESIGN section 4); for small angles about ``1 - exp(-t^2 / (2 sigma^2))``.

    Examples
    --------
    At two sigmas, close to the small-angle ``1 - exp(-2) = 0.8647``:

    >>> round(mass_inside(2.5, 5.0), 3)
    0.865
    """
    s, t = math.radians(sigma_deg), math.radians(min(half_angle_deg, 180.0))

    def f(theta: float) -> float:
        return math.exp(-0.5 * (theta / s) ** 2) * math.sin(theta)

    upper = min(math.pi, 40.0 * s)  # beyond 40 sigma the integrand is below 1e-300
    total = integrate.quad(f, 0.0, upper, limit=200)[0]
    return float(min(1.0, integrate.quad(f, 0.0, min(t, upper), limit=200)[0] / total))


def half_angle_holding(sigma_deg: float, fraction: float = 0.95) -> float:
    """Half-angle (deg) of the cone holding ``fraction`` (in (0, 1)) of the PSF's mass."""
    if not 0 < fraction < 1:
        raise ValueError(f"fraction must be in (0, 1), got {fraction}")
    top = min(180.0, 40.0 * sigma_deg)
    return float(optimize.brentq(lambda t: mass_inside(sigma_deg, t) - fraction, 0.0, top))


def fit_psf(
    angle_deg: ArrayLike,
    response: ArrayLike,
    background: ArrayLike | None = None,
    *,
    fit_centre: bool = True,
) -> PsfFit:
    """Fit ``background + amplitude exp(-(theta - theta0)^2 / (2 sigma^2))`` to a sweep.

    Parameters
    ----------
    angle_deg
        ``(n,)`` angle between the sensor's axis and the source (deg), signed across the
        source.
    response
        ``(n,)`` sensor response (degC or normalised).
    background
        Optional ``(n,)`` reading without the source at each sample, subtracted before
        fitting; then no constant background is fitted.
    fit_centre
        Fit the centre ``theta0`` (default) or fix it at 0 deg.

    Returns
    -------
    PsfFit

    Raises
    ------
    ValueError
        Mismatched or non-finite inputs; fewer than
        ``MIN_POINTS_PER_PARAMETER x parameters`` samples or distinct angles; a flat
        response; a fit whose peak is not detected (``|amplitude|`` below
        :data:`DETECTION` standard errors), not resolved (``sigma_s`` or ``theta0`` on a
        bound, or ``sigma_s`` below the median angle step) or whose standard errors are
        undefined.
    """
    t, r = _inputs(angle_deg, response, background)
    n_par = 2 + int(fit_centre) + int(background is None)
    distinct = np.unique(t)
    need = MIN_POINTS_PER_PARAMETER * n_par
    if t.size < need or distinct.size < need:
        raise ValueError(
            f"{t.size} samples at {distinct.size} distinct angles; fitting {n_par} parameters "
            f"needs at least {need} of each"
        )
    if np.ptp(r) == 0:
        raise ValueError("the response is flat (every value equal): no peak to fit")
    step = float(np.min(np.diff(distinct)))
    span = float(distinct[-1] - distinct[0])
    lower, upper, x0 = _bounds_and_start(t, r, step, span, fit_centre, background is None)
    model = _Model(t, r, fit_centre, background is None)
    res = optimize.least_squares(
        model.residual, x0, jac=model.jacobian, bounds=(lower, upper), method="trf",
        x_scale=np.maximum(np.abs(x0), 1e-3 * np.maximum(np.ptp(r), step)),
        ftol=1e-12, xtol=1e-12, gtol=1e-12, max_nfev=1000,
    )  # fmt: skip
    fit = _result(model, res, lower, upper)
    typical = float(np.median(np.diff(distinct)))
    if fit.sigma_deg < typical:
        raise ValueError(
            f"the peak is not resolved: sigma_s = {fit.sigma_deg:.3g} deg is below the "
            f"sweep's median step of {typical:.3g} deg (sweep more finely)"
        )
    return fit


def _inputs(
    angle_deg: ArrayLike, response: ArrayLike, background: ArrayLike | None
) -> tuple[Array, Array]:
    t = np.asarray(angle_deg, dtype=float)
    r = np.asarray(response, dtype=float)
    if t.ndim != 1 or r.shape != t.shape:
        raise ValueError(f"angle and response must be 1-D of one length, got {t.shape}, {r.shape}")
    if background is not None:
        b = np.asarray(background, dtype=float)
        if b.shape != t.shape:
            raise ValueError(f"background has shape {b.shape}, the sweep {t.shape}")
        r = r - b
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(r))):
        raise ValueError("angles, responses and backgrounds must be finite numbers")
    return t, r


@dataclass(frozen=True)
class _Model:
    """Residuals and Jacobian for the parameter vector ``[amp, sigma, (theta0), (bg)]``."""

    t: Array
    r: Array
    fit_centre: bool
    fit_background: bool

    def unpack(self, p: Array) -> tuple[float, float, float, float]:
        amp, sigma = float(p[0]), float(p[1])
        centre = float(p[2]) if self.fit_centre else 0.0
        bg = float(p[-1]) if self.fit_background else 0.0
        return amp, sigma, centre, bg

    def residual(self, p: Array) -> Array:
        amp, sigma, centre, bg = self.unpack(p)
        return bg + amp * np.exp(-0.5 * ((self.t - centre) / sigma) ** 2) - self.r

    def jacobian(self, p: Array) -> Array:
        amp, sigma, centre, _ = self.unpack(p)
        u = (self.t - centre) / sigma
        g = np.exp(-0.5 * u * u)
        cols = [g, amp * g * u * u / sigma]
        if self.fit_centre:
            cols.append(amp * g * u / sigma)
        if self.fit_background:
            cols.append(np.ones_like(g))
        return np.column_stack(cols)


def _bounds_and_start(
    t: Array, r: Array, step: float, span: float, fit_centre: bool, fit_background: bool
) -> tuple[Array, Array, Array]:
    """Bounds and a start: background from the quartile on the far side of the peak, the
    peak's sign from which side of the median is farther, width from the half maximum."""
    med = float(np.median(r))
    sign = 1.0 if np.max(r) - med >= med - np.min(r) else -1.0
    s = sign * r
    bg = sign * float(np.mean(np.sort(s)[: max(1, s.size // 4)])) if fit_background else 0.0
    excess = s - sign * bg
    peak = int(np.argmax(excess))
    half = t[excess >= 0.5 * excess[peak]]
    sigma = max(float(np.ptp(half)), step) / (2.0 * math.sqrt(2.0 * math.log(2.0)))
    lo = [-np.inf, SIGMA_LOWER * step]
    hi = [np.inf, span]
    x0 = [sign * float(excess[peak]), sigma]
    if fit_centre:
        lo.append(float(t.min()))
        hi.append(float(t.max()))
        x0.append(float(t[peak]))
    if fit_background:
        lo.append(-np.inf)
        hi.append(np.inf)
        x0.append(bg)
    lower, upper = np.array(lo), np.array(hi)
    inner = 1e-3 * np.where(np.isfinite(upper - lower), upper - lower, 0.0)
    return lower, upper, np.clip(np.array(x0), lower + inner, upper - inner)


def _result(model: _Model, res: optimize.OptimizeResult, lower: Array, upper: Array) -> PsfFit:
    p = res.x
    n, k = model.t.size, p.size
    rss = float(np.sum(res.fun**2))
    J = model.jacobian(p)
    with np.errstate(divide="ignore", invalid="ignore"):
        try:
            cov = np.linalg.inv(J.T @ J) * rss / (n - k)
        except np.linalg.LinAlgError:
            cov = np.full((k, k), np.nan)
        se = np.sqrt(np.diag(cov))
    amp, sigma, centre, bg = model.unpack(p)
    if not np.all(np.isfinite(se)):
        raise ValueError("the fit's standard errors are undefined: the sweep shows no peak")
    if abs(amp) < DETECTION * se[0]:
        raise ValueError(
            f"no peak: the fitted amplitude {amp:.3g} is within {DETECTION:g} standard errors "
            f"({se[0]:.2g}) of zero"
        )
    width = upper - lower
    for i, name in ((1, "sigma_s"), (2, "the centre theta0")):
        if i < k and np.isfinite(width[i]):
            if i == 2 and not model.fit_centre:
                continue
            if min(p[i] - lower[i], upper[i] - p[i]) <= BOUND_TOL * width[i]:
                raise ValueError(
                    f"the peak is not resolved: {name} = {p[i]:.4g} deg ends on its bound "
                    f"[{lower[i]:.4g}, {upper[i]:.4g}] deg (sweep a wider range, more finely)"
                )
    return PsfFit(
        sigma_deg=sigma,
        sigma_se=float(se[1]),
        centre_deg=centre,
        centre_se=float(se[2]) if model.fit_centre else 0.0,
        amplitude=amp,
        amplitude_se=float(se[0]),
        background=bg if model.fit_background else None,
        background_se=float(se[-1]) if model.fit_background else None,
        residual_rms=math.sqrt(rss / n),
        n=n,
    )
