"""Calibration scores of a predictive std map (fieldsense.evaluation.metrics).

Oracles: the closed-form CRPS of a Gaussian (Gneiting & Raftery 2007, Eq. 21, written here
with scipy's normal cdf and pdf) against the ``scoringrules`` library the package calls;
binomial tolerances for the coverage of a correctly specified map; and ``estimate --truth``
printing the line for a truth drawn from the configured model.
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from fieldsense.cli.main import main
from fieldsense.config import load
from fieldsense.evaluation.metrics import calibration
from fieldsense.geometry.poses import Poses
from fieldsense.gp.fields import GridSampler
from fieldsense.gp.prior import area_from_config, model_from_config, sensor_from_config
from fieldsense.io.rasters import write_fields
from fieldsense.io.readings import ReadingsTable, write_readings
from fieldsense.sensing.readings import field_values


def _maps(seed: int, std: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    mean = rng.normal(30.0, 3.0, (60, 60))
    return mean, np.full_like(mean, std), mean + 2.0 * rng.standard_normal(mean.shape)


def test_crps_equals_the_closed_form() -> None:
    mean, std, truth = _maps(0, 1.5)
    z = (truth - mean) / std
    closed = std * (z * (2 * stats.norm.cdf(z) - 1) + 2 * stats.norm.pdf(z) - 1 / np.sqrt(np.pi))
    assert calibration(mean, std, truth).crps == pytest.approx(float(closed.mean()), rel=1e-10)


def test_coverage_of_an_honest_map_is_nominal_and_of_an_overconfident_one_low() -> None:
    # 3600 independent cells: the binomial sd of a fraction near 0.68 is 0.008, near 0.95
    # 0.004; 4 sds either side
    honest = calibration(*_maps(1, 2.0))
    assert honest.coverage[0.68] == pytest.approx(0.68, abs=0.032)
    assert honest.coverage[0.95] == pytest.approx(0.95, abs=0.016)
    over = calibration(*_maps(1, 1.0))  # std half the truth's: P(|z| <= 0.99 / 2) = 0.38
    assert over.coverage[0.68] < 0.45
    assert over.crps > honest.crps  # a proper score prefers the honest map


def test_nan_truth_cells_and_the_nugget() -> None:
    mean, std, truth = _maps(2, 1.0)
    truth[:10] = np.nan
    c = calibration(mean, std, truth, nugget=3.0)  # predictive variance 1 + 3 = truth's 4
    assert c.cells == 50 * 60
    assert c.coverage[0.95] == pytest.approx(0.95, abs=0.016)


def test_estimate_with_truth_reports_calibration(tmp_path: Path) -> None:
    cfg_path = tmp_path / "c.toml"
    cfg_path.write_text(
        "[area]\nsize = [2.0, 2.0]\nresolution = 0.1\nflight_region = [[0.0, 0.0], [2.0, 2.0]]\n"
        "[platform]\nstart = [1.0, 1.0]\n",
        encoding="utf-8",
    )
    cfg = load(cfg_path)
    area = area_from_config(cfg)
    rng = np.random.default_rng(5)
    truth = GridSampler.build(model_from_config(cfg), area).sample(rng, 1, cfg.field.mean)[0]
    xy = rng.uniform(0.1, 1.9, (200, 2))
    poses = Poses.nadir(xy, cfg.platform.height)
    values = field_values(truth, area, sensor_from_config(cfg).footprint(poses))
    values = values + cfg.sensor.noise_std * rng.standard_normal(len(xy))
    write_readings(
        tmp_path / "r.csv", ReadingsTable.from_arrays(np.arange(200.0), poses.position, values)
    )
    write_fields(tmp_path / "truth.nc", area, {"truth": truth})
    argv = ["estimate", str(cfg_path), "--readings", str(tmp_path / "r.csv")]
    argv += ["--truth", str(tmp_path / "truth.nc"), "--out", str(tmp_path / "e.nc")]
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(argv) == 0
    line = next(x for x in buf.getvalue().splitlines() if x.startswith("calibration"))
    assert "68 % interval holds" in line
    assert "CRPS" in line
