"""The figure of a sweep: which planner ends best at each point of the swept plane."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fieldsense.config import toml_value
from fieldsense.study.plots import COLOURS, LABELS
from fieldsense.study.report import Results
from fieldsense.study.sweep import Axis, best_at_end

Z_CONFIRM = 2.0


def best_planner_figure(
    path: Path, axes: Sequence[Axis], results: Sequence[tuple[tuple[Any, ...], Any, Results]]
) -> None:
    """One panel per static count over the first two swept keys (rows: the second key, or
    one row): each cell coloured by the planner with the lowest final mean RMSE, labelled
    with the runner-up's paired margin ± SE (degC); hatched where the margin is below 2 SE."""
    from matplotlib.colors import to_rgba
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch, Rectangle

    ax_x = axes[0]
    ax_y = axes[1] if len(axes) > 1 else None
    ny = len(ax_y.values) if ax_y else 1
    nx = len(ax_x.values)
    statics = results[0][2].statics
    fig = Figure(figsize=(1.0 + 1.5 * nx * len(statics), 1.3 + 1.1 * ny), layout="constrained")
    panels = fig.subplots(1, len(statics), squeeze=False)[0]
    for combo, _, res in results:
        names, margin, se = best_at_end(res)
        ix = ax_x.values.index(combo[0])
        iy = ax_y.values.index(combo[1]) if ax_y else 0
        for i, panel in enumerate(panels):
            sure = bool(np.isfinite(se[i]) and margin[i] >= Z_CONFIRM * se[i])
            panel.add_patch(
                Rectangle(
                    (ix - 0.5, iy - 0.5),
                    1,
                    1,
                    facecolor=to_rgba(COLOURS.get(names[i], "grey"), 0.85 if sure else 0.35),
                    edgecolor="white",
                    hatch="" if sure else "//",
                )
            )
            panel.text(
                ix,
                iy,
                f"{names[i]}\n+{margin[i]:.2f}±{se[i]:.2f}",
                ha="center",
                va="center",
                fontsize=7,
            )
    for panel, c in zip(panels, statics, strict=True):
        panel.set_xlim(-0.5, nx - 0.5)
        panel.set_ylim(-0.5, ny - 0.5)
        panel.set_xticks(range(nx), [toml_value(v) for v in ax_x.values])
        panel.set_xlabel(ax_x.name)
        if ax_y:
            panel.set_yticks(range(ny), [toml_value(v) for v in ax_y.values])
            panel.set_ylabel(ax_y.name)
        else:
            panel.set_yticks([])
        panel.set_title(f"{c} static nodes")
    handles = [Patch(color=COLOURS[p], label=LABELS[p]) for p in COLOURS]
    handles.append(Patch(facecolor="white", edgecolor="grey", hatch="//", label="margin < 2 SE"))
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize=8)
    fig.suptitle("Lowest mean RMSE at the end of the budget (label: runner-up − best, °C ± SE)")
    fig.savefig(path, dpi=120)
