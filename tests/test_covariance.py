"""Covariance models (fieldsense.gp.covariance): contracts, conventions and spectra, with oracles.

Contracts hold for every model in ``MODELS``, with and without a nugget. Conventions are
checked against libraries that implement the same kernels independently (scikit-learn,
GSTools), and spectral densities against transforms computed here with scipy.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import gstools as gs
import numpy as np
import pytest
from scipy import integrate, optimize, special
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Kernel, Matern

from fieldsense.gp.covariance import (
    MODELS,
    CovarianceModel,
    Exponential,
    Gaussian,
    Matern32,
    Matern52,
    Spherical,
    make_model,
)

SILL = 36.0  # degC^2: DESIGN section 9, [field] sill
RANGE = 0.646  # m: the paper's fitted Gaussian range (DESIGN section 3)
NUGGET = 9.0  # degC^2: chosen, 1/4 of the sill, so that a misplaced nugget is visible
SIZE = 4.0  # m: the paper's 4 m x 4 m floor (DESIGN section 1); random points lie in it
PSD_TOL = 1e-10 * SILL  # degC^2: eigenvalue floor of the brief (rounding of a PSD matrix)
EXACT = 1e-12  # relative: same formula evaluated twice, different floating-point order
CANCEL = 1e-13 * SILL  # degC^2: absolute rounding of sigma^2 - K(d), a difference of ~ sigma^2

# an IntegrationWarning in an oracle's quad would mean the oracle itself is unreliable
pytestmark = pytest.mark.filterwarnings("error::scipy.integrate.IntegrationWarning")

MODEL_CASES = [cls(sill=SILL, range=RANGE) for cls in MODELS.values()] + [
    cls(sill=SILL, range=RANGE, nugget=NUGGET) for cls in MODELS.values()
]


def _ids(model: CovarianceModel) -> str:
    return f"{model.name}{'+nugget' if model.nugget else ''}"


def _points(seed: int, n: int = 60) -> np.ndarray:
    """``(n, 2)`` uniform points over the 4 m x 4 m area; any set must satisfy the contracts."""
    return np.random.default_rng(seed).uniform(0.0, SIZE, size=(n, 2))


# a regular 10 x 10 grid at the paper's 0.05 m resolution (DESIGN section 9 [area]): the
# near-singular case that DESIGN section 3 warns about, for the Gaussian kernel
FINE_GRID = np.stack(np.meshgrid(np.arange(10) * 0.05, np.arange(10) * 0.05), -1).reshape(-1, 2)

POINT_SETS = {"random": _points(1), "fine-grid": FINE_GRID}


# ----------------------------------------------------------------------------- contracts


@pytest.mark.parametrize("points", POINT_SETS.values(), ids=POINT_SETS.keys())
@pytest.mark.parametrize("model", MODEL_CASES, ids=_ids)
def test_matrix_is_symmetric_positive_semidefinite(
    model: CovarianceModel, points: np.ndarray
) -> None:
    k = model.matrix(points)
    np.testing.assert_array_equal(k, k.T)  # |a - b| == |b - a| bit for bit
    assert np.linalg.eigvalsh(k).min() >= -PSD_TOL
    # with a nugget the matrix is K_smooth + tau^2 I: its spectrum is shifted by tau^2
    if model.nugget:
        assert np.linalg.eigvalsh(k).min() >= model.nugget - PSD_TOL


@pytest.mark.parametrize("model", MODEL_CASES, ids=_ids)
def test_value_at_zero_and_diagonal(model: CovarianceModel) -> None:
    # K(0) = sigma^2 + tau^2 (DESIGN section 3: the nugget is tau^2 [d = 0])
    assert float(model(0.0)) == pytest.approx(SILL + model.nugget, rel=EXACT)
    # the nugget sits at d = 0 only: just off zero K is the smooth part, rho(0+) = 1
    assert float(model(1e-9 * RANGE)) == pytest.approx(SILL, rel=1e-8)  # |rho'(0)| r <= 1e-8
    pts = _points(2)
    np.testing.assert_allclose(np.diag(model.matrix(pts)), model(0.0), rtol=EXACT)
    np.testing.assert_allclose(np.diag(model.matrix(pts, nugget=False)), SILL, rtol=EXACT)


@pytest.mark.parametrize("model", MODEL_CASES, ids=_ids)
def test_variogram(model: CovarianceModel) -> None:
    d = np.concatenate([[0.0], np.geomspace(1e-3, 10.0, 50)]) * RANGE
    gamma = model.variogram(d)
    assert gamma[0] == 0.0  # gamma(0) = 0 exactly, nugget or not
    np.testing.assert_allclose(gamma, SILL + model.nugget - model(d), rtol=EXACT, atol=CANCEL)
    # the textbook nugget + partial-sill form, gamma(d) = tau^2 + sigma^2 (1 - rho(d / a)) for
    # d > 0 (e.g. Cressie 1993, Statistics for Spatial Data, chapter 2)
    rho = model.correlation(d[1:] / RANGE)
    np.testing.assert_allclose(gamma[1:], model.nugget + SILL * (1 - rho), rtol=EXACT, atol=CANCEL)
    # from the definition gamma(d) = Var(Z(x) - Z(y)) / 2 with the 2 x 2 covariance matrix of
    # two points at distance d, each with its own nugget
    for dist in d[1::7]:
        m = model.matrix([[0.0, 0.0], [dist * 0.6, dist * 0.8]])  # 0.6^2 + 0.8^2 = 1
        half_var = 0.5 * (m[0, 0] + m[1, 1] - 2 * m[0, 1])
        assert half_var == pytest.approx(float(model.variogram(dist)), rel=EXACT, abs=CANCEL)


@pytest.mark.parametrize("model", MODEL_CASES, ids=_ids)
def test_stationary_and_isotropic(model: CovarianceModel) -> None:
    pts = _points(3)
    angle = math.radians(37.0)  # any rotation and shift: K depends on |x - y| only
    rot = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    moved = pts @ rot.T + np.array([-12.5, 3.25])
    np.testing.assert_allclose(model.matrix(moved), model.matrix(pts), rtol=0, atol=1e-12 * SILL)


@pytest.mark.parametrize("model", MODEL_CASES, ids=_ids)
def test_cross_matrix_is_a_block_of_the_joint_matrix(model: CovarianceModel) -> None:
    a, b = _points(4, 25), _points(5, 15)
    joint = model.matrix(np.vstack([a, b]))
    n = len(a)
    np.testing.assert_allclose(joint[:n, :n], model.matrix(a), rtol=EXACT)
    np.testing.assert_allclose(joint[n:, n:], model.matrix(b), rtol=EXACT)
    np.testing.assert_allclose(joint[:n, n:], model.matrix(a, b), rtol=EXACT)
    np.testing.assert_allclose(joint[n:, :n], model.matrix(b, a), rtol=EXACT)
    assert model.matrix(a, b).shape == (25, 15)
    # documented (matrix docstring): with b given there is no nugget, even where a and b meet
    np.testing.assert_allclose(model.matrix(a, a), model.matrix(a, nugget=False), rtol=EXACT)


# ------------------------------------------------------------- conventions (DESIGN sec. 3)

SKLEARN_TWINS: list[tuple[type[CovarianceModel], Kernel]] = [
    # DESIGN section 3: scikit-learn RBF length_scale = a / sqrt(2); exp(-d^2 / (2 l^2))
    (Gaussian, ConstantKernel(SILL) * RBF(length_scale=RANGE / math.sqrt(2))),
    # covariance.py docstring: the Matern models are sklearn's Matern with length_scale = a
    (Matern32, ConstantKernel(SILL) * Matern(length_scale=RANGE, nu=1.5)),
    (Matern52, ConstantKernel(SILL) * Matern(length_scale=RANGE, nu=2.5)),
    # exp(-r) is Matern nu = 1/2 (Rasmussen & Williams 2006, Eq. 4.14 with p = 0)
    (Exponential, ConstantKernel(SILL) * Matern(length_scale=RANGE, nu=0.5)),
]


@pytest.mark.parametrize(("cls", "kernel"), SKLEARN_TWINS, ids=lambda c: getattr(c, "name", ""))
def test_agrees_with_scikit_learn(cls: type[CovarianceModel], kernel: Kernel) -> None:
    a, b = _points(6, 30), _points(7, 20)
    model = cls(sill=SILL, range=RANGE)
    np.testing.assert_allclose(model.matrix(a, b), kernel(a, b), rtol=EXACT, atol=1e-14 * SILL)
    np.testing.assert_allclose(model.matrix(a), kernel(a), rtol=EXACT, atol=1e-14 * SILL)


def test_gaussian_agrees_with_gstools_and_default_rescale_is_13_percent_longer() -> None:
    d = np.linspace(0.0, 6.0 * RANGE, 301)
    ours = Gaussian(sill=SILL, range=RANGE)
    twin = gs.Gaussian(dim=2, var=SILL, len_scale=RANGE, rescale=1.0)  # DESIGN section 3
    np.testing.assert_allclose(ours(d), twin.covariance(d), rtol=EXACT, atol=1e-14 * SILL)
    # with the nugget: GSTools' cov_nugget adds it at r = 0 only, like ours
    with_nugget = Gaussian(sill=SILL, range=RANGE, nugget=NUGGET)
    twin_n = gs.Gaussian(dim=2, var=SILL, len_scale=RANGE, rescale=1.0, nugget=NUGGET)
    np.testing.assert_allclose(with_nugget(d), twin_n.cov_nugget(d), rtol=EXACT, atol=1e-14)

    # GSTools' default: cor(h) = exp(-h^2) with h = rescale d / len_scale and rescale
    # sqrt(pi) / 2 (GSTools 1.7 Gaussian.default_rescale), so len_scale = L is our range
    # 2 L / sqrt(pi): 12.8 % longer, DESIGN section 3's "13 % longer range"
    default = gs.Gaussian(dim=2, var=SILL, len_scale=RANGE)
    assert default.rescale == pytest.approx(math.sqrt(math.pi) / 2, rel=EXACT)
    longer = Gaussian(sill=SILL, range=RANGE * 2 / math.sqrt(math.pi))
    np.testing.assert_allclose(longer(d), default.covariance(d), rtol=EXACT, atol=1e-14 * SILL)
    assert 2 / math.sqrt(math.pi) - 1 == pytest.approx(0.13, abs=0.005)
    # and the default is not our convention: at d = a, exp(-pi / 4) = 0.456 vs exp(-1) = 0.368
    assert float(default.covariance(RANGE)) / SILL == pytest.approx(math.exp(-math.pi / 4))
    assert float(ours(RANGE)) / SILL == pytest.approx(math.exp(-1.0))
    # practical ranges (5 %): sqrt(3) a for ours, 13 % longer for the default-rescale twin
    r_ours = optimize.brentq(lambda x: float(ours(x)) - 0.05 * SILL, 0.1, 5.0)
    r_default = optimize.brentq(lambda x: float(default.covariance(x)) - 0.05 * SILL, 0.1, 5.0)
    assert r_default / r_ours == pytest.approx(2 / math.sqrt(math.pi), rel=1e-9)


@pytest.mark.parametrize(
    ("model", "twin"),
    [
        # GSTools 1.7: Exponential and Spherical have default rescale 1 (their docstrings,
        # "the standard rescale factor is s = 1"), cor(h) = exp(-h) and 1 - 3h/2 + h^3/2
        (Exponential(sill=SILL, range=RANGE), gs.Exponential(dim=2, var=SILL, len_scale=RANGE)),
        (Spherical(sill=SILL, range=RANGE), gs.Spherical(dim=2, var=SILL, len_scale=RANGE)),
    ],
    ids=["exponential", "spherical"],
)
def test_agrees_with_gstools(model: CovarianceModel, twin: gs.CovModel) -> None:
    assert twin.rescale == 1.0
    d = np.linspace(0.0, 4.0 * RANGE, 401)  # beyond a: the spherical's zero tail too
    np.testing.assert_allclose(model(d), twin.covariance(d), rtol=EXACT, atol=1e-14 * SILL)


def test_gaussian_practical_range() -> None:
    model = Gaussian(sill=SILL, range=RANGE)
    # K(sqrt(3) a) = sigma^2 exp(-3) = 0.0498 sigma^2: the 5 % practical range (DESIGN sec. 3)
    assert float(model(math.sqrt(3) * RANGE)) == pytest.approx(SILL * math.exp(-3), rel=EXACT)
    assert float(model(math.sqrt(3) * RANGE)) / SILL == pytest.approx(0.05, abs=3e-4)
    assert math.sqrt(3) * RANGE == pytest.approx(1.12, abs=0.005)  # DESIGN: "1.12 m"


# ------------------------------------------------------------------- spectral densities


def _gl(upper: float, panel: float, nodes: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Composite Gauss-Legendre rule on ``[0, upper]``: panels of width ``panel``."""
    x, g = np.polynomial.legendre.leggauss(nodes)
    edges = np.arange(0.0, upper + panel / 2, panel)
    lo, width = edges[:-1, None], np.diff(edges)[:, None]
    return (lo + width * (x + 1) / 2).ravel(), (width * g / 2).ravel()


# Frequency rule for the radial integrals: panels of pi / a are half a period of J0(w d) for
# d <= a (and of the spherical's cos(w a) ripple); 16 nodes each: 8 leave 5e-8 sigma^2 of error.
# The spherical's density is numerical (one quad per node), so it stops at 100 / a.
W_MAX = {"spherical": 100.0 / RANGE}
W_MAX_DEFAULT = 2000.0 / RANGE


def _tail_constant(model: CovarianceModel) -> float:
    """``C`` with ``S(w) ~ C / w^3`` as ``w -> inf`` for the non-smooth models.

    The 2-D Fourier transform of ``|x|`` is ``-2 pi / |w|^3`` (Gel'fand & Shilov, Generalized
    Functions I, the transform of ``r^lambda`` with lambda = 1, n = 2), so a kernel
    ``K(d) = sigma^2 (1 - c d / a + ...)`` has ``S ~ 2 pi c sigma^2 / (a w^3)``: c = 1 for the
    exponential, 3/2 for the spherical.
    """
    c = {"exponential": 1.0, "spherical": 1.5}[model.name]
    return 2 * math.pi * c * model.sill / model.range


@functools.cache  # models are frozen dataclasses: hashed by (sill, range, nugget) and class
def _density_on_rule(model: CovarianceModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(w, weights, S(w))`` on the frequency rule, shared by the mass and inverse tests."""
    w, q = _gl(W_MAX.get(model.name, W_MAX_DEFAULT), math.pi / RANGE)
    return w, q, model.spectral_density(w)


@pytest.mark.parametrize("model", MODEL_CASES, ids=_ids)
def test_spectral_mass_is_the_sill(model: CovarianceModel) -> None:
    # K(0) = (2 pi)^-2 int S d^2w = (2 pi)^-1 int_0^inf S(w) w dw (spectral_density docstring);
    # S is of the smooth part, so the mass is sigma^2 with or without the nugget
    if model.name == "spherical":
        w, q, s = _density_on_rule(model)
        upper = W_MAX["spherical"]
        # tail beyond W: (2 pi)^-1 int_W^inf C / w^2 dw = C / (2 pi W); without it 1.5 % short
        mass = np.sum(q * s * w) / (2 * math.pi) + _tail_constant(model) / (2 * math.pi * upper)
        # what is left after the leading tail is O(W^-3/2) (the cos(w a) ripple of the kink of
        # rho'' at r = 1): measured 9e-5 sigma^2 at W = 100 / a; allow 5e-4 sigma^2
        assert mass == pytest.approx(SILL, rel=5e-4)
    else:

        def f(w: float) -> float:
            return float(model.spectral_density(w)) * w / (2 * math.pi)

        mass, err = integrate.quad(f, 0.0, np.inf, epsabs=0.0, epsrel=1e-11, limit=200)
        assert err < 1e-9 * SILL
        assert mass == pytest.approx(SILL, rel=1e-9)


HANKEL_CUTOFF = {  # upper limit of the d integral, in ranges: K there < 1e-20 sigma^2
    "gaussian": 7.0,  # exp(-49) = 5e-22
    "exponential": 50.0,  # exp(-50) = 2e-22
    "matern32": 30.0,  # (1 + 52) exp(-52) = 1.4e-21
    "matern52": 25.0,  # (1 + 55.9 + 1042) exp(-55.9) = 6e-22
}
CLOSED_FORMS = [MODELS[name](sill=SILL, range=RANGE) for name in HANKEL_CUTOFF]
OMEGAS = np.array([0.0, 0.5, 1.0, 2.0, 5.0, 10.0]) / RANGE  # rad/m: over the spectrum's decay


# degC^2 m^2: absolute floor of the d integral, ~ 1e-16 rounding of its ~ sigma^2 a^2 terms;
# far in the tail (the Gaussian at 10 / a: S = exp(-25) S(0)) only this floor is reachable
HANKEL_ABS = 1e-14 * SILL * RANGE**2


def _hankel(k: Callable[[float], float], w: float, upper: float) -> float:
    """``2 pi int_0^upper K(d) J0(w d) d dd``: the 2-D Fourier transform of a radial K."""
    value, err = integrate.quad(
        lambda d: k(d) * special.j0(w * d) * d,
        0.0,
        upper,
        epsabs=HANKEL_ABS,
        epsrel=1e-10,
        limit=1000,
    )
    assert err < 1e-10 * SILL * RANGE**2
    return float(2 * math.pi * value)


@pytest.mark.parametrize("model", CLOSED_FORMS, ids=_ids)
def test_closed_form_density_equals_numerical_hankel_transform(model: CovarianceModel) -> None:
    upper = HANKEL_CUTOFF[model.name] * RANGE
    # the correlation is written out here again, from the formulas of DESIGN section 3 and
    # covariance.py's docstring, so that the oracle does not call the code under test
    rho: dict[str, Callable[[float], float]] = {
        "gaussian": lambda r: math.exp(-(r**2)),
        "exponential": lambda r: math.exp(-r),
        "matern32": lambda r: (1 + math.sqrt(3) * r) * math.exp(-math.sqrt(3) * r),
        "matern52": lambda r: (1 + math.sqrt(5) * r + 5 * r * r / 3) * math.exp(-math.sqrt(5) * r),
    }
    r = rho[model.name]
    expected = np.array([_hankel(lambda d: SILL * r(d / RANGE), w, upper) for w in OMEGAS])
    atol = 2 * math.pi * 100 * HANKEL_ABS  # the oracle's absolute floor, with margin
    np.testing.assert_allclose(model.spectral_density(OMEGAS), expected, rtol=1e-8, atol=atol)
    # the base class's numerical path (what the spherical model uses) agrees as well
    numerical = CovarianceModel.spectral_density(model, OMEGAS)
    np.testing.assert_allclose(numerical, expected, rtol=1e-8, atol=atol)


@pytest.mark.parametrize(
    ("model", "twin"),
    [
        (
            Gaussian(sill=SILL, range=RANGE),
            gs.Gaussian(dim=2, var=SILL, len_scale=RANGE, rescale=1),
        ),
        (Exponential(sill=SILL, range=RANGE), gs.Exponential(dim=2, var=SILL, len_scale=RANGE)),
    ],
    ids=["gaussian", "exponential"],
)
def test_density_agrees_with_gstools_spectrum(model: CovarianceModel, twin: gs.CovModel) -> None:
    # GSTools' spectrum is (2 pi)^-n int C(r) exp(i k.r) d^n r (CovModel.spectrum docstring),
    # ours the same integral without (2 pi)^-2; both models have closed forms in GSTools
    np.testing.assert_allclose(
        model.spectral_density(OMEGAS), (2 * math.pi) ** 2 * twin.spectrum(OMEGAS), rtol=1e-12
    )


def test_spherical_density_equals_the_ball_overlap_construction() -> None:
    # The spherical correlation of range a is the overlap volume of two balls of radius
    # R = a / 2 at distance d over the ball's volume V (Matheron's construction of the model,
    # e.g. Chiles & Delfiner, Geostatistics, chapter 2): the lens volume of two such balls is
    # V (1 - 3 d / (4 R) + d^3 / (16 R^3)) = V (1 - 3 r / 2 + r^3 / 2) for d <= 2 R = a.
    # So its 3-D spectrum is S3(k) = sigma^2 B(k)^2 / V with the ball's transform
    # B(k) = 4 pi (sin kR - kR cos kR) / k^3, and the 2-D density is the projection
    # S(w) = (2 pi)^-1 int S3(sqrt(w^2 + kz^2)) dkz (the slice z = 0 of K in 3-D).
    model = Spherical(sill=SILL, range=RANGE)
    R = RANGE / 2
    V = 4 / 3 * math.pi * R**3

    def s3(k: float) -> float:
        kr = k * R
        # series 1 - kr^2 / 10 for small kr, where the closed form cancels (error kr^4 / 280)
        b = (
            V * (1 - kr * kr / 10)
            if kr < 1e-3
            else 4 * math.pi * (math.sin(kr) - kr * math.cos(kr)) / k**3
        )
        return SILL * b * b / V

    omegas = OMEGAS[OMEGAS <= 10.0 / RANGE]
    expected = []
    for w in omegas:
        half, _ = integrate.quad(
            lambda kz, w=w: s3(math.hypot(w, kz)), 0.0, np.inf, epsabs=0.0, epsrel=1e-10, limit=2000
        )
        expected.append(2 * half / (2 * math.pi))  # the kz integrand is even
    np.testing.assert_allclose(model.spectral_density(omegas), expected, rtol=1e-7)
    # and S(0) = int K d^2x = 2 pi sigma^2 a^2 int_0^1 (1 - 3r/2 + r^3/2) r dr = pi sigma^2 a^2 / 5
    assert float(model.spectral_density(0.0)) == pytest.approx(math.pi * SILL * RANGE**2 / 5)


@pytest.mark.parametrize(
    "model", [cls(sill=SILL, range=RANGE) for cls in MODELS.values()], ids=_ids
)
def test_fourier_inverse_recovers_the_covariance(model: CovarianceModel) -> None:
    # K(d) = (2 pi)^-1 int_0^inf S(w) J0(w d) w dw: the 2-D inverse transform of a radial S
    w, q, s = _density_on_rule(model)
    upper = W_MAX.get(model.name, W_MAX_DEFAULT)
    x = np.linspace(1e-6, 2000.0, 200_001)
    assert np.all(np.abs(special.j0(x)) * np.sqrt(math.pi * x / 2) <= 1.0)  # the J0 bound
    for d in np.array([0.25, 0.5, 1.0, 1.5]) * RANGE:
        value = np.sum(q * s * w * special.j0(w * d)) / (2 * math.pi)
        # truncation at W, with |J0(x)| <= sqrt(2 / (pi x)) (J0 is bounded by its modulus
        # M0, and x M0(x)^2 increases to 2 / pi: DLMF section 10.18; checked above):
        # |tail| <= (2 pi)^-1 sqrt(2 / (pi d)) int_W^inf S(w) w^(1/2) dw
        if model.name in ("exponential", "spherical"):
            # S ~ C / w^3: int_W^inf C w^(-5/2) dw = 2 C / (3 W^(3/2))
            tail = _tail_constant(model) * 2 / (3 * upper**1.5)
        else:
            tail, _ = integrate.quad(
                lambda x: float(model.spectral_density(x)) * math.sqrt(x), upper, np.inf
            )
        bound = tail * math.sqrt(2 / (math.pi * d)) / (2 * math.pi)
        assert abs(value - float(model(d))) <= bound + 1e-9 * SILL


# ---------------------------------------------------------- correlation length and refusals


@pytest.mark.parametrize("tol", [0.05, 1e-3, 1e-8])
@pytest.mark.parametrize("cls", MODELS.values(), ids=lambda c: c.name)
def test_correlation_length(cls: type[CovarianceModel], tol: float) -> None:
    model = cls(sill=SILL, range=RANGE)
    length = model.correlation_length(tol)
    # beyond it |rho| <= tol, checked densely over the next ten ranges
    beyond = length + np.linspace(0.0, 10.0 * RANGE, 5001)
    assert np.all(np.abs(model.correlation(beyond / RANGE)) <= tol)
    # and it is the smallest such distance, to 0.5 % (the method searches a grid): every
    # model here decreases, so the exact answer is the root of rho(d / a) = tol
    exact = RANGE * optimize.brentq(lambda r: float(model.correlation(r)) - tol, 0.0, 60.0)
    assert exact <= length <= exact * 1.005
    if cls is Gaussian:
        assert exact == pytest.approx(RANGE * math.sqrt(-math.log(tol)), rel=1e-10)


@pytest.mark.parametrize("tol", [1e-17, 1e-30])
@pytest.mark.parametrize("cls", MODELS.values(), ids=lambda c: c.name)
def test_correlation_length_below_the_search_support(
    cls: type[CovarianceModel], tol: float
) -> None:
    # regression: these tolerances lie below |rho| at the end of the first search grid (the
    # model's _support, e.g. 6.1 ranges for the Gaussian, where exp(-6.1^2) = 6.9e-17), which
    # used to index one past the grid (IndexError; reached from SpectralBasis.fit, tol = 1e-16)
    model = cls(sill=SILL, range=RANGE)
    length = model.correlation_length(tol)
    beyond = length + np.linspace(0.0, 10.0 * RANGE, 5001)
    assert np.all(np.abs(model.correlation(beyond / RANGE)) <= tol)
    # exact: sqrt(ln 1e17) a = 6.26 a for the Gaussian, 69.1 a for the exponential at 1e-30
    exact = RANGE * optimize.brentq(lambda r: float(model.correlation(r)) - tol, 0.0, 200.0)
    assert exact <= length <= exact * 1.005  # the same 0.5 % grid resolution as above


def test_make_model() -> None:
    for name, cls in MODELS.items():
        model = make_model(name, sill=SILL, range=RANGE, nugget=NUGGET)
        assert type(model) is cls
        assert (model.sill, model.range, model.nugget) == (SILL, RANGE, NUGGET)
    # DESIGN section 9: model = gaussian | exponential | matern32 | matern52 | spherical
    assert sorted(MODELS) == ["exponential", "gaussian", "matern32", "matern52", "spherical"]
    with pytest.raises(ValueError, match="unknown covariance model 'cubic'"):
        make_model("cubic", sill=SILL, range=RANGE)


@pytest.mark.parametrize("cls", MODELS.values(), ids=lambda c: c.name)
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"sill": 0.0}, "sill"),
        ({"sill": -1.0}, "sill"),
        ({"sill": math.nan}, "sill"),
        ({"sill": math.inf}, "sill"),
        ({"range": 0.0}, "range"),
        ({"range": -RANGE}, "range"),
        ({"range": math.nan}, "range"),
        ({"nugget": -1e-9}, "nugget"),
        ({"nugget": math.nan}, "nugget"),
    ],
)
def test_constructor_refuses_bad_parameters(
    cls: type[CovarianceModel], kwargs: dict[str, float], match: str
) -> None:
    params = {"sill": SILL, "range": RANGE, "nugget": 0.0} | kwargs
    with pytest.raises(ValueError, match=match):
        cls(**params)
