"""``fieldsense estimate``: readings file -> posterior mean and std maps (NetCDF).

Readings are conditioned on in time order, in chunks (each chunk one incremental update),
so memory stays bounded by the solver's state, not by the number of readings. The prior is
built over the area grown to cover every reading's footprint, so a tilted sensor looking
past the border is modelled, not clipped.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from fieldsense import __version__
from fieldsense.config import Config, render
from fieldsense.errors import InputError
from fieldsense.geometry import Area
from fieldsense.gp import area_from_config, prior_from_config, sensor_from_config
from fieldsense.posterior import Estimate, Posterior
from fieldsense.readings import Readings
from fieldsense.sensors import Footprint
from fieldsense.workflow import rmse

if TYPE_CHECKING:
    from fieldsense.io.logs import LogOptions
    from fieldsense.io.readings import ReadingsTable

Array = NDArray[np.float64]

CHUNK = 2000


@dataclass(frozen=True)
class EstimateResult:
    """What ``estimate`` produced, for the report printed by the command line."""

    estimate: Estimate
    report: list[str]
    solver: str
    rmse: float | None
    out: Path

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
        out.append(f"wrote {self.out}")
        return out


def observations(table: ReadingsTable, cfg: Config, where: str) -> Readings:
    """The readings of ``table`` as functionals of the field, with the configured sensor."""
    sensor = sensor_from_config(cfg)
    try:
        fp = sensor.footprint(table.poses())
    except ValueError as exc:
        raise InputError(f"{where}: {exc}") from None
    return Readings(fp, np.full(len(fp), sensor.noise_std**2), table.value)


def extent(parts: list[Footprint], area: Area) -> tuple[Array, Array]:
    """Corners (m) of the area grown to every footprint node with weight."""
    pts = np.concatenate([p.points[p.weights > 0] for p in parts] + [np.zeros((0, 2))])
    lower, upper = np.zeros(2), np.asarray(area.size, dtype=float)
    if len(pts):
        lower, upper = np.minimum(pts.min(axis=0), lower), np.maximum(pts.max(axis=0), upper)
    return lower - 1e-6, upper + 1e-6


def condition_in_chunks(post: Posterior, obs: Readings) -> Posterior:
    """``post`` conditioned on ``obs`` in order, :data:`CHUNK` readings per update."""
    for k in range(0, len(obs), CHUNK):
        post = post.condition(obs[k : k + CHUNK])
    return post


def read_inputs(
    cfg: Config,
    readings: Path,
    nodes: Path | None,
    truth: Path | None,
    log: LogOptions | None,
) -> tuple[ReadingsTable, list[str], Array | None]:
    """The readings (static poses from ``nodes`` when given), their report, and the truth."""
    from fieldsense.io.logs import read_log
    from fieldsense.io.rasters import read_field
    from fieldsense.io.tables import read_nodes
    from fieldsense.scoring import with_node_poses

    area = area_from_config(cfg)
    table, report = read_log(readings, log, area=area)
    if len(table) == 0:
        raise InputError(f"{readings}: no usable readings ({'; '.join(report.lines())})")
    truth_values = read_field(truth, area=area)[0] if truth is not None else None
    if nodes is not None:
        ids, poses = read_nodes(nodes, area)
        table = with_node_poses(table, ids, poses, str(nodes))
    return table, report.lines(), truth_values


def score_from_files(
    cfg: Config,
    readings: Path,
    out_dir: Path,
    *,
    truth: Path,
    nodes: Path | None = None,
    log: LogOptions | None = None,
    start: float | None = None,
) -> list[str]:
    """``estimate --out DIR/``: score a flight over time (see :mod:`fieldsense.scoring`)."""
    from fieldsense.scoring import score_flight

    table, report, truth_values = read_inputs(cfg, readings, nodes, truth, log)
    assert truth_values is not None
    score = score_flight(
        cfg,
        table,
        truth_values,
        out_dir,
        start=start,
        where=str(readings),
        attrs={"readings": str(readings), "truth": str(truth)},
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
) -> EstimateResult:
    """Read, fuse, predict and write; see the module docstring."""
    from fieldsense.io.rasters import write_fields

    area = area_from_config(cfg)
    table, report, truth_values = read_inputs(cfg, readings, nodes, truth, log)
    obs = observations(table, cfg, str(readings))
    lower, upper = extent([obs.footprint], area)
    order = np.argsort(table.t, kind="stable")
    post = condition_in_chunks(prior_from_config(cfg, lower, upper), obs[order])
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
        "mean_level_degC": est.level,
    }
    if score is not None:
        attrs["rmse_degC"] = score
    write_fields(out, area, variables, attrs=attrs)
    return EstimateResult(est, report, type(post).__name__, score, out)
