"""Does one planner dominate the others over the whole flight? Paired margins per time.

For a chosen planner ``p`` (the horizon planner in the default use), each static
count ``c`` and each evaluation time ``t``, the *best other* planner is the other planner
with the lowest mean RMSE over the runs at ``(c, t)``, and the margin is the paired
difference ``d = RMSE_p - RMSE_best_other`` over the runs (they share their fields), with
its standard error (over layout blocks with several static layouts, as the claims do;
:func:`fieldsense.study.report.paired`). ``p`` is **ahead** where ``-d >= 2 SE``,
**behind** where ``d >= 2 SE``, and **level** otherwise; it *dominates* a static count when
it is never behind. Choosing the best other planner by its sample mean picks, of nearly
tied rivals, the luckier one, which makes ``d`` slightly conservative for ``p``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from fieldsense._typing import Array
from fieldsense.study.report import Z_CONFIRM, Results, paired


def margins(res: Results, planner: str) -> list[dict[str, Any]]:
    """One row per ``(static count, time)``: the best other planner and ``d`` +- SE (degC).

    Empty when ``planner`` is not in the study or has no rival.
    """
    if planner not in res.planners or len(res.planners) < 2:
        return []
    j = res.planners.index(planner)
    others = [k for k in range(len(res.planners)) if k != j]
    n_layouts = int(res.layout.max()) + 1
    rows: list[dict[str, Any]] = []
    for i, c in enumerate(res.statics):
        clustered = n_layouts > 1
        means = res.rmse[i].mean(axis=1)  # (planner, time)
        rival = np.array(others)[np.argmin(means[others], axis=0)]  # (time,)
        mean, se = paired(_diagonal(res.rmse[i], j, rival), res.layout, clustered)
        for k, t in enumerate(res.steps):
            rows.append(
                {
                    "static": c,
                    "time_s": float(t),
                    "planner": planner,
                    "best_other": res.planners[int(rival[k])],
                    "rmse_degC": float(means[j, k]),
                    "best_other_rmse_degC": float(means[rival[k], k]),
                    "difference_degC": float(mean[k]),
                    "se_degC": float(se[k]),
                    "verdict": verdict(float(mean[k]), float(se[k])),
                }
            )
    return rows


def _diagonal(rmse: Array, j: int, rival: Array) -> Array:
    """``(run, time)`` paired differences of planner ``j`` against ``rival[k]`` at time ``k``."""
    cols = np.arange(rmse.shape[2])
    return np.asarray(rmse[j] - rmse[rival, :, cols].T, dtype=float)


def verdict(mean: float, se: float) -> str:
    """``ahead`` (``-mean >= 2 SE``), ``behind`` (``mean >= 2 SE``) or ``level``; with no
    standard error (one run) a nonzero difference is ``ahead`` / ``behind`` untested."""
    if not np.isfinite(se):
        return "level" if mean == 0 else ("ahead (1 run)" if mean < 0 else "behind (1 run)")
    if -mean >= Z_CONFIRM * se and mean < 0:
        return "ahead"
    if mean >= Z_CONFIRM * se and mean > 0:
        return "behind"
    return "level"


def summary_lines(rows: list[dict[str, Any]]) -> list[str]:
    """Per static count: the share of times ahead / level / behind, and the worst margin."""
    lines = []
    for c in sorted({r["static"] for r in rows}):
        mine = [r for r in rows if r["static"] == c and r["time_s"] > 0]
        if not mine:
            continue
        counts = {v: sum(r["verdict"] == v for r in mine) for v in ("ahead", "level", "behind")}
        worst = max(mine, key=lambda r: r["difference_degC"])
        lines.append(
            f"{c} static nodes: {mine[0]['planner']} ahead at 2 SE at {counts['ahead']} of "
            f"{len(mine)} times, level at {counts['level']}, behind at {counts['behind']}; "
            f"worst margin {worst['difference_degC']:+.3f} ± {worst['se_degC']:.3f} degC "
            f"at {worst['time_s']:g} s (vs {worst['best_other']})"
        )
    return lines


def write_dominance(out: Path, res: Results, planner: str = "horizon") -> list[dict[str, Any]]:
    """``dominance.csv`` and ``dominance.png`` when ``planner`` is in the study (else
    nothing); returns the :func:`margins` rows written."""
    from fieldsense.study.plots import margin_figure
    from fieldsense.study.report import write_csv

    rows = margins(res, planner)
    if not rows:
        return []
    write_csv(out / "dominance.csv", rows)
    margin_figure(out / "dominance.png", rows)
    return rows
