"""``fieldsense psf SWEEP.csv --out sensor.toml [--plot psf.png]`` (paper Fig. 2).

``SWEEP.csv`` has a header and the columns ``angle_deg`` (deg, angle between the sensor's
axis and the heat source, signed across it) and ``response`` (degC or normalised), and
optionally ``background`` (the reading at the same pose without the source, same unit),
which is then subtracted instead of fitting a constant. Extra columns are ignored; an empty
or non-numeric cell is refused (CSV rules of :mod:`fieldsense.io.tables`).

The Gaussian PSF is fitted by :func:`fieldsense.calibration.psf.fit_psf` and written as a
``[sensor]``
table: ``sigma_deg`` from the fit, every other key from ``--config`` (or the defaults),
so the datasheet ``fov_deg`` is kept; a comment block reports the fit with standard errors
and the PSF mass inside the FOV.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fieldsense.cli.common import EPILOG, load_config, write_with_plot
from fieldsense.config import toml_value

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from fieldsense.calibration.psf import PsfFit
    from fieldsense.config import SensorConfig

NAME = "psf"
HELP = "fit the sensor's Gaussian PSF (sigma_s) to a sweep over a small heat source"
MASS = 0.95
"""Fraction of the PSF's mass whose cone half-angle is reported."""


def add_parser(subparsers: Any) -> None:
    """Add the ``psf`` subcommand to an ``argparse`` subparsers object."""

    p = subparsers.add_parser(NAME, help=HELP, description=HELP, epilog=EPILOG)
    p.add_argument(
        "sweep",
        type=Path,
        metavar="SWEEP.csv",
        help="CSV: angle_deg (deg), response (degC or normalised), optional background",
    )
    p.add_argument("--out", type=Path, required=True, help="TOML file with the [sensor] table")
    p.add_argument("--plot", type=Path, help="figure of the sweep, the fit and the FOV (PNG)")
    p.add_argument(
        "--config",
        type=Path,
        help="TOML configuration whose other [sensor] keys are kept (default: the defaults)",
    )
    p.add_argument(
        "--no-offset",
        action="store_true",
        help="fix the peak's centre at 0 deg (default: fit a centre offset theta0)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``fieldsense psf``; returns the exit status (0)."""
    from fieldsense.calibration.psf import fit_psf
    from fieldsense.errors import InputError

    cfg = load_config(args)
    angle, response, background = read_sweep(args.sweep)
    try:
        fit = fit_psf(angle, response, background, fit_centre=not args.no_offset)
    except ValueError as exc:
        raise InputError(f"{args.sweep}: {exc}") from None
    sensor = cfg.with_values(sensor={"sigma_deg": fit.sigma_deg}).sensor
    text = render(fit, sensor, args.sweep, background is not None)
    r = response if background is None else response - background
    write_with_plot(
        args.out,
        text,
        args.plot,
        lambda tmp: plot_psf(
            tmp, fit, sensor.fov_deg / 2, angle, r, background is not None, args.plot
        ),
    )
    print(
        f"sigma_s = {fit.sigma_deg:.4g} +- {fit.sigma_se:.2g} deg from {fit.n} samples "
        f"(residual RMS {fit.residual_rms:.3g}); {100 * fit.mass_inside(sensor.fov_deg / 2):.1f} "
        f"% of the PSF inside the {sensor.fov_deg:g} deg FOV; wrote {args.out}"
        + (f" and {args.plot}" if args.plot else "")
    )
    return 0


def read_sweep(path: Path) -> tuple[NDArray[Any], NDArray[Any], NDArray[Any] | None]:
    """``(angle_deg, response, background or None)`` from a sweep CSV (module docstring)."""
    from fieldsense.io.tables import read_csv

    table = read_csv(path)
    table.require("angle_deg", "response")
    angle = table.numbers("angle_deg", allow_missing=False)
    response = table.numbers("response", allow_missing=False)
    background = (
        table.numbers("background", allow_missing=False) if table.has("background") else None
    )
    return angle, response, background


def render(fit: PsfFit, sensor: SensorConfig, sweep: Path, subtracted: bool) -> str:
    """The output TOML: the fit report as comments, then the ``[sensor]`` table."""
    theta_s = sensor.fov_deg / 2
    bg = (
        "background per sample subtracted (column 'background')"
        if subtracted or fit.background is None
        else f"background = {fit.background:.6g} +- {fit.background_se:.2g}"
    )
    centre = (
        f"theta0 = {fit.centre_deg:.4g} +- {fit.centre_se:.2g} deg"
        if fit.centre_se > 0
        else "theta0 fixed at 0 deg"
    )
    lines = [
        f"# fieldsense psf: Gaussian PSF fitted to {sweep} ({fit.n} samples)",
        "# response(theta) = background + amplitude exp(-(theta - theta0)^2 / (2 sigma_s^2))",
        f"# sigma_s = {fit.sigma_deg:.6g} +- {fit.sigma_se:.2g} deg (one standard error)",
        f"# {centre}; amplitude = {fit.amplitude:.6g} +- {fit.amplitude_se:.2g};",
        f"# {bg}; residual RMS {fit.residual_rms:.4g} (response unit)",
        f"# FOV kept from the configuration: fov_deg = {sensor.fov_deg:g} (theta_s = "
        f"{theta_s:g} deg) holds {100 * fit.mass_inside(theta_s):.2f} % of the PSF's mass;",
        f"# the cone holding {100 * MASS:g} % has half-angle "
        f"{fit.half_angle_holding(MASS):.4g} deg.",
        "",
        "[sensor]",
    ]
    for f in dataclasses.fields(sensor):
        value = toml_value(getattr(sensor, f.name))
        unit, doc = f.metadata.get("unit", ""), f.metadata.get("doc", "")
        note = f"{unit}; {doc}" if unit else doc
        lines.append(f"{f.name + ' = ' + value:<38} # {note}")
    return "\n".join(lines) + "\n"


def plot_psf(
    path: Path,
    fit: PsfFit,
    theta_s: float,
    angle: NDArray[Any],
    response: NDArray[Any],
    subtracted: bool,
    name: Path | None = None,
) -> None:
    """Fig. 2: the sweep's samples, the fitted Gaussian, and the FOV ``theta0 +- theta_s``.

    ``name`` is the intended file name: its suffix picks the format (default PNG).
    """
    import numpy as np

    from fieldsense.errors import InputError
    from fieldsense.viz import figure

    fmt = (name or path).suffix.lstrip(".").lower() or "png"
    fig, ax = figure(figsize=(6.4, 4.4))
    if fmt not in fig.canvas.get_supported_filetypes():
        raise InputError(f"{name or path}: unknown figure format {fmt!r} (use .png)")
    ax.plot(angle, response, "o", ms=3.5, color="0.25", label="sweep")
    lo, hi = float(np.min(angle)), float(np.max(angle))
    t = np.linspace(lo, hi, 600)
    ax.plot(
        t,
        fit.profile(t),
        color="tab:blue",
        lw=2,
        label=f"Gaussian fit: σ_s = {fit.sigma_deg:.3g} ± {fit.sigma_se:.2g}°",
    )
    for k, side in enumerate((-1.0, 1.0)):
        ax.axvline(
            fit.centre_deg + side * theta_s,
            color="red",
            lw=1.2,
            label=f"datasheet FOV (θ_s = {theta_s:g}°)" if k == 0 else None,
        )
    ax.set_xlabel("angle between sensor axis and heat source (°)")
    ax.set_ylabel("response − background" if subtracted else "response (°C or normalised)")
    ax.set_title("sensor point-spread function")
    ax.legend(fontsize=8)
    fig.savefig(path, format=fmt, dpi=110)
