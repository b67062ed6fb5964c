"""Numerics that refuse rather than lie (issue 8, item 1): both solvers against mpmath.

Each cell of the matrix (noise 0.5 ... 1e-14 degC, duplicated poses, sill 1e-12 ... 1e12
degC^2, range 1e-3 ... 1e3 of the area) either agrees with a 32-digit ``mpmath`` evaluation
of Eqs. 4-5 with the GLS mean at the noise the solver states it used (the floor of
:mod:`fieldsense.gp.numerics`), or is a clean refusal (:class:`InputError`, one line naming a
configuration key). Nothing else passes: a wrong finite map fails the cell.
"""

from __future__ import annotations

import functools
import math
import re

import mpmath as mp
import numpy as np
import pytest

from fieldsense._typing import Array
from fieldsense.errors import InputError
from fieldsense.geometry.poses import Poses
from fieldsense.gp.covariance import Gaussian
from fieldsense.gp.numerics import JITTER, check_level, check_pivots, floor_note
from fieldsense.gp.posterior import Estimate, Posterior
from fieldsense.gp.prior import make_prior
from fieldsense.gp.spectral import SpectralPosterior
from fieldsense.sensing.readings import observe
from fieldsense.sensing.sensors import PointSensor

SIDE = 1.0  # m, the square area
MU0 = 30.0  # degC, prior mean (DESIGN section 9 default)
N = 12  # readings (duplicated poses: the first 6 again, with their own noise)
NOISES = (0.5, 1e-3, 1e-6, 1e-10, 1e-14)
SILLS = (1e-12, 1.0, 1e12)
RANGES = (1e-3, 0.3, 1e3)  # of SIDE
DIGITS = 32
KEY = re.compile(r"\[(sensor|field|solver)\]")


def _problem(noise: float, dup: bool, sill: float, a: float) -> tuple[np.ndarray, np.ndarray]:
    """Poses ``(n, 2)`` and values consistent with the model (a smooth sine field)."""
    rng = np.random.default_rng(8)
    xy = rng.uniform(0.05, 0.95, (N, 2)) * SIDE
    if dup:
        xy = np.concatenate([xy, xy[:6]])
    field = np.sin(1.3 * xy[:, 0] / a + 0.2) * np.cos(0.7 * xy[:, 1] / a)
    return xy, MU0 + math.sqrt(sill) * field + noise * rng.standard_normal(len(xy))


def _points() -> np.ndarray:
    t = np.linspace(0.0, SIDE, 4)
    return np.array([(x, y) for x in t for y in t])


@functools.cache
def _reference(
    noise: float, dup: bool, sill: float, a: float, floor: float
) -> tuple[np.ndarray, ...]:
    """Eqs. 4-5 with the GLS mean, from the definition in ``DIGITS``-digit arithmetic, at
    the effective noise variance ``max(noise^2, floor)`` the solver states."""
    mp.mp.dps = DIGITS
    xy, v = _problem(noise, dup, sill, a)
    r = max(mp.mpf(noise) ** 2, mp.mpf(floor))
    S, A = mp.mpf(sill), mp.mpf(a)

    def k(p: np.ndarray, q: np.ndarray) -> mp.mpf:
        d2 = (mp.mpf(p[0]) - mp.mpf(q[0])) ** 2 + (mp.mpf(p[1]) - mp.mpf(q[1])) ** 2
        return S * mp.exp(-d2 / A**2)

    n = len(xy)
    C = mp.matrix(n, n)
    for i in range(n):
        for j in range(n):
            C[i, j] = k(xy[i], xy[j]) + (r if i == j else 0)
    u = mp.matrix([mp.mpf(x) - MU0 for x in v])
    one = mp.matrix([1] * n)
    L = mp.cholesky(C)

    def solve(b: mp.matrix) -> mp.matrix:  # C^-1 b by forward and back substitution on L
        y = mp.matrix(n, 1)
        for i in range(n):
            y[i] = (b[i] - mp.fsum(L[i, j] * y[j] for j in range(i))) / L[i, i]
        x = mp.matrix(n, 1)
        for i in reversed(range(n)):
            x[i] = (y[i] - mp.fsum(L[j, i] * x[j] for j in range(i + 1, n))) / L[i, i]
        return x

    cu, c1 = solve(u), solve(one)
    oo = mp.fsum(c1)
    beta = mp.fsum(cu) / oo
    alpha = solve(u - beta * one)
    mean, std = [], []
    for p in _points():
        kp = mp.matrix([k(p, q) for q in xy])
        ck = solve(kp)
        mean.append(MU0 + beta + mp.fsum(kp[i] * alpha[i] for i in range(n)))
        gap = 1 - mp.fsum(ck)
        var = S - mp.fsum(kp[i] * ck[i] for i in range(n)) + gap**2 / oo
        std.append(mp.sqrt(max(var, 0)))
    return (
        np.array([float(m) for m in mean]),
        np.array([float(s) for s in std]),
        np.array([float(MU0 + beta), float(1 / mp.sqrt(oo))]),
    )


def _solve(
    method: str, noise: float, dup: bool, sill: float, a: float
) -> tuple[Posterior, Estimate, Array]:
    xy, v = _problem(noise, dup, sill, a)
    prior = make_prior(
        Gaussian(sill, a), [0.0, 0.0], [SIDE, SIDE], mean=MU0, mean_std=math.inf, method=method
    )
    post = prior.condition(observe(PointSensor(noise), Poses.nadir(xy, 1.0), v))
    return post, post.predict_points(_points()), v


CELLS = [
    (method, noise, dup, sill, frac)
    for method in ("dense", "spectral")
    for noise in NOISES
    for dup in (False, True)
    for sill in SILLS
    for frac in RANGES
]


@pytest.mark.parametrize(("method", "noise", "dup", "sill", "frac"), CELLS)
def test_cell_agrees_with_mpmath_or_is_refused(
    method: str, noise: float, dup: bool, sill: float, frac: float
) -> None:
    """Agreement with the 32-digit reference: mean and std to 1e-6 of the data's scale
    ``max|v - mu_0| + sqrt(sill)`` (dense) and 1e-4 (spectral, whose kernel is within 1e-6
    of the sill); the GLS level to 1e-6 of its own scale ``|level - mu_0| + scale``. A
    refusal must be an InputError of one line naming a configuration key."""
    a = frac * SIDE
    try:
        post, est, v = _solve(method, noise, dup, sill, a)
    except InputError as exc:
        text = str(exc)
        assert "\n" not in text
        assert KEY.search(text), text
        return
    mean, std, (level, level_std) = _reference(noise, dup, sill, a, post.noise_floor())
    scale = float(np.max(np.abs(v - MU0))) + math.sqrt(sill)
    tol = 1e-6 if method == "dense" else 1e-4
    assert np.all(np.isfinite(est.mean))
    assert np.all(np.isfinite(est.std))
    np.testing.assert_allclose(est.mean, mean, rtol=0, atol=tol * scale)
    np.testing.assert_allclose(est.std, std, rtol=0, atol=tol * scale)
    assert abs(est.level - level) <= tol * (abs(level - MU0) + scale)
    assert est.level_std == pytest.approx(level_std, rel=1e-3)


def test_floor_is_stated_only_when_it_applies() -> None:
    """The note names the key and the noise used; none when the sensor's noise is above."""
    prior = make_prior(Gaussian(36.0, 0.646), [0.0, 0.0], [SIDE, SIDE], method="dense")
    assert prior.floor_note(0.5) is None
    note = prior.floor_note(1e-6)
    assert note is not None
    assert "[sensor] noise_std" in note
    assert "\n" not in note
    assert f"{math.sqrt(JITTER * 36.0):.3g}" in note
    assert floor_note(1e-6, 0.0, 1e-4, "why") == (
        "noise floor: readings are fused with noise_std 0.01 degC, not [sensor] noise_std = "
        "1e-06 degC (why)"
    )


def test_pivot_below_noise_is_refused() -> None:
    """Exact pivots are conditional variances >= r; a smaller one means rounding won."""
    with pytest.raises(InputError, match=r"\[sensor\] noise_std"):
        check_pivots(np.array([1.0, 1e-9]), np.array([0.25, 0.25]), "dense solver")


def test_level_beyond_cauchy_schwarz_is_refused() -> None:
    """|1'C^-1 u| <= sqrt(1'C^-1 1 u'C^-1 u): a level beyond it is refused."""
    check_level(uu=4.0, u1=2.0, oo=1.0)  # at the bound: accepted
    with pytest.raises(InputError, match="mean level"):
        check_level(uu=4.0, u1=3.0, oo=1.0)


def test_issue_case_is_finite_and_each_solver_states_its_noise() -> None:
    """Issue 8's case: 390 readings of 16.6-33.7 degC on 2 x 2 m at noise_std = 1e-6 gave
    maps of -9,555 ... 6,608 degC and solvers 9,600 degC apart. Now each solver's map lies
    within the readings' range widened by 3 prior std (18 degC), and the spectral map equals
    the dense one computed at the noise the spectral solver states (to 1e-3 degC; docs/solver.md:
    the two agree to about 1e-5 degC at ordinary noise)."""
    from fieldsense.geometry.area import Area
    from fieldsense.sensing.sensors import InfraredSensor

    rng = np.random.default_rng(390)
    area = Area((2.0, 2.0), 0.2, ((0.3, 0.3), (1.7, 1.7)))
    xy = rng.uniform(0.3, 1.7, (390, 2))
    v = 25.0 + 4.0 * np.sin(2.0 * xy[:, 0]) * np.cos(1.5 * xy[:, 1]) + 1e-6 * rng.normal(size=390)

    def fused(method: str, noise: float) -> Posterior:
        sensor = InfraredSensor(10.0, 2.5, noise, 3, 6)
        prior = make_prior(
            Gaussian(36.0, 0.646),
            [-0.2, -0.2],
            [2.2, 2.2],
            mean=MU0,
            mean_std=math.inf,
            method=method,
        )
        return prior.condition(observe(sensor, Poses.nadir(xy, 1.8), v))

    spectral = fused("spectral", 1e-6)
    note = spectral.floor_note(1e-6)
    assert note is not None
    assert "[solver] method" in note
    dense = fused("dense", math.sqrt(spectral.noise_floor()))
    assert dense.floor_note(math.sqrt(spectral.noise_floor())) is None
    maps = [post.predict(area) for post in (spectral, dense, fused("dense", 1e-6))]
    for est in maps:
        assert v.min() - 18 <= est.mean.min()
        assert est.mean.max() <= v.max() + 18
        assert np.all(np.isfinite(est.std))
        assert 0 < est.level_std < 6
    np.testing.assert_allclose(maps[0].mean, maps[1].mean, atol=1e-3)


def test_spectral_prior_is_the_spectral_solver() -> None:
    """The matrix's spectral cells really use the spectral solver when it is built."""
    prior = make_prior(Gaussian(1.0, 0.3), [0.0, 0.0], [SIDE, SIDE], method="spectral")
    assert isinstance(prior, SpectralPosterior)


@pytest.mark.parametrize("mu0", [MU0, 28.0, 25.5])
@pytest.mark.parametrize("method", ["dense", "spectral"])
def test_identical_readings_at_tiny_noise(method: str, mu0: float) -> None:
    """Issue 8: 1,000 identical readings at noise 1e-12 raised LinAlgError in both solvers.
    Oracle (closed form, C = sill 11' + r I): the GLS level is the readings' average and
    so is the mean everywhere, whatever the prior mean; the variance at the pose is
    sill r / (n sill + r) + r^2 / (n (n sill + r)) with r the stated effective noise variance.
    The spectral solver once put the level 5e-5 degC off at a prior mean of 28 degC without
    a word (its quadratic forms subtracted numbers near n / r); it must be right or refuse."""
    n, sill = 1000, 36.0
    rng = np.random.default_rng(1000)
    xy = np.full((n, 2), 0.5)
    v = 25.0 + 1e-12 * rng.standard_normal(n)
    prior = make_prior(
        Gaussian(sill, 0.3), [0.0, 0.0], [SIDE, SIDE], mean=mu0, mean_std=math.inf, method=method
    )
    try:  # the spectral solver may refuse, conditioning or predicting, pointing to dense
        post = prior.condition(observe(PointSensor(1e-12), Poses.nadir(xy, 1.0), v))
        est = post.predict_points(np.array([[0.5, 0.5], [0.1, 0.9]]))
    except InputError as exc:
        text = str(exc)
        assert method == "spectral"
        assert "[solver] method = 'dense'" in text
        return
    r = post.noise_floor()
    assert est.level == pytest.approx(float(np.mean(v)), abs=1e-9)
    np.testing.assert_allclose(est.mean, np.mean(v), atol=1e-6)
    var = sill * r / (n * sill + r) + r**2 / (n * (n * sill + r))
    assert est.std[0] == pytest.approx(math.sqrt(var), rel=1e-2)
