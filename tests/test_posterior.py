"""Posterior given integral readings (DESIGN section 5, Eqs. 4-7), against oracles."""

from __future__ import annotations

import math

import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Kernel, Matern

from fieldsense.geometry.area import Area
from fieldsense.geometry.poses import Poses
from fieldsense.gp.covariance import CovarianceModel, Gaussian, Matern32, Matern52
from fieldsense.gp.dense import DensePosterior
from fieldsense.gp.fields import GridSampler
from fieldsense.gp.prior import make_prior
from fieldsense.gp.spectral import SpectralBasis, SpectralPosterior
from fieldsense.sensing.readings import Readings, observe, simulate
from fieldsense.sensing.sensors import Footprint, InfraredSensor, PointSensor

# The paper's field model (Section V: Gaussian, a = 0.646 m) and DESIGN section 9's sill.
MODEL = Gaussian(sill=36.0, range=0.646)
NOISE = 0.5  # degC, DESIGN section 9 default sigma_n
AREA = Area(size=(2.0, 2.0), resolution=0.1, flight_region=((0.3, 0.3), (1.7, 1.7)))
LOWER, UPPER = np.array([-0.2, -0.2]), np.array([2.2, 2.2])  # area + a 1.8 m footprint


def _point_readings(rng: np.random.Generator, n: int) -> tuple[np.ndarray, Readings]:
    xy = rng.uniform(0.0, 2.0, (n, 2))
    values = rng.normal(30.0, 6.0, n)
    return xy, observe(PointSensor(NOISE), Poses.nadir(xy, 1.0), values)


def _ir_readings(rng: np.random.Generator, n: int, values: bool = True) -> Readings:
    xy = rng.uniform(0.3, 1.7, (n, 2))
    v = rng.normal(30.0, 6.0, n) if values else None
    return observe(InfraredSensor(noise_std=NOISE), Poses.nadir(xy, 1.8), v)


@pytest.mark.parametrize(
    ("model", "kernel"),
    [
        # DESIGN section 3: sklearn RBF length_scale = a / sqrt(2) for our Gaussian.
        (MODEL, ConstantKernel(36.0, "fixed") * RBF(0.646 / math.sqrt(2), "fixed")),
        # covariance.py docstring: our Matérn is sklearn's Matern(length_scale=a).
        (Matern32(36.0, 0.646), ConstantKernel(36.0, "fixed") * Matern(0.646, "fixed", 1.5)),
        (Matern52(36.0, 0.646), ConstantKernel(36.0, "fixed") * Matern(0.646, "fixed", 2.5)),
    ],
)
def test_point_sensor_posterior_equals_scikit_learn(model: CovarianceModel, kernel: Kernel) -> None:
    """Oracle: scikit-learn's GaussianProcessRegressor with a fixed kernel, alpha = sigma_n^2,
    zero mean on v - mu (the known-mean case of Eqs. 4-5), to 1e-8 relative (issue 2)."""
    rng = np.random.default_rng(1)
    xy, readings = _point_readings(rng, 60)
    post = DensePosterior(model, mean=30.0).condition(readings)
    gpr = GaussianProcessRegressor(kernel, alpha=NOISE**2, optimizer=None, normalize_y=False)
    assert readings.values is not None
    gpr.fit(xy, readings.values - 30.0)
    mu, sd = gpr.predict(AREA.cells, return_std=True)
    est = post.predict(AREA)
    np.testing.assert_allclose(est.mean.ravel() - 30.0, mu, rtol=1e-8, atol=1e-8 * np.abs(mu).max())
    np.testing.assert_allclose(est.std.ravel(), sd, rtol=1e-8)
    assert post.log_marginal_likelihood() == pytest.approx(
        gpr.log_marginal_likelihood_value_, rel=1e-8
    )


def _grid_footprints(area: Area, poses: Poses, sensor: InfraredSensor) -> Footprint:
    """Eq. 1-2 literally on grid cells: w_i = N(theta_i; 0, sigma_s) inside theta_s."""
    cells = area.cells
    ground = np.column_stack([cells, np.zeros(len(cells))])
    weights = []
    for p, f in zip(poses.position, poses.facing, strict=True):
        ray = ground - p
        cos = ray @ f / np.linalg.norm(ray, axis=1)
        theta = np.arccos(np.clip(cos, -1.0, 1.0))  # Eq. 2
        w = np.where(
            theta <= sensor.theta_s,
            np.exp(-0.5 * (theta / math.radians(sensor.sigma_deg)) ** 2),
            0.0,
        )
        weights.append(w / w.sum())  # Eq. 3 normalises
    return Footprint(np.broadcast_to(cells, (len(poses), *cells.shape)).copy(), np.array(weights))


def test_infrared_posterior_equals_dense_definition_of_eqs_4_to_7() -> None:
    """Oracle: Eqs. 4-7 from the definition with numpy's dense inverse on a small grid,
    readings as Gaussian-weighted sums of grid cells (Eqs. 1-3); to 1e-8 relative."""
    area = Area(size=(1.2, 1.2), resolution=0.05, flight_region=((0.2, 0.2), (1.0, 1.0)))
    rng = np.random.default_rng(2)
    sensor = InfraredSensor(fov_deg=20.0, sigma_deg=5.0, noise_std=NOISE)
    poses = Poses.nadir(rng.uniform(0.3, 0.9, (15, 2)), 1.0)
    fp = _grid_footprints(area, poses, sensor)
    v = rng.normal(30.0, 6.0, len(poses))
    K = MODEL.matrix(area.cells)
    W = fp.weights
    cov_vx = W @ K  # Eq. 6
    cov_v = W @ K @ W.T  # Eq. 7
    gain = np.linalg.inv(cov_v + NOISE**2 * np.eye(len(v)))
    mean = 30.0 + cov_vx.T @ gain @ (v - 30.0)  # Eq. 4
    cov = K - cov_vx.T @ gain @ cov_vx  # Eq. 5
    post = DensePosterior(MODEL, mean=30.0).condition(Readings(fp, np.full(len(v), NOISE**2), v))
    est = post.predict(area)
    np.testing.assert_allclose(est.mean.ravel(), mean, rtol=1e-8)
    np.testing.assert_allclose(est.std.ravel(), np.sqrt(np.diag(cov)), rtol=1e-8)
    # the posterior covariance of readings (Eq. 5 mapped through Eq. 7)
    np.testing.assert_allclose(post.covariance(fp), W @ cov @ W.T, rtol=1e-7, atol=1e-9)


def test_incremental_reading_by_reading_equals_batch() -> None:
    """Conditioning one reading at a time (31 Hz streams) equals one batch, Eqs. 4-5."""
    rng = np.random.default_rng(3)
    readings = _ir_readings(rng, 40)
    for prior in (
        make_prior(MODEL, LOWER, UPPER, mean=30.0, method="dense"),
        make_prior(MODEL, LOWER, UPPER, mean=30.0, method="spectral"),
    ):
        batch = prior.condition(readings)
        step = prior
        for i in range(len(readings)):
            step = step.condition(readings[i : i + 1])
        a, b = batch.predict(AREA), step.predict(AREA)
        np.testing.assert_allclose(b.mean, a.mean, atol=1e-9)
        np.testing.assert_allclose(b.std, a.std, atol=1e-9)
        assert step.log_marginal_likelihood() == pytest.approx(
            batch.log_marginal_likelihood(), rel=1e-10
        )


def test_estimated_mean_is_generalised_least_squares() -> None:
    """Oracle: ordinary kriging / GLS from the definition (Cressie 1993, Eq. 3.2.12-16):
    mu_hat = 1'C^-1 v / 1'C^-1 1, mean = mu_hat + k'C^-1 (v - mu_hat),
    var = K0 - k'C^-1 k + (1 - 1'C^-1 k)^2 / 1'C^-1 1; profile log-likelihood at mu_hat."""
    rng = np.random.default_rng(4)
    xy, readings = _point_readings(rng, 50)
    v = readings.values
    assert v is not None
    C = MODEL.matrix(xy) + NOISE**2 * np.eye(len(v))
    Ci = np.linalg.inv(C)
    one = np.ones(len(v))
    mu = one @ Ci @ v / (one @ Ci @ one)
    k = MODEL.matrix(xy, AREA.cells)
    mean = mu + k.T @ Ci @ (v - mu)
    var = 36.0 - np.sum(k * (Ci @ k), axis=0) + (1 - one @ Ci @ k) ** 2 / (one @ Ci @ one)
    r = v - mu
    lml = -0.5 * (r @ Ci @ r + np.linalg.slogdet(C)[1] + len(v) * math.log(2 * math.pi))
    for method in ("dense", "spectral"):
        post = make_prior(
            MODEL, LOWER, UPPER, mean=0.0, mean_std=math.inf, method=method
        ).condition(readings)
        est = post.predict(AREA)
        tol = 1e-8 if method == "dense" else 1e-4  # spectral: see test_spectral_matches_dense
        assert est.level == pytest.approx(mu, rel=tol)
        np.testing.assert_allclose(est.mean.ravel(), mean, rtol=tol)
        np.testing.assert_allclose(est.std.ravel(), np.sqrt(var), rtol=tol)
        assert post.log_marginal_likelihood() == pytest.approx(lml, rel=tol)


@pytest.mark.parametrize("tau", [0.0, 3.0])
def test_mean_prior_is_the_kernel_plus_its_variance(tau: float) -> None:
    """Oracle: a constant mean ~ N(mu_0, tau^2) integrated out is the zero-mean-offset GP
    with kernel K + tau^2 (Rasmussen & Williams 2006, Sec. 2.7), evaluated from the
    definition: mean = mu_0 + k~'C~^-1 (v - mu_0), var = K0 + tau^2 - k~'C~^-1 k~, and
    log p(v) = log N(v; mu_0, C~). tau = 0 is the known mean (the paper's Eq. 4)."""
    rng = np.random.default_rng(14)
    xy, readings = _point_readings(rng, 40)
    assert readings.values is not None
    v, mu0 = readings.values - 30.0 + 27.0, 27.0
    readings = readings.with_values(v)
    C = MODEL.matrix(xy) + tau**2 + NOISE**2 * np.eye(len(v))
    Ci = np.linalg.inv(C)
    k = MODEL.matrix(xy, AREA.cells) + tau**2
    mean = mu0 + k.T @ Ci @ (v - mu0)
    var = 36.0 + tau**2 - np.sum(k * (Ci @ k), axis=0)
    r = v - mu0
    lml = -0.5 * (r @ Ci @ r + np.linalg.slogdet(C)[1] + len(v) * math.log(2 * math.pi))
    one = np.ones(len(v))
    C0i = np.linalg.inv(C - tau**2)
    level_std = 0.0 if tau == 0 else 1 / math.sqrt(one @ C0i @ one + tau**-2)
    for method in ("dense", "spectral"):
        post = make_prior(MODEL, LOWER, UPPER, mean=mu0, mean_std=tau, method=method).condition(
            readings
        )
        est = post.predict(AREA)
        tol = 1e-8 if method == "dense" else 1e-4  # spectral: see test_spectral_matches_dense
        np.testing.assert_allclose(est.mean.ravel(), mean, rtol=tol)
        np.testing.assert_allclose(est.std.ravel(), np.sqrt(var), rtol=tol)
        assert est.level_std == pytest.approx(level_std, rel=tol)
        assert post.log_marginal_likelihood() == pytest.approx(lml, rel=tol)


def test_spectral_matches_dense() -> None:
    """The spectral solver's kernel error is bounded by tolerance x sill (measured on
    random pairs here, independently of the fit's own check points), and its posterior
    maps agree with the exact solver's. Tolerance 2e-4 degC on mean and std: the kernel
    error 1e-6 x 36 degC^2 propagates through the gain (C^-1 with sigma_n^2 = 0.25) to a
    few 1e-5 degC on these 60 readings (measured 1e-5); 2e-4 is 2500 times below
    sigma_n."""
    rng = np.random.default_rng(5)
    basis = SpectralBasis.fit(MODEL, LOWER, UPPER, tol=1e-6)
    assert basis is not None
    pts = rng.uniform(LOWER, UPPER, (300, 2))
    err = np.abs(basis.kernel(pts, pts) - MODEL.matrix(pts, nugget=False))
    assert err.max() <= 1e-6 * MODEL.sill
    readings = _ir_readings(rng, 60)
    dense = DensePosterior(MODEL, 30.0).condition(readings).predict(AREA)
    spec = SpectralPosterior.prior(MODEL, basis, 30.0).condition(readings).predict(AREA)
    np.testing.assert_allclose(spec.mean, dense.mean, atol=2e-4)
    np.testing.assert_allclose(spec.std, dense.std, atol=2e-4)


def test_outside_the_spectral_region_is_refused() -> None:
    basis = SpectralBasis.fit(MODEL, LOWER, UPPER, tol=1e-6)
    assert basis is not None
    far = observe(PointSensor(NOISE), Poses.nadir([[5.0, 1.0]], 1.0))
    with pytest.raises(ValueError, match="outside the spectral solver's region"):
        SpectralPosterior.prior(MODEL, basis).condition(far)


def test_predictions_do_not_depend_on_the_output_grid() -> None:
    """DESIGN section 4: the observation is a functional of the continuous field, so the
    posterior at a point is the same whatever grid it is reported on."""
    rng = np.random.default_rng(6)
    post = DensePosterior(MODEL, 30.0).condition(_ir_readings(rng, 20))
    coarse = Area(size=(2.0, 2.0), resolution=0.2)
    fine = Area(size=(2.0, 2.0), resolution=2.0 / 30)  # cells at (k + 1/2) / 15: 0.3 is k = 4
    a = post.predict(coarse)
    b = post.predict_points(coarse.cells)
    np.testing.assert_allclose(a.mean.ravel(), b.mean, rtol=1e-12)
    c = post.predict(fine)
    # the cell (0.3, 0.3) of the fine grid is the cell (0.3, 0.3) of the coarse grid
    i_f = np.flatnonzero(np.all(np.isclose(fine.cells, [0.3, 0.3], atol=1e-12), axis=1))[0]
    i_c = np.flatnonzero(np.all(np.isclose(coarse.cells, [0.3, 0.3], atol=1e-12), axis=1))[0]
    assert c.mean.ravel()[i_f] == pytest.approx(a.mean.ravel()[i_c], rel=1e-12)


def test_noise_free_posterior_interpolates_its_data() -> None:
    """With sigma_n -> 0 a point-sensor posterior passes through its readings with zero
    variance there (Rasmussen & Williams 2006, Sec. 2.2)."""
    rng = np.random.default_rng(7)
    xy = rng.uniform(0.0, 2.0, (12, 2))
    v = rng.normal(30.0, 6.0, 12)
    readings = observe(PointSensor(1e-4), Poses.nadir(xy, 1.0), v)
    est = DensePosterior(MODEL, 30.0).condition(readings).predict_points(xy)
    np.testing.assert_allclose(est.mean, v, atol=1e-5)
    assert np.all(est.std < 1e-3)


def test_posterior_z_scores_are_standard_normal() -> None:
    """Statistical check (tinygp-style): over many fields drawn from the prior, the
    standardised errors (truth - mean) / std at fixed cells are N(0, 1). With 400 runs x 5
    cells (correlated cells at >= 0.8 m apart are nearly independent), the mean of z has
    standard error ~ 1/sqrt(2000) = 0.022 and the variance ~ sqrt(2/2000) = 0.032: a
    4-sigma bound is 0.09 and 0.13."""
    rng = np.random.default_rng(8)
    sampler = GridSampler.build(MODEL, AREA)
    readings = _ir_readings(np.random.default_rng(9), 25, values=False)
    post0 = make_prior(MODEL, LOWER, UPPER, mean=30.0, mean_std=math.inf, method="spectral")
    cells = np.array([22, 55, 88, 137, 171])
    z = []
    for field in sampler.sample(rng, 400, mean=30.0):
        est = post0.condition(simulate(field, AREA, readings, rng)).predict(AREA)
        z.append(((field - est.mean) / est.std).ravel()[cells])
    zz = np.concatenate(z)
    assert abs(zz.mean()) < 0.09
    assert abs(zz.var() - 1.0) < 0.13


def test_planning_needs_no_values_and_predicting_does() -> None:
    """DESIGN section 5: Eq. 5 does not depend on the values; the mean (Eq. 4) does."""
    rng = np.random.default_rng(10)
    readings = _ir_readings(rng, 10, values=False)
    post = DensePosterior(MODEL, 30.0).condition(readings)
    valued = DensePosterior(MODEL, 30.0).condition(readings.with_values(np.full(10, 31.0)))
    np.testing.assert_allclose(post.prior_std(AREA), valued.predict(AREA).std, rtol=1e-12)
    with pytest.raises(ValueError, match="no values"):
        post.predict(AREA)


def test_large_batches_in_information_form_equal_small_ones() -> None:
    """A batch larger than a quarter of the basis goes through the M x M information form
    (matrix determinant lemma for log|S|); it must equal the Woodbury path reading by
    reading, log-likelihood included (to 1e-9 relative)."""
    rng = np.random.default_rng(11)
    readings = _ir_readings(rng, 400)
    prior = make_prior(MODEL, LOWER, UPPER, mean=30.0, mean_std=math.inf, method="spectral")
    assert len(readings) > prior.basis.size // 4  # type: ignore[attr-defined]
    big = prior.condition(readings)
    small = prior
    for s in range(0, len(readings), 20):
        small = small.condition(readings[s : s + 20])
    a, b = big.predict(AREA), small.predict(AREA)
    np.testing.assert_allclose(a.mean, b.mean, atol=1e-8)
    np.testing.assert_allclose(a.std, b.std, atol=1e-8)
    assert big.log_marginal_likelihood() == pytest.approx(small.log_marginal_likelihood(), rel=1e-9)


def test_woodbury_steps_equal_the_information_form_definition() -> None:
    """Small batches update the weights' covariance by one product into a copy of it
    (``Sigma - C'C``, ``C = L^-1 H Sigma``). Oracle: the definition ``(I + H' R^-1 H)^-1``
    for the covariance and ``Sigma H' R^-1 u`` for the means, by ``numpy.linalg.inv`` (to
    1e-10); the gain ``K = Sigma H' S^-1`` of each batch from its own ``S``; and the
    covariance symmetric to rounding (1e-13)."""
    from fieldsense.gp.numerics import effective_noise

    rng = np.random.default_rng(12)
    readings = _ir_readings(rng, 60)
    prior = make_prior(MODEL, LOWER, UPPER, mean=30.0, mean_std=0.0, method="spectral")
    assert isinstance(prior, SpectralPosterior)
    post = prior
    for s in range(0, 60, 7):  # batches of 7: Woodbury (< M / 4 readings)
        before = post
        post, gain = post.condition_with_gain(readings[s : s + 7])
        h = prior.basis.features(readings[s : s + 7].footprint)
        r = effective_noise(readings.noise_var[s : s + 7], MODEL.nugget, prior.noise_floor())
        S = h @ before.sigma @ h.T + np.diag(r)
        np.testing.assert_allclose(gain.K, before.sigma @ h.T @ np.linalg.inv(S), atol=1e-10)
    h = prior.basis.features(readings.footprint)
    r = effective_noise(readings.noise_var, MODEL.nugget, prior.noise_floor())
    want = np.linalg.inv(np.eye(prior.basis.size) + h.T @ (h / r[:, None]))
    np.testing.assert_allclose(post.sigma, want, rtol=0, atol=1e-10)
    assert np.max(np.abs(post.sigma - post.sigma.T)) <= 1e-13
    assert readings.values is not None
    u = readings.values - 30.0
    np.testing.assert_allclose(post.mu, want @ h.T @ (u / r), rtol=0, atol=1e-9 * np.max(np.abs(u)))
    np.testing.assert_allclose(post.m1, want @ h.T @ (1.0 / r), rtol=0, atol=1e-9)


def test_sampling_matrix_is_bilinear_interpolation() -> None:
    """Oracle: scipy's RegularGridInterpolator (linear), clamped at the outer centres, then
    the quadrature weights (Eq. 3 on a gridded field)."""
    from scipy.interpolate import RegularGridInterpolator

    from fieldsense.sensing.readings import field_values

    rng = np.random.default_rng(12)
    field = rng.normal(30.0, 6.0, AREA.shape)
    fp = _ir_readings(rng, 30).footprint
    fp = Footprint(
        np.concatenate([fp.points, [[[-0.3, 2.4]] * fp.points.shape[1]]]),
        np.concatenate([fp.weights, fp.weights[:1]]),
    )  # one beyond the corner
    interp = RegularGridInterpolator((AREA.y, AREA.x), field, method="linear")
    lo, hi = [AREA.x[0], AREA.y[0]], [AREA.x[-1], AREA.y[-1]]
    pts = np.clip(fp.points.reshape(-1, 2), lo, hi)
    expected = np.sum(interp(pts[:, ::-1]).reshape(fp.weights.shape) * fp.weights, axis=1)
    np.testing.assert_allclose(field_values(field, AREA, fp), expected, rtol=1e-12)


def test_basis_factors_equal_the_sines_they_stand_for() -> None:
    """The recurrence for sin(j theta) equals numpy's sine (Solin & Särkkä's eigenfunctions
    written out) to 1e-12 at every mode of the default basis."""
    basis = SpectralBasis.fit(MODEL, LOWER, UPPER, tol=1e-6)
    assert basis is not None
    x = np.linspace(LOWER[0], UPPER[0], 57)
    lw = basis.half_width[0]
    j = np.arange(1, basis.modes[0] + 1)
    direct = np.sin(np.pi * j * (x[:, None] - basis.centre[0] + lw) / (2 * lw)) / np.sqrt(lw)
    np.testing.assert_allclose(basis.axis(x, 0), direct, rtol=0, atol=1e-12)
    # more points than one block of the recurrence, in a 2-D array (readings x nodes)
    xs = np.random.default_rng(5).uniform(LOWER[0], UPPER[0], (300, 70))
    direct = np.sin(np.pi * j * (xs[..., None] - basis.centre[0] + lw) / (2 * lw)) / np.sqrt(lw)
    np.testing.assert_allclose(basis.axis(xs, 0), direct, rtol=0, atol=1e-12)


def test_spectral_inverse_and_std_map_equal_their_definitions() -> None:
    """The blocked triangular inverse and the symmetric inverse from it equal
    ``numpy.linalg.inv`` (to 1e-10 relative at condition number ~1e3), and the separable std
    map equals ``diag(Phi D Sigma D Phi')`` from the point features (to 1e-12)."""
    from fieldsense.gp.spectral import _inverse, _triangular_inverse

    basis = SpectralBasis.fit(MODEL, LOWER, UPPER, tol=1e-6)
    assert basis is not None
    m = basis.size
    rng = np.random.default_rng(6)
    a = rng.standard_normal((m, m + 50))
    sigma = a @ a.T / (m + 50) + 0.05 * np.eye(m)
    low = np.linalg.cholesky(sigma)
    want = np.linalg.inv(sigma)
    scale = np.max(np.abs(want))
    tri = _triangular_inverse(np.asfortranarray(low), "test matrix")
    np.testing.assert_allclose(tri, np.linalg.inv(low), rtol=0, atol=1e-10 * np.max(np.abs(tri)))
    assert np.all(np.triu(tri, 1) == 0.0)
    np.testing.assert_allclose(
        _inverse(np.asfortranarray(low), "test matrix"), want, atol=1e-10 * scale
    )
    cov = sigma / np.max(np.diag(sigma))
    phi = basis.point_features(AREA.cells)
    direct = np.einsum("nm,nm->n", phi @ cov, phi).reshape(AREA.shape)
    got = basis.grid_variance(cov, AREA.x, AREA.y)
    np.testing.assert_allclose(got, direct, rtol=0, atol=1e-12 * np.max(direct))


@pytest.mark.parametrize("method", ["dense", "spectral"])
def test_mean_map_and_mean_variance_equal_the_full_prediction(method: str) -> None:
    """`predict_mean` and `mean_variance` (the spectral one through the basis' Gram matrix)
    equal the mean map and the average of std^2 of `predict`, over all cells and a mask."""
    rng = np.random.default_rng(13)
    post = make_prior(MODEL, LOWER, UPPER, mean=30.0, mean_std=math.inf, method=method).condition(
        _ir_readings(rng, 30)
    )
    est = post.predict(AREA)
    np.testing.assert_allclose(post.predict_mean(AREA), est.mean, rtol=1e-12)
    mask = rng.random(AREA.shape) < 0.5
    for cells in (None, mask):
        expected = float(np.mean(est.std[cells if cells is not None else slice(None)] ** 2))
        assert post.mean_variance(AREA, cells) == pytest.approx(expected, rel=1e-9)
