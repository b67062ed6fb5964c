"""Figures of a scored flight (matplotlib, imported lazily; the ``plot`` extra).

- :func:`rmse_figure` (Fig. 9 style): RMSE of the posterior mean over time, with a band of
  plus or minus ``mean_std``, the grid-RMS posterior std (the RMSE the posterior expects;
  one flight has no run-to-run spread), drawn also as a dashed line.
- :func:`trajectory_figure` (Figs. 11-12 style): the flown path over the posterior std of
  the static network alone, static nodes marked.
- :func:`maps_figure` (Fig. 10 style): final estimate, truth and error side by side; estimate
  and truth share one colour scale, the error has a symmetric diverging one.

Every figure is written to a temporary file and renamed over the target when complete.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fieldsense.viz import figure, save

if TYPE_CHECKING:
    from fieldsense.evaluation.flight import FlightScore

DPI = 110


def _map_axes(ax: Any, score: FlightScore, title: str) -> list[float]:
    ax.set_title(title)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal")
    return [0.0, score.area.size[0], 0.0, score.area.size[1]]


def rmse_figure(path: Path, score: FlightScore) -> None:
    """RMSE (degC) over time (s) with the ``rmse +/- mean_std`` band."""
    fig, ax = figure(figsize=(6.4, 4.0))
    t, r, s = score.t, score.rmse, score.mean_std
    ax.fill_between(
        t,
        np.maximum(r - s, 0.0),
        r + s,
        alpha=0.25,
        label="± grid-RMS posterior std",
    )
    ax.plot(t, r, lw=1.6, marker="o" if len(t) == 1 else None, label="RMSE of the estimate")
    ax.plot(t, s, ls="--", lw=1.0, color="0.3", label="grid-RMS posterior std")
    ax.set_xlabel("time since start (s)")
    ax.set_ylabel("RMSE (°C)")
    ax.set_title(f"Estimate against truth: final RMSE {r[-1]:.2f} °C")
    ax.set_xlim(float(t[0]), float(max(t[-1], t[0] + 1e-9)))
    ax.set_ylim(bottom=0.0)
    ax.grid(alpha=0.3)
    ax.legend()
    save(fig, path, dpi=DPI)


def trajectory_figure(path: Path, score: FlightScore) -> None:
    """The mobile path over the static network's posterior std, static nodes marked."""
    fig, ax = figure(figsize=(5.6, 4.8))
    extent = _map_axes(ax, score, "Trajectory over the static network's posterior std")
    im = ax.imshow(score.static_std, origin="lower", extent=extent, cmap="viridis")
    fig.colorbar(im, ax=ax, label="posterior std, static nodes only (°C)", shrink=0.85)
    p = score.path
    if len(p):
        ax.plot(p[:, 0], p[:, 1], color="white", lw=1.0, label="mobile path")
        ax.plot(p[0, 0], p[0, 1], "o", color="white", mec="black", ms=6, label="start")
    if len(score.nodes):
        nodes = score.nodes
        ax.plot(nodes[:, 0], nodes[:, 1], "^", color="red", mec="black", ms=7, label="static node")
    if len(p) or len(score.nodes):
        ax.legend(loc="lower right", fontsize=8)
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    save(fig, path, dpi=DPI)


def maps_figure(path: Path, score: FlightScore) -> None:
    """Final estimate, truth and error (degC) side by side, with colour bars."""
    fig, axes = figure(1, 3, figsize=(15.0, 4.6))
    est, truth, err = score.estimate.mean, score.truth, score.error
    lo = float(min(np.min(est), np.nanmin(truth)))
    hi = float(max(np.max(est), np.nanmax(truth)))
    bound = float(np.nanmax(np.abs(err))) or 1.0
    error_title = f"error (RMSE {score.rmse[-1]:.2f} °C)"
    panels = [
        (est, "final estimate", "inferno", lo, hi, "temperature (°C)"),
        (truth, "truth", "inferno", lo, hi, "temperature (°C)"),
        (err, error_title, "RdBu_r", -bound, bound, "estimate - truth (°C)"),
    ]
    for ax, (values, title, cmap, vmin, vmax, label) in zip(axes, panels, strict=True):
        extent = _map_axes(ax, score, title)
        im = ax.imshow(values, origin="lower", extent=extent, cmap=cmap, vmin=vmin, vmax=vmax)
        fig.colorbar(im, ax=ax, label=label, shrink=0.85)
    save(fig, path, dpi=DPI)
