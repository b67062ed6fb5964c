"""A finished study's outputs: ``results.nc``, ``summary.csv``, the claims and the figures.

The paper's claims (DESIGN section 8) are checked on the mean RMSE over runs, and each
verdict is written with the numbers it rests on (``claims.csv``):

1. *greedy planners lead early*: at the first quarter of the budget both greedy planners'
   mean RMSE is below the grid's, for every static count;
2. *the fixed grid ends best*: at the end the grid's mean RMSE is the lowest, for every
   static count;
3. *MI beats entropy with no static nodes*: with 0 static nodes MI's mean RMSE is below
   entropy's at most decision steps (the fraction is reported);
4. *with static nodes entropy finds pockets of information better*: with static nodes,
   entropy's mean RMSE is below MI's at most steps;
5. *greedy planners stay competitive longer as static density grows*: the time after which
   the grid stays below both greedy planners increases with the static count.
"""

from __future__ import annotations

import csv
import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fieldsense._typing import Array
from fieldsense._version import __version__
from fieldsense.config import Config, render
from fieldsense.io.rasters import apply_cf
from fieldsense.io.tables import atomic_path
from fieldsense.study.cells import STUDY_SEEDS, config_text, run_fields, steps_of
from fieldsense.study.runner import Store, tasks_of

QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)


@dataclass(frozen=True)
class Results:
    """RMSE ``(static, planner, run, time)`` (degC) and run 0's final maps."""

    statics: tuple[int, ...]
    planners: tuple[str, ...]
    steps: Array
    rmse: Array
    finals: dict[tuple[int, str], Array]  # run 0's final mean map
    paths: dict[tuple[int, str], Array]  # planned path (k, 3)
    nodes: dict[int, Array]  # static node positions (c, 2)
    static_std: dict[int, Array]  # std map of the static network alone


def collect(cfg: Config, store: Store, runs: int) -> Results:
    """Gather every task's part into one array."""
    statics, planners = tuple(cfg.study.static_counts), tuple(cfg.study.planners)
    steps = steps_of(cfg)
    rmse = np.full((len(statics), len(planners), runs, len(steps)), np.nan)
    finals, paths, nodes, static_std = {}, {}, {}, {}
    for task in tasks_of(cfg, runs):
        part = store.load(task)
        i, j = statics.index(task.static), planners.index(task.planner)
        rmse[i, j, task.start : task.stop] = part["rmse"]
        if "final" in part:
            finals[(task.static, task.planner)] = part["final"]
            paths[(task.static, task.planner)] = part["path"]
            nodes[task.static] = part["nodes"]
            static_std[task.static] = part["static_std"]
    return Results(statics, planners, steps, rmse, finals, paths, nodes, static_std)


def write_results(path: Path, cfg: Config, res: Results) -> None:
    """``results.nc``: RMSE on ``(static, planner, run, time)`` with the config and seeds."""
    import xarray as xr

    ds = xr.Dataset(
        {
            "rmse": (
                ("static", "planner", "run", "time"),
                res.rmse,
                {"units": "degC", "long_name": "RMSE of the posterior mean against the true field"},
            )
        },
        coords={
            "static": ("static", np.array(res.statics), {"long_name": "static nodes"}),
            "planner": ("planner", np.array(res.planners, dtype=object)),
            "run": ("run", np.arange(res.rmse.shape[2])),
            "time": ("time", res.steps, {"units": "s"}),
        },
        attrs={
            "title": "fieldsense simulation study",
            "fieldsense_version": __version__,
            "config": render(cfg),
            "seed": cfg.study.seed,
            "seeds": STUDY_SEEDS,
        },
    )
    with atomic_path(path) as tmp:
        apply_cf(ds).to_netcdf(tmp, engine="netcdf4")


def summary_rows(res: Results) -> list[dict[str, Any]]:
    """Mean, std and quantiles over runs for every cell and time."""
    rows = []
    for i, c in enumerate(res.statics):
        for j, p in enumerate(res.planners):
            x = res.rmse[i, j]
            q = np.quantile(x, QUANTILES, axis=0)
            for k, t in enumerate(res.steps):
                row: dict[str, Any] = {
                    "static": c,
                    "planner": p,
                    "time_s": float(t),
                    "mean": float(x[:, k].mean()),
                    "std": float(x[:, k].std(ddof=1)) if len(x) > 1 else 0.0,
                }
                row |= {f"q{round(100 * qq):02d}": float(q[n, k]) for n, qq in enumerate(QUANTILES)}
                rows.append(row)
    return rows


def write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    """Rows as CSV (atomic)."""
    with atomic_path(path) as tmp, open(tmp, "w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        for row in rows:
            writer.writerow(
                {k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()}
            )


def claims(res: Results) -> list[dict[str, Any]]:
    """The verdicts on DESIGN section 8's claims, with their numbers (module docstring)."""
    mean = res.rmse.mean(axis=2)  # (static, planner, time)
    idx = {p: j for j, p in enumerate(res.planners)}
    out: list[dict[str, Any]] = []
    if not {"grid", "entropy", "mi"} <= set(idx):
        return out
    g, e, m = (mean[:, idx[p]] for p in ("grid", "entropy", "mi"))
    early = int(np.searchsorted(res.steps, res.steps[-1] / 4))
    for i, c in enumerate(res.statics):
        out.append(
            _claim(
                1,
                c,
                f"at t = {res.steps[early]:g} s: grid {g[i, early]:.2f}, "
                f"entropy {e[i, early]:.2f}, mi {m[i, early]:.2f} degC",
                bool(e[i, early] < g[i, early] and m[i, early] < g[i, early]),
            )
        )
        out.append(
            _claim(
                2,
                c,
                f"at t = {res.steps[-1]:g} s: grid {g[i, -1]:.2f}, "
                f"entropy {e[i, -1]:.2f}, mi {m[i, -1]:.2f} degC",
                bool(g[i, -1] < e[i, -1] and g[i, -1] < m[i, -1]),
            )
        )
        frac = float(np.mean(m[i, 1:] < e[i, 1:]))
        if c == 0:
            out.append(
                _claim(
                    3,
                    c,
                    f"mi below entropy at {100 * frac:.0f} % of steps; mean "
                    f"over time mi {m[i].mean():.2f}, entropy {e[i].mean():.2f} degC",
                    frac > 0.5,
                )
            )
        else:
            out.append(
                _claim(
                    4,
                    c,
                    f"entropy below mi at {100 * (1 - frac):.0f} % of steps; "
                    f"mean over time entropy {e[i].mean():.2f}, mi {m[i].mean():.2f}",
                    frac < 0.5,
                )
            )
    cross = [_crossover(res.steps, g[i], np.minimum(e[i], m[i])) for i in range(len(res.statics))]
    text = ", ".join(f"{c} nodes: {t:g} s" for c, t in zip(res.statics, cross, strict=True))
    out.append(
        _claim(
            5,
            None,
            f"grid stays best after: {text}",
            len(cross) > 1 and all(a < b for a, b in itertools.pairwise(cross)),
        )
    )
    return out


def _crossover(steps: Array, grid: Array, greedy: Array) -> float:
    """The first time after which the grid's mean RMSE stays below the greedy ones'."""
    below = grid < greedy
    for k in range(len(steps)):
        if np.all(below[k:]):
            return float(steps[k])
    return float("inf")


CLAIMS = {
    1: "greedy planners lead early",
    2: "the fixed grid ends best",
    3: "MI beats entropy with no static nodes",
    4: "with static nodes, entropy finds pockets of information better",
    5: "greedy planners stay competitive longer as static density grows",
}


def _claim(n: int, static: int | None, numbers: str, holds: bool) -> dict[str, Any]:
    return {
        "claim": n,
        "statement": CLAIMS[n],
        "static": "" if static is None else static,
        "confirmed": "yes" if holds else "no",
        "numbers": numbers,
    }


def write_figures(out: Path, cfg: Config, res: Results) -> list[Path]:
    """Fig. 8 (RMSE over time), trajectories over the static network's std, final maps."""
    from fieldsense.gp.prior import area_from_config
    from fieldsense.study.plots import final_maps_figure, rmse_figure, trajectories_figure

    area = area_from_config(cfg)
    paths = [out / "rmse.png"]
    rmse_figure(paths[0], res.statics, res.planners, res.steps, res.rmse)
    for c in res.statics:
        path = out / f"trajectories_static{c}.png"
        trajectories_figure(
            path,
            area,
            res.static_std[c],
            res.nodes[c],
            {p: res.paths[(c, p)] for p in res.planners},
            c,
        )
        paths.append(path)
    truth = run_fields(config_text(cfg), np.arange(1))[0]
    path = out / "final_run0.png"
    final_maps_figure(
        path, area, truth, res.finals, res.rmse[:, :, 0, -1], res.statics, res.planners
    )
    paths.append(path)
    return paths
