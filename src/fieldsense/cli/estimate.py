"""``fieldsense estimate``: readings file -> posterior mean and std maps (NetCDF).

Readings are conditioned on in time order, in chunks (each chunk one incremental update),
so memory stays bounded by the solver's state, not by the number of readings. The prior is
built over the area grown to cover every reading's footprint, so a tilted sensor looking
past the border is modelled, not clipped.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fieldsense._version import __version__
from fieldsense.cli.common import (
    add_log_options,
    add_origin_option,
    add_quiet_option,
    command,
    load_config,
    log_options,
    origin_of,
    progress_bar,
)
from fieldsense.config import Config, render
from fieldsense.errors import InputError
from fieldsense.evaluation.metrics import Calibration, calibration, rmse
from fieldsense.gp.fusion import condition_in_chunks, dropped_line, extent, observations, within
from fieldsense.gp.local import LocalPosterior
from fieldsense.gp.posterior import Estimate
from fieldsense.gp.prior import area_from_config, describe, prior_from_config

if TYPE_CHECKING:
    from fieldsense._typing import Progress
    from fieldsense.geometry.geodesy import GeodeticOrigin
    from fieldsense.io.logs import LogOptions
    from fieldsense.io.readings import ReadingsTable

from fieldsense._typing import Array


@dataclass(frozen=True)
class EstimateResult:
    """What ``estimate`` produced, for the report printed by the command line."""

    estimate: Estimate
    report: list[str]
    solver: str
    rmse: float | None
    out: Path
    calibration: Calibration | None = None

    def lines(self) -> list[str]:
        """Human-readable report lines."""
        out = [
            *self.report,
            f"solver: {self.solver}",
            f"mean level: {self.estimate.level:.3f} degC (standard error "
            f"{self.estimate.level_std:.3f} degC)",
            f"posterior std: mean {float(np.mean(self.estimate.std)):.3f} degC, "
            f"max {float(np.max(self.estimate.std)):.3f} degC",
        ]
        if self.rmse is not None:
            out.append(f"RMSE against truth: {self.rmse:.3f} degC")
        if self.calibration is not None:
            out.append(self.calibration.line())
        out.append(f"wrote {self.out}")
        return out


def read_inputs(
    cfg: Config,
    readings: Path,
    nodes: Path | None,
    truth: Path | None,
    log: LogOptions | None,
    values: Path | None = None,
) -> tuple[ReadingsTable, list[str], Array | None]:
    """The readings (static poses from ``nodes`` when given; values from the ``values`` CSV
    when given), their report, and the truth."""
    from fieldsense.evaluation.scoring import with_node_poses
    from fieldsense.io.logs import read_log
    from fieldsense.io.rasters import read_field
    from fieldsense.io.tables import read_nodes

    area = area_from_config(cfg)
    table, report = read_log(readings, log, area=area, values=values)
    if len(table) == 0:
        raise InputError(f"{readings}: no usable readings ({'; '.join(report.lines())})")
    refuse_below_ground(table, readings, report.format)
    truth_values = read_field(truth, area=area)[0] if truth is not None else None
    if truth_values is not None and not np.any(np.isfinite(truth_values)):
        raise InputError(f"{truth}: the truth field has no finite values to score against")
    if nodes is not None:
        ids, poses = read_nodes(nodes, area)
        table = with_node_poses(table, ids, poses, str(nodes))
    return table, report.lines(), truth_values


def refuse_below_ground(table: ReadingsTable, readings: Path, kind: str) -> None:
    """Refuse mobile readings at or below the ground (z <= 0), naming the first one, its
    time and height, and the option that moves a log's heights onto the ground."""
    mobile = np.flatnonzero(table.node == "")
    low = mobile[~(table.position[mobile, 2] > 0)]
    if not low.size:
        return
    i = int(low[0])
    fix = (
        "the file's z must be the height above the ground"
        if kind == "csv"
        else "if the log's heights are above another level (say the take-off point or mean sea "
        "level), give the ground's position in the log's frame with --local-origin X Y Z"
    )
    raise InputError(
        f"{readings}: reading {i} (t = {table.t[i]:.3f} s) has the sensor at "
        f"z = {table.position[i, 2]:.3f} m, not above the ground (z > 0); {low.size} of "
        f"{mobile.size} mobile readings are not; {fix}"
    )


def score_from_files(
    cfg: Config,
    readings: Path,
    out_dir: Path,
    *,
    truth: Path,
    nodes: Path | None = None,
    log: LogOptions | None = None,
    start: float | None = None,
    values: Path | None = None,
) -> list[str]:
    """``estimate --out DIR/``: score a flight over time.

    See :mod:`fieldsense.evaluation.scoring`.
    """
    from fieldsense.evaluation.scoring import score_flight

    table, report, truth_values = read_inputs(cfg, readings, nodes, truth, log, values)
    assert truth_values is not None
    score = score_flight(
        cfg,
        table,
        truth_values,
        out_dir,
        start=start,
        where=str(readings),
        attrs={"readings": str(readings), "truth": str(truth)},
        announce=announce,
    )
    return [*report, *score.lines()]


def estimate_from_files(
    cfg: Config,
    readings: Path,
    out: Path,
    *,
    nodes: Path | None = None,
    truth: Path | None = None,
    log: LogOptions | None = None,
    origin: GeodeticOrigin | None = None,
    progress: Progress | None = None,
    values: Path | None = None,
) -> EstimateResult:
    """Read, fuse, predict and write; see the module docstring.

    ``origin``: the WGS 84 position of the area's corner, written as the file's grid mapping;
    ``progress(readings conditioned on, readings)``; ``values``: a ``t,value`` CSV of
    readings logged apart from the poses of the ``readings`` log.
    """
    from fieldsense.io.rasters import write_fields

    area = area_from_config(cfg)
    table, report, truth_values = read_inputs(cfg, readings, nodes, truth, log, values)
    obs = observations(table.poses(), table.value, cfg, str(readings))
    obs, keep = within(obs, area, cfg.area.margin)
    if not np.all(keep):
        announce(dropped_line(int(np.sum(~keep)), cfg.area.margin))
    if len(obs) == 0:
        raise InputError(f"{readings}: no reading lies within [area].margin of the area")
    lower, upper = extent([obs.footprint], area)
    order = np.argsort(table.t[keep], kind="stable")
    prior = prior_from_config(cfg, lower, upper)
    solver = describe(prior)
    announce(solver)  # stated before the work, and in the file
    reach = prior.reach_note(obs.footprint.centres()) if isinstance(prior, LocalPosterior) else None
    if reach is not None:
        announce(reach)  # stated before the work, and in the file
    note = prior.floor_note(cfg.sensor.noise_std)  # stated before the work, and in the file
    if note is not None:
        print(f"fieldsense estimate: {note}", file=sys.stderr)
    post = condition_in_chunks(prior, obs[order], progress)
    est = post.predict(area)
    score = rmse(est.mean, truth_values) if truth_values is not None else None
    variables = {"mean": est.mean, "std": est.std}
    if truth_values is not None:
        variables |= {"truth": truth_values, "error": est.mean - truth_values}
    attrs: dict[str, str | float | int] = {
        "title": "fieldsense posterior estimate",
        "fieldsense_version": __version__,
        "config": render(cfg),
        "readings": str(readings),
        "readings_used": len(obs),
        "solver": type(post).__name__,
        "solver_description": solver if reach is None else f"{solver}; {reach}",
        "mean_level_degC": est.level,
    }
    calib = None
    if truth_values is not None:
        calib = calibration(est.mean, est.std, truth_values, cfg.field.nugget)
    if score is not None and calib is not None:
        attrs["rmse_degC"] = score
        if np.isfinite(calib.crps):
            attrs["crps_degC"] = calib.crps
        for p, c in calib.coverage.items():
            attrs[f"coverage_{100 * p:.0f}"] = c
    if note is not None:
        attrs["noise_floor"] = note
    write_fields(out, area, variables, attrs=attrs, origin=origin)
    return EstimateResult(est, report, type(post).__name__, score, out, calib)


def announce(line: str) -> None:
    """Print ``line`` (the solver, readings dropped) before the work it describes starts."""
    print(line, flush=True)


HELP = "fuse readings into mean and std maps (NetCDF)"


def add_parser(sub: Any) -> None:
    """Register the subcommand."""
    c = command(sub, "estimate", HELP)
    _options(c)
    c.set_defaults(func=run)


def _options(c: argparse.ArgumentParser) -> None:
    c.add_argument(
        "--readings",
        type=Path,
        required=True,
        help="readings CSV: t (s), x, y, z (m), value (degC), optional attitude, node; or a "
        "flight log: ROS 1/2 bag, PX4 ULog (.ulg), ArduPilot DataFlash (.bin)",
    )
    c.add_argument(
        "--nodes", type=Path, help="static nodes CSV: poses for readings whose `node` is set"
    )
    c.add_argument("--truth", type=Path, help="truth field (NetCDF) to score against (RMSE)")
    c.add_argument(
        "--out",
        required=True,
        help="output NetCDF with mean and std; or a folder (ending in / or "
        "existing) to score the flight over time against --truth: "
        "estimate.nc, rmse.csv and figures",
    )
    c.add_argument(
        "--start",
        type=float,
        metavar="S",
        help="scoring: time (s) of the first evaluation (default: the first mobile reading)",
    )
    c.add_argument(
        "--values",
        type=Path,
        metavar="CSV",
        help="readings logged apart from the poses: a CSV with t (s, on the --readings log's "
        "clock, shifted by --clock-offset) and value (degC); --readings then gives the poses",
    )
    add_origin_option(c)
    add_quiet_option(c)
    add_log_options(c)


def run(args: argparse.Namespace) -> int:
    """Estimate (or score) from the files named on the command line."""
    import os

    from fieldsense.cli.estimate import estimate_from_files, score_from_files

    cfg = load_config(args)
    if args.start is not None and not np.isfinite(args.start):
        raise InputError(f"--start: must be a finite time (s), got {args.start}")
    out = Path(args.out)
    if args.out.endswith(("/", os.sep)) or out.is_dir():
        if args.truth is None:
            raise InputError(f"--truth: scoring into the folder {out} needs the truth field")
        if args.origin is not None:
            raise InputError("--origin: only for an output NetCDF file (--out FILE.nc)")
        lines = score_from_files(
            cfg,
            args.readings,
            out,
            truth=args.truth,
            nodes=args.nodes,
            log=log_options(args),
            start=args.start,
            values=args.values,
        )
    else:
        if args.start is not None:
            raise InputError("--start: only for scoring into a folder (--out DIR/)")
        log, origin = log_options(args), origin_of(args)
        with progress_bar(args, "estimate: readings") as progress:
            result = estimate_from_files(
                cfg,
                args.readings,
                out,
                nodes=args.nodes,
                truth=args.truth,
                log=log,
                origin=origin,
                progress=progress,
                values=args.values,
            )
        lines = result.lines()
    for line in lines:
        print(line)
    return 0
