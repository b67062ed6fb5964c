"""A finished study's outputs: ``results.nc``, ``summary.csv``, the claims and the figures.

The paper's claims (DESIGN section 8) are checked on paired differences of RMSE over runs
(the planners and static counts share each run's field): every verdict states the mean
difference ``d`` of the runs and its standard error, and is confirmed only at ``d >= 2 SE``.
With several layouts (``[study] layouts``) the runs of a layout's block share its
placement, its lattices and plans, so the standard error is that of the blocks' means
(``n`` = layouts, whatever the static count); otherwise it is that of the runs,
conditional on the one layout and its paths. The claims
(``claims.csv``):

1. *greedy planners lead early*: at the first quarter of the budget the grid's RMSE exceeds
   both greedy planners', for each static count;
2. *the fixed grid ends best*: at the end both greedy planners' RMSE exceeds the grid's;
3. *MI beats entropy with no static nodes*: entropy's time-averaged RMSE over the flight
   exceeds MI's (the share of steps where either is ahead at 2 SE is reported);
4. *with static nodes entropy finds pockets of information better*: MI's time-averaged
   RMSE exceeds entropy's;
5. *greedy planners stay competitive longer as static density grows*: the time after
   which the grid stays ahead of both greedy planners at 2 SE increases with the count;
6. *the greedy planners measure where the static-only variance is high* (the paper's
   remark): the static network's std at each greedy planner's mobile readings exceeds its
   average over the scored region (tested over layouts; with one layout ``n = 1`` and the
   numbers are reported untested).
"""

from __future__ import annotations

import csv
import itertools
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fieldsense._typing import Array
from fieldsense._version import __version__
from fieldsense.config import Config, render
from fieldsense.io.rasters import apply_cf
from fieldsense.io.tables import atomic_path
from fieldsense.study.cells import STUDY_SEEDS, config_text, layout_blocks, run_fields, steps_of
from fieldsense.study.runner import Store, tasks_of
from fieldsense.study.solver import describe_study

QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)
Z_CONFIRM = 2.0


@dataclass(frozen=True)
class Results:
    """RMSE ``(static, planner, run, time)`` (degC), the layouts and run 0's final maps."""

    statics: tuple[int, ...]
    planners: tuple[str, ...]
    steps: Array
    rmse: Array
    finals: dict[tuple[int, str], Array]  # run 0's final mean map
    paths: dict[tuple[int, str], Array]  # planned path (k, 3)
    nodes: dict[int, Array]  # static node positions (c, 2)
    static_std: dict[int, Array]  # std map of the static network alone
    layout: NDArray[np.int64]  # (run,) static layout of each run
    seeking: Array  # (static, planner, layout, 2): static-only std at readings, over region


def collect(cfg: Config, store: Store, runs: int) -> Results:
    """Gather every task's part into one array."""
    statics, planners = tuple(cfg.study.static_counts), tuple(cfg.study.planners)
    steps = steps_of(cfg)
    rmse = np.full((len(statics), len(planners), runs, len(steps)), np.nan)
    seeking = np.full((len(statics), len(planners), cfg.study.layouts, 2), np.nan)
    layout = np.zeros(runs, dtype=np.int64)
    for b, (start, stop) in enumerate(layout_blocks(cfg.study.layouts, runs)):
        layout[start:stop] = b
    finals, paths, nodes, static_std = {}, {}, {}, {}
    for task in tasks_of(cfg, runs):
        part = store.load(task)
        i, j = statics.index(task.static), planners.index(task.planner)
        rmse[i, j, task.start : task.stop] = part["rmse"]
        if "seeking" in part:
            seeking[i, j, task.layout] = part["seeking"]
        if "final" in part:
            finals[(task.static, task.planner)] = part["final"]
            paths[(task.static, task.planner)] = part["path"]
            nodes[task.static] = part["nodes"]
            static_std[task.static] = part["static_std"]
    return Results(
        statics, planners, steps, rmse, finals, paths, nodes, static_std, layout, seeking
    )


def score_box(cfg: Config) -> list[float]:
    """``[x_min, y_min, x_max, y_max]`` (m) of the region RMSE is scored on."""
    box = cfg.study.score_region or ((0.0, 0.0), cfg.area.size)
    return [float(box[0][0]), float(box[0][1]), float(box[1][0]), float(box[1][1])]


def dataset(cfg: Config, res: Results) -> Any:
    """The study as an ``xarray.Dataset`` (what ``results.nc`` holds)."""
    import xarray as xr

    box = score_box(cfg)
    return xr.Dataset(
        {
            "rmse": (
                ("static", "planner", "run", "time"),
                res.rmse,
                {
                    "units": "degC",
                    "long_name": "RMSE of the posterior mean against the true field over "
                    "the score region",
                },
            ),
            "static_std_at_readings": (
                ("static", "planner", "layout"),
                res.seeking[..., 0],
                {
                    "units": "degC",
                    "long_name": "static-only posterior std averaged over the mobile readings",
                },
            ),
            "static_std_over_region": (
                ("static", "planner", "layout"),
                res.seeking[..., 1],
                {
                    "units": "degC",
                    "long_name": "static-only posterior std averaged over the score region",
                },
            ),
        },
        coords={
            "static": ("static", np.array(res.statics), {"long_name": "static nodes"}),
            "planner": ("planner", np.array(res.planners, dtype=object)),
            "run": ("run", np.arange(res.rmse.shape[2])),
            "time": ("time", res.steps, {"units": "s"}),
            "layout": ("layout", np.arange(res.seeking.shape[2])),
            "run_layout": ("run", res.layout, {"long_name": "static layout of each run"}),
        },
        attrs={
            "title": "fieldsense simulation study",
            "fieldsense_version": __version__,
            "config": render(cfg),
            "seed": cfg.study.seed,
            "seeds": STUDY_SEEDS,
            "solver_description": describe_study(cfg),
            "score_region": np.array(box),
            "score_region_units": "m: x_min, y_min, x_max, y_max",
        },
    )


def write_results(path: Path, cfg: Config, res: Results) -> None:
    """``results.nc``: RMSE on ``(static, planner, run, time)`` with the config and seeds."""
    with atomic_path(path) as tmp:
        apply_cf(dataset(cfg, res)).to_netcdf(tmp, engine="netcdf4")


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


def paired(d: Array, layout: NDArray[np.int64], clustered: bool) -> tuple[Array, Array]:
    """Mean and standard error over runs (axis 0) of paired differences ``d``; with
    ``clustered``, the SE of the layout blocks' means (runs of a block are not
    independent). NaN SE with fewer than 2 runs (or blocks)."""
    if clustered:
        d = np.stack([d[layout == b].mean(axis=0) for b in np.unique(layout)])
    n = d.shape[0]
    mean = np.asarray(d.mean(axis=0), dtype=float)
    se = d.std(axis=0, ddof=1) / np.sqrt(n) if n > 1 else np.full_like(mean, np.nan)
    return mean, np.asarray(se, dtype=float)


def _pm(mean: float, se: float) -> str:
    return f"{mean:+.3f} ± {se:.3f}"


@dataclass(frozen=True)
class _Cmp:
    """A paired comparison ``a - b`` (degC): mean and SE at every step (or one value)."""

    a: str
    b: str
    mean: Array
    se: Array

    def at(self, k: int) -> tuple[float, float]:
        return float(self.mean[k]), float(self.se[k])

    def text(self, k: int) -> str:
        return f"{self.a} − {self.b} {_pm(*self.at(k))}"


def _z(margin: tuple[float, float]) -> float:
    mean, se = margin
    return mean / se if se > 0 else (np.inf if mean > 0 else -np.inf)


def claims(res: Results) -> list[dict[str, Any]]:
    """The verdicts on DESIGN section 8's claims, with their numbers (module docstring)."""
    idx = {p: j for j, p in enumerate(res.planners)}
    if not {"grid", "entropy", "mi"} <= set(idx):
        return []
    n_layouts = int(res.layout.max()) + 1
    out: list[dict[str, Any]] = []
    cross = []
    for i, c in enumerate(res.statics):
        clusters = n_layouts if n_layouts > 1 else 0
        curves = {p: res.rmse[i, idx[p]] for p in ("grid", "entropy", "mi")}  # (run, time)

        def cmp(
            a: str,
            b: str,
            avg: bool = False,
            cl: int = clusters,
            curves: dict[str, Array] = curves,
        ) -> _Cmp:
            d = curves[a] - curves[b]
            d = d[:, 1:].mean(axis=1, keepdims=True) if avg else d
            return _Cmp(a, b, *paired(d, res.layout, cl > 0))

        out += _lead_and_end(res.steps, c, clusters, cmp)
        out.append(_mi_vs_entropy(c, clusters, cmp))
        ahead_e, ahead_m = cmp("entropy", "grid"), cmp("mi", "grid")
        ahead = (ahead_e.mean >= Z_CONFIRM * ahead_e.se) & (ahead_m.mean >= Z_CONFIRM * ahead_m.se)
        cross.append(_crossover(res.steps, ahead))
        if c > 0:
            out.append(_seeking(res, i, c, idx, n_layouts))
    text = ", ".join(f"{c} nodes: {t:g} s" for c, t in zip(res.statics, cross, strict=True))
    holds = len(cross) > 1 and all(a < b and np.isfinite(a) for a, b in itertools.pairwise(cross))
    row = _claim(5, None, (np.nan, np.nan), f"grid ahead of both at 2 SE from: {text}", 0)
    row["confirmed"] = "yes" if holds else "no"
    out.append(row)
    return out


def _lead_and_end(
    steps: Array, c: int, clusters: int, cmp: Callable[[str, str], _Cmp]
) -> list[dict[str, Any]]:
    """Claims 1 (at the first quarter of the budget) and 2 (at the end)."""
    early = int(np.searchsorted(steps, steps[-1] / 4))
    rows = []
    for n, k, pairs in (
        (1, early, (("grid", "entropy"), ("grid", "mi"))),
        (2, len(steps) - 1, (("entropy", "grid"), ("mi", "grid"))),
    ):
        cmps = [cmp(a, b) for a, b in pairs]
        weakest = min((x.at(k) for x in cmps), key=_z)
        text = ", ".join(x.text(k) for x in cmps)
        rows.append(_claim(n, c, weakest, f"at t = {steps[k]:g} s: {text} degC", clusters))
    return rows


def _mi_vs_entropy(c: int, clusters: int, cmp: Callable[..., _Cmp]) -> dict[str, Any]:
    """Claim 3 (no static nodes: MI ahead) or 4 (static nodes: entropy ahead), on the
    time-averaged RMSE over the flight; the share of steps ahead at 2 SE is reported."""
    a, b = ("entropy", "mi") if c == 0 else ("mi", "entropy")
    avg = cmp(a, b, True)
    steps = cmp(a, b)
    m, se = steps.mean[1:], steps.se[1:]
    text = (
        f"time-averaged {avg.text(0)} degC; {b} ahead at 2 SE at "
        f"{100 * np.mean(m >= Z_CONFIRM * se):.0f} % of steps, {a} at "
        f"{100 * np.mean(-m >= Z_CONFIRM * se):.0f} %"
    )
    return _claim(3 if c == 0 else 4, c, avg.at(0), text, clusters)


def _seeking(res: Results, i: int, c: int, idx: dict[str, int], n_layouts: int) -> dict[str, Any]:
    """Claim 6 for static count ``c``: static-only std at the greedy readings vs the region,
    paired over layouts."""
    region = res.seeking[i, idx["mi"], :, 1]
    cmps = {
        p: _Cmp(
            p,
            "region",
            *paired(
                res.seeking[i, idx[p], :, 0, None] - region[:, None], np.arange(n_layouts), False
            ),
        )
        for p in ("grid", "entropy", "mi")
    }
    parts = ", ".join(
        f"{p} {float(np.mean(res.seeking[i, idx[p], :, 0])):.2f}"
        + (f" ({x.text(0)})" if n_layouts > 1 else "")
        for p, x in cmps.items()
    )
    weakest = min((cmps[p].at(0) for p in ("entropy", "mi")), key=_z)
    row = _claim(
        6,
        c,
        weakest,
        f"static-only std at the mobile readings: {parts}; region mean "
        f"{float(np.mean(region)):.2f} degC over {n_layouts} layout(s)",
        n_layouts,
    )
    if n_layouts < 2:
        row["confirmed"] = "untested (1 layout)"
    return row


def _crossover(steps: Array, ahead: NDArray[np.bool_]) -> float:
    """The first time after which ``ahead`` holds at every step (inf: never)."""
    for k in range(len(steps)):
        if np.all(ahead[k:]):
            return float(steps[k])
    return float("inf")


CLAIMS = {
    1: "greedy planners lead early",
    2: "the fixed grid ends best",
    3: "MI beats entropy with no static nodes",
    4: "with static nodes, entropy finds pockets of information better",
    5: "greedy planners stay competitive longer as static density grows",
    6: "the greedy planners measure where the static-only variance is high",
}


def _claim(
    n: int, static: int | None, margin: tuple[float, float], numbers: str, clusters: int
) -> dict[str, Any]:
    """A verdict row: confirmed when the margin (the least significant of its paired mean
    differences) is at least 2 SE."""
    mean, se = margin
    holds = bool(np.isfinite(se) and se >= 0 and mean >= Z_CONFIRM * se and mean > 0)
    return {
        "claim": n,
        "statement": CLAIMS[n],
        "static": "" if static is None else static,
        "confirmed": "yes" if holds else "no",
        "margin_degC": mean,
        "se_degC": se,
        "se_over": f"{clusters} layouts" if clusters else "runs",
        "numbers": numbers,
    }


FigureJob = tuple[Callable[..., None], tuple[Any, ...]]
"""A figure to draw: a function of :mod:`fieldsense.study.plots` and its arguments, the
figure's path first."""


def figure_jobs(out: Path, cfg: Config, res: Results) -> list[FigureJob]:
    """The study's figures, each a job of its own (drawn here by :func:`write_figures`, or
    each in a worker process, since matplotlib's state is process-local), the costliest
    first: the final maps of run 0, Fig. 8 (RMSE over time) and the trajectories over the
    static network's std, one per static count."""
    from fieldsense.gp.prior import area_from_config
    from fieldsense.study.plots import final_maps_figure, rmse_figure, trajectories_figure

    area = area_from_config(cfg)
    truth = run_fields(config_text(cfg), np.arange(1))[0]
    final = (out / "final_run0.png", area, truth, res.finals, res.rmse[:, :, 0, -1])
    jobs: list[FigureJob] = [
        (final_maps_figure, (*final, res.statics, res.planners)),
        (rmse_figure, (out / "rmse.png", res.statics, res.planners, res.steps, res.rmse)),
    ]
    for c in res.statics:
        paths = {p: res.paths[(c, p)] for p in res.planners}
        where = out / f"trajectories_static{c}.png"
        jobs.append((trajectories_figure, (where, area, res.static_std[c], res.nodes[c], paths, c)))
    return jobs


def write_figures(out: Path, cfg: Config, res: Results) -> list[Path]:
    """Draw :func:`figure_jobs` here, one after the other; their paths."""
    jobs = figure_jobs(out, cfg, res)
    for draw, args in jobs:
        draw(*args)
    return [args[0] for _, args in jobs]
