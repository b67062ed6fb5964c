"""Entropy and mutual-information gains (DESIGN section 6) against brute-force log-determinants."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fieldsense.config import Config
from fieldsense.geometry.area import Area
from fieldsense.geometry.poses import Poses
from fieldsense.gp.covariance import Gaussian
from fieldsense.gp.dense import footprint_covariance
from fieldsense.gp.prior import area_from_config, make_prior, prior_from_config, sensor_from_config
from fieldsense.planning.information import Lattice, best, entropy_gain, mi_gain
from fieldsense.planning.lattice import lattice_points, make_lattice
from fieldsense.sensing.readings import Readings, observe
from fieldsense.sensing.sensors import InfraredSensor

MODEL = Gaussian(sill=36.0, range=0.646)  # the paper's fitted model (Section V)
SENSOR = InfraredSensor(fov_deg=20.0, noise_std=0.5)  # a wide FOV: several exclusions
HEIGHT = 1.8
AREA = Area(size=(1.2, 1.2), resolution=0.1, flight_region=((0.2, 0.2), (1.0, 1.0)))
LOWER, UPPER = np.array([-0.4, -0.4]), np.array([1.6, 1.6])


def _logdet(c: np.ndarray) -> float:
    return float(np.linalg.slogdet(c)[1]) if c.size else 0.0


def _cond_entropy(cov: np.ndarray, y: int, given: list[int]) -> float:
    """H(y | given) = 1/2 log(2 pi e) + 1/2 (log|S_{g u y}| - log|S_g|) (Cover & Thomas 8.4)."""
    both = [*given, y]
    return 0.5 * math.log(2 * math.pi * math.e) + 0.5 * (
        _logdet(cov[np.ix_(both, both)]) - _logdet(cov[np.ix_(given, given)])
    )


def _setup() -> tuple[Readings, Readings, Lattice]:
    rng = np.random.default_rng(0)
    flown = observe(SENSOR, Poses.nadir(rng.uniform(0.2, 1.0, (7, 2)), HEIGHT))
    cand = observe(SENSOR, Poses.nadir(rng.uniform(0.2, 1.0, (6, 2)), HEIGHT))
    lattice = make_lattice(AREA, SENSOR, HEIGHT, 0.3)
    return flown, cand, lattice


@pytest.mark.parametrize("method", ["dense", "spectral"])
def test_gains_equal_brute_force_log_determinants(method: str) -> None:
    """Oracle: the joint covariance of every reading (Eq. 7 + noise), with each lattice
    reading's noise variance N_j / (1 - w_j) (the soft removal of DESIGN section 6, w_j =
    exp(-d_j^2 / 2 rho^2); w_j = 1 removes it), and the entropies as log-determinants. The
    fast formulas (Schur complements and the reverse Woodbury removal) must agree to 1e-8
    (dense) / 1e-6 (spectral); the fast path ignores w < 1e-6, which moves a gain by less
    than 1e-6 nats here (measured 2e-8)."""
    flown, cand, lattice = _setup()
    everything = Readings.concat([flown, cand, lattice.readings])
    cov = footprint_covariance(MODEL, everything.footprint, everything.footprint)
    cov[np.diag_indices_from(cov)] += everything.noise_var
    nA, nC = len(flown), len(cand)
    A = list(range(nA))
    S = np.arange(nA + nC, len(everything))
    excluded = lattice.excluded(cand.footprint.centres())
    assert any(np.sum(w > 0.1) > 1 for _, w in excluded)  # several readings removed
    prior = make_prior(MODEL, LOWER, UPPER, method=method)
    post = prior.condition(flown)
    post_all = post.condition(lattice.readings)
    ent = entropy_gain(post, cand)
    mi = mi_gain(post, post_all, cand, lattice)
    tol = 1e-8 if method == "dense" else 1e-6
    rho = lattice.taper
    for k in range(nC):
        y = nA + k
        d2 = np.sum((lattice.centres - cand.footprint.centres()[k]) ** 2, axis=1)
        w = np.exp(-d2 / (2 * rho**2))
        keep = [int(j) for i, j in enumerate(S) if w[i] < 1 - 1e-12]
        soft = cov.copy()
        for i, j in enumerate(S):
            if w[i] < 1 - 1e-12:
                soft[j, j] += everything.noise_var[j] * w[i] / (1 - w[i])
        h_a = _cond_entropy(cov, y, A)
        h_as = _cond_entropy(soft, y, A + keep)
        assert ent[k] == pytest.approx(h_a, abs=tol)
        assert mi[k] == pytest.approx(h_a - h_as, abs=max(tol, 1e-6))


@pytest.mark.parametrize("spacing", [0.1, 0.2, 0.25])
def test_mi_does_not_alias_with_the_lattice(spacing: float) -> None:
    """DESIGN section 6: at the first decision (no readings), MI at 6 x 6 offsets spanning
    one lattice cell near the centre of the default area varies by less than 1 % (the
    hard cut at the footprint radius that it replaced rippled by 5.8 %: 2.326 nats on a
    lattice point, 2.195 at a cell's centre, issue 10). Over 0.2 m near the centre the
    border's own effect is below 1e-4 nats."""
    cfg = Config().with_values(static={"candidate_spacing": spacing})
    prior = prior_from_config(cfg)
    sensor = sensor_from_config(cfg)
    lattice = make_lattice(area_from_config(cfg), sensor, 1.8, spacing)
    post_all = prior.condition(lattice.readings)
    base = lattice.centres[np.argmin(np.linalg.norm(lattice.centres - 2.0, axis=1))]
    grid = np.linspace(0.0, 1.0, 6)
    offsets = spacing * np.array([(a, b) for a in grid for b in grid])
    cand = observe(sensor, Poses.nadir(base + offsets, 1.8))
    gains = mi_gain(prior, post_all, cand, lattice)
    assert (gains.max() - gains.min()) / gains.mean() < 0.01


def test_mi_values_stated_in_design() -> None:
    """docs/design.md measured, on the default setting with no earlier readings and the
    density-normalised S: 2.17 nats at the centre, 2.11 at 0.2 m from a border, 2.04 at
    (0.2, 0.2) near a corner, to the 0.01 nats those figures are quoted to (the hard cut
    gave 2.19 / 2.07 / 1.54, the per-point soft exclusion 2.24 / 2.18 / 2.11)."""
    cfg = Config()
    prior = prior_from_config(cfg)
    sensor = sensor_from_config(cfg)
    lattice = make_lattice(area_from_config(cfg), sensor, 1.8, 0.2)
    post_all = prior.condition(lattice.readings)
    cand = observe(sensor, Poses.nadir([[2.0, 2.0], [2.0, 0.2], [0.2, 0.2]], 1.8))
    gains = mi_gain(prior, post_all, cand, lattice)
    np.testing.assert_allclose(gains, [2.17, 2.11, 2.04], atol=0.01)


def test_entropy_goes_to_the_edges_and_mi_does_not() -> None:
    """DESIGN section 6: with no readings entropy is flat (every candidate has the prior
    variance) while MI prefers the interior."""
    cfg = Config()
    prior = prior_from_config(cfg)
    sensor = sensor_from_config(cfg)
    lattice = make_lattice(area_from_config(cfg), sensor, 1.8, 0.2)
    cand = observe(sensor, Poses.nadir([[2.0, 2.0], [0.2, 0.2]], 1.8))
    ent = entropy_gain(prior, cand)
    assert ent[0] == pytest.approx(ent[1], abs=1e-6)  # spectral solver's 1e-6 tolerance
    mi = mi_gain(prior, prior.condition(lattice.readings), cand, lattice)
    assert mi[0] > mi[1]


def test_ties_break_to_the_first_candidate() -> None:
    assert best(np.array([1.0, 1.0 + 1e-9, 0.5])) == 0  # within TIE_NATS = 1e-6
    assert best(np.array([1.0, 1.0 + 1e-3, 0.5])) == 1


CONV_SENSOR = InfraredSensor(n_theta=2, n_phi=6)  # 12 quadrature nodes: a fast dense oracle
CONV_AREA = Area(size=(1.6, 1.6), resolution=0.1)
CONV_CAND = np.array([[0.8, 0.8], [0.83, 0.77], [0.8, 0.2], [0.2, 0.2]])
CONV_LOWER, CONV_UPPER = np.array([-0.4, -0.4]), np.array([2.0, 2.0])


def _mi_from_the_definition(flown: Readings, cand: Readings, spacing: float) -> np.ndarray:
    """``1/2 log(Var(y | A) / Var(y | A u S_y))`` from the joint prior covariance (Eq. 7,
    gp.dense.footprint_covariance) and the definition of S in DESIGN section 6: lattice
    reading j with total noise ``sigma_n^2 pi r^2 / c`` (c its cell), divided by
    ``1 - w_j``, ``w_j = exp(-d_j^2 / 2 r^2)``; conditional variances by direct solves."""
    pts = lattice_points(CONV_AREA, spacing)  # cell-centred, written out independently
    lattice = observe(CONV_SENSOR, Poses.nadir(pts, HEIGHT))
    r = CONV_SENSOR.footprint_radius(HEIGHT)
    side = 1.6 / round(1.6 / spacing)
    noise_s = CONV_SENSOR.noise_std**2 * math.pi * r**2 / side**2
    allr = Readings.concat([flown, cand, lattice])
    cov = footprint_covariance(MODEL, allr.footprint, allr.footprint)
    noise = np.concatenate([flown.noise_var, cand.noise_var, np.full(len(pts), noise_s)])
    nA, nC = len(flown), len(cand)

    def cond_var(y: int, given: np.ndarray, extra: np.ndarray) -> float:
        c = cov[np.ix_(given, given)] + np.diag(noise[given] + extra)
        k = cov[y, given]
        return float(cov[y, y] + noise[y] - k @ np.linalg.solve(c, k))

    out = []
    for k, centre in enumerate(cand.footprint.centres()):
        w = np.exp(-np.sum((pts - centre) ** 2, axis=1) / (2 * r**2))
        keep = np.flatnonzero(w < 1 - 1e-12)
        given = np.concatenate([np.arange(nA), nA + nC + keep])
        extra = np.concatenate([np.zeros(nA), noise_s * w[keep] / (1 - w[keep])])
        out.append(
            0.5
            * math.log(
                cond_var(nA + k, np.arange(nA), np.zeros(nA)) / cond_var(nA + k, given, extra)
            )
        )
    return np.array(out)


def test_mi_converges_over_the_lattice_spacing() -> None:
    """DESIGN section 6: S is the whole field at a fixed information density, read on a
    quadrature lattice at the footprint radius whatever ``static.candidate_spacing``.
    Oracle: the definition computed densely on a 0.05 m lattice (it moves by < 2e-4 nats
    going to 0.04 m, measured). Candidates at the centre, off-lattice, near an edge and
    near a corner, after 5 readings. The lattice is the same for every spacing, and
    fieldsense's fast path (spectral solver, reverse Woodbury) is within 1 % of the oracle
    (measured <= 0.26 %). The previous definition (each reading of a lattice at the
    spacing with the sensor's noise, rho = max(r, spacing)) moved by 27 % over the
    spacings (0.889 -> 0.652 nats at the centre) and misses the 1 % at each."""
    rng = np.random.default_rng(1)
    flown = observe(CONV_SENSOR, Poses.nadir(rng.uniform(0.3, 1.3, (5, 2)), HEIGHT))
    cand = observe(CONV_SENSOR, Poses.nadir(CONV_CAND, HEIGHT))
    oracle = _mi_from_the_definition(flown, cand, 0.05)
    post = make_prior(MODEL, CONV_LOWER, CONV_UPPER).condition(flown)
    lat = make_lattice(CONV_AREA, CONV_SENSOR, HEIGHT, 0.2)
    assert lat.spacing == pytest.approx(CONV_SENSOR.footprint_radius(HEIGHT))
    gains = mi_gain(post, post.condition(lat.readings), cand, lat)
    np.testing.assert_allclose(gains, oracle, rtol=0.01)
    for spacing in (0.1, 0.15, 0.2, 0.25):
        other = make_lattice(CONV_AREA, CONV_SENSOR, HEIGHT, spacing)
        np.testing.assert_array_equal(other.centres, lat.centres)
        np.testing.assert_array_equal(other.readings.noise_var, lat.readings.noise_var)
        pts = lattice_points(CONV_AREA, spacing)
        old_readings = observe(CONV_SENSOR, Poses.nadir(pts, HEIGHT))
        old = Lattice(old_readings, pts, lat.radius, spacing, max(lat.radius, spacing))
        old_gains = mi_gain(post, post.condition(old.readings), cand, old)
        assert not np.allclose(old_gains, oracle, rtol=0.01)  # the previous definition fails


def test_a_shifted_quadrature_lattice_keeps_mi_within_one_percent() -> None:
    """A study re-draws MI's quadrature lattice per block of runs (``[study] layouts``) by
    a sub-cell shift; the criterion must not move beyond the quadrature's own error. Oracle:
    the dense definition on a 0.05 m lattice, as above; shifts of up to half a cell in each
    direction. Interior points move by the shift; the
    clipped edge cells still tile the area (their areas, read back from the readings' noise
    ``(sigma_n^2 + nugget) pi r^2 / c``, sum to it). Shifting the points without clipping
    the edge cells missed by up to 5.2 % at the corner candidate (measured)."""
    rng = np.random.default_rng(1)
    flown = observe(CONV_SENSOR, Poses.nadir(rng.uniform(0.3, 1.3, (5, 2)), HEIGHT))
    cand = observe(CONV_SENSOR, Poses.nadir(CONV_CAND, HEIGHT))
    oracle = _mi_from_the_definition(flown, cand, 0.05)
    post = make_prior(MODEL, CONV_LOWER, CONV_UPPER).condition(flown)
    sigma2 = CONV_SENSOR.noise_std**2
    for spacing in (0.2,):  # the quadrature lattice is at r whatever the spacing
        base = make_lattice(CONV_AREA, CONV_SENSOR, HEIGHT, spacing)
        for shift in ((0.5, -0.5), (-0.31, 0.17)):
            lat = make_lattice(CONV_AREA, CONV_SENSOR, HEIGHT, spacing, shift=shift)
            cell = CONV_AREA.size[0] / len(np.unique(base.centres[:, 0]))  # square lattice
            inner = np.all(
                (base.centres > cell) & (base.centres < CONV_AREA.size[0] - cell), axis=1
            )
            moved = lat.centres[inner] - base.centres[inner]
            np.testing.assert_allclose(moved, np.tile(shift, (inner.sum(), 1)) * cell, atol=1e-12)
            cells = sigma2 * math.pi * lat.taper**2 / lat.readings.noise_var
            assert math.isclose(cells.sum(), CONV_AREA.size[0] * CONV_AREA.size[1], rel_tol=1e-12)
            gains = mi_gain(post, post.condition(lat.readings), cand, lat)
            np.testing.assert_allclose(gains, oracle, rtol=0.01, err_msg=f"{spacing} m, {shift}")
