"""Empirical variograms and model fits (fieldsense.calibration.variogram, ``fieldsense variogram``).

Oracles: GSTools 1.7's ``vario_estimate`` (its own Cython pair loop) for the estimator;
a brute-force pair enumeration with ``scipy.spatial.distance.pdist`` for the default,
lattice-aligned bins; GSTools' ``CovModel.fit_variogram`` (``scipy.optimize.curve_fit``) for
the weighted least-squares fits; exact model variograms, which every fit must recover; and
fields drawn from a known model with ``fieldsense.gp.fields.GridSampler`` (exact in
distribution), whose range the fit must recover up to DESIGN section 3's finite-domain bias.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gstools as gs
import numpy as np
import pytest
import xarray as xr
from scipy.spatial import distance

from fieldsense.calibration.variogram import (
    EDGE_TOL,
    Variogram,
    best_fit,
    default_max_lag,
    empirical_variogram,
    fit_model,
    fit_models,
)
from fieldsense.cli.common import MODULES
from fieldsense.cli.main import main
from fieldsense.config import load
from fieldsense.geometry.area import Area
from fieldsense.gp.covariance import MODELS, Gaussian, make_model
from fieldsense.gp.fields import GridSampler
from fieldsense.io.rasters import write_fields

SILL, RANGE, MEAN = 36.0, 0.646, 30.0  # DESIGN section 9 defaults: the paper's Gaussian model
PAPER = Gaussian(sill=SILL, range=RANGE)
SMALL = Area(size=(2.0, 1.5), resolution=0.05)  # 30 x 40 cells: GSTools' pair loop stays fast
EXACT = 1e-10  # the brief's tolerance for estimator equality (FFT rounding is ~1e-13)
FIT_RTOL = 1e-6  # both optimisers run to 1e-12..1e-14 tolerances; measured agreement ~3e-8


def _fields(area: Area, n: int, seed: int, holes: bool = True) -> np.ndarray:
    """``n`` fields of the paper's model on ``area``, with NaN holes in the first two."""
    f = GridSampler.build(PAPER, area).sample(np.random.default_rng(seed), n=n, mean=MEAN)
    if holes:
        f[0, 3:7, 5:9] = np.nan  # a block of no data
        f[1, :, 0] = np.nan  # a missing column
    return f


def _lattice_distances(shape: tuple[int, int], dx: float, dy: float) -> np.ndarray:
    ky, kx = np.meshgrid(np.arange(shape[0]), np.arange(shape[1]), indexing="ij")
    return np.unique(np.hypot(ky * dy, kx * dx))


# --- the estimator --------------------------------------------------------------------------


@pytest.mark.parametrize("spacing", [(0.05, 0.05), (0.05, 0.07)], ids=["square", "dx!=dy"])
def test_estimator_equals_gstools_vario_estimate(spacing: tuple[float, float]) -> None:
    fields = _fields(SMALL, 3, seed=11)
    dx, dy = spacing
    ny, nx = SMALL.shape
    # bins off the lattice: no pair distance within 1e-6 m of an edge, so GSTools' own
    # float distances and ours cannot straddle an edge
    edges = np.linspace(0.0, 0.9, 13) + 0.013
    gap = np.min(np.abs(_lattice_distances((ny, nx), dx, dy)[:, None] - edges[None, :]))
    assert gap > 1e-6
    ours = empirical_variogram(fields, spacing, edges)
    # GSTools wants (x, y) axes and fields indexed (x, y); NaN cells are skipped per field
    x, y = dx * (0.5 + np.arange(nx)), dy * (0.5 + np.arange(ny))
    _, gamma, counts = gs.vario_estimate(
        (x, y), [f.T for f in fields], edges, mesh_type="structured", return_counts=True
    )
    np.testing.assert_array_equal(ours.counts, counts)
    np.testing.assert_allclose(ours.gamma, gamma, rtol=EXACT)
    np.testing.assert_array_equal(ours.edges, edges)


def test_bins_on_lattice_distances_equal_brute_force_pairs_with_the_edge_rule() -> None:
    # 7 bins on [0, 0.35] m have edges k 0.05 m, on lattice distances (axis lags of k
    # cells): the rule "[lo, hi), within EDGE_TOL spacings below an edge counts as on it"
    # is applied to every pair from scipy's pdist
    area = Area(size=(1.0, 0.75), resolution=0.05)  # 15 x 20 cells
    fields = _fields(area, 3, seed=5)
    ours = empirical_variogram(fields, area, 7, max_lag=0.35)
    lattice = _lattice_distances(area.shape, 0.05, 0.05)
    assert np.sum(np.isclose(lattice[:, None], ours.edges[None, 1:], atol=1e-12)) == 7
    k = ours.edges.size - 1
    sums, counts, lag_sums = np.zeros(k), np.zeros(k), np.zeros(k)
    for f in fields:
        ok = np.isfinite(f).ravel()
        pts, z = area.cells[ok], f.ravel()[ok]
        d = distance.pdist(pts)
        sq = distance.pdist(z[:, None], "sqeuclidean")
        idx = np.searchsorted(ours.edges, d + EDGE_TOL * area.resolution, side="right") - 1
        sel = (idx >= 0) & (idx < k)
        sums += np.bincount(idx[sel], weights=sq[sel], minlength=k)
        counts += np.bincount(idx[sel], minlength=k)
        lag_sums += np.bincount(idx[sel], weights=d[sel], minlength=k)
    np.testing.assert_array_equal(ours.counts, counts)
    assert counts[0] == 0  # [0, 0.05): the one-cell lag 0.05 m sits on the edge, goes up
    with np.errstate(invalid="ignore"):  # the empty bin is NaN on both sides
        np.testing.assert_allclose(ours.gamma, sums / (2 * counts), rtol=EXACT)
        np.testing.assert_allclose(ours.lags, lag_sums / counts, rtol=EXACT)  # pair mean
    valid = fields[np.isfinite(fields)]
    assert ours.mean == pytest.approx(valid.mean(), rel=1e-14)
    assert ours.variance == pytest.approx(valid.var(), rel=1e-12)
    assert ours.n_fields == 3


def test_empty_bins_and_shift_invariance() -> None:
    fields = _fields(SMALL, 2, seed=2, holes=False)
    edges = np.array([0.0, 0.01, 0.2, 0.4])  # nothing below one spacing (0.05 m)
    v = empirical_variogram(fields, SMALL, edges)
    assert v.counts[0] == 0
    assert np.isnan(v.gamma[0])
    assert np.isnan(v.lags[0])
    # a constant offset changes the mean, not the variogram
    w = empirical_variogram(fields + 1000.0, SMALL, edges)
    np.testing.assert_allclose(w.gamma[1:], v.gamma[1:], rtol=1e-9)
    assert w.mean == pytest.approx(v.mean + 1000.0)


def test_estimator_refuses_bad_arguments() -> None:
    with pytest.raises(ValueError, match="one shape"):
        empirical_variogram([np.zeros((3, 4)), np.zeros((4, 3))], 0.1)
    with pytest.raises(ValueError, match="no valid"):
        empirical_variogram(np.full((3, 4, 4), np.nan), 0.1)
    with pytest.raises(ValueError, match="spacing"):
        empirical_variogram(np.zeros((4, 4)), 0.0)
    with pytest.raises(ValueError, match="increasing"):
        empirical_variogram(np.zeros((4, 4)), 0.1, [0.0, 0.2, 0.1])
    with pytest.raises(ValueError, match="positive integer"):
        empirical_variogram(np.zeros((4, 4)), 0.1, 0)
    assert default_max_lag((40, 30), (0.05, 0.07)) == pytest.approx(0.75)  # min(1.5, 2.8) / 2


def test_default_bins() -> None:
    # 4 x 4 m at 0.05 m: half the smaller side is 2 m, DEFAULT_BINS = 20 bins of 0.1 m
    v = empirical_variogram(np.zeros((80, 80)), Area())
    np.testing.assert_allclose(v.edges, np.linspace(0.0, 2.0, 21), rtol=1e-15)
    # 1 x 0.75 m: 0.375 m holds 7 bins of at least one 0.05 m spacing, not 20 of 0.019 m
    small = Area(size=(1.0, 0.75), resolution=0.05)
    w = empirical_variogram(np.zeros(small.shape), small)
    np.testing.assert_allclose(w.edges, np.linspace(0.0, 0.375, 8), rtol=1e-15)
    assert np.all(w.counts > 0)


# --- the fits -------------------------------------------------------------------------------

# GSTools 1.7 twins of our models: Gaussian needs rescale=1 (DESIGN section 3); Matérn's
# len_scale is ours / sqrt(2) (GSTools' Matern uses sqrt(nu) h / len_scale where
# scikit-learn, and we, use sqrt(2 nu) d / a), with nu held fixed in the fit
GSTOOLS: dict[str, tuple[Callable[[], Any], float, dict[str, bool]]] = {
    "gaussian": (lambda: gs.Gaussian(dim=2, rescale=1.0), 1.0, {}),
    "exponential": (lambda: gs.Exponential(dim=2), 1.0, {}),
    "matern32": (lambda: gs.Matern(dim=2, nu=1.5), math.sqrt(2.0), {"nu": False}),
    "matern52": (lambda: gs.Matern(dim=2, nu=2.5), math.sqrt(2.0), {"nu": False}),
    "spherical": (lambda: gs.Spherical(dim=2), 1.0, {}),
}


def test_gstools_twins_have_our_correlation() -> None:
    d = np.linspace(0.0, 3.0, 61)
    for name, (twin, scale, _) in GSTOOLS.items():
        model = make_model(name, SILL, RANGE, 0.0)
        cov = twin()
        cov.var, cov.len_scale = SILL, RANGE / scale
        np.testing.assert_allclose(model(d), cov.covariance(d), rtol=1e-12, atol=1e-12 * SILL)


@pytest.mark.parametrize("name", list(MODELS))
def test_fit_agrees_with_gstools_fit_variogram(name: str) -> None:
    # seed 3 gives a Gaussian fit with a non-zero nugget (0.7 degC^2): all three parameters
    # are free at the optimum for that model
    v = empirical_variogram(_fields(Area(), 10, seed=3, holes=False), Area())
    ours = fit_model(v, name)
    twin, scale, fixed = GSTOOLS[name]
    model = twin()
    keep = v.nonempty()
    # GSTools passes sigma = 1 / weights to curve_fit, i.e. least-squares weights
    # weights^2: sqrt(N_h) gives our N_h weights; linear loss (its default is soft_l1)
    para, _ = model.fit_variogram(
        v.lags[keep],
        v.gamma[keep],
        weights=np.sqrt(v.counts[keep]),
        loss="linear",
        curve_fit_kwargs={"ftol": 1e-14, "xtol": 1e-14, "gtol": 1e-14},
        **fixed,
    )
    assert ours.sill == pytest.approx(para["var"], rel=FIT_RTOL)
    assert ours.range == pytest.approx(para["len_scale"] * scale, rel=FIT_RTOL)
    assert ours.nugget == pytest.approx(para["nugget"], abs=FIT_RTOL * SILL)


@pytest.mark.parametrize("name", list(MODELS))
def test_fit_recovers_an_exact_model_variogram_and_picks_it(name: str) -> None:
    truth = make_model(name, SILL, RANGE, 1.5)  # with a nugget of 1.5 degC^2
    edges = np.linspace(0.0, 2.0, 21)
    lags = 0.5 * (edges[:-1] + edges[1:])
    counts = np.arange(1000, 3000, 100, dtype=np.int64)  # any positive weights
    exact = Variogram(edges, lags, truth.variogram(lags), counts, MEAN, SILL, 1)
    fits = fit_models(exact)
    got = next(f for f in fits if f.model == name)
    assert (got.sill, got.range, got.nugget) == pytest.approx((SILL, RANGE, 1.5), rel=1e-6)
    assert got.residual < 1e-6 * SILL
    assert best_fit(fits).model == name


# Measured in development over 60 seeds of 20 fields on the default 4 x 4 m grid: fitted
# Gaussian range / true range had mean 0.993 and standard deviation 0.041, and the Gaussian
# model won in 58 of 60 seeds (Matérn 5/2 the other two).
RANGE_SD_20 = 0.041
BIAS = 0.05  # DESIGN section 3: ranges fitted on a ~6a domain come out up to ~5 % short


def test_fields_of_the_paper_model_give_back_its_range_and_the_gaussian() -> None:
    area = Area()
    fields = _fields(area, 20, seed=2024, holes=False)
    fits = fit_models(empirical_variogram(fields, area))
    best = best_fit(fits)
    assert best.model == "gaussian"
    ratio = best.range / RANGE
    assert 1 - BIAS - 3 * RANGE_SD_20 <= ratio <= 1 + 3 * RANGE_SD_20
    assert best.sill == pytest.approx(SILL, rel=BIAS + 3 * 0.062)  # sill sd 2.2 / 36 measured


def test_range_over_batches_is_within_the_bias_window() -> None:
    # ten independent batches of ten fields: the mean ratio must sit inside
    # [1 - BIAS, 1] widened by 3 standard errors estimated from the batches themselves.
    # A range read as GSTools' default-rescale len_scale (13 % long) would fall outside.
    area = Area()
    sampler = GridSampler.build(PAPER, area)
    ratios, winners = [], []
    for seed in range(100, 110):
        fields = sampler.sample(np.random.default_rng(seed), n=10, mean=MEAN)
        fits = fit_models(empirical_variogram(fields, area))
        ratios.append(next(f for f in fits if f.model == "gaussian").range / RANGE)
        winners.append(best_fit(fits).model)
    r = np.array(ratios)
    se = r.std(ddof=1) / math.sqrt(r.size)
    assert 1 - BIAS - 3 * se <= r.mean() <= 1 + 3 * se
    assert se < 0.03  # measured sd per batch 0.056: se ~0.018; the window stays informative
    assert winners.count("gaussian") >= 7  # measured win rate 37/40 with ten fields


def test_fit_refuses_too_few_bins_and_constant_fields() -> None:
    flat = empirical_variogram(np.full((2, 20, 20), 5.0), 0.1)
    with pytest.raises(ValueError, match="constant"):
        fit_model(flat, "gaussian")
    few = empirical_variogram(_fields(SMALL, 1, seed=1, holes=False), SMALL, 3)
    with pytest.raises(ValueError, match="at least 4"):
        fit_model(few, "gaussian")
    with pytest.raises(ValueError, match="unknown"):
        fit_model(few, "cubic")


# --- the command line -----------------------------------------------------------------------


def _write_fields(
    tmp_path: Path, fields: np.ndarray, area: Area, name: str = "truth"
) -> list[Path]:
    paths = []
    for i, f in enumerate(fields):
        p = tmp_path / f"field{i}.nc"
        write_fields(p, area, {name: f})
        paths.append(p)
    return paths


def test_command_is_registered() -> None:
    assert "fieldsense.cli.variogram" in MODULES


def test_command_writes_the_best_fit_as_the_field_table(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    area = Area()
    fields = _fields(area, 10, seed=3)
    paths = _write_fields(tmp_path, fields, area)
    out, plot = tmp_path / "model.toml", tmp_path / "v.png"
    status = main(["variogram", *map(str, paths), "--out", str(out), "--plot", str(plot)])
    stdout, err = capsys.readouterr()
    assert (status, err) == (0, "")
    assert "best model" in stdout
    # the library on the same fields is the oracle for what the file must hold
    fits = fit_models(empirical_variogram(fields, area))
    best = best_fit(fits)
    text = out.read_text(encoding="utf-8")
    table = tomllib.loads(text)["field"]
    assert table == {
        "model": best.model,
        "sill": best.sill,
        "range": best.range,
        "nugget": best.nugget,
        "mean": pytest.approx(float(np.nanmean(fields)), rel=1e-14),
        "mean_std": math.inf,  # GLS, as the old estimate_mean = true
    }
    cfg = load(out)  # the other commands read it
    assert (cfg.field.model, cfg.field.range) == (best.model, best.range)
    comments = [line for line in text.splitlines() if line.startswith("#")]
    for f in fits:
        assert any(line.startswith(f"# {f.model} ") for line in comments)
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_command_options_bins_max_lag_and_variable(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    fields = _fields(SMALL, 2, seed=4)
    paths = _write_fields(tmp_path, fields, SMALL, name="temperature")
    out = tmp_path / "m.toml"
    argv = ["variogram", *map(str, paths), "--out", str(out), "--variable", "temperature"]
    assert main([*argv, "--bins", "12", "--max-lag", "0.6"]) == 0
    capsys.readouterr()
    best = best_fit(fit_models(empirical_variogram(fields, SMALL, 12, 0.6)))
    assert tomllib.loads(out.read_text(encoding="utf-8"))["field"]["range"] == best.range


def _bad_inputs(tmp_path: Path) -> dict[str, tuple[list[str], str]]:
    fields = _fields(SMALL, 2, seed=6)
    good = _write_fields(tmp_path, fields, SMALL)
    other = tmp_path / "other.nc"
    write_fields(other, Area(size=(1.0, 1.5), resolution=0.05), {"truth": fields[0][:, :20]})
    empty = tmp_path / "empty.nc"
    write_fields(empty, SMALL, {"truth": np.full(SMALL.shape, np.nan)})
    flat = tmp_path / "flat.nc"
    write_fields(flat, SMALL, {"truth": np.full(SMALL.shape, 25.0)})
    irregular = tmp_path / "irregular.nc"  # x steps of 0.05 m but one of 0.1 m
    x = SMALL.x.copy()
    x[-1] += 0.05
    xr.Dataset({"truth": (("y", "x"), fields[0])}, coords={"x": x, "y": SMALL.y}).to_netcdf(
        irregular, engine="netcdf4"
    )
    g = [str(p) for p in good]
    return {
        "no files": ([], "no FIELD files"),
        "missing file": ([str(tmp_path / "absent.nc")], "no such file"),
        "missing variable": ([*g, "--variable", "std"], "no variable 'std'"),
        "different grids": ([*g, str(other)], "all fields must share one grid"),
        "all NaN": ([*g, str(empty)], "all NaN"),
        "constant": ([str(flat)], "constant"),
        "irregular grid": ([str(irregular), *g], "must be a regular grid"),
        "too few bins": ([*g, "--bins", "2"], "at least 4"),
        "bad bins": ([*g, "--bins", "0"], "--bins"),
        "bad max lag": ([*g, "--max-lag", "-1"], "--max-lag"),
    }


CASES = [
    "no files",
    "missing file",
    "missing variable",
    "different grids",
    "all NaN",
    "constant",
    "irregular grid",
    "too few bins",
    "bad bins",
    "bad max lag",
]


@pytest.mark.parametrize("case", CASES)
def test_bad_input_is_one_line_exit_2_and_nothing_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], case: str
) -> None:
    argv, expected = _bad_inputs(tmp_path)[case]
    out, plot = tmp_path / "model.toml", tmp_path / "v.png"
    status = main(["variogram", *argv, "--out", str(out), "--plot", str(plot)])
    stdout, err = capsys.readouterr()
    assert status == 2
    assert stdout == ""
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("fieldsense variogram: ")
    assert expected in lines[0]
    assert not out.exists()
    assert not plot.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary left
