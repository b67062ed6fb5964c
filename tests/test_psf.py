"""Sensor PSF calibration (fieldsense.calibration.psf, ``fieldsense psf``; paper Fig. 2).

Oracles: synthetic sweeps drawn from the model itself with known parameters and Gaussian
noise (the fit must recover them within its own standard errors, and those errors must be
calibrated: z-scores over many seeds standard normal); a physical simulation of a
translation sweep over a small hot disc, integrated with scipy's ``dblquad`` from DESIGN
section 4's solid-angle integral, against the closed-form narrowing stated in
``fieldsense.calibration.psf``; and scipy quadrature for the PSF mass inside the FOV.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pytest
from scipy import integrate, stats

from fieldsense.calibration.psf import fit_psf, half_angle_holding, mass_inside
from fieldsense.cli.common import MODULES
from fieldsense.cli.main import main
from fieldsense.config import Config, load

SIGMA = 2.5  # deg: DESIGN section 9's sigma_deg default
CENTRE = 0.4  # deg: a mounting offset the fit must find
BACKGROUND, AMPLITUDE = 25.0, 20.0  # degC: a 45 degC source peak over a 25 degC floor
NOISE = 0.5  # degC: DESIGN section 9's noise_std default
ANGLES = np.linspace(-15.0, 15.0, 61)  # deg: +-6 sigma in 0.5 deg steps


def _sweep(seed: int, centre: float = CENTRE, amplitude: float = AMPLITUDE) -> np.ndarray:
    rng = np.random.default_rng(seed)
    clean = BACKGROUND + amplitude * np.exp(-0.5 * ((ANGLES - centre) / SIGMA) ** 2)
    return clean + rng.normal(0.0, NOISE, ANGLES.size)


def test_recovers_sigma_within_four_standard_errors() -> None:
    for seed in range(10):
        fit = fit_psf(ANGLES, _sweep(seed))
        assert abs(fit.sigma_deg - SIGMA) <= 4 * fit.sigma_se
        assert abs(fit.centre_deg - CENTRE) <= 4 * fit.centre_se
        assert abs(fit.amplitude - AMPLITUDE) <= 4 * fit.amplitude_se
        assert fit.background is not None
        assert fit.background_se is not None
        assert abs(fit.background - BACKGROUND) <= 4 * fit.background_se
        # the errors are small enough for the check to mean something: ~1.2 % of sigma
        assert fit.sigma_se < 0.02 * SIGMA
        assert fit.residual_rms == pytest.approx(NOISE, rel=0.3)  # 61 samples: sd ~9 %


def test_standard_errors_are_calibrated() -> None:
    # 400 seeds: under calibration z ~ N(0, 1) (t with 57 dof, sd 1.02); the sample mean's
    # sd is 0.05 and the sample sd's about 0.035, so the windows are ~4 of their sds
    z_sigma, z_centre = [], []
    for seed in range(1000, 1400):
        fit = fit_psf(ANGLES, _sweep(seed))
        z_sigma.append((fit.sigma_deg - SIGMA) / fit.sigma_se)
        z_centre.append((fit.centre_deg - CENTRE) / fit.centre_se)
    for z in (np.array(z_sigma), np.array(z_centre)):
        assert abs(z.mean()) < 0.2
        assert 0.85 < z.std() < 1.15
        assert stats.kstest(z, "norm").pvalue > 1e-3


def test_fixed_centre_and_a_per_sample_background() -> None:
    rng = np.random.default_rng(7)
    drift = 24.0 + 0.1 * ANGLES  # degC: a floor warming along the sweep, measured per pose
    response = (
        drift
        + AMPLITUDE * np.exp(-0.5 * (ANGLES / SIGMA) ** 2)
        + rng.normal(0.0, NOISE, ANGLES.size)
    )
    fit = fit_psf(ANGLES, response, drift, fit_centre=False)
    assert fit.background is None
    assert (fit.centre_deg, fit.centre_se) == (0.0, 0.0)
    assert abs(fit.sigma_deg - SIGMA) <= 4 * fit.sigma_se
    # without the background column a constant cannot absorb the drift
    assert fit_psf(ANGLES, response, fit_centre=False).residual_rms > 2 * fit.residual_rms


def test_a_cold_source_gives_a_negative_amplitude() -> None:
    fit = fit_psf(ANGLES, _sweep(3, amplitude=-8.0))
    assert abs(fit.amplitude + 8.0) <= 4 * fit.amplitude_se
    assert abs(fit.sigma_deg - SIGMA) <= 4 * fit.sigma_se


def _disc_sweep(height: float, radius: float, sigma_deg: float, angles: np.ndarray) -> np.ndarray:
    """Excess reading of a nadir sensor moved sideways at ``height`` over a hot disc.

    DESIGN section 4 on the ground: the disc's contribution is the integral over it of
    ``N(theta) cos(incidence) / distance^2 dA`` with ``cos(incidence) = h / distance`` and
    ``theta = arccos(h / distance)`` (normalisation and temperature excess are constant
    factors, dropped; no truncation: the real sensor has none).
    """
    s = math.radians(sigma_deg)

    def excess(xs: float) -> float:
        def f(r: float, phi: float) -> float:
            d = math.sqrt((r * math.cos(phi) - xs) ** 2 + (r * math.sin(phi)) ** 2 + height**2)
            return math.exp(-0.5 * (math.acos(height / d) / s) ** 2) * height / d**3 * r

        return float(integrate.dblquad(f, 0.0, 2 * math.pi, 0.0, radius, epsabs=0, epsrel=1e-10)[0])

    xs = height * np.tan(np.radians(angles))
    e = np.array([excess(float(x)) for x in xs])
    return np.asarray(e / e.max())


def test_small_source_sweep_traces_the_psf_with_the_stated_corrections() -> None:
    # the paper's geometry: 1.62 m above a small source (Fig. 2), here a 5 mm disc
    height, radius = 1.62, 0.005
    angles = np.linspace(-12.0, 12.0, 49)
    response = BACKGROUND + AMPLITUDE * _disc_sweep(height, radius, SIGMA, angles)
    fit = fit_psf(angles, response)
    # fieldsense.calibration.psf's docstring: cos^3 narrowing (1 + 3 s^2)^-1/2 (s in rad) and the
    # disc's
    # blur sqrt(1 + rho^2 / (4 s^2)) (rho its angular radius)
    s, rho = math.radians(SIGMA), radius / height
    predicted = (1 + 3 * s * s) ** -0.5 * math.sqrt(1 + rho * rho / (4 * s * s))
    assert fit.sigma_deg / SIGMA == pytest.approx(predicted, abs=1e-4)  # measured 2e-6
    assert 1 - fit.sigma_deg / SIGMA > 1e-3  # the effect is real (0.22 %) though small
    assert abs(fit.centre_deg) < 1e-6  # symmetric sweep
    assert fit.residual_rms < 1e-3 * AMPLITUDE  # and the Gaussian describes it


def test_mass_inside_the_fov() -> None:
    def f(t: float) -> float:
        return math.exp(-0.5 * (t / math.radians(SIGMA)) ** 2) * math.sin(t)

    inside = integrate.quad(f, 0.0, math.radians(5.0))[0] / integrate.quad(f, 0.0, math.pi)[0]
    assert mass_inside(SIGMA, 5.0) == pytest.approx(inside, rel=1e-9)
    # small angles: the Rayleigh law 1 - exp(-t^2 / (2 s^2)), here 1 - exp(-2)
    assert mass_inside(SIGMA, 5.0) == pytest.approx(1 - math.exp(-2.0), rel=1e-3)
    assert mass_inside(SIGMA, 180.0) == pytest.approx(1.0)
    t95 = half_angle_holding(SIGMA, 0.95)
    assert mass_inside(SIGMA, t95) == pytest.approx(0.95, abs=1e-9)
    assert t95 == pytest.approx(SIGMA * math.sqrt(-2 * math.log(0.05)), rel=1e-3)  # Rayleigh


def test_fit_refuses_what_it_cannot_fit() -> None:
    with pytest.raises(ValueError, match="flat"):
        fit_psf(ANGLES, np.full(ANGLES.size, 25.0))
    noise = BACKGROUND + np.random.default_rng(1).normal(0.0, NOISE, ANGLES.size)
    with pytest.raises(ValueError, match="no peak"):
        fit_psf(ANGLES, noise)
    with pytest.raises(ValueError, match="at least 8"):  # 4 parameters, 2 samples each
        fit_psf(ANGLES[:7], _sweep(0)[:7])
    with pytest.raises(ValueError, match="distinct angles"):
        fit_psf(np.zeros(10), np.arange(10.0))
    # a ramp: the best "peak" is at the sweep's end
    ramp = BACKGROUND + 0.5 * ANGLES + np.random.default_rng(0).normal(0.0, NOISE, ANGLES.size)
    with pytest.raises(ValueError, match="not resolved"):
        fit_psf(ANGLES, ramp)
    # a spike on one sample: the peak falls between samples (sigma 0.06 deg < 0.5 deg step)
    spike = np.where(ANGLES == 0.0, 45.0, 25.0)
    with pytest.raises(ValueError, match="below the sweep's median step"):
        fit_psf(ANGLES, spike)
    with pytest.raises(ValueError, match="finite"):
        fit_psf(ANGLES, np.where(ANGLES == 0, np.nan, _sweep(0)))


# --- the command line -----------------------------------------------------------------------


def _write_sweep(path: Path, columns: Mapping[str, object]) -> None:
    header = ",".join(columns)
    rows = zip(*[np.asarray(v).tolist() for v in columns.values()], strict=True)
    path.write_text(header + "\n" + "".join(",".join(map(str, r)) + "\n" for r in rows))


def test_command_is_registered() -> None:
    assert "fieldsense.cli.psf" in MODULES


def test_command_writes_sigma_and_keeps_the_other_sensor_keys(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sweep, out, plot = tmp_path / "sweep.csv", tmp_path / "sensor.toml", tmp_path / "psf.png"
    response = _sweep(42)
    _write_sweep(sweep, {"angle_deg": ANGLES, "response": response})
    config = tmp_path / "config.toml"
    config.write_text("[sensor]\nfov_deg = 12.0\nnoise_std = 0.8\n")
    argv = ["psf", str(sweep), "--out", str(out), "--plot", str(plot), "--config", str(config)]
    status = main(argv)
    stdout, err = capsys.readouterr()
    assert (status, err) == (0, "")
    assert "sigma_s" in stdout
    fit = fit_psf(ANGLES, response)  # str(float) in the CSV reads back exactly
    table = tomllib.loads(out.read_text(encoding="utf-8"))
    assert set(table) == {"sensor"}
    expected = Config().sensor
    assert table["sensor"] == {
        "kind": expected.kind,
        "fov_deg": 12.0,  # from --config
        "sigma_deg": fit.sigma_deg,
        "noise_std": 0.8,  # from --config
        "rate_hz": expected.rate_hz,
        "quadrature": list(expected.quadrature),
    }
    assert load(out).sensor.sigma_deg == fit.sigma_deg  # the other commands read it
    assert f"{fit.sigma_se:.2g}" in out.read_text(encoding="utf-8")  # the report's SE
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_command_with_background_column_and_no_offset(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sweep, out = tmp_path / "sweep.csv", tmp_path / "sensor.toml"
    response = _sweep(5, centre=0.0)
    _write_sweep(
        sweep, {"angle_deg": ANGLES, "response": response, "background": [BACKGROUND] * 61}
    )
    assert main(["psf", str(sweep), "--out", str(out), "--no-offset"]) == 0
    capsys.readouterr()
    fit = fit_psf(ANGLES, response, np.full(61, BACKGROUND), fit_centre=False)
    assert load(out).sensor.sigma_deg == pytest.approx(fit.sigma_deg, rel=1e-12)
    assert "theta0 fixed at 0 deg" in out.read_text(encoding="utf-8")


def _bad(tmp_path: Path, case: str) -> tuple[list[str], str]:
    sweep = tmp_path / "sweep.csv"
    good = {"angle_deg": ANGLES, "response": _sweep(0)}
    if case == "missing column":
        _write_sweep(sweep, {"angle": ANGLES, "response": _sweep(0)})
        return [str(sweep)], "missing required column 'angle_deg'"
    if case == "too few points":
        _write_sweep(sweep, {"angle_deg": ANGLES[28:33], "response": _sweep(0)[28:33]})
        return [str(sweep)], "needs at least 8"
    if case == "non-numeric":
        _write_sweep(sweep, {**good, "response": ["hot", *_sweep(0)[1:]]})
        return [str(sweep)], "line 2: column 'response' is not a number"
    if case == "empty cell":
        _write_sweep(sweep, {**good, "background": ["", *([25.0] * 60)]})
        return [str(sweep)], "line 2: column 'background' is empty"
    if case == "flat":
        _write_sweep(sweep, {"angle_deg": ANGLES, "response": [25.0] * 61})
        return [str(sweep)], "flat"
    if case == "noise only":
        noise = BACKGROUND + np.random.default_rng(1).normal(0.0, NOISE, 61)
        _write_sweep(sweep, {"angle_deg": ANGLES, "response": noise})
        return [str(sweep)], "no peak"
    if case == "missing file":
        return [str(tmp_path / "absent.csv")], "no such file"
    assert case == "bad config"
    _write_sweep(sweep, good)
    config = tmp_path / "bad.toml"
    config.write_text("[sensor]\nfov_deg = 200.0\n")
    return [str(sweep), "--config", str(config)], "[sensor].fov_deg"


BAD = [
    "missing column",
    "too few points",
    "non-numeric",
    "empty cell",
    "flat",
    "noise only",
    "missing file",
    "bad config",
]


@pytest.mark.parametrize("case", BAD)
def test_bad_input_is_one_line_exit_2_and_nothing_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], case: str
) -> None:
    argv, expected = _bad(tmp_path, case)
    out, plot = tmp_path / "sensor.toml", tmp_path / "psf.png"
    status = main(["psf", *argv, "--out", str(out), "--plot", str(plot)])
    stdout, err = capsys.readouterr()
    assert status == 2
    assert stdout == ""
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("fieldsense psf: ")
    assert expected in lines[0]
    assert not out.exists()
    assert not plot.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary left
