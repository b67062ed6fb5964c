"""Maximum marginal likelihood of the field's statistics (fieldsense.calibration.fit, ``fit``).

Oracles: scikit-learn's ``GaussianProcessRegressor.log_marginal_likelihood`` for point
readings (the same kernel in its parametrisation, DESIGN section 3's conversions); the
posteriors' own ``log_marginal_likelihood`` (block-Cholesky chain rule, dense and spectral
solvers) for integral readings; central finite differences for the analytic gradients;
and fields drawn from known statistics, whose fit must recover them within its reported
standard errors (z-scores over many seeds, as for the PSF fit in tests/test_psf.py).
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Matern, WhiteKernel

from fieldsense.calibration.fit import (
    FitOptions,
    Problem,
    default_bounds,
    fit_model,
)
from fieldsense.calibration.likelihood import (
    DenseLikelihood,
    SpectralLikelihood,
    fit_basis,
    group_repeats,
)
from fieldsense.cli.main import main
from fieldsense.config import load
from fieldsense.geometry.poses import Poses
from fieldsense.gp.covariance import make_model
from fieldsense.gp.dense import DensePosterior, footprint_covariance
from fieldsense.gp.spectral import SpectralBasis, SpectralPosterior
from fieldsense.sensing.readings import Readings, observe
from fieldsense.sensing.sensors import InfraredSensor, PointSensor

MODELS = ("gaussian", "exponential", "matern32", "matern52", "spherical")
X = np.log([4.0, 0.6, 0.3])  # log (sill degC^2, range m, white degC^2): arbitrary test point
SMALL_IR = InfraredSensor(n_theta=3, n_phi=6)  # 18 quadrature nodes: keeps dense tests fast
LOWER, UPPER = np.array([-0.3, -0.3]), np.array([4.3, 4.3])  # m: a 4 m area plus footprints


def _points(seed: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.uniform(0.0, 4.0, (n, 2)), rng.normal(30.0, 2.0, n)


def _sklearn_kernel(name: str) -> object:
    sill, a, white = np.exp(X)
    shape = {
        "gaussian": RBF(a / math.sqrt(2.0)),  # DESIGN section 3: length_scale = a / sqrt 2
        "exponential": Matern(a, nu=0.5),
        "matern32": Matern(a, nu=1.5),
        "matern52": Matern(a, nu=2.5),
    }[name]
    return ConstantKernel(sill) * shape + WhiteKernel(white)


@pytest.mark.parametrize("name", ["gaussian", "exponential", "matern32", "matern52"])
def test_point_likelihood_equals_scikit_learn(name: str) -> None:
    xy, v = _points(1, 80)
    readings = observe(PointSensor(0.5), Poses.nadir(xy, 1.0), v - 30.0)
    ours = DenseLikelihood(name, group_repeats(readings), mean=0.0)(X).value
    gp = GaussianProcessRegressor(_sklearn_kernel(name), alpha=0.0, optimizer=None)
    theirs = gp.fit(xy, v - 30.0).log_marginal_likelihood_value_
    assert ours == pytest.approx(theirs, abs=1e-8)


def _ir_readings(
    seed: int, n: int, repeats: int = 0, sensor: InfraredSensor = SMALL_IR
) -> Readings:
    xy, v = _points(seed, n)
    r = observe(sensor, Poses.nadir(xy, 1.8), v)
    if repeats:  # a static node read again: same footprint, new values
        extra = r[:repeats].with_values(np.random.default_rng(seed + 1).normal(30, 2, repeats))
        r = Readings.concat([r, extra])
    return r


@pytest.mark.parametrize("name", MODELS)
def test_dense_likelihood_equals_the_posterior_chain_rule(name: str) -> None:
    readings = _ir_readings(2, 40, repeats=10)
    data = group_repeats(readings)
    assert len(data.values) == 40
    sill, a, white = np.exp(X)
    nugget = white - 0.25  # white = nugget + noise_std^2
    for mean, estimate in ((None, True), (30.0, False)):
        e = DenseLikelihood(name, data, mean)(X)
        tau = math.inf if estimate else 0.0
        post = DensePosterior(make_model(name, sill, a, nugget), 30.0, tau)
        assert e.value == pytest.approx(
            post.condition(readings).log_marginal_likelihood(), abs=1e-8
        )


# the Matern 5/2 spectrum decays as omega^-7: 1e-2 of the sill keeps its basis small
# (these tests check the formulas in a given basis, not its accuracy)
SPECTRAL = [("gaussian", 1e-4), ("matern52", 1e-2)]


@pytest.mark.parametrize(("name", "tol"), SPECTRAL)
def test_spectral_likelihood_equals_the_spectral_posterior(name: str, tol: float) -> None:
    readings = _ir_readings(3, 200, repeats=30, sensor=InfraredSensor())
    fb = fit_basis(name, LOWER, UPPER, (0.5, 0.75), tol, 2500)
    assert fb is not None
    assert fb.kernel_error <= tol
    sill, a, white = np.exp(X)
    model = make_model(name, sill, a, white - 0.25)
    scale = np.sqrt(np.maximum(model.spectral_density(fb.omega), 0.0))
    b = fb.basis
    basis = SpectralBasis(b.centre, b.half_width, b.modes, scale, 0.0, LOWER, UPPER)
    post = SpectralPosterior.prior(model, basis, 30.0, math.inf).condition(readings)
    e = SpectralLikelihood(name, group_repeats(readings), fb, None)(X)
    assert e.value == pytest.approx(post.log_marginal_likelihood(), rel=1e-10)


def _finite_difference(f: DenseLikelihood | SpectralLikelihood, h: float = 1e-5) -> np.ndarray:
    return np.array([(f(X + d).value - f(X - d).value) / (2 * h) for d in np.eye(3) * h])


@pytest.mark.parametrize("name", MODELS)
def test_dense_gradient_equals_finite_differences(name: str) -> None:
    f = DenseLikelihood(name, group_repeats(_ir_readings(4, 30, repeats=8)), None)
    # central differences at h = 1e-5: truncation ~h^2 |l'''| and rounding ~eps |l| / h
    assert f(X).grad == pytest.approx(_finite_difference(f), rel=1e-5, abs=1e-5)


@pytest.mark.parametrize(("name", "tol"), SPECTRAL)
def test_spectral_gradient_equals_finite_differences(name: str, tol: float) -> None:
    fb = fit_basis(name, LOWER, UPPER, (0.5, 0.75), tol, 2500)
    assert fb is not None
    f = SpectralLikelihood(name, group_repeats(_ir_readings(5, 150, repeats=20)), fb, None)
    assert f(X).grad == pytest.approx(_finite_difference(f), rel=1e-5, abs=1e-5)


def _draw(seed: int, xy: np.ndarray, sill: float, a: float, white: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    cov = make_model("gaussian", sill, a).matrix(xy) + white * np.eye(len(xy))
    return 30.0 + np.linalg.cholesky(cov) @ rng.standard_normal(len(xy))


def test_fit_recovers_known_statistics_within_its_standard_errors() -> None:
    # 30 fields drawn exactly (Cholesky) from sill 4, range 0.6 m, white 0.25 at 120 random
    # points. Under calibration the z-scores are ~N(0, 1): the mean of 30 has sd 0.18 and
    # the sd's sd is ~0.13, so |mean| < 0.6 and sd in [0.6, 1.6] are > 3 of their sds.
    truth = np.log([4.0, 0.6, 0.25])
    z = []
    for seed in range(30):
        xy = np.random.default_rng(1000 + seed).uniform(0.0, 4.0, (120, 2))
        v = _draw(seed, xy, 4.0, 0.6, 0.25)
        data = group_repeats(observe(PointSensor(0.5), Poses.nadir(xy, 1.0), v))
        problem = Problem(data, np.zeros(2), np.full(2, 4.0), default_bounds(v, 4.0, 0.25), 4.0)
        fit = fit_model(
            "gaussian", problem, FitOptions(solver="dense", restarts=2, profile_points=0)
        )
        assert np.all(np.isfinite(fit.se))
        z.append((fit.x - truth) / fit.se)
    zs = np.array(z)
    assert np.all(np.abs(zs.mean(axis=0)) < 0.6)
    assert np.all((zs.std(axis=0) > 0.6) & (zs.std(axis=0) < 1.6))


def test_twenty_static_nodes_report_a_wide_range_interval() -> None:
    # 20 nadir nodes on a 5 x 4 lattice 0.8-1.0 m apart, each read 50 times, over fields of the
    # paper's statistics (sill 36, range 0.646 m): the nodes are further apart than the range,
    # so the data cannot tell a short range from white variation between nodes.
    gx, gy = np.meshgrid(np.linspace(0.4, 3.6, 5), np.linspace(0.5, 3.5, 4))
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    fp = SMALL_IR.footprint(Poses.nadir(xy, 1.8))
    cov = footprint_covariance(make_model("gaussian", 36.0, 0.646), fp, fp)
    rng = np.random.default_rng(7)
    for _ in range(2):
        node = 30.0 + np.linalg.cholesky(cov + 1e-9 * np.eye(20)) @ rng.standard_normal(20)
        values = np.repeat(node, 50) + 0.5 * rng.standard_normal(1000)
        readings = observe(SMALL_IR, Poses.nadir(np.repeat(xy, 50, axis=0), 1.8), values)
        data = group_repeats(readings)
        bounds = default_bounds(data.values, 4.0, 0.25)
        problem = Problem(data, LOWER, UPPER, bounds, 4.0)
        fit = fit_model(
            "gaussian", problem, FitOptions(solver="dense", restarts=2, profile_points=15)
        )
        lo, hi = fit.range_interval
        assert fit.interval_kind == "profile"
        assert lo <= 0.646 <= hi
        assert hi / lo > 4.0  # wide: not a confident point estimate
        assert fit.prior is not None  # the interval reaches a bound: the prior takes over
        assert bounds.range[0] < fit.range < hi


def test_cli_writes_a_field_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    xy = np.random.default_rng(3).uniform(0.1, 3.9, (150, 2))
    v = _draw(4, xy, 4.0, 0.6, 0.25)
    csv = tmp_path / "r.csv"
    rows = [
        f"{i * 0.1:g},{x:.6f},{y:.6f},1.8,{val:.6f}"
        for i, ((x, y), val) in enumerate(zip(xy, v, strict=True))
    ]
    csv.write_text("t,x,y,z,value\n" + "\n".join(rows) + "\n", encoding="utf-8")
    cfg = tmp_path / "c.toml"
    cfg.write_text('[sensor]\nkind = "point"\n', encoding="utf-8")
    out = tmp_path / "model.toml"
    argv = ["fit", str(cfg), "--readings", str(csv), "--out", str(out), "--restarts", "2"]
    assert main([*argv, "--models", "gaussian", "spherical"]) == 0
    printed = capsys.readouterr().out
    assert "gaussian" in printed
    assert "spherical" in printed
    assert "best model by BIC" in printed
    table = tomllib.loads(out.read_text(encoding="utf-8"))["field"]
    assert table["model"] in ("gaussian", "spherical")
    loaded = load(out)  # the written table is a valid configuration
    assert loaded.field.sill == table["sill"]
    # bad input: one line, status 2, nothing written
    bad = tmp_path / "bad.toml"
    assert main([*argv[:-4], "--out", str(bad), "--range-bounds", "1", "0.5"]) == 2
    err = capsys.readouterr().err
    assert "--range-bounds" in err
    assert len(err.strip().splitlines()) == 1
    assert not bad.exists()
