"""Figures from result objects (matplotlib, imported lazily; the ``plot`` extra)."""

from __future__ import annotations

from typing import Any

from fieldsense.geometry.area import Area


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _extent(area: Area) -> list[float]:
    return [0.0, area.size[0], 0.0, area.size[1]]
