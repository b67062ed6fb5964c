"""Figures without global state: matplotlib's object-oriented API (the ``plot`` extra).

Library code makes every figure with :class:`matplotlib.figure.Figure`, never through
``pyplot`` or ``matplotlib.use``: a notebook user's backend and open figures are untouched,
and nothing needs closing. Only the command line may choose a backend. Figures are written
atomically (a temporary file renamed over the target when complete).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from fieldsense.geometry.area import Area
from fieldsense.io.tables import save_figure

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def figure(
    nrows: int = 1, ncols: int = 1, *, figsize: tuple[float, float], **subplots: Any
) -> tuple[Figure, Any]:
    """A new figure (constrained layout) and its axes, as ``Figure.subplots`` returns them."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    return fig, fig.subplots(nrows, ncols, **subplots)


def save(fig: Figure, path: str | Path, dpi: int = 110) -> None:
    """Write ``fig`` as a PNG at ``path``, atomically."""
    save_figure(fig, path, format="png", dpi=dpi)


def area_extent(area: Area) -> list[float]:
    """``imshow`` extent of the area's grid: ``[0, size_x, 0, size_y]`` (m)."""
    return [0.0, area.size[0], 0.0, area.size[1]]
