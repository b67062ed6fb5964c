"""The testbed study's outputs: the gap to the Gaussian-field study and the cost of each
non-ideality, with the files and figures they rest on.

Definitions (degC; "final" is the RMSE at the end of the budget, over the area's grid):

- **gap** of a planner and static count: mean final RMSE of the real flights over heater
  floors minus that of the Gaussian-field study, with the standard error of a difference of
  two independent means (the two studies' fields differ);
- **floor gap** and **flight gap** split it: ideal flights over heater floors minus the
  Gaussian-field study (the fields are not Gaussian), and real minus ideal flights over the
  same floors (paired over runs, same plan, same floor);
- **cost** of a non-ideality: the paired mean over runs of the final RMSE with it alone
  minus that of the ideal flight, ± its standard error, per planner and over every cell.

Files (in the output folder): ``fitted.toml`` (the whole configuration with the fitted
``[field]`` table), ``summary.csv``, ``gaps.csv``, ``nonidealities.csv``, ``results.nc``
(RMSE on ``variant, static, planner, run, time``), ``logs/flight_static{c}_{planner}.csv``
(run 0's real flight, in the readings format, static nodes first) with ``logs/truth_run0.nc``
(its floor), and the figures of :mod:`fieldsense.study.testbed_plots`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from fieldsense._typing import Array
from fieldsense._version import __version__
from fieldsense.config import Config, render
from fieldsense.geometry.poses import Poses
from fieldsense.gp.prior import area_from_config
from fieldsense.io.rasters import write_fields
from fieldsense.io.readings import ReadingsTable, write_readings
from fieldsense.io.tables import atomic_path, atomic_write_text
from fieldsense.study.report import write_csv
from fieldsense.study.testbed import TESTBED_SEEDS, TestbedResults
from fieldsense.testbed import NAMES, FlightLog


def _se(x: Array) -> float:
    return float(x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else float("nan")


def summary_rows(res: TestbedResults) -> list[dict[str, Any]]:
    """Final and time-averaged RMSE of every variant and cell: mean, std, SE over runs."""
    rows = []
    for v, variant in enumerate(res.variants):
        for i, c in enumerate(res.statics):
            for j, p in enumerate(res.planners):
                final, avg = res.rmse[v, i, j, :, -1], res.rmse[v, i, j].mean(axis=1)
                rows.append(
                    {
                        "variant": variant,
                        "static": c,
                        "planner": p,
                        "runs": len(final),
                        "final_rmse_mean_degC": round(float(final.mean()), 4),
                        "final_rmse_std_degC": round(float(final.std(ddof=1)), 4)
                        if len(final) > 1
                        else "",
                        "final_rmse_se_degC": round(_se(final), 4) if len(final) > 1 else "",
                        "time_mean_rmse_degC": round(float(avg.mean()), 4),
                    }
                )
    return rows


def gap_rows(res: TestbedResults) -> list[dict[str, Any]]:
    """The gap to the Gaussian-field study per cell, split into floor and flight gaps."""
    real, ideal = res.variants.index("real"), res.variants.index("ideal")
    rows = []
    for i, c in enumerate(res.statics):
        for j, p in enumerate(res.planners):
            g, h, r = (res.rmse[k, i, j, :, -1] for k in (0, ideal, real))
            n = len(g)
            unpaired = float(np.sqrt(g.var(ddof=1) / n + r.var(ddof=1) / n)) if n > 1 else np.nan
            rows.append(
                {
                    "static": c,
                    "planner": p,
                    "gaussian_degC": round(float(g.mean()), 3),
                    "heater_ideal_degC": round(float(h.mean()), 3),
                    "heater_real_degC": round(float(r.mean()), 3),
                    "gap_degC": round(float(r.mean() - g.mean()), 3),
                    "gap_se_degC": round(unpaired, 3),
                    "floor_gap_degC": round(float(h.mean() - g.mean()), 3),
                    "flight_gap_degC": round(float((r - h).mean()), 3),
                    "flight_gap_se_degC": round(_se(r - h), 3),
                }
            )
    return rows


def cost_rows(res: TestbedResults) -> list[dict[str, Any]]:
    """Cost of each non-ideality alone, per planner and over all cells (``planner = all``),
    ranked within each planner from the costliest."""
    ideal = res.variants.index("ideal")
    rows: list[dict[str, Any]] = []
    for p in (*res.planners, "all"):
        cols = [res.planners.index(p)] if p != "all" else list(range(len(res.planners)))
        base = res.rmse[ideal][:, cols, :, -1].ravel()
        block: list[dict[str, Any]] = []
        for name in NAMES:
            if f"only_{name}" not in res.variants:
                continue
            alone = res.rmse[res.variants.index(f"only_{name}")][:, cols, :, -1].ravel()
            d = alone - base
            block.append(
                {
                    "nonideality": name,
                    "planner": p,
                    "cost_degC": round(float(d.mean()), 3),
                    "se_degC": round(_se(d), 3),
                    "pairs": len(d),
                }
            )
        block.sort(key=lambda r: -float(r["cost_degC"]))
        rows += [dict(r, rank=k + 1) for k, r in enumerate(block)]
    return rows


def flight_table(res: TestbedResults, count: int, planner: str) -> ReadingsTable:
    """Run 0's real flight of a cell as a readings table (see :func:`log_table`)."""
    return log_table(
        res.cells[(count, planner)].placement.poses,
        res.static_values[count],
        res.logs[(count, planner)],
    )


def log_table(nodes: Poses, static_values: Array, log: FlightLog) -> ReadingsTable:
    """A flight as a readings table: the static nodes' readings (at ``t = 0``, ids ``s00``,
    ``s01``, ...; values in degC) first, then the mobile node's logged readings."""
    n = len(nodes)
    return ReadingsTable(
        np.concatenate([np.zeros(n), log.t]),
        np.concatenate([nodes.position, log.position]),
        np.concatenate([nodes.facing, log.facing]),
        np.concatenate([static_values, log.value]),
        np.array([f"s{k:02d}" for k in range(n)] + [""] * len(log.t)),
    )


def write_outputs(out: Path, cfg: Config, res: TestbedResults) -> list[Path]:
    """Write every file of the module docstring; returns the figures written."""
    from fieldsense.study import testbed_plots as plots

    fitted = res.calibration.config
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "fitted.toml", render(fitted))
    write_csv(out / "summary.csv", summary_rows(res))
    write_csv(out / "gaps.csv", gap_rows(res))
    costs = cost_rows(res)
    if costs:
        write_csv(out / "nonidealities.csv", costs)
    _write_results(out / "results.nc", fitted, res)
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    write_fields(logs / "truth_run0.nc", area_from_config(fitted), {"truth": res.truth0})
    for c in res.statics:
        for p in res.planners:
            write_readings(logs / f"flight_static{c}_{p}.csv", flight_table(res, c, p))
    figures = [out / "floors.png", out / "variogram.png", out / "rmse.png"]
    plots.floors_figure(figures[0], res.calibration)
    plots.variogram_figure(figures[1], res.calibration)
    plots.rmse_figure(figures[2], res)
    for c in res.statics:
        figures.append(out / f"trajectories_static{c}.png")
        plots.trajectories_figure(figures[-1], res, c)
    figures.append(out / "final_run0.png")
    plots.finals_figure(figures[-1], res)
    if costs:
        figures.append(out / "nonidealities.png")
        plots.costs_figure(figures[-1], costs)
    return figures


def _write_results(path: Path, cfg: Config, res: TestbedResults) -> None:
    import xarray as xr

    fit = res.calibration.fit
    ds = xr.Dataset(
        {"rmse": (("variant", "static", "planner", "run", "time"), res.rmse, {"units": "degC"})},
        coords={
            "variant": list(res.variants),
            "static": list(res.statics),
            "planner": list(res.planners),
            "run": np.arange(res.rmse.shape[3]),
            "time": ("time", res.steps, {"units": "s"}),
        },
        attrs={
            "fieldsense_version": __version__,
            "config": render(cfg),
            "seeds": TESTBED_SEEDS,
            "fit": f"{fit.model}: sill {fit.sill!r} degC^2, range {fit.range!r} m, "
            f"nugget {fit.nugget!r} degC^2, mean {res.calibration.variogram.mean!r} degC",
        },
    )
    with atomic_path(path) as tmp:
        ds.to_netcdf(tmp, engine="netcdf4")


def lines(res: TestbedResults) -> list[str]:
    """The gaps and the costliest non-ideality, as printed by ``fieldsense simulate``."""
    fit = res.calibration.fit
    out = [
        f"fitted on {res.calibration.variogram.n_fields} heater floors: {fit.model}, sill "
        f"{fit.sill:.3g} degC^2, range {fit.range:.3g} m, nugget {fit.nugget:.3g} degC^2"
    ]
    for r in gap_rows(res):
        out.append(
            f"{r['static']:>3} static, {r['planner']:<7}: final RMSE {r['heater_real_degC']:.2f} "
            f"(real flight) vs {r['gaussian_degC']:.2f} degC (Gaussian fields): gap "
            f"{r['gap_degC']:+.2f} ± {r['gap_se_degC']:.2f} (floor {r['floor_gap_degC']:+.2f}, "
            f"flight {r['flight_gap_degC']:+.2f})"
        )
    for r in cost_rows(res):
        if r["planner"] == "all":
            out.append(
                f"non-ideality {r['nonideality']:<12} alone: final RMSE {r['cost_degC']:+.3f} ± "
                f"{r['se_degC']:.3f} degC over the ideal flight (rank {r['rank']})"
            )
    return out
