"""Information criteria of candidate readings (DESIGN section 6, Eqs. 8-11).

Everything is Gaussian, so entropies are log-variances:

    H(y | A) = 1/2 log(2 pi e Var(y | A))                                     (8, 9)
    MI gain(y) = H(y | A) - H(y | A u S_y)                                    (11)

where ``S_y`` stands for the rest of the field (Krause, Singh & Guestrin 2008, where it is
the candidate set ``V \\ (A u y)``). ``S`` is read on a lattice, but as a quadrature of a
continuum, so that the gain does not depend on the spacing: the whole field observed at
a fixed information density of one sensor reading per footprint area ``pi r^2``. Lattice
reading ``j`` stands for its cell (area ``c``), so its noise variance is
``N_j = (sigma_n^2 + nugget) pi r^2 / c`` (with the same noise per reading, a finer
lattice would make ``S`` ever more informative and the gain drift with the spacing: by
27 % over 0.10-0.25 m). The removal around ``y`` is *soft* and of fixed width in metres:
reading ``j`` at distance ``d_j`` from ``y``'s centre keeps the fraction ``1 - w_j`` of
its information, ``w_j = exp(-d_j^2 / (2 rho^2))`` with ``rho = r``, i.e. its noise
variance becomes ``N_j / (1 - w_j)`` (one coinciding with ``y`` is removed entirely). A
hard cut at the footprint radius removes 1 to 4 readings depending on where ``y`` sits
between lattice points and makes the gain ripple with the lattice; the smooth weight's
sum over a lattice of spacing ``s`` does not depend on the offset to within
``exp(-2 pi^2 rho^2 / s^2)`` (Poisson summation: 4e-4 at ``s = 0.25 m``). A point sensor
(``r = 0``) has no such scale: there ``rho`` is the spacing and each lattice reading has
the sensor's noise (the discrete criterion, spacing-dependent). ``Var(y | A u S_y)``
comes from the posterior given ``A u S`` (all of the lattice) by giving back the removed
information ``H_R' W N_R^-1 H_R`` of the readings ``R`` with ``w_j >= 1e-6`` (Woodbury's
identity run backwards):

    Var(y | A u S_y) = Var(y | A u S) + c' (N_R W^-1 - Cov(f_R | A u S))^-1 c,
    c = Cov(f_y, f_R | A u S),

with ``N_R`` the readings' noise covariance and ``W = diag(w_j)``. All functions are pure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from fieldsense._typing import Array
from fieldsense.gp import nogil
from fieldsense.gp.numerics import effective_noise
from fieldsense.gp.posterior import Posterior
from fieldsense.gp.spectral import SpectralBasis, SpectralPosterior
from fieldsense.sensing.readings import Readings
from fieldsense.sensing.sensors import Footprint

LOG_2PI_E = math.log(2 * math.pi * math.e)


def entropy(variance: Array | float) -> Array:
    """Differential entropy (nats) of Gaussians with ``variance``."""
    return 0.5 * (LOG_2PI_E + np.log(variance))


def entropy_gain(posterior: Posterior, candidates: Readings) -> Array:
    """``H(y | A)`` for each candidate reading ``y`` (nats), ``A`` = the posterior's readings."""
    return entropy(posterior.reading_variance(candidates.footprint, candidates.noise_var))


@dataclass(frozen=True)
class Lattice:
    """The candidate readings ``S`` of the MI criterion: a quadrature of the continuum.

    Attributes
    ----------
    readings
        Candidate readings on the lattice (no values), each with the noise variance that
        gives ``S`` its fixed information density (see the module docstring).
    centres
        ``(m, 2)`` their footprint centres (m).
    radius
        The candidate readings' footprint radius (m).
    spacing
        The lattice's spacing (m): the taper (footprint sensors), or
        ``static.candidate_spacing`` for a point sensor
        (:func:`fieldsense.planning.lattice.make_lattice`).
    taper
        ``rho`` (m) of the soft exclusion.
    """

    readings: Readings
    centres: Array
    radius: float
    spacing: float
    taper: float
    _features: list[tuple[SpectralBasis, Array]] = field(
        default_factory=list, init=False, repr=False, compare=False
    )

    def features(self, basis: SpectralBasis) -> Array:
        """The lattice readings' whitened features ``(m, M)`` in ``basis``, computed once
        per basis (the lattice does not change during a plan)."""
        for b, h in self._features:
            if b is basis:
                return h
        h = basis.features(self.readings.footprint)
        self._features[:] = [(basis, h)]
        return h

    def excluded(self, centres: Array) -> list[tuple[NDArray[np.intp], Array]]:
        """For each candidate centre ``(k, 2)``: the lattice readings it removes (those with
        ``w >= 1e-6``) and the fraction ``w`` of each one's information removed."""
        rho = self.taper
        d2 = np.sum((centres[:, None, :] - self.centres[None, :, :]) ** 2, axis=2)
        w = np.exp(-d2 / (2 * rho**2))
        out = []
        for row in w:
            idx = np.flatnonzero(row >= _W_MIN)
            out.append((idx, row[idx]))
        return out


_W_MIN = 1e-6


def conditional_variance_without(
    post_all: Posterior,
    candidates: Readings,
    lattice: Lattice,
    excluded: list[tuple[NDArray[np.intp], Array]],
    features: Array | None = None,
) -> Array:
    """``Var(y | A u S_y)`` of each candidate, from ``post_all`` = posterior given A u S,
    with the soft removal ``excluded`` of :meth:`Lattice.excluded`.

    One joint posterior covariance of the candidates and the union ``U`` of the removed
    readings serves every candidate; each then costs a Cholesky factorisation of its
    ``N_R W^-1 - Cov(f_R | A u S)`` (positive definite: ``Cov(f_R | A u S) < N_R`` since
    ``R`` is in ``S``, and ``w <= 1``). With the spectral solver, ``features`` are the
    candidates' whitened features (computed here if ``None``)."""
    nugget, floor = post_all.model.nugget, post_all.noise_floor()
    k = len(candidates)
    union = np.unique(np.concatenate([e for e, _ in excluded if e.size] or [np.zeros(0, int)]))
    if union.size == 0:
        return post_all.reading_variance(candidates.footprint, candidates.noise_var)
    if isinstance(post_all, SpectralPosterior):
        hc = post_all.basis.features(candidates.footprint) if features is None else features
        h = np.vstack([hc, lattice.features(post_all.basis)[union]])
        joint = h @ post_all.sigma @ h.T
    else:
        fr = lattice.readings.footprint[union]
        joint = post_all.covariance(Footprint.concat([candidates.footprint, fr]))
    out = np.diag(joint)[:k] + effective_noise(candidates.noise_var, nugget, floor)
    c_all, cov_r = joint[:k, k:], joint[k:, k:]
    noise = effective_noise(lattice.readings.noise_var[union], nugget, floor)
    for y, (idx, w) in enumerate(excluded):
        if idx.size == 0:
            continue
        pos = np.searchsorted(union, idx)
        gap = -cov_r[np.ix_(pos, pos)]
        gap.flat[:: pos.size + 1] += noise[pos] / w
        z = nogil.solve_triangular(np.linalg.cholesky(gap), c_all[y, pos], lower=True)
        out[y] += float(z @ z)
    return out


def mi_gain(post: Posterior, post_all: Posterior, candidates: Readings, lattice: Lattice) -> Array:
    """``H(y | A) - H(y | A u S_y)`` (nats) for each candidate reading (Eq. 11).

    ``post`` is conditioned on ``A``; ``post_all`` on ``A`` and every lattice reading.
    """
    excluded = lattice.excluded(candidates.footprint.centres())
    hc = None
    if (
        isinstance(post, SpectralPosterior)
        and isinstance(post_all, SpectralPosterior)
        and post.basis is post_all.basis
    ):  # the candidates' features once for both posteriors
        hc = post.basis.features(candidates.footprint)
        noise = effective_noise(candidates.noise_var, post.model.nugget, post.noise_floor())
        var_a = np.einsum("nm,nm->n", hc @ post.sigma, hc) + noise
    else:
        var_a = post.reading_variance(candidates.footprint, candidates.noise_var)
    var_s = conditional_variance_without(post_all, candidates, lattice, excluded, hc)
    return np.asarray(0.5 * (np.log(var_a) - np.log(var_s)), dtype=np.float64)


TIE_NATS = 1e-6


def best(gains: Array, tie: float = TIE_NATS) -> int:
    """Index of the largest gain; gains within ``tie`` nats of it are ties, and go to the
    lowest index. The default 1e-6 nats is below any difference a planner should act on and
    above the spectral solver's error (a variance error ``eps`` shifts an entropy by
    ``eps / 2``)."""
    top = float(np.max(gains))
    return int(np.flatnonzero(gains >= top - tie)[0])
