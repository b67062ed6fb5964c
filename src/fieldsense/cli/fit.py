"""``fieldsense fit CONFIG --readings FILE [--nodes nodes.csv] --out model.toml`` (issue 13).

Fits every covariance model's sill, range and white variance to the readings by maximum
marginal likelihood (:mod:`fieldsense.calibration.fit`), with the mean profiled out (or
known, when the configuration says ``mean_std = 0``), and writes the best model by
BIC as the ``[field]`` table, as ``fieldsense variogram`` does; a comment block lists every
model side by side with its range interval. The readings are read as ``estimate`` reads
them (CSV or flight logs; ``--nodes`` gives the static nodes' poses), with the configured
sensor.

Readings see the nugget and the sensor's noise alike, so only their sum (the white
variance) is fitted: the written ``nugget`` is the white variance minus ``[sensor]
noise_std^2``, or 0 with a note when the readings are quieter than the configured noise.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fieldsense.cli.common import add_log_options, command, load_config, log_options

if TYPE_CHECKING:
    from fieldsense.calibration.fit import FitOptions, ModelFit, Problem

HELP = "fit the field's statistics to readings by maximum marginal likelihood; write [field]"
MODELS = ("gaussian", "exponential", "matern32", "matern52", "spherical")


def add_parser(sub: Any) -> None:
    """Register the subcommand."""
    c = command(sub, "fit", HELP)
    c.add_argument(
        "--readings",
        type=Path,
        required=True,
        help="readings CSV or flight log, as for `fieldsense estimate`",
    )
    c.add_argument("--nodes", type=Path, help="static nodes CSV: poses of readings with `node`")
    c.add_argument("--out", type=Path, required=True, help="TOML file with the [field] table")
    c.add_argument(
        "--models",
        nargs="+",
        choices=MODELS,
        default=list(MODELS),
        help="covariance models to fit (default: all five)",
    )
    c.add_argument(
        "--solver",
        choices=["auto", "dense", "spectral"],
        default="auto",
        help="likelihood solver (auto: dense up to 1500 distinct readings, else spectral "
        "for the Gaussian and Matérn 5/2 models)",
    )
    c.add_argument("--restarts", type=int, default=4, help="starting ranges (default 4)")
    c.add_argument(
        "--range-bounds",
        type=float,
        nargs=2,
        metavar=("LO", "HI"),
        help="search bounds of the range in m (default 0.02 and 2 times the area's larger side)",
    )
    c.add_argument(
        "--nonstationary",
        type=int,
        nargs=2,
        metavar=("KY", "KX"),
        help="also fit the best model with an amplitude on a KY x KX grid of control points "
        "over the area (exact, dense; readings subsampled to its memory cap), and write it "
        "as [field] amplitude when BIC prefers it",
    )
    add_log_options(c)
    c.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Read, fit every model, write the best; returns 0."""
    from fieldsense.calibration.fit import FitOptions
    from fieldsense.errors import InputError
    from fieldsense.io.tables import atomic_path

    cfg = load_config(args)
    if args.restarts < 1:
        raise InputError(f"--restarts: must be >= 1, got {args.restarts}")
    problem = read_problem(args)
    mean = None if cfg.field.estimate_mean else cfg.field.mean
    opts = FitOptions(
        restarts=args.restarts, solver=args.solver, mean=mean, tolerance=cfg.solver.tolerance
    )
    opts = _fit_tolerance(opts)
    print(
        f"fitting {len(args.models)} models to {problem.data.n} readings "
        f"({len(problem.data.values)} distinct footprints), mean "
        + ("profiled (GLS)" if mean is None else f"known ({mean:g} degC)")
    )
    fits, skipped = [], []
    for name in args.models:
        try:
            fits.append(_fit(name, problem, opts))
        except ValueError as exc:  # neither solver can serve this model on these readings
            skipped.append(f"{name}: not fitted: {exc}")
            print(skipped[-1])
            continue
        print(summary_line(fits[-1]))
    if not fits:
        raise InputError(f"{args.readings}: no model could be fitted ({'; '.join(skipped)})")
    best = min(fits, key=lambda f: f.bic)
    text = render(fits, best, problem, cfg.sensor.noise_std, args.readings, skipped)
    if args.nonstationary is not None:
        text = _nonstationary(args, cfg, best, problem, mean, text)
    with atomic_path(args.out) as tmp:
        tmp.write_text(text, encoding="utf-8")
    for note in notes(best, cfg.sensor.noise_std):
        print(note)
    close = [f.model for f in fits if f is not best and f.bic - best.bic < 2.0]
    if close:  # Kass & Raftery (1995): a BIC difference below 2 is not worth more than a mention
        print(f"note: BIC does not tell {best.model} from {', '.join(close)} (difference < 2)")
    print(f"best model by BIC: {best.model}; wrote {args.out}")
    return 0


def _fit_tolerance(opts: FitOptions) -> FitOptions:
    """The fitting basis' tolerance: the solver's, but no tighter than 1e-4 of the sill."""
    from dataclasses import replace

    return replace(opts, tolerance=max(opts.tolerance, 1e-4))


def _fit(name: str, problem: Problem, opts: FitOptions) -> ModelFit:
    from fieldsense.calibration.fit import fit_model

    return fit_model(name, problem, opts)


def read_problem(args: argparse.Namespace) -> Problem:
    """The readings of ``--readings`` (and ``--nodes``), grouped, with extent and bounds."""
    import numpy as np

    from fieldsense.calibration.fit import Bounds, Problem, default_bounds
    from fieldsense.calibration.likelihood import group_repeats
    from fieldsense.cli.estimate import read_inputs
    from fieldsense.errors import InputError
    from fieldsense.gp.fusion import extent, observations
    from fieldsense.gp.prior import area_from_config

    cfg = load_config(args)
    area = area_from_config(cfg)
    table, _, _ = read_inputs(cfg, args.readings, args.nodes, None, log_options(args))
    obs = observations(table.poses(), table.value, cfg, str(args.readings))
    if len(obs) < 4:
        raise InputError(f"{args.readings}: {len(obs)} readings; a fit needs at least 4")
    data = group_repeats(obs)
    lower, upper = extent([obs.footprint], area)
    side = float(max(cfg.area.size))
    bounds = default_bounds(data.values, side, cfg.sensor.noise_std**2)
    if args.range_bounds is not None:
        lo, hi = args.range_bounds
        if not 0 < lo < hi < math.inf:
            raise InputError(f"--range-bounds: need 0 < LO < HI (m), got {lo:g} {hi:g}")
        bounds = Bounds(bounds.sill, (lo, hi), bounds.white)
    if not np.all(np.isfinite(data.values)):
        raise InputError(f"{args.readings}: non-finite reading values")
    return Problem(data, lower, upper, bounds, side)


def summary_line(f: ModelFit) -> str:
    """One line per model: estimates, interval, likelihood, cost."""
    lo, hi = f.range_interval
    bound = f"  ({', '.join(f.at_bound)} at bound)" if f.at_bound else ""
    prior = f"  [range prior {f.prior}]" if f.prior else ""
    return (
        f"{f.model:<12} sill {f.sill:9.4g} degC^2  range {f.range:7.4g} m "
        f"[{lo:.3g}, {hi:.3g}] ({f.interval_kind})  white {f.white:8.3g} degC^2  "
        f"logL {f.log_likelihood:11.3f}  BIC {f.bic:11.3f}  {f.evaluations} evaluations, "
        f"{f.solver}{bound}{prior}"
    )


def notes(best: ModelFit, noise_std: float) -> list[str]:
    """Warnings a user must see about the chosen fit."""
    out = []
    if best.prior:
        lo, hi = best.range_interval
        out.append(
            f"note: the readings do not identify the range (95 % profile interval "
            f"[{lo:.3g}, {hi:.3g}] m reaches a search bound); the written range is the "
            f"maximum a posteriori under the weakly-informative prior {best.prior}"
        )
    se = float(best.se[2]) if math.isfinite(float(best.se[2])) else 0.0
    if best.white * math.exp(2.0 * se) < noise_std**2:  # below by more than 2 standard errors
        out.append(
            f"note: the white variance {best.white:.3g} degC^2 is below [sensor] noise_std^2 "
            f"= {noise_std**2:.3g} degC^2: nugget 0, and the readings suggest noise_std "
            f"~ {math.sqrt(best.white):.3g} degC"
        )
    if best.at_bound:
        out.append(f"note: {', '.join(best.at_bound)} ended at a search bound")
    return out


def render(
    fits: list[ModelFit],
    best: ModelFit,
    problem: Problem,
    noise_std: float,
    source: Path,
    skipped: list[str] | None = None,
) -> str:
    """The output TOML: every model's fit as comments, then the best's ``[field]`` table."""
    nugget = max(best.white - noise_std**2, 0.0)
    lines = [
        f"# fieldsense fit: [field] by maximum marginal likelihood (type II) of "
        f"{problem.data.n} readings",
        f"#   {source}",
        f"# ({len(problem.data.values)} distinct footprints; repeats of a footprint merged "
        "exactly). Mean " + ("profiled (GLS)." if best.mean_se > 0 else "known."),
        "# white = nugget + noise_std^2 per reading (readings cannot tell them apart);",
        f"# nugget = white - noise_std^2 with [sensor] noise_std = {noise_std:g} degC.",
        "# Range interval: 95 %, profile likelihood (dense) or Wald on log range.",
        f"# {'model':<12} {'sill':>10} {'range (m)':>10} {'95 % range':>19} "
        f"{'white':>9} {'logL':>12} {'BIC':>12}",
    ]
    for f in fits:
        lo, hi = f.range_interval
        mark = "  <- best (BIC)" if f is best else ""
        if f.prior:
            mark += f"  (range prior {f.prior})"
        if f.at_bound:
            mark += f"  ({', '.join(f.at_bound)} at bound)"
        lines.append(
            f"# {f.model:<12} {f.sill:>10.5g} {f.range:>10.5g} [{lo:>8.4g}, {hi:>8.4g}] "
            f"{f.white:>9.4g} {f.log_likelihood:>12.4f} {f.bic:>12.4f}{mark}"
        )
    lines += [f"# {line}" for line in skipped or []]
    lines += [
        f"# mean {best.mean:.6g} degC, standard error {best.mean_se:.3g} degC",
        "",
        "[field]",
        f'model = "{best.model}"',
        f"sill = {best.sill!r}",
        f"range = {best.range!r}",
        f"nugget = {nugget!r}",
        f"mean = {best.mean!r}",
        f"mean_std = {'inf' if best.mean_se > 0 else '0.0'}",
        "",
    ]
    return "\n".join(lines)


def _nonstationary(
    args: argparse.Namespace, cfg: Any, best: ModelFit, problem: Problem, mean: float | None,
    text: str,
) -> str:  # fmt: skip
    """Fit ``best.model`` with an amplitude grid beside the stationary model; the output
    text with the comparison, and with ``amplitude`` in ``[field]`` when BIC prefers it."""
    import numpy as np

    from fieldsense.calibration.nonstationary import compare, subset_size
    from fieldsense.errors import InputError

    ky, kx = args.nonstationary
    if not (1 <= ky <= 16 and 1 <= kx <= 16):
        raise InputError(f"--nonstationary: KY and KX must be in 1..16, got {ky} {kx}")
    data = problem.data
    keep = subset_size(data.footprint.weights.shape[1])
    if len(data.values) > keep:
        print(
            f"note: the nonstationary fit is exact (dense): it uses a random {keep} of the "
            f"{len(data.values)} distinct footprints, and so does its stationary twin"
        )
    upper = (float(cfg.area.size[0]), float(cfg.area.size[1]))
    noise = cfg.sensor.noise_std**2
    try:
        cmp = compare(best.model, data, (0.0, 0.0), upper, (ky, kx), mean, noise)
    except ValueError as exc:
        raise InputError(f"{args.readings}: the nonstationary fit failed: {exc}") from None
    rows = [("stationary", cmp.stationary), (f"amplitude {ky}x{kx}", cmp.nonstationary)]
    lines = [
        f"# nonstationary check of {best.model} on {cmp.used} of {cmp.total} footprints "
        "(same code for both rows):",
    ]
    for label, f in rows:
        line = (
            f"{label:<16} range {f.range:7.4g} m  white {f.white:8.3g} degC^2  "
            f"logL {f.loglik:11.3f}  BIC {f.bic:11.3f}  ({f.params} parameters)"
        )
        print(line)
        lines.append(f"#   {line}")
    verdict = (
        f"BIC prefers the amplitude model by {-cmp.delta_bic:.1f}"
        if cmp.delta_bic < 0
        else f"BIC prefers the stationary model by {cmp.delta_bic:.1f}; no amplitude written"
    )
    print(verdict)
    lines.append(f"#   {verdict}")
    head, sep, table = text.partition("[field]")
    if cmp.delta_bic >= 0:
        return head + "\n".join(lines) + "\n\n" + sep + table
    f = cmp.nonstationary
    amp = np.exp(f.amplitude.log_values)
    grid = "[" + ", ".join("[" + ", ".join(f"{v:.6g}" for v in row) + "]" for row in amp) + "]"
    table = (
        f'\nmodel = "{f.name}"\nsill = {f.amplitude.maximum**2!r}\nrange = {f.range!r}\n'
        f"nugget = {max(f.white - noise, 0.0)!r}\nmean = {f.mean!r}\n"
        f"mean_std = {'inf' if f.mean_se > 0 else '0.0'}\n"
        f"amplitude = {grid}  # degC, rows along y; sill = the largest squared (unused)\n"
    )
    return head + "\n".join(lines) + "\n\n" + sep + table
