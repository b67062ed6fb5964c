"""The fleet study: 1, 2, 3 ... drones at equal total flight time (docs/fleet.md).

``fieldsense simulate --drones 1,2,3`` runs the study of the configuration once per drone
count ``k`` with ``[platform] count = k`` and ``budget_s = T / k`` (``T`` the configured
budget): every fleet spends the same total flight time ``T`` drone-seconds, the larger
ones in less mission time. Every point keeps the study's seeds, so run ``r`` scores every
fleet on the same field, and differences between fleets are paired over runs. A point's
parts live in ``DIR/points/drones=k/`` (resumable like any study).

RMSE is compared at equal **flight time spent** ``k t`` (drone-seconds): the fleet of ``k``
at mission time ``t``. The table (``fleet.csv``) gives, per static count, planner, fleet
and flight time, the mean RMSE over runs with its standard error, and the paired
difference to the single drone with its standard error (confirmed at 2 SE as in
:mod:`fieldsense.study.report`); ``fleet.png`` draws RMSE (mean ± SE) against flight time
spent and against mission time.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fieldsense._typing import Array
from fieldsense.config import Config, ConfigError
from fieldsense.errors import InputError
from fieldsense.study.report import Z_CONFIRM, Results, collect, paired
from fieldsense.study.runner import run_tasks

FLIGHT_TIMES = (0.25, 0.5, 0.75, 1.0)
"""Fractions of the total flight time at which the table compares the fleets."""


def parse_drones(text: str) -> tuple[int, ...]:
    """``--drones 1,2,3`` as distinct drone counts (each >= 1)."""
    try:
        counts = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"--drones {text!r}: must be distinct integers >= 1, e.g. 1,2,3") from None
    if not counts or min(counts) < 1 or len(set(counts)) != len(counts):
        raise InputError(f"--drones {text!r}: must be distinct integers >= 1, e.g. 1,2,3")
    return counts


def fleet_points(cfg: Config, drones: Sequence[int]) -> list[tuple[int, Config]]:
    """The configuration of each fleet: ``count = k``, ``budget_s`` the configured one / k."""
    out = []
    for k in drones:
        try:
            out.append(
                (k, cfg.with_values(platform={"count": k, "budget_s": cfg.platform.budget_s / k}))
            )
        except ConfigError as exc:
            raise InputError(f"--drones: with {k} drones: {exc}") from None
    return out


def run_fleet(
    cfg: Config,
    drones: Sequence[int],
    out: Path,
    runs: int,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Callable[[], Callable[[int, int], None]] | None = None,
    announce: Callable[[str], None] | None = None,
) -> list[tuple[int, Config, Results]]:
    """Run (or resume) every fleet's study; ``progress`` makes each one's callback."""
    done = []
    todo = fleet_points(cfg, drones)
    for n, (k, pcfg) in enumerate(todo):
        if announce:
            announce(
                f"fleet {n + 1}/{len(todo)}: {k} drone{'s' * (k > 1)} x "
                f"{pcfg.platform.budget_s:g} s"
            )
        folder = out / "points" / f"drones={k}"
        store = run_tasks(pcfg, folder, runs, workers, scheduler, progress() if progress else None)
        done.append((k, pcfg, collect(pcfg, store, runs)))
    return done


def at_flight_time(res: Results, k: int, spent: float) -> Array | None:
    """RMSE ``(static, planner, run)`` of fleet ``k`` once ``spent`` drone-seconds are flown
    (mission time ``spent / k``), or ``None`` if that is not one of its decision times."""
    hit = np.flatnonzero(np.abs(res.steps * k - spent) < 1e-6)
    return None if hit.size == 0 else np.asarray(res.rmse[..., hit[0]], dtype=float)


def fleet_rows(cfg: Config, results: Sequence[tuple[int, Config, Results]]) -> list[dict[str, Any]]:
    """The table of the module docstring, one row per (static, planner, fleet, flight time)."""
    total = cfg.platform.budget_s
    base = next((r for k, _, r in results if k == 1), None)
    rows = []
    for frac in FLIGHT_TIMES:
        spent = frac * total
        ref = at_flight_time(base, 1, spent) if base is not None else None
        for k, _, res in results:
            now = at_flight_time(res, k, spent)
            if now is None:
                continue
            for i, c in enumerate(res.statics):
                clustered = int(res.layout.max()) > 0 and c > 0
                for j, p in enumerate(res.planners):
                    x = now[i, j]
                    m, se = paired(x, res.layout, clustered)
                    row: dict[str, Any] = {
                        "static": c,
                        "planner": p,
                        "drones": k,
                        "flight_time_s": spent,
                        "mission_time_s": spent / k,
                        "rmse_mean": round(float(m), 4),
                        "rmse_se": round(float(se), 4),
                        "minus_one_drone": "",
                        "minus_one_drone_se": "",
                        "confirmed": "",
                    }
                    if ref is not None and k != 1:
                        d, dse = paired(x - ref[i, j], res.layout, clustered)
                        row |= {
                            "minus_one_drone": round(float(d), 4),
                            "minus_one_drone_se": round(float(dse), 4),
                            "confirmed": _verdict(float(d), float(dse)),
                        }
                    rows.append(row)
    return rows


def _verdict(d: float, se: float) -> str:
    """``better`` / ``worse`` than one drone at ``Z_CONFIRM`` standard errors, else ``no``."""
    if not np.isfinite(se) or abs(d) < Z_CONFIRM * se:
        return "no"
    return "better" if d < 0 else "worse"


def fleet_figure(path: Path, results: Sequence[tuple[int, Config, Results]]) -> None:
    """RMSE (mean ± SE over runs) against flight time spent (top) and mission time
    (bottom); one column per (static count, planner), one curve per fleet."""
    from fieldsense.viz import figure, save

    first = results[0][2]
    panels = [
        (i, c, j, p) for i, c in enumerate(first.statics) for j, p in enumerate(first.planners)
    ]
    fig, axes = figure(2, len(panels), figsize=(4.2 * len(panels), 6.6), sharey=True, squeeze=False)
    for col, (i, c, j, p) in enumerate(panels):
        for k, _, res in results:
            x = res.rmse[i, j]
            mu = x.mean(axis=0)
            se = x.std(axis=0, ddof=1) / np.sqrt(len(x)) if len(x) > 1 else 0 * mu
            label = f"{k} drone{'s' * (k > 1)} x {res.steps[-1]:g} s"
            for row, scale in ((0, k), (1, 1)):
                ax = axes[row, col]
                (line,) = ax.plot(res.steps * scale, mu, label=label, color=f"C{k - 1}")
                ax.fill_between(
                    res.steps * scale, mu - se, mu + se, color=line.get_color(), alpha=0.25, lw=0
                )
        axes[0, col].set_title(f"{p}, {c} static nodes")
        axes[0, col].set_xlabel("flight time spent, all drones (s)")
        axes[1, col].set_xlabel("mission time (s)")
        for row in (0, 1):
            axes[row, col].grid(alpha=0.3)
    for row in (0, 1):
        axes[row, 0].set_ylabel("RMSE of the estimate (°C)")
    axes[0, 0].legend()
    runs = first.rmse.shape[2]
    fig.suptitle(f"Fleets at equal total flight time: RMSE over {runs} runs, mean ± 1 SE")
    save(fig, path, dpi=110)


def fleet_lines(rows: Sequence[dict[str, Any]]) -> list[str]:
    """The table as text lines (the command line prints them)."""
    out = []
    for r in rows:
        diff = ""
        if r["minus_one_drone"] != "":
            diff = (
                f"; minus 1 drone {r['minus_one_drone']:+.3f} ± {r['minus_one_drone_se']:.3f} "
                f"({r['confirmed']})"
            )
        out.append(
            f"{r['planner']:<8} {r['static']:>2} static, {r['drones']} drone(s), "
            f"{r['flight_time_s']:6.1f} s flown ({r['mission_time_s']:5.1f} s mission): "
            f"RMSE {r['rmse_mean']:.3f} ± {r['rmse_se']:.3f} degC{diff}"
        )
    return out
