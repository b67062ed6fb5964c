"""The study's solver choice and the batched dense runs (issue 11: the Matern 3/2 study).

Oracles: the generic path (each run conditioned step by step through the Posterior API,
:func:`fieldsense.study.cells._generic`) and Eq. 4 written from the definition, a
``numpy.linalg.solve`` on the full covariance of the readings so far, with Eqs. 6-7 summed
node by node (:func:`fieldsense.gp.dense.footprint_covariance`, itself checked against
scikit-learn in test_posterior.py).
"""

from __future__ import annotations

import math
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fieldsense.budgets import BudgetError
from fieldsense.cli.main import main
from fieldsense.config import Config, from_mapping, load
from fieldsense.gp.dense import DensePosterior, footprint_covariance, point_covariance
from fieldsense.gp.local import LocalPosterior
from fieldsense.gp.numerics import effective_noise
from fieldsense.gp.prior import area_from_config
from fieldsense.gp.spectral import SpectralPosterior
from fieldsense.study.cells import (
    Cell,
    _generic,
    _simulate_chunk,
    config_text,
    prepare,
    run_fields,
    run_noise,
)
from fieldsense.study.solver import (
    DENSE_BYTES,
    cell_bytes,
    check_memory,
    dense_bytes,
    describe_study,
    study_prior,
)
from studies import small_study

# tests/test_study.py's small study (2 x 2 m, 10 s at 5 Hz, 0 and 3 nodes) under a rough kernel
SMALL = small_study(extra='[field]\nmodel = "matern32"\n')


def _cfg(**field: object) -> Config:
    data = tomllib.loads(SMALL)
    model = field.pop("method", None)
    data["field"].update(field)
    if model is not None:
        data["solver"] = {"method": model}
    return from_mapping(data)


def _values(cfg: Config, cell: Cell, runs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    fields = run_fields(config_text(cfg), runs)
    values = cell.sampling @ fields.reshape(len(runs), -1).T + run_noise(cfg, cell, runs)
    return fields, values


def test_rough_kernels_take_the_dense_solver_when_it_fits() -> None:
    """``auto``: tabulated dense for the rough kernels, spectral for the Gaussian, the
    nearest-neighbour solver when the dense memory exceeds the cap or when asked for."""
    for name in ("matern32", "exponential", "spherical", "matern52"):
        prior = study_prior(_cfg(model=name))
        assert isinstance(prior, DensePosterior)
        assert prior.tables is not None
        assert 0 < prior.tables.error <= prior.tables.tol
        line = describe_study(_cfg(model=name))
        assert line.startswith(f"solver: dense ({name})")
        assert "tables" in line
    assert isinstance(study_prior(_cfg(model="gaussian")), SpectralPosterior)
    assert isinstance(study_prior(_cfg(method="local")), LocalPosterior)
    long = _cfg().with_values(platform={"budget_s": 4000.0})  # 20,000 readings: 9.6 GB
    assert dense_bytes(long) > DENSE_BYTES
    assert isinstance(study_prior(long), LocalPosterior)
    exact = study_prior(_cfg(method="dense"))
    assert isinstance(exact, DensePosterior)
    assert exact.tables is None


@pytest.mark.parametrize(
    ("name", "mean_std", "planner"),
    [
        ("matern32", 0.0, "mi"),
        ("matern32", 2.0, "entropy"),
        ("matern32", math.inf, "mi"),
        ("exponential", math.inf, "grid"),
        ("spherical", 0.0, "grid"),
    ],
)
def test_batched_dense_equals_conditioning_each_run(
    name: str, mean_std: float, planner: str
) -> None:
    """Every run's RMSE at every step and its final map from the batched dense path equal
    the generic path's (each run conditioned step by step) to 1e-9 degC, under each mean
    prior (known, N(mean, 2^2), GLS)."""
    cfg = _cfg(model=name, mean_std=mean_std)
    cell = prepare(config_text(cfg), 3, planner)
    assert cell.dense is not None
    assert cell.whitened is not None
    runs = np.arange(3)
    fields, values = _values(cfg, cell, runs)
    fast, fast_final = _simulate_chunk(config_text(cfg), cell, runs)
    slow, slow_final = _generic(cfg, cell, area_from_config(cfg), fields, values)
    np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast_final, slow_final, rtol=0, atol=1e-9)


def _oracle(
    cfg: Config, cell: Cell, values: np.ndarray, n: int, exact: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 4 on the grid from readings ``:n`` by a solve on their full covariance: the maps
    ``(cells, runs)``, ``C`` and ``K_X*`` (node by node when ``exact``, else the cell's
    prior's tabulated covariances)."""
    fp = cell.readings.footprint[:n]
    model, area = cell.prior.model, area_from_config(cfg)
    if exact:
        c = footprint_covariance(model, fp, fp)
        k = point_covariance(model, area.cells, fp)
    else:
        c = cell.prior.covariance(fp)
        assert isinstance(cell.prior, DensePosterior)
        k = cell.prior.condition(cell.readings[:n])._point_cov(area.cells).T
    r = effective_noise(cell.readings.noise_var[:n], model.nugget, cell.prior.noise_floor())
    cn = c + np.diag(r)
    u = values[:n] - cfg.field.mean
    alpha, beta = np.linalg.solve(cn, u), np.linalg.solve(cn, np.ones(n))
    tau = cfg.field.mean_std
    prec = beta.sum() + (0.0 if math.isinf(tau) else tau**-2) if tau > 0 else math.inf
    shift = alpha.sum(axis=0) / prec if math.isfinite(prec) else np.zeros(u.shape[1])
    maps = cfg.field.mean + shift + k @ (alpha - np.outer(beta, shift))
    return maps, cn, k


@pytest.mark.parametrize("mean_std", [0.0, math.inf])
def test_batched_exact_dense_equals_a_solve_on_the_full_covariance(mean_std: float) -> None:
    """``[solver] method = "dense"`` (Eq. 7 node by node): the batched path's maps after
    the static readings, mid-flight and at the end equal Eq. 4 from a dense solve on the
    full covariance (no incremental factor) to 1e-9 degC."""
    cfg = _cfg(method="dense", mean_std=mean_std)
    cell = prepare(config_text(cfg), 3, "grid")
    assert cell.dense is not None
    assert cell.dense.tables is None
    runs = np.arange(2)
    fields, values = _values(cfg, cell, runs)
    rmse, final = _simulate_chunk(config_text(cfg), cell, runs)
    for t in (0, 4, len(cell.bounds) - 1):
        maps, _, _ = _oracle(cfg, cell, values, int(cell.bounds[t]))
        want = np.sqrt(np.mean((maps.T.reshape(fields.shape) - fields) ** 2, axis=(1, 2)))
        np.testing.assert_allclose(rmse[:, t], want, rtol=0, atol=1e-9)
    np.testing.assert_allclose(final, maps.T.reshape(fields.shape), rtol=0, atol=1e-9)


@pytest.mark.parametrize("name", ["matern32", "exponential"])
def test_tabulated_dense_within_its_bound_of_the_exact_posterior(name: str) -> None:
    """The tabulated covariances are within the tables' tolerance of the node-by-node sums,
    and the batched maps differ from the exact Eq. 4 by at most the first-order-free bound
    ``|dm_p| <= (|dk_p| + |C^-1 k_p| |dC|_2) |C~^-1 u|`` (from ``m~ - m = dk' C~^-1 u -
    k' C^-1 dC C~^-1 u``, known mean; every norm computed here)."""
    cfg = _cfg(model=name, mean_std=0.0)
    cell = prepare(config_text(cfg), 3, "grid")
    assert isinstance(cell.prior, DensePosterior)
    assert cell.prior.tables is not None
    runs = np.arange(2)
    _, values = _values(cfg, cell, runs)
    _, final = _simulate_chunk(config_text(cfg), cell, runs)
    n = len(cell.readings)
    exact, cn, k = _oracle(cfg, cell, values, n)
    tabled, cn_t, k_t = _oracle(cfg, cell, values, n, exact=False)
    tol = cell.prior.tables.tol * cell.prior.model.sill
    assert np.max(np.abs(cn_t - cn)) <= tol
    assert np.max(np.abs(k_t - k)) <= tol
    np.testing.assert_allclose(final.reshape(len(runs), -1).T, tabled, rtol=0, atol=1e-9)
    dc = np.linalg.norm(cn_t - cn, 2)
    ck = np.linalg.norm(np.linalg.solve(cn, k.T), axis=0)  # |C^-1 k_p|
    dk = np.linalg.norm(k_t - k, axis=1)
    cu = np.linalg.norm(np.linalg.solve(cn_t, values - cfg.field.mean), axis=0)
    bound = (dk + ck * dc)[:, None] * cu[None, :]
    assert np.all(np.abs(tabled - exact) <= bound * (1 + 1e-9) + 1e-12)


def test_simulate_announces_the_solver_and_records_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The solver line is printed before the work and kept in results.nc."""
    path = tmp_path / "rough.toml"
    path.write_text(
        SMALL.replace("static_counts = [0, 3]", 'static_counts = [0]\nplanners = ["grid"]')
    )
    out = tmp_path / "out"
    assert main(["simulate", str(path), "--out", str(out), "--runs", "2", "--workers", "1"]) == 0
    err = capsys.readouterr().err
    line = describe_study(load(path))
    assert line in err
    assert err.index(line) < err.index("cells to prepare")
    with xr.open_dataset(out / "results.nc") as ds:
        assert ds.attrs["solver_description"] == line


def test_max_memory_counts_the_dense_study_cells(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--max-memory`` counts ``auto``'s dense choice: one cell's :func:`cell_bytes` (its
    dense allocations and its write buffer) per worker preparing at once; refused in one
    line, exit 2, before any work."""
    cfg = _cfg(model="matern32")
    each = cell_bytes(cfg)
    assert each > dense_bytes(cfg)
    cells = len(cfg.study.static_counts) * len(cfg.study.planners)
    assert cells >= 2
    check_memory(cfg, each, workers=1)  # one cell at a time fits exactly
    with pytest.raises(BudgetError, match=r"2 dense study cells prepared at once"):
        check_memory(cfg, 2 * each - 1, workers=2)
    check_memory(cfg, cells * each, workers=100)  # capped at the cells prepared at once
    with pytest.raises(BudgetError, match=rf"{cells} dense study cells"):
        check_memory(cfg, cells * each - 1, workers=100)
    check_memory(_cfg(model="gaussian"), 1.0, workers=2)  # spectral: nothing dense to count
    check_memory(_cfg(model="matern32", method="local"), 1.0, workers=2)
    path = tmp_path / "rough.toml"
    path.write_text('[field]\nmodel = "matern32"\n')
    out = tmp_path / "out"
    limit = f"{int(1.5 * cell_bytes(load(path)))}"  # the defaults' cells: 0.9 GB each
    argv = ["simulate", str(path), "--out", str(out), "--workers", "2", "--max-memory", limit]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "2 dense study cells prepared at once" in err[0]
    assert "--max-memory" in err[0]
    assert not out.exists()


def test_max_memory_counts_every_sweep_point_as_it_will_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A sweep point whose cells are larger than the base configuration's (a longer flight)
    is counted as it will run: refused in one line, before any point is written."""
    path = tmp_path / "rough.toml"
    path.write_text('[field]\nmodel = "matern32"\n')
    base = load(path)
    longer = base.with_values(platform={"budget_s": 150.0})
    assert cell_bytes(longer) > cell_bytes(base)
    limit = str(int(0.5 * (cell_bytes(base) + cell_bytes(longer))))  # only the base fits
    out = tmp_path / "out"
    argv = ["simulate", str(path), "--out", str(out), "--workers", "1", "--max-memory", limit]
    assert main([*argv, "--sweep", "platform.budget_s=120,150"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "1 dense study cell prepared at once" in err[0]
    assert not out.exists()
