"""Figures of the testbed study (paper Figs. 7, 9-12), drawn with ``matplotlib.figure.Figure``.

Every function takes the results and a path and writes one PNG; nothing touches pyplot's
global state.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from fieldsense._typing import Array
from fieldsense.geometry.area import Area
from fieldsense.gp.prior import area_from_config
from fieldsense.study.testbed import Calibration, TestbedResults

COLOURS = {"grid": "tab:blue", "entropy": "tab:orange", "mi": "tab:green", "horizon": "tab:red"}
LABELS = {
    "grid": "fixed grid",
    "entropy": "greedy max. entropy",
    "mi": "greedy MI",
    "horizon": "horizon (hedged whole-flight plan)",
}


def _figure(width: float, height: float) -> Any:
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), layout="constrained")


def _extent(area: Area) -> list[float]:
    return [0.0, area.size[0], 0.0, area.size[1]]


def floors_figure(path: Path, cal: Calibration, count: int = 4) -> None:
    """The first calibration floors (degC)."""
    area = area_from_config(cal.config)
    n = min(count, cal.fields.shape[0])
    fig = _figure(3.4 * n, 3.2)
    axes = fig.subplots(1, n, squeeze=False)[0]
    for k, ax in enumerate(axes):
        im = ax.imshow(cal.fields[k], origin="lower", extent=_extent(area), cmap="inferno")
        ax.set_title(f"heater floor {k}")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    fig.colorbar(im, ax=list(axes), shrink=0.85, label="temperature (°C)")
    fig.savefig(path, dpi=110)


def variogram_figure(path: Path, cal: Calibration) -> None:
    """Fig. 7: the pooled empirical variogram of the calibration floors and the fit."""
    v, fit = cal.variogram, cal.fit
    keep = v.nonempty()
    fig = _figure(5.4, 3.8)
    ax = fig.subplots()
    ax.plot(v.lags[keep], v.gamma[keep], "o", color="black", ms=4, label="empirical")
    d = np.linspace(0.0, float(np.nanmax(v.lags)), 200)
    ax.plot(
        d,
        fit.semivariance(d),
        color="tab:red",
        label=f"{fit.model}: sill {fit.sill:.1f} °C², a = {fit.range:.3f} m, "
        f"nugget {fit.nugget:.2f} °C²",
    )
    ax.set_xlabel("lag (m)")
    ax.set_ylabel("semivariance (°C²)")
    ax.set_title(f"Variogram of {v.n_fields} heater floors")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.savefig(path, dpi=120)


def rmse_figure(path: Path, res: TestbedResults) -> None:
    """Fig. 9: RMSE over time of the real flights (mean ± 1 std over runs), with the ideal
    flights over the same floors (dotted) and the Gaussian-field study (dashed)."""
    real, ideal = res.variants.index("real"), res.variants.index("ideal")
    fig = _figure(4.6 * len(res.statics), 3.9)
    axes = fig.subplots(1, len(res.statics), sharey=True, squeeze=False)[0]
    for i, (ax, c) in enumerate(zip(axes, res.statics, strict=True)):
        for j, p in enumerate(res.planners):
            x, colour = res.rmse[real, i, j], COLOURS.get(p)
            mu = x.mean(axis=0)
            sd = x.std(axis=0, ddof=1) if len(x) > 1 else np.zeros_like(mu)
            ax.plot(res.steps, mu, color=colour, label=f"{LABELS.get(p, p)}: heater, real flight")
            ax.fill_between(res.steps, mu - sd, mu + sd, color=colour, alpha=0.18, lw=0)
            ax.plot(res.steps, res.rmse[ideal, i, j].mean(axis=0), ":", color=colour, lw=1)
            ax.plot(res.steps, res.rmse[0, i, j].mean(axis=0), "--", color=colour, lw=1)
        ax.set_title(f"{c} static nodes")
        ax.set_xlabel("time (s)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("RMSE of the estimate (°C)")
    axes[0].plot([], [], ":", color="grey", label="heater floor, ideal flight")
    axes[0].plot([], [], "--", color="grey", label="Gaussian-field study")
    axes[0].legend(fontsize=7)
    fig.suptitle(f"RMSE over {res.rmse.shape[3]} runs (band: ± 1 std of the real flights)")
    fig.savefig(path, dpi=120)


def trajectories_figure(path: Path, res: TestbedResults, count: int) -> None:
    """Figs. 10-11: each planner's flown path (run 0) over the static network's posterior
    std, with the planned path dashed and the static nodes."""
    area = area_from_config(res.calibration.config)
    fig = _figure(4.4 * len(res.planners), 4.0)
    axes = fig.subplots(1, len(res.planners), squeeze=False)[0]
    for ax, p in zip(axes, res.planners, strict=True):
        cell, log = res.cells[(count, p)], res.logs[(count, p)]
        std = cell.prior.condition(cell.readings[: int(cell.bounds[0])]).prior_std(area)
        im = ax.imshow(std, origin="lower", extent=_extent(area), cmap="viridis")
        ax.plot(cell.plan.path[:, 0], cell.plan.path[:, 1], "--", color="white", lw=0.8)
        ax.plot(log.true_position[:, 0], log.true_position[:, 1], color="red", lw=0.8)
        nodes = cell.placement.poses.position
        if len(nodes):
            ax.plot(nodes[:, 0], nodes[:, 1], "^", color="white", ms=6, mec="black")
        ax.set_title(LABELS.get(p, p))
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        fig.colorbar(im, ax=ax, shrink=0.8, label="std, static nodes only (°C)")
    fig.suptitle(f"{count} static nodes: flown (red) and planned (dashed) paths, run 0")
    fig.savefig(path, dpi=110)


def finals_figure(path: Path, res: TestbedResults) -> None:
    """Fig. 12: run 0's floor next to each planner's final estimate, per static count."""
    area = area_from_config(res.calibration.config)
    real = res.variants.index("real")
    rows, cols = len(res.statics), len(res.planners) + 1
    fig = _figure(3.6 * cols, 3.2 * rows)
    axes = fig.subplots(rows, cols, squeeze=False)
    lo, hi = float(res.truth0.min()), float(res.truth0.max())
    for i, c in enumerate(res.statics):
        im = _map(axes[i, 0], res.truth0, area, lo, hi, f"heater floor (run 0); {c} static")
        for j, p in enumerate(res.planners):
            rmse = res.rmse[real, i, j, 0, -1]
            _map(
                axes[i, j + 1],
                res.finals[(c, p)],
                area,
                lo,
                hi,
                f"{LABELS.get(p, p)}: {rmse:.2f} °C",
            )
        fig.colorbar(im, ax=axes[i, -1], shrink=0.85, label="temperature (°C)")
    fig.suptitle("Final estimates of the real flights of run 0 (title: RMSE)")
    fig.savefig(path, dpi=100)


def _map(ax: Any, values: Array, area: Area, lo: float, hi: float, title: str) -> Any:
    im = ax.imshow(values, origin="lower", extent=_extent(area), vmin=lo, vmax=hi, cmap="inferno")
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    return im


def costs_figure(path: Path, rows: list[dict[str, Any]]) -> None:
    """The final-RMSE cost of each non-ideality alone (paired mean ± 1 SE over runs)."""
    names = list(dict.fromkeys(r["nonideality"] for r in rows))
    planners = [p for p in dict.fromkeys(r["planner"] for r in rows) if p != "all"]
    fig = _figure(6.4, 3.8)
    ax = fig.subplots()
    width = 0.8 / max(len(planners), 1)
    for j, p in enumerate(planners):
        sel = [next(r for r in rows if r["nonideality"] == n and r["planner"] == p) for n in names]
        x = np.arange(len(names)) + (j - (len(planners) - 1) / 2) * width
        ax.bar(
            x,
            [r["cost_degC"] for r in sel],
            width,
            yerr=[r["se_degC"] for r in sel],
            color=COLOURS.get(p),
            label=LABELS.get(p, p),
        )
    ax.axhline(0.0, color="black", lw=0.8)
    ax.set_xticks(np.arange(len(names)), [n.replace("_", " ") for n in names])
    ax.set_ylabel("final RMSE minus ideal flight's (°C)")
    ax.set_title("Cost of each non-ideality alone (all static counts)")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=120)
