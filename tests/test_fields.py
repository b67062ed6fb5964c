"""Random fields on the grid (fieldsense.gp.fields): exact in distribution, with stated oracles."""

from __future__ import annotations

import math

import gstools as gs
import numpy as np
import pytest
from scipy import fft as sfft

from fieldsense.geometry.area import Area
from fieldsense.gp.covariance import MODELS, CovarianceModel, Exponential, Gaussian, Spherical
from fieldsense.gp.fields import DENSE_LIMIT, NEGATIVE_MASS_TOL, GridSampler, Method, sample_fields

SILL = 36.0  # degC^2: DESIGN section 9, [field] sill
RANGE = 0.646  # m: the paper's fitted Gaussian range (DESIGN section 3)
NUGGET = 9.0  # degC^2: chosen, 1/4 of the sill: without it the diagonal would be 11 sigma off
MEAN = 30.0  # degC: DESIGN section 9, [field] mean
EXACT = 1e-6 * SILL  # degC^2: the "exact in distribution" promise (fields.py docstring)
Z = 5.0  # sigmas: per-entry bound; over the <= 5050 distinct entries of a 100-cell grid the
# Bonferroni false-alarm probability is <= 5050 * P(|N(0,1)| > 5) = 5050 * 5.7e-7 = 0.3 %

MODEL_CASES = [cls(sill=SILL, range=RANGE) for cls in MODELS.values()] + [
    Gaussian(sill=SILL, range=RANGE, nugget=NUGGET)
]
AREA_CASES = [
    Area(size=(1.0, 1.0), resolution=0.1),  # 10 x 10, about 1.5 ranges across: needs padding
    Area(size=(1.2, 0.8), resolution=0.1),  # ny = 8, nx = 12: catches a swapped (y, x) order
]


def _ids(model: CovarianceModel) -> str:
    return f"{model.name}{'+nugget' if model.nugget else ''}"


def _implied_covariance(sampler: GridSampler) -> np.ndarray:
    """Grid covariance ``(ny nx, ny nx)`` of the sampler's fields, rebuilt from its spectrum.

    Circulant: the inverse FFT of the clipped eigenvalues is the periodic covariance of lag
    ``(ky, kx)``; cells ``i``, ``j`` of the grid see lag ``(iy - jy, ix - jx) mod (my, mx)``.
    Dense: ``V diag(lam) V^T``. Both plus the nugget on the diagonal.
    """
    model, (ny, nx) = sampler.model, sampler.area.shape
    if sampler.eigenvectors is None:
        c = sfft.ifft2(sampler.eigenvalues).real
        iy, ix = (g.ravel() for g in np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij"))
        my, mx = c.shape
        k = c[(iy[:, None] - iy[None, :]) % my, (ix[:, None] - ix[None, :]) % mx]
    else:
        v = sampler.eigenvectors
        k = (v * sampler.eigenvalues) @ v.T
    return np.asarray(k + model.nugget * np.eye(ny * nx))


@pytest.mark.parametrize("area", AREA_CASES, ids=["square", "non-square"])
@pytest.mark.parametrize("model", MODEL_CASES, ids=_ids)
@pytest.mark.parametrize("method", ["auto", "dense"])
def test_implied_covariance_is_the_model(
    model: CovarianceModel, area: Area, method: Method
) -> None:
    # oracle: the dense model matrix K(|x_i - x_j|) at the cell centres (covariance.py)
    sampler = GridSampler.build(model, area, method=method)
    assert sampler.method == ("circulant" if method == "auto" else "dense")
    error = np.abs(_implied_covariance(sampler) - model.matrix(area.cells)).max()
    assert error <= EXACT
    # the stated bound is a bound; 1e-12 sill = 3.6e-11 of slack for FFT and eigh rounding
    # (measured <= 6.2e-13 on these grids), which the clipping bound does not count
    assert error <= sampler.max_covariance_error + 1e-12 * SILL
    if sampler.method == "circulant":
        assert sampler.max_covariance_error <= NEGATIVE_MASS_TOL * SILL  # module docstring


@pytest.mark.parametrize("cls", [MODELS["gaussian"], MODELS["matern52"]])
def test_embedding_on_the_default_grid(cls: type[CovarianceModel]) -> None:
    # the paper's 80 x 80 grid (DESIGN section 9 [area]); matern52 needs 1.5x padding there.
    # Oracle: K at every grid lag (ky, kx), 0 <= ky < ny, |kx| < nx, which is every entry of
    # the stationary grid covariance without building its 6400^2 matrix.
    model, area = cls(sill=SILL, range=RANGE), Area()
    sampler = GridSampler.build(model, area)
    assert sampler.method == "circulant"
    (ny, nx), c = area.shape, sfft.ifft2(sampler.eigenvalues).real
    ky, kx = np.arange(ny)[:, None], np.arange(-(nx - 1), nx)[None, :]
    implied = c[ky, kx % c.shape[1]]
    assert np.abs(implied - model(area.resolution * np.hypot(ky, kx))).max() <= EXACT


@pytest.mark.parametrize("area", AREA_CASES, ids=["square", "non-square"])
@pytest.mark.parametrize("model", MODEL_CASES, ids=_ids)
@pytest.mark.parametrize("method", ["auto", "dense"])
def test_sample_moments_match_the_model(model: CovarianceModel, area: Area, method: Method) -> None:
    n = 6000  # draws: standard error of a covariance entry <= sqrt(2) K_00 / sqrt(n) = 1.8 % sill
    sampler = GridSampler.build(model, area, method=method)
    x = sampler.sample(np.random.default_rng(20240601), n=n, mean=MEAN).reshape(n, -1) - MEAN
    k = model.matrix(area.cells)
    # known mean: S = X^T X / n is unbiased, Var(S_ij) = (K_ii K_jj + K_ij^2) / n (Isserlis)
    s = x.T @ x / n
    se = np.sqrt((np.outer(np.diag(k), np.diag(k)) + k * k) / n)
    assert np.all(np.abs(s - k) <= Z * se)
    # cell means: standard error sqrt(K_ii / n)
    assert np.all(np.abs(x.mean(axis=0)) <= Z * np.sqrt(np.diag(k) / n))
    # consecutive draws (the real and imaginary parts of one FFT) are independent: their
    # cross-covariance over n / 2 pairs is 0 with standard error sqrt(K_ii K_jj / (n / 2))
    cross = x[0::2].T @ x[1::2] / (n // 2)
    assert np.all(np.abs(cross) <= Z * np.sqrt(np.outer(np.diag(k), np.diag(k)) / (n // 2)))


GSTOOLS_TWINS = [  # our model -> GSTools' model of the same kernel (covariance.py docstring)
    (Gaussian(sill=SILL, range=RANGE), gs.Gaussian(dim=2, var=SILL, len_scale=RANGE, rescale=1.0)),
    (Exponential(sill=SILL, range=RANGE), gs.Exponential(dim=2, var=SILL, len_scale=RANGE)),
    (Spherical(sill=SILL, range=RANGE), gs.Spherical(dim=2, var=SILL, len_scale=RANGE)),
]


@pytest.mark.parametrize(("model", "twin"), GSTOOLS_TWINS, ids=lambda m: getattr(m, "name", ""))
def test_variogram_agrees_with_gstools(model: CovarianceModel, twin: gs.CovModel) -> None:
    area = Area(size=(3.0, 3.0), resolution=0.1)  # 30 x 30 cells: 405 k pairs per field
    h = area.resolution
    # bin edges at half-integer multiples of h: no grid distance h sqrt(p^2 + q^2) lies on one
    edges = (np.arange(16) + 0.5) * h  # up to 1.55 m = 2.4 ranges, half the area's width
    batches, per_batch = 20, 10  # 200 fields: independent batches give the standard error
    sampler = GridSampler.build(model, area)
    rng = np.random.default_rng(7)
    estimates = []
    for _ in range(batches):
        fields = sampler.sample(rng, n=per_batch, mean=MEAN).transpose(0, 2, 1)  # GSTools: (x, y)
        _, gamma, counts = gs.vario_estimate(
            (area.x, area.y), fields, edges, mesh_type="structured", return_counts=True
        )
        estimates.append(gamma)
    est = np.mean(estimates, axis=0)
    se = np.std(estimates, axis=0, ddof=1) / math.sqrt(batches)

    # exact expectation of Matheron's estimator in each bin: the pair-weighted mean of
    # gamma(d) over the grid lags (ky, kx) falling in it, (ny - |ky|)(nx - |kx|) / 2 pairs each
    (ny, nx) = area.shape
    ky, kx = np.meshgrid(np.arange(1 - ny, ny), np.arange(1 - nx, nx), indexing="ij")
    d = (h * np.hypot(ky, kx)).ravel()
    pairs = ((ny - np.abs(ky)) * (nx - np.abs(kx))).ravel() / 2.0
    bins = np.digitize(d, edges) - 1
    inside = (bins >= 0) & (bins < edges.size - 1)
    n_pairs = np.bincount(bins[inside], pairs[inside], edges.size - 1)
    assert np.array_equal(n_pairs * per_batch, counts)  # the oracle's pair set is GSTools'

    def expected(variogram: np.ndarray) -> np.ndarray:
        return np.bincount(bins[inside], (pairs * variogram)[inside], edges.size - 1) / n_pairs

    ours, theirs = expected(model.variogram(d)), expected(twin.variogram(d))
    np.testing.assert_allclose(ours, theirs, rtol=1e-12, atol=1e-12 * SILL)  # same convention
    # 5 standard errors; with the SE estimated from 20 batches this is Student's t (19 dof):
    # P(|t| > 5) = 8e-5 per bin, 1e-3 over the 15 bins
    assert np.all(np.abs(est - ours) <= Z * se)


def test_same_seed_same_fields_and_shapes() -> None:
    model, area = Gaussian(sill=SILL, range=RANGE, nugget=NUGGET), AREA_CASES[1]
    sampler = GridSampler.build(model, area)
    a = sampler.sample(np.random.default_rng(3), n=3, mean=MEAN)  # odd n: one imaginary part unused
    b = sampler.sample(np.random.default_rng(3), n=3, mean=MEAN)
    c = sampler.sample(np.random.default_rng(4), n=3, mean=MEAN)
    assert a.shape == (3, *area.shape) == (3, 8, 12)  # AREA_CASES[1] is ny = 8, nx = 12
    np.testing.assert_array_equal(a, b)
    assert not np.any(a == c)
    np.testing.assert_array_equal(sample_fields(model, area, np.random.default_rng(3), 3, MEAN), a)
    shifted = sampler.sample(np.random.default_rng(3), n=3, mean=0.0)
    np.testing.assert_allclose(a - MEAN, shifted, rtol=0, atol=1e-12)  # mean only shifts
    assert sampler.sample(np.random.default_rng(3), n=0).shape == (0, 8, 12)
    assert sampler.sample(np.random.default_rng(3)).shape == (1, 8, 12)  # n defaults to 1
    with pytest.raises(ValueError, match="n must be"):
        sampler.sample(np.random.default_rng(3), n=-1)


def test_fallback_to_dense_when_the_embedding_fails() -> None:
    # a range of 5 m on a 0.9 m wide grid: 8x padding gives a period of 14.4 m, where the
    # Gaussian still has rho(7.2 / 5) = 0.13, so the periodic covariance cannot be valid
    model, area = Gaussian(sill=SILL, range=5.0), AREA_CASES[0]
    sampler = GridSampler.build(model, area)
    assert sampler.method == "dense"
    assert sampler.embedding_shape == area.shape
    assert np.abs(_implied_covariance(sampler) - model.matrix(area.cells)).max() <= EXACT
    with pytest.raises(ValueError, match="circulant embedding"):
        GridSampler.build(model, area, method="circulant")


def test_dense_refuses_large_grids() -> None:
    big = Area(size=(5.05, 5.05), resolution=0.05)  # 101 x 101 = 10 201 cells > DENSE_LIMIT
    assert big.shape[0] * big.shape[1] > DENSE_LIMIT
    with pytest.raises(ValueError, match="ny \\* nx <= 10000"):
        GridSampler.build(Gaussian(sill=SILL, range=RANGE), big, method="dense")
    # range 40 m on a 5 m grid: 8x padding (8 * 2 * 100 = 1600 cells of 0.05 m, period 80 m)
    # still has rho(40 m / 40 m) = exp(-1) = 0.37 at half the period, so the embedding fails
    with pytest.raises(ValueError, match="circulant embedding failed"):
        GridSampler.build(Gaussian(sill=SILL, range=40.0), big)
    with pytest.raises(ValueError, match="max_padding must be"):
        GridSampler.build(Gaussian(sill=SILL, range=RANGE), big, max_padding=0.5)
    with pytest.raises(ValueError, match="method must be"):
        GridSampler.build(Gaussian(sill=SILL, range=RANGE), big, method="fft")  # type: ignore[arg-type]
