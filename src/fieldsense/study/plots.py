"""Figures of a study (matplotlib, imported lazily): Fig. 8, Figs. 11-12 style maps."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from fieldsense._typing import Array
from fieldsense.geometry.area import Area
from fieldsense.viz import area_extent, figure, save

COLOURS = {"grid": "tab:blue", "entropy": "tab:orange", "mi": "tab:green", "horizon": "tab:red"}
LABELS = {
    "grid": "fixed grid",
    "entropy": "greedy max. entropy",
    "mi": "greedy MI",
    "horizon": "horizon (hedged whole-flight plan)",
}


def rmse_figure(
    path: Path, statics: Sequence[int], planners: Sequence[str], steps: Array, rmse: Array
) -> None:
    """RMSE over time, mean over runs with a +-1 std band; one panel per static count."""
    fig, axes = figure(
        1,
        len(statics),
        figsize=(4.6 * len(statics), 3.8),
        sharey=True,
        squeeze=False,
    )
    for i, c in enumerate(statics):
        ax = axes[0, i]
        for j, p in enumerate(planners):
            x = rmse[i, j]
            mu, sd = x.mean(axis=0), x.std(axis=0, ddof=1) if len(x) > 1 else 0 * x[0]
            colour = COLOURS.get(p)
            ax.plot(steps, mu, color=colour, label=LABELS.get(p, p))
            ax.fill_between(steps, mu - sd, mu + sd, color=colour, alpha=0.2, lw=0)
        ax.set_title(f"{c} static nodes")
        ax.set_xlabel("time (s)")
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("RMSE of the estimate (°C)")
    axes[0, 0].legend()
    fig.suptitle(f"RMSE over {rmse.shape[2]} runs: mean ± 1 std (static nodes placed before t = 0)")
    save(fig, path, dpi=120)


def std_limits(std: Array) -> tuple[float | None, float | None]:
    """Colour limits (degC) of a std map: automatic, except for a (numerically) constant map,
    which gets the fixed scale 0 to its value (auto-scaling a constant map blows its
    rounding noise up into the whole colour bar)."""
    lo, hi = float(np.nanmin(std)), float(np.nanmax(std))
    if hi - lo > 1e-6 * max(abs(hi), 1.0):
        return None, None
    return 0.0, hi if hi > 0 else 1.0


def trajectories_figure(
    path: Path, area: Area, static_std: Array, nodes: Array, paths: Mapping[str, Array], count: int
) -> None:
    """Each planner's path over the static network's posterior std, nodes marked."""
    fig, axes = figure(1, len(paths), figsize=(4.4 * len(paths), 4.0), squeeze=False)
    vmin, vmax = std_limits(static_std)
    for ax, (name, xyz) in zip(axes[0], paths.items(), strict=True):
        im = ax.imshow(
            static_std,
            origin="lower",
            extent=area_extent(area),
            cmap="viridis",
            vmin=vmin,
            vmax=vmax,
        )
        ax.plot(xyz[:, 0], xyz[:, 1], color="white", lw=1.0)
        ax.plot(xyz[0, 0], xyz[0, 1], "o", color="white", ms=5, label="start")
        if len(nodes):
            ax.plot(nodes[:, 0], nodes[:, 1], "^", color="red", ms=6, label="static node")
        ax.set_title(LABELS.get(name, name))
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.legend(loc="lower right", fontsize=7)
        fig.colorbar(im, ax=ax, shrink=0.85, label="posterior std, static nodes only (°C)")
    fig.suptitle(f"Planned paths with {count} static nodes")
    save(fig, path, dpi=120)


def final_maps_figure(
    path: Path,
    area: Area,
    truth: Array,
    finals: Mapping[tuple[int, str], Array],
    final_rmse: Array,
    statics: Sequence[int],
    planners: Sequence[str],
) -> None:
    """Run 0: the true field next to each planner's final estimate, for every static count."""
    fig, axes = figure(
        len(statics),
        len(planners) + 1,
        figsize=(3.8 * (len(planners) + 1), 3.4 * len(statics)),
        squeeze=False,
    )
    lo, hi = float(truth.min()), float(truth.max())
    for i, c in enumerate(statics):
        im = axes[i, 0].imshow(
            truth, origin="lower", extent=area_extent(area), vmin=lo, vmax=hi, cmap="inferno"
        )
        axes[i, 0].set_title(f"truth (run 0); {c} static nodes")
        for j, p in enumerate(planners):
            ax = axes[i, j + 1]
            ax.imshow(
                finals[(c, p)],
                origin="lower",
                extent=area_extent(area),
                vmin=lo,
                vmax=hi,
                cmap="inferno",
            )
            ax.set_title(f"{LABELS.get(p, p)}: RMSE {final_rmse[i, j]:.2f} °C")
        for ax in axes[i]:
            ax.set_xlabel("x (m)")
            ax.set_ylabel("y (m)")
        fig.colorbar(im, ax=axes[i, -1], shrink=0.85, label="temperature (°C)")
    fig.suptitle("Final estimates of run 0")
    save(fig, path, dpi=110)


def margin_figure(path: Path, rows: Sequence[Mapping[str, object]]) -> None:
    """A planner's paired margin to the best other planner over time (``dominance.csv``
    rows): the mean difference with a +-2 SE band, one panel per static count."""
    statics = sorted({int(str(r["static"])) for r in rows})
    fig, axes = figure(
        1, len(statics), figsize=(4.6 * len(statics), 3.4), sharey=True, squeeze=False
    )
    for ax, c in zip(axes[0], statics, strict=True):
        mine = [r for r in rows if int(str(r["static"])) == c]
        t = np.array([float(str(r["time_s"])) for r in mine])
        d = np.array([float(str(r["difference_degC"])) for r in mine])
        se = np.nan_to_num(np.array([float(str(r["se_degC"])) for r in mine]))
        colour = COLOURS.get(str(mine[0]["planner"]))
        ax.axhline(0.0, color="black", lw=0.8)
        ax.plot(t, d, color=colour)
        ax.fill_between(t, d - 2 * se, d + 2 * se, color=colour, alpha=0.25, lw=0)
        ax.set_title(f"{c} static nodes")
        ax.set_xlabel("time (s)")
        ax.grid(alpha=0.3)
    name = LABELS.get(str(rows[0]["planner"]), str(rows[0]["planner"]))
    axes[0, 0].set_ylabel("RMSE difference (°C)")
    fig.suptitle(f"{name} − best other planner at each time: paired mean ± 2 SE (below 0: ahead)")
    save(fig, path, dpi=120)
