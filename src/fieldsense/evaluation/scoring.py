"""Scoring a flight: the estimate over time against a ground truth (paper Figs. 9-12).

:func:`score_flight` takes the readings of one flight (a
:class:`~fieldsense.io.readings.ReadingsTable`), the truth on the area's grid and a folder,
and writes there

``estimate.nc``
    final ``mean``, ``std``, ``truth``, ``error = mean - truth`` and ``static_std`` on
    ``(y, x)``; ``rmse``, ``mean_std`` and ``mobile_readings`` on ``time`` (s since the
    flight's start); the configuration and the conventions below as attributes.
``rmse.csv``
    ``t_s, rmse_degC, mean_std_degC, mobile_readings`` at the evaluation times.
``rmse.png``, ``trajectory.png``, ``maps.png``
    the figures of :mod:`fieldsense.evaluation.plots`.

Definitions and decisions
-------------------------
- **Static and mobile**: rows with a ``node`` id are static nodes; the rest is the mobile
  node, taken in time order. Static nodes are placed before the flight (paper, Fig. 9: "before
  time zero"): all their readings condition the estimate first, whatever their time stamps.
- **Evaluation times** ``tau_k = start + k dt`` with ``dt = platform.decision_period_s``,
  from ``k = 0`` while ``tau_k`` is at most the last mobile reading's time, plus that last
  time when it is not on the grid of steps. ``start`` defaults to the first mobile reading's
  time. The estimate at ``tau`` uses every static reading and the mobile readings taken at or
  before ``tau`` (within 1 ns); ``t_s = tau - start``.
- **RMSE** ``sqrt(mean over cells (mean - truth)^2)`` on the area's grid (degC), the mean
  being the posterior mean of the smooth field (with the constant mean's posterior level
  under its ``field.mean_std`` prior). Cells where the truth is NaN (a mosaic's uncovered cells) are
  left out of the RMSE and of ``mean_std``, and are NaN in ``error``.
- **mean_std** is the posterior std averaged over the scored cells in the quadratic sense,
  ``sqrt(mean over cells std^2)`` (degC), ``std`` including the mean level's uncertainty as
  in :meth:`~fieldsense.gp.posterior.Posterior.predict`. It is the RMSE the posterior expects
  of itself (``E[RMSE^2]`` equals it squared when the model is right), so it is the band of
  ``rmse.png``: one flight has no run-to-run spread, unlike Figs. 8-9.
- **static_std** is :meth:`~fieldsense.gp.posterior.Posterior.prior_std` after the static
  readings only (mean treated as known, Eq. 5): the "posterior variance of the static
  network" over which Figs. 11-12 draw the trajectory (as a std, degC).
- **Efficiency**: the readings between two evaluation times are one incremental
  ``condition`` (in chunks of :data:`fieldsense.estimate.CHUNK`); nothing is refitted. For
  the spectral solver each evaluation costs ``O(M^2)`` (see ``_GridScore``); the
  nearest-neighbour solver keeps its grid blocks' factors between evaluations and grows
  only those the new readings enter (:mod:`fieldsense.gp.blocks`); other solvers evaluate
  with ``predict``.
- **Prior extent**: as ``fieldsense estimate``, the area grown to cover every reading's
  footprint.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fieldsense._typing import Array
from fieldsense.config import Config
from fieldsense.errors import InputError
from fieldsense.evaluation.flight import FlightScore
from fieldsense.geometry.area import Area
from fieldsense.geometry.poses import Poses
from fieldsense.gp.fusion import (
    CHUNK,
    condition_in_chunks,
    dropped_line,
    extent,
    observations,
    within,
)
from fieldsense.gp.local import LocalPosterior
from fieldsense.gp.posterior import Posterior
from fieldsense.gp.prior import area_from_config, describe, prior_from_config
from fieldsense.gp.spectral import SpectralBasis, SpectralPosterior
from fieldsense.io.readings import ReadingsTable
from fieldsense.sensing.readings import Readings

PriorFactory = Callable[[Array, Array], Posterior]
"""``prior(lower, upper) -> Posterior``: the prior over the rectangle of corners (m)."""

TIME_TOL = 1e-9
"""s: a reading at most this much after an evaluation time counts as taken by then."""
FILES = ("estimate.nc", "rmse.csv", "rmse.png", "trajectory.png", "maps.png")


def with_node_poses(
    table: ReadingsTable, ids: list[str], poses: Poses, where: str = "nodes"
) -> ReadingsTable:
    """``table`` with each static row's position and facing taken from its node's pose.

    Raises
    ------
    InputError
        A row naming a node id that ``ids`` lacks (``where`` names the nodes file).
    """
    index = {str(i): k for k, i in enumerate(ids)}
    position, facing = table.position.copy(), table.facing.copy()
    for row in np.flatnonzero(table.node != ""):
        name = str(table.node[row])
        if name not in index:
            raise InputError(f"{where}: no static node {name!r}, which the readings name")
        position[row] = poses.position[index[name]]
        facing[row] = poses.facing[index[name]]
    return ReadingsTable(table.t, position, facing, table.value, table.node)


def evaluation_times(first: float, last: float, step: float) -> Array:
    """``first + k step`` up to ``last`` (within :data:`TIME_TOL`), plus ``last`` (s)."""
    n = int(np.floor((last - first) / step + TIME_TOL)) if last > first else 0
    taus = first + step * np.arange(n + 1)
    if last - taus[-1] > TIME_TOL:
        taus = np.append(taus, last)
    return np.asarray(taus, dtype=float)


class _GridScore:
    """Posterior mean map and mean variance over the scored cells; the spectral solver's
    Gram matrix of the basis over those cells is computed once per basis."""

    def __init__(self, area: Area, cells: NDArray[np.bool_]) -> None:
        self.area, self.cells = area, cells
        self._gram: tuple[SpectralBasis, Array] | None = None

    def __call__(self, post: Posterior) -> tuple[Array, float]:
        gram = None
        if isinstance(post, SpectralPosterior):
            if self._gram is None or self._gram[0] is not post.basis:
                self._gram = (post.basis, post.basis.gram(self.area, self.cells))
            gram = self._gram[1]
        return post.predict_mean(self.area), post.mean_variance(self.area, self.cells, gram)


def evaluate_flight(
    cfg: Config,
    readings: ReadingsTable,
    truth: ArrayLike,
    *,
    prior: PriorFactory | None = None,
    start: float | None = None,
    where: str = "readings",
    announce: Callable[[str], None] | None = None,
) -> FlightScore:
    """Condition on a flight's readings over time and score each step against ``truth``.

    Parameters
    ----------
    cfg
        The configuration (area, field model, sensor, ``platform.decision_period_s``).
    readings
        Static (``node`` set) and mobile readings; positions in m, values in degC.
    truth
        ``(ny, nx)`` ground truth on the area's grid (degC).
    prior
        ``prior(lower, upper)``; default :func:`fieldsense.gp.prior_from_config`.
    start
        The flight's start (s, the readings' clock); default the first mobile reading.
    where
        Name of the readings' source, for error messages.
    announce
        Called with the solver's one-line description (:func:`fieldsense.gp.prior.describe`)
        before any reading is conditioned on, and with the count of readings dropped by
        ``[area].margin``.

    Returns
    -------
    FlightScore
        See the module docstring for every definition.
    """
    area = area_from_config(cfg)
    truth = np.asarray(truth, dtype=float)
    if truth.shape != area.shape:
        raise InputError(
            f"truth has shape {truth.shape}; the area's grid needs {area.shape} (y, x)"
        )
    if not np.any(np.isfinite(truth)):
        raise InputError("truth has no finite cell to score against")
    if len(readings) == 0:
        raise InputError(f"{where}: no readings to score")
    static, mobile = _split(readings)
    margin = cfg.area.margin
    parts_s, keep_s = _observations(static, cfg, area, where)
    parts_m, keep_m = _observations(mobile, cfg, area, where)
    dropped = int(np.sum(~keep_s) + np.sum(~keep_m))
    if dropped and announce is not None:
        announce(dropped_line(dropped, margin))
    static, mobile = static.take(np.flatnonzero(keep_s)), mobile.take(np.flatnonzero(keep_m))
    if len(mobile) == 0 and len(static) == 0:
        raise InputError(f"{where}: no reading lies within [area].margin of the area")
    corners = np.array([extent([p.footprint], area) for p in parts_s + parts_m])
    lower, upper = corners[:, 0].min(axis=0), corners[:, 1].max(axis=0)  # extent() of all
    obs_s, obs_m = Readings.concat(parts_s), Readings.concat(parts_m)
    make = prior or (lambda lo, hi: prior_from_config(cfg, lo, hi))
    post = make(lower, upper)
    if announce is not None:
        announce(describe(post))
        if isinstance(post, LocalPosterior):  # the reach at the end of the flight
            centres = Readings.concat([obs_s, obs_m]).footprint.centres()
            reach = post.reach_note(centres)
            if reach is not None:
                announce(reach)
    post = condition_in_chunks(post, obs_s)
    static_std = post.prior_std(area)
    t0 = float(start) if start is not None else float((mobile.t if len(mobile) else static.t)[0])
    taus = evaluation_times(
        t0, float(mobile.t[-1]) if len(mobile) else t0, cfg.platform.decision_period_s
    )
    post, curves = _over_time(post, obs_m, mobile.t, taus, truth, area)
    ids, first = np.unique(static.node, return_index=True)
    return FlightScore(
        area=area,
        t=taus - t0,
        rmse=curves[:, 0],
        mean_std=curves[:, 1],
        mobile_readings=curves[:, 2].astype(int),
        estimate=post.predict(area),
        truth=truth,
        static_std=static_std,
        path=mobile.position.copy(),
        nodes=static.position[first].reshape(-1, 3),
        node_ids=tuple(str(i) for i in ids),
        start=t0,
        solver=type(post).__name__,
        static_readings=len(static),
    )


def _over_time(
    post: Posterior, obs: Readings, t: Array, taus: Array, truth: Array, area: Area
) -> tuple[Posterior, Array]:
    """Condition on the readings up to each time; ``(k, 3)`` RMSE, mean std, readings used."""
    cells = np.isfinite(truth)
    grid = _GridScore(area, cells)
    curves, done = np.zeros((len(taus), 3)), 0
    for k, tau in enumerate(taus):
        upto = int(np.searchsorted(t, tau + TIME_TOL, side="right"))
        post, done = condition_in_chunks(post, obs[done:upto]), upto
        mean, var = grid(post)
        rmse = np.sqrt(np.mean((mean[cells] - truth[cells]) ** 2))
        curves[k] = (rmse, np.sqrt(max(var, 0.0)), done)
    return post, curves


def _observations(
    table: ReadingsTable, cfg: Config, area: Area, where: str
) -> tuple[list[Readings], NDArray[np.bool_]]:
    """The table's rows as readings (:func:`~fieldsense.gp.fusion.observations`) within
    ``[area].margin`` (:func:`~fieldsense.gp.fusion.within`), computed :data:`CHUNK` rows at
    a time so that the footprints' temporaries stay small: the kept readings of each chunk,
    and the mask of the rows kept. A refusal names the row of the whole table."""
    chunks = [np.arange(k, min(k + CHUNK, len(table))) for k in range(0, len(table), CHUNK)]
    parts, keep = [], []
    for rows in chunks or [np.arange(0)]:
        part = table.take(rows)
        try:
            obs = observations(part.poses(), part.value, cfg, where)
        except InputError:  # the same refusal, with the row and counts of the whole table
            observations(table.poses(), table.value, cfg, where)
            raise
        obs, kept = within(obs, area, cfg.area.margin)
        parts.append(obs)
        keep.append(kept)
    return parts, np.concatenate(keep)


def _split(readings: ReadingsTable) -> tuple[ReadingsTable, ReadingsTable]:
    """Static rows and mobile rows, each in time order (stable)."""
    parts = []
    for rows in (readings.node != "", readings.node == ""):
        index = np.flatnonzero(rows)
        parts.append(readings.take(index[np.argsort(readings.t[index], kind="stable")]))
    return parts[0], parts[1]


def write_score(
    out_dir: str | Path, cfg: Config, score: FlightScore, attrs: Mapping[str, Any] | None = None
) -> list[Path]:
    """Write the files of the module docstring into ``out_dir`` (created if missing).

    Each file is written atomically; ``attrs`` are added to the NetCDF's global attributes.
    Returns the paths written.
    """
    from fieldsense.evaluation import plots as scoring_plots
    from fieldsense.io.tables import number_text, write_csv

    folder = Path(out_dir)
    if folder.exists() and not folder.is_dir():
        raise InputError(f"{folder}: exists and is not a directory")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{folder}: cannot create the folder ({exc.strerror or exc})") from None
    paths = [folder / name for name in FILES]
    _write_netcdf(paths[0], cfg, score, attrs or {})
    columns = [number_text(score.t), number_text(score.rmse), number_text(score.mean_std)]
    columns.append([str(int(n)) for n in score.mobile_readings])
    write_csv(paths[1], ["t_s", "rmse_degC", "mean_std_degC", "mobile_readings"], columns)
    scoring_plots.rmse_figure(paths[2], score)
    scoring_plots.trajectory_figure(paths[3], score)
    scoring_plots.maps_figure(paths[4], score)
    return paths


def _write_netcdf(path: Path, cfg: Config, score: FlightScore, attrs: Mapping[str, Any]) -> None:
    """``estimate.nc``: maps on ``(y, x)``, series on ``time``; conventions of io.rasters."""
    import xarray as xr

    from fieldsense._version import __version__
    from fieldsense.config import render
    from fieldsense.io.rasters import apply_cf
    from fieldsense.io.tables import atomic_path

    area, est = score.area, score.estimate

    def grid(values: Array, name: str, units: str = "degC") -> tuple[Any, ...]:
        return (("y", "x"), np.asarray(values, dtype=float), {"units": units, "long_name": name})

    def series(values: ArrayLike, name: str, units: str = "degC") -> tuple[Any, ...]:
        return (("time",), np.asarray(values), {"units": units, "long_name": name})

    data = {
        "mean": grid(est.mean, "final posterior mean"),
        "std": grid(est.std, "final posterior std"),
        "truth": grid(score.truth, "ground truth"),
        "error": grid(score.error, "final posterior mean minus truth"),
        "static_std": grid(score.static_std, "posterior std of the static network only"),
        "rmse": series(score.rmse, "RMSE of the posterior mean against the truth"),
        "mean_std": series(score.mean_std, "sqrt of the grid-mean posterior variance"),
        "mobile_readings": series(score.mobile_readings, "mobile readings used", "1"),
    }
    coords = {
        "x": ("x", area.x, {"units": "m", "long_name": "x (east) of the cell centre"}),
        "y": ("y", area.y, {"units": "m", "long_name": "y (north) of the cell centre"}),
        "time": ("time", score.t, {"units": "s", "long_name": "time since the flight's start"}),
    }
    meta = {
        "title": "fieldsense flight score",
        "fieldsense_version": __version__,
        "config": render(cfg),
        "solver": score.solver,
        "time_origin_s": score.start,
        "rmse_degC": float(score.rmse[-1]),
        "mean_level_degC": est.level,
        "static_readings": score.static_readings,
        "mobile_readings_used": int(score.mobile_readings[-1]),
        "band": "rmse.png band: rmse +/- mean_std, the grid-RMS posterior std",
        **attrs,
    }
    ds = apply_cf(xr.Dataset(data, coords=coords, attrs=meta))
    with atomic_path(path) as tmp:
        ds.to_netcdf(tmp, engine="netcdf4", encoding={c: {"_FillValue": None} for c in coords})


def score_flight(
    cfg: Config,
    readings: ReadingsTable,
    truth: ArrayLike,
    out_dir: str | Path,
    *,
    prior: PriorFactory | None = None,
    start: float | None = None,
    where: str = "readings",
    attrs: Mapping[str, Any] | None = None,
    announce: Callable[[str], None] | None = None,
) -> FlightScore:
    """:func:`evaluate_flight`, then :func:`write_score` into ``out_dir``."""
    score = evaluate_flight(
        cfg, readings, truth, prior=prior, start=start, where=where, announce=announce
    )
    write_score(out_dir, cfg, score, attrs)
    return score
