"""``fieldsense variogram FIELD... --out model.toml [--plot v.png]`` (paper Fig. 7).

Reads gridded fields (NetCDF, DESIGN section 9; NaN cells are no data), pools their
empirical semivariogram (:func:`fieldsense.calibration.variogram.empirical_variogram`), fits every
covariance model by weighted least squares (:func:`fieldsense.calibration.variogram.fit_models`) and
writes the best as the ``[field]`` table the other commands read, with ``mean`` the pooled
mean of the fields and ``mean_std = inf`` (the GLS mean); a comment block above it lists every
model's fit and residual. The fields must share one regular grid (the first file's).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fieldsense.cli.common import EPILOG, write_with_plot

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

    from fieldsense.calibration.variogram import Fit, Variogram

NAME = "variogram"
HELP = "fit covariance models to the pooled empirical variogram of fields; write [field]"


def add_parser(subparsers: Any) -> None:
    """Add the ``variogram`` subcommand to an ``argparse`` subparsers object."""
    from fieldsense.calibration.variogram import DEFAULT_BINS

    p = subparsers.add_parser(NAME, help=HELP, description=HELP, epilog=EPILOG)
    p.add_argument(
        "fields",
        nargs="*",
        type=Path,
        metavar="FIELD",
        help="NetCDF fields on one regular grid (coordinates x, y in m; NaN = no data)",
    )
    p.add_argument("--out", type=Path, required=True, help="TOML file with the [field] table")
    p.add_argument("--plot", type=Path, help="figure of empirical points and fitted curves (PNG)")
    p.add_argument(
        "--variable",
        help="variable to read (default: truth, else mean, else the file's only variable)",
    )
    p.add_argument(
        "--bins",
        type=int,
        help=f"equal-width lag bins from 0 to --max-lag (default: {DEFAULT_BINS}, fewer "
        "if a bin would be narrower than the grid spacing)",
    )
    p.add_argument(
        "--max-lag",
        type=float,
        help="largest lag in m (default: half the grid's smaller side)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``fieldsense variogram``; returns the exit status (0)."""
    from fieldsense.calibration.variogram import best_fit, empirical_variogram, fit_models
    from fieldsense.errors import InputError

    paths: list[Path] = list(args.fields)
    if not paths:
        raise InputError("no FIELD files given (NetCDF fields to pool)")
    if args.bins is not None and args.bins < 1:
        raise InputError(f"--bins: must be a positive integer, got {args.bins}")
    if args.bins is not None:
        from fieldsense.budgets import check_count

        check_count("--bins", args.bins, 64, None)  # a few float64 arrays per bin
    if args.max_lag is not None and not 0 < args.max_lag < float("inf"):
        raise InputError(f"--max-lag: must be a finite distance > 0 (m), got {args.max_lag}")
    values, spacing = read_fields(paths, args.variable)
    where = _names(paths)
    try:
        vario = empirical_variogram(values, spacing, args.bins, args.max_lag)
        fits = fit_models(vario)
    except ValueError as exc:
        raise InputError(f"{where}: {exc} (try other --bins or --max-lag)") from None
    best = best_fit(fits)
    text = render(vario, fits, best, paths, args.variable)
    write_with_plot(
        args.out, text, args.plot, lambda tmp: plot_variogram(tmp, vario, fits, best, args.plot)
    )
    print(
        f"{vario.n_fields} fields, {vario.pairs} pairs in {int(vario.nonempty().sum())} lag "
        f"bins up to {vario.edges[-1]:g} m; best model {best.model}: sill {best.sill:.4g} "
        f"degC^2, range {best.range:.4g} m, nugget {best.nugget:.3g} degC^2; wrote {args.out}"
        + (f" and {args.plot}" if args.plot else "")
    )
    return 0


def read_fields(
    paths: Sequence[Path], variable: str | None
) -> tuple[NDArray[np.float64], tuple[float, float]]:
    """Read the fields ``(n, ny, nx)`` and their grid spacing ``(dx, dy)`` in metres.

    Raises
    ------
    InputError
        An unreadable file or variable (from :func:`fieldsense.io.rasters.read_field`), a
        grid with fewer than 2 cells along x or y, irregular spacing, a grid different from
        the first file's, or a field without any valid cell.
    """
    import numpy as np

    from fieldsense.errors import InputError
    from fieldsense.io.rasters import COORD_TOL, read_field

    arrays = []
    grid: tuple[Any, Any] | None = None
    for path in paths:
        values, x, y = read_field(path, variable)
        if grid is None:
            _check_regular(path, "x", x)
            _check_regular(path, "y", y)
            grid = (x, y)
        elif not all(
            a.shape == b.shape and np.all(np.abs(a - b) <= COORD_TOL)
            for a, b in zip((x, y), grid, strict=True)
        ):
            raise InputError(
                f"{path}: grid {y.size} x {x.size} (y, x) from ({x[0]:g}, {y[0]:g}) m differs "
                f"from {paths[0]}'s {grid[1].size} x {grid[0].size} from "
                f"({grid[0][0]:g}, {grid[1][0]:g}) m; all fields must share one grid"
            )
        if not np.any(np.isfinite(values)):
            raise InputError(f"{path}: the field has no valid cell (all NaN)")
        arrays.append(np.where(np.isfinite(values), values, np.nan))
    assert grid is not None
    x, y = grid
    spacing = ((x[-1] - x[0]) / (x.size - 1), (y[-1] - y[0]) / (y.size - 1))
    return np.stack(arrays), (float(spacing[0]), float(spacing[1]))


def _check_regular(path: Path, name: str, c: NDArray[np.float64]) -> None:
    import numpy as np

    from fieldsense.errors import InputError
    from fieldsense.io.rasters import COORD_TOL

    step = (c[-1] - c[0]) / max(c.size - 1, 1)
    if c.size < 2 or np.max(np.abs(np.diff(c) - step)) > COORD_TOL:
        raise InputError(
            f"{path}: coordinate {name!r} must be a regular grid of at least 2 cells "
            f"(equal steps within {COORD_TOL:g} m)"
        )


def _names(paths: Sequence[Path]) -> str:
    return str(paths[0]) if len(paths) == 1 else f"{paths[0]} and {len(paths) - 1} more"


def render(
    vario: Variogram, fits: Sequence[Fit], best: Fit, paths: Sequence[Path], variable: str | None
) -> str:
    """The output TOML: a comment block with every fit, then the ``[field]`` table."""
    what = f"variable {variable!r}" if variable else "default variable"
    lines = [
        f"# fieldsense variogram: [field] fitted to {vario.n_fields} fields ({what}):",
        *(f"#   {p}" for p in paths),
        f"# Empirical semivariogram: Matheron estimator pooled over the fields, "
        f"{vario.edges.size - 1} bins on [{vario.edges[0]:g}, {vario.edges[-1]:g}] m,",
        f"# {vario.pairs} pairs; pooled mean {vario.mean:.6g} degC, "
        f"variance {vario.variance:.6g} degC^2.",
        "# Fits: weighted least squares, weights = pairs per bin (N_h); best = smallest",
        "# weighted RMS residual sqrt(sum N_h r_h^2 / sum N_h).",
        f"# {'model':<12} {'sill (degC^2)':>14} {'range (m)':>11} {'nugget (degC^2)':>16} "
        f"{'wRMS (degC^2)':>14}",
    ]
    for f in fits:
        note = "  <- best" if f is best else ""
        if f.at_bound:
            note += f"  ({', '.join(f.at_bound)} at bound)"
        lines.append(
            f"# {f.model:<12} {f.sill:>14.6g} {f.range:>11.6g} {f.nugget:>16.6g} "
            f"{f.residual:>14.6g}{note}"
        )
    lines += [
        "# Ranges fitted on a domain about 6 ranges wide run a few per cent short",
        "# (DESIGN section 3).",
        "",
        "[field]",
        f'model = "{best.model}"',
        f"sill = {best.sill!r}",
        f"range = {best.range!r}",
        f"nugget = {best.nugget!r}",
        f"mean = {vario.mean!r}",
        "mean_std = inf",
        "",
    ]
    return "\n".join(lines)


def plot_variogram(
    path: Path, vario: Variogram, fits: Sequence[Fit], best: Fit, name: Path | None = None
) -> None:
    """Fig. 7: empirical points (area by pair count) and every fitted curve, best in bold.

    ``name`` is the intended file name: its suffix picks the format (default PNG).
    """
    import numpy as np

    from fieldsense.errors import InputError
    from fieldsense.viz import figure

    fmt = (name or path).suffix.lstrip(".").lower() or "png"
    keep = vario.nonempty()
    fig, ax = figure(figsize=(6.4, 4.4))
    if fmt not in fig.canvas.get_supported_filetypes():
        raise InputError(f"{name or path}: unknown figure format {fmt!r} (use .png)")
    counts = vario.counts[keep]
    size = 12 + 100 * counts / counts.max()
    ax.scatter(vario.lags[keep], vario.gamma[keep], s=size, color="0.2", label="empirical")
    d = np.linspace(0.0, float(vario.edges[-1]), 400)
    for f in fits:
        is_best = f is best
        ax.plot(
            d,
            f.semivariance(d),
            lw=2.4 if is_best else 1.0,
            ls="-" if is_best else "--",
            zorder=3 if is_best else 2,
            label=f"{f.model}: a = {f.range:.3g} m" + (" (best)" if is_best else ""),
        )
    ax.set_xlabel("lag distance (m)")
    ax.set_ylabel("semivariance (°C²)")
    ax.set_xlim(0.0, float(vario.edges[-1]))
    ax.set_ylim(bottom=0.0)
    ax.set_title(f"variogram of {vario.n_fields} fields (marker area ∝ pairs)")
    ax.legend(fontsize=8)
    fig.savefig(path, format=fmt, dpi=110)
