"""Empirical semivariograms of gridded fields and covariance-model fits (paper Fig. 7).

Estimator. Matheron's method of moments, pooled over several fields on one regular grid:

    gamma(k) = sum over fields f, pairs (i, j) in bin k of (z_f(i) - z_f(j))^2 / (2 N_k)

where the pairs are the unordered pairs of valid (non-NaN) cells of one field whose distance
``d`` lies in ``[edges[k], edges[k + 1])`` (a distance within ``EDGE_TOL`` spacings below an
edge counts as on it: lattice distances often fall exactly on round edges), and ``N_k`` is
the number of such pairs over all fields. Pairs never mix two fields. This is GSTools'
``vario_estimate`` with the fields passed as a list (tests/test_variogram.py checks counts
and values to 1e-10).

Computation. On a regular grid every pair is a lattice offset ``h = (dy, dx)``, and the
per-offset sums are cross-correlations evaluated by FFT (zero-padded, so nothing wraps):
with ``m`` the mask of valid cells and ``z`` the field minus its own mean (zero where
invalid), for each offset

    S(h) = sum_x m(x) m(x + h),   A(h) = sum_x z(x)^2 m(x + h),   C(h) = sum_x z(x) z(x + h)

and over a bin (a set symmetric in ``h -> -h``, each unordered pair seen twice) the pair
count is ``sum S / 2`` and the sum of squared differences ``sum (A - C)``, so
``gamma = sum (A - C) / sum S``. Counts are integers, rounded from the FFT. Six FFTs of the
padded grid per field plus three inverse ones in all: 10 fields of 80 x 80 take a few ms.
The lag of a bin is the mean distance of its pairs (not the bin centre); fits use it.

Fits. Each model of :data:`fieldsense.gp.covariance.MODELS` is fitted as
``gamma(d) = nugget + sill (1 - rho(d / range))`` by weighted least squares on the
non-empty bins with weights ``N_k`` (pair counts), minimising
``sum_k N_k (gamma_model(lag_k) - gamma_k)^2`` under bounds with
``scipy.optimize.least_squares`` from three starting ranges. The weights do not depend on
the model (unlike Cressie's ``N_k / gamma_model^2``), so the criterion is the same for every
model and the residuals compare directly: the best fit is the one with the smallest weighted
RMS residual ``sqrt(sum N_k r_k^2 / sum N_k)`` (degC^2); all models have three parameters,
so no penalty is needed; exact ties go to the first model in ``MODELS`` order.

A field-scale caveat (DESIGN section 3): on a domain some six ranges wide, the fitted range
of a Gaussian field comes out a few per cent short of the true one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import fft as sfft
from scipy import optimize

from fieldsense._typing import Array
from fieldsense.geometry.area import Area
from fieldsense.gp.covariance import MODELS, CovarianceModel, make_model

DEFAULT_BINS = 20
"""Equal-width lag bins from 0 to the maximum lag when none are given (fewer on coarse
grids: a default bin is never narrower than the grid spacing)."""
EDGE_TOL = 1e-9
"""A distance within this many grid spacings below a bin edge counts as on the edge."""
MIN_BINS = 4
"""Fewest non-empty bins a three-parameter fit accepts."""
START_FACTORS = (0.5, 1.0, 2.0)
"""Starting ranges tried, as multiples of the half-sill heuristic (see ``_starts``)."""
RANGE_BOUNDS = (1e-3, 10.0)
"""Range bounds as multiples of the smallest and the largest lag."""
SILL_UPPER = 10.0
"""Upper bound of sill and nugget, as a multiple of the largest empirical semivariance."""
NUGGET_ZERO = 1e-10
"""A fitted nugget below this fraction of the largest semivariance is reported as 0."""


@dataclass(frozen=True)
class Variogram:
    """An empirical isotropic semivariogram.

    Attributes
    ----------
    edges
        ``(k + 1,)`` bin edges in metres; bin ``i`` is ``[edges[i], edges[i + 1])``.
    lags
        ``(k,)`` mean distance of each bin's pairs (m); NaN for an empty bin.
    gamma
        ``(k,)`` semivariance (field unit^2, e.g. degC^2); NaN for an empty bin.
    counts
        ``(k,)`` number of pairs in each bin, pooled over the fields.
    mean
        Mean of all valid cells of all fields (field unit).
    variance
        Variance of all valid cells about ``mean`` (field unit^2).
    n_fields
        Number of fields pooled.
    """

    edges: Array
    lags: Array
    gamma: Array
    counts: NDArray[np.int64]
    mean: float
    variance: float
    n_fields: int

    @property
    def centres(self) -> Array:
        """``(k,)`` bin centres (m)."""
        return 0.5 * (self.edges[:-1] + self.edges[1:])

    @property
    def pairs(self) -> int:
        """Total number of pairs in the bins."""
        return int(self.counts.sum())

    def nonempty(self) -> NDArray[np.bool_]:
        """``(k,)`` which bins hold at least one pair."""
        return self.counts > 0


@dataclass(frozen=True)
class Fit:
    """A covariance model fitted to an empirical semivariogram.

    Attributes
    ----------
    model
        Model name, a key of :data:`fieldsense.gp.covariance.MODELS`.
    sill, range, nugget
        Fitted parameters: sill and nugget in field unit^2, range in metres (the convention
        of :mod:`fieldsense.gp.covariance`).
    residual
        Weighted RMS residual ``sqrt(sum N_k r_k^2 / sum N_k)``, field unit^2.
    at_bound
        Names of the parameters that ended on a bound other than ``nugget = 0`` (a sign the
        data do not constrain them, e.g. a range longer than the lags reach).
    """

    model: str
    sill: float
    range: float
    nugget: float
    residual: float
    at_bound: tuple[str, ...] = ()

    def covariance(self) -> CovarianceModel:
        """The fitted :class:`~fieldsense.gp.covariance.CovarianceModel`."""
        return make_model(self.model, self.sill, self.range, self.nugget)

    def semivariance(self, d: ArrayLike) -> Array:
        """``gamma(d)`` of the fit (field unit^2) at distances ``d`` (m), zero at ``d = 0``."""
        return self.covariance().variogram(d)


def default_max_lag(shape: tuple[int, int], spacing: tuple[float, float]) -> float:
    """Half the smaller side of the grid's extent, ``min(nx dx, ny dy) / 2`` (m).

    Beyond it pairs become few and come only from cells near opposite edges, so estimates
    are noisy (the usual rule of thumb, after Journel & Huijbregts 1978, Mining
    Geostatistics).
    """
    (ny, nx), (dx, dy) = shape, spacing
    return 0.5 * min(nx * dx, ny * dy)


def empirical_variogram(
    fields: ArrayLike | Sequence[ArrayLike],
    spacing: float | tuple[float, float] | Area,
    bins: int | ArrayLike | None = None,
    max_lag: float | None = None,
) -> Variogram:
    """Matheron semivariogram pooled over fields on one regular grid (module docstring).

    Parameters
    ----------
    fields
        ``(n, ny, nx)`` array, or a sequence of ``(ny, nx)`` arrays, indexed ``(y, x)``;
        NaN cells are no data and are skipped.
    spacing
        Grid spacing in metres: one number, ``(dx, dy)``, or an
        :class:`~fieldsense.geometry.Area` (its resolution).
    bins
        Number of equal-width bins on ``[0, max_lag]``, or the ``(k + 1,)`` increasing edges
        in metres (then ``max_lag`` is ignored); default :data:`DEFAULT_BINS`, or as many
        as fit with a width of at least the smaller grid spacing (at least one).
    max_lag
        Largest lag in metres when ``bins`` is a number; default :func:`default_max_lag`.

    Returns
    -------
    Variogram
        Empty bins have count 0 and NaN lag and semivariance.

    Raises
    ------
    ValueError
        Fields of different or non-2-D shapes, a non-positive spacing, bad bins, or no valid
        cell at all.
    """
    z = _stack(fields)
    dx, dy = _spacing(spacing)
    edges = _edges(bins, max_lag, z.shape[1:], (dx, dy))
    valid = np.isfinite(z)
    if not valid.any():
        raise ValueError("the fields have no valid (non-NaN) cell")
    s, a_minus_c, d = _lag_sums(z, valid, edges[-1], (dx, dy))
    k = edges.size - 1
    idx = np.searchsorted(edges, d + EDGE_TOL * min(dx, dy), side="right") - 1
    keep = (idx >= 0) & (idx < k) & (d > 0)
    idx, s, a_minus_c, d = idx[keep], s[keep], a_minus_c[keep], d[keep]
    total = np.bincount(idx, weights=s, minlength=k)
    with np.errstate(invalid="ignore", divide="ignore"):
        gamma = np.bincount(idx, weights=a_minus_c, minlength=k) / total
        lags = np.bincount(idx, weights=s * d, minlength=k) / total
    counts = np.rint(total / 2).astype(np.int64)
    values = z[valid]
    mean = float(values.mean())
    return Variogram(
        edges=edges,
        lags=np.where(counts > 0, lags, np.nan),
        gamma=np.where(counts > 0, gamma, np.nan),
        counts=counts,
        mean=mean,
        variance=float(np.mean((values - mean) ** 2)),
        n_fields=int(z.shape[0]),
    )


def _stack(fields: ArrayLike | Sequence[ArrayLike]) -> Array:
    if isinstance(fields, np.ndarray):
        arrays = [fields] if fields.ndim == 2 else list(fields)
    else:
        arrays = [np.asarray(f, dtype=float) for f in fields]  # type: ignore[union-attr]
    if not arrays:
        raise ValueError("no fields given")
    shapes = {np.shape(a) for a in arrays}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise ValueError(f"fields must be 2-D arrays of one shape (ny, nx), got {sorted(shapes)}")
    return np.asarray(np.stack(arrays), dtype=float)


def _spacing(spacing: float | tuple[float, float] | Area) -> tuple[float, float]:
    if isinstance(spacing, Area):
        dx = dy = float(spacing.resolution)
    elif isinstance(spacing, tuple | list):
        dx, dy = (float(v) for v in spacing)
    else:
        dx = dy = float(spacing)
    if not (dx > 0 and dy > 0 and math.isfinite(dx) and math.isfinite(dy)):
        raise ValueError(f"spacing must be finite and > 0 (m), got {(dx, dy)}")
    return dx, dy


def _edges(
    bins: int | ArrayLike | None,
    max_lag: float | None,
    shape: tuple[int, ...],
    spacing: tuple[float, float],
) -> Array:
    if bins is None or np.ndim(bins) == 0:
        top = default_max_lag((shape[0], shape[1]), spacing) if max_lag is None else max_lag
        if not (top > 0 and math.isfinite(top)):
            raise ValueError(f"max_lag must be finite and > 0 (m), got {top}")
        if bins is None:
            n = max(1, min(DEFAULT_BINS, math.floor(top / min(spacing) + EDGE_TOL)))
        else:
            n = int(bins)  # type: ignore[arg-type]
            if n < 1 or n != bins:
                raise ValueError(f"bins must be a positive integer or bin edges, got {bins!r}")
        return np.linspace(0.0, float(top), n + 1)
    edges = np.asarray(bins, dtype=float)
    if edges.ndim != 1 or edges.size < 2 or not np.all(np.isfinite(edges)):
        raise ValueError("bin edges must be a 1-D array of at least 2 finite distances (m)")
    if edges[0] < 0 or np.any(np.diff(edges) <= 0):
        raise ValueError("bin edges must be >= 0 and strictly increasing (m)")
    return edges


def _lag_sums(
    z: Array, valid: NDArray[np.bool_], top: float, spacing: tuple[float, float]
) -> tuple[Array, Array, Array]:
    """Per-offset ``S``, ``A - C`` and distance over offsets with ``|h| <= top``, flattened."""
    n, ny, nx = z.shape
    dx, dy = spacing
    shape = (sfft.next_fast_len(2 * ny - 1, real=True), sfft.next_fast_len(2 * nx - 1, real=True))
    acc = [np.zeros((shape[0], shape[1] // 2 + 1), dtype=complex) for _ in range(3)]
    for f in range(n):
        m = valid[f].astype(float)
        if not m.any():
            continue
        c = np.where(valid[f], z[f] - z[f][valid[f]].mean(), 0.0)
        M, Z, Z2 = (sfft.rfft2(a, s=shape) for a in (m, c, c * c))
        acc[0] += np.conj(M) * M
        acc[1] += np.conj(Z2) * M
        acc[2] += np.conj(Z) * Z
    s, a, cc = (sfft.irfft2(x, s=shape) for x in acc)
    ky = np.arange(-min(ny - 1, int(top / dy) + 1), min(ny - 1, int(top / dy) + 1) + 1)
    kx = np.arange(-min(nx - 1, int(top / dx) + 1), min(nx - 1, int(top / dx) + 1) + 1)
    rows, cols = np.ix_(ky % shape[0], kx % shape[1])
    counts = np.rint(s[rows, cols])
    diff = np.where(counts > 0, a[rows, cols] - cc[rows, cols], 0.0)
    d = np.hypot(ky[:, None] * dy, kx[None, :] * dx)
    return counts.ravel(), diff.ravel(), d.ravel()


def fit_model(variogram: Variogram, name: str) -> Fit:
    """Fit one covariance model to ``variogram`` by weighted least squares (weights ``N_k``).

    Parameters
    ----------
    variogram
        The empirical semivariogram; empty bins are ignored.
    name
        A key of :data:`fieldsense.gp.covariance.MODELS`.

    Returns
    -------
    Fit
        Sill and nugget bounded to ``[0, SILL_UPPER max gamma]`` (the sill strictly above
        0), range to ``[1e-3 smallest lag, 10 largest lag]``; the best of the starts in
        :data:`START_FACTORS`.

    Raises
    ------
    ValueError
        An unknown model, fewer than :data:`MIN_BINS` non-empty bins, or a semivariogram
        that is zero everywhere (constant fields).
    """
    if name not in MODELS:
        raise ValueError(f"unknown covariance model {name!r}; choose from {sorted(MODELS)}")
    keep = variogram.nonempty()
    h, g = variogram.lags[keep], variogram.gamma[keep]
    w = variogram.counts[keep].astype(float)
    if h.size < MIN_BINS:
        raise ValueError(
            f"only {h.size} non-empty lag bins; a 3-parameter fit needs at least {MIN_BINS}"
        )
    top = float(np.max(g))
    if not top > 0:
        raise ValueError("the semivariogram is zero at every lag: the fields are constant")
    unit = MODELS[name]()
    root_w = np.sqrt(w / w.sum())

    def residual(p: Array) -> Array:
        return np.asarray(
            root_w * (p[2] + p[0] * (1.0 - unit.correlation(h / p[1])) - g), dtype=np.float64
        )

    lower = np.array([1e-9 * top, RANGE_BOUNDS[0] * h[0], 0.0])
    upper = np.array([SILL_UPPER * top, RANGE_BOUNDS[1] * h[-1], SILL_UPPER * top])
    best: optimize.OptimizeResult | None = None
    for x0 in _starts(unit, h, g, lower, upper):
        res = optimize.least_squares(
            residual,
            x0,
            bounds=(lower, upper),
            x_scale=np.abs(x0) + 1e-3 * np.array([top, h[-1], top]),
            jac="3-point",
            ftol=1e-12,
            xtol=1e-12,
            gtol=1e-12,
            max_nfev=2000,
        )
        if best is None or res.cost < best.cost:
            best = res
    assert best is not None
    sill, rng, nugget = (float(v) for v in best.x)
    names = ("sill", "range", "nugget")
    tight = 1e-6 * (upper - lower)
    hit = [
        n
        for i, n in enumerate(names)
        if best.x[i] >= upper[i] - tight[i] or (best.x[i] <= lower[i] + tight[i] and n != "nugget")
    ]
    rms = float(np.sqrt(2.0 * best.cost))  # cost = sum(r^2) / 2, weights sum to 1
    nugget = nugget if nugget > NUGGET_ZERO * top else 0.0
    return Fit(name, sill, rng, nugget, rms, tuple(hit))


def _starts(unit: CovarianceModel, h: Array, g: Array, lower: Array, upper: Array) -> list[Array]:
    """Starting ``(sill, range, nugget)``: the sill from the upper half of the lags, the
    nugget by extrapolating the first two bins to zero (clipped), the range such that the
    model reaches half the sill where the data do."""
    sill = float(np.mean(g[h >= np.median(h)]))
    slope = (g[1] - g[0]) / (h[1] - h[0])
    nugget = float(np.clip(g[0] - slope * h[0], 0.0, 0.5 * sill))
    partial = max(sill - nugget, 1e-6 * sill)
    crossing = np.flatnonzero(g - nugget >= 0.5 * partial)
    h_half = float(h[crossing[0]]) if crossing.size else float(h[-1])
    r_half = optimize.brentq(lambda r: float(unit.correlation(np.asarray(r))) - 0.5, 1e-9, 50.0)
    out = []
    for factor in START_FACTORS:
        x0 = np.array([partial, factor * h_half / r_half, nugget])
        out.append(np.clip(x0, lower + 1e-9 * (upper - lower), upper - 1e-9 * (upper - lower)))
    return out


def fit_models(variogram: Variogram, names: Sequence[str] | None = None) -> list[Fit]:
    """Fit every model (default: all of ``MODELS``, in its order); see :func:`fit_model`."""
    return [fit_model(variogram, n) for n in (names if names is not None else list(MODELS))]


def best_fit(fits: Sequence[Fit]) -> Fit:
    """The fit with the smallest weighted RMS residual; ties go to the earliest fit."""
    if not fits:
        raise ValueError("no fits to choose from")
    return min(fits, key=lambda f: f.residual)  # min keeps the first of equal keys
