"""The candidate lattice: evenly spaced poses over the area, shared by placement and MI."""

from __future__ import annotations

import numpy as np

from fieldsense._typing import Array
from fieldsense.geometry.area import Area
from fieldsense.geometry.poses import Poses
from fieldsense.planning.information import Lattice
from fieldsense.sensing.readings import observe
from fieldsense.sensing.sensors import Sensor


def lattice_points(area: Area, spacing: float, offset: tuple[float, float] = (0.0, 0.0)) -> Array:
    """Cell-centred lattice ``(m, 2)`` (m) over the whole area, row by row from the lowest y.

    ``offset`` (m, each within half a cell) shifts every point; a study re-draws its static
    layouts this way (``[study] layouts``)."""
    nx = max(1, round(area.size[0] / spacing))
    ny = max(1, round(area.size[1] / spacing))
    xs = (np.arange(nx) + 0.5) * area.size[0] / nx + offset[0]
    ys = (np.arange(ny) + 0.5) * area.size[1] / ny + offset[1]
    xx, yy = np.meshgrid(xs, ys)
    return np.column_stack([xx.ravel(), yy.ravel()])


def make_lattice(area: Area, sensor: Sensor, height: float, spacing: float) -> Lattice:
    """The MI criterion's candidate readings: nadir poses at ``height`` on the lattice."""
    pts = lattice_points(area, spacing)
    readings = observe(sensor, Poses.nadir(pts, height))
    return Lattice(readings, readings.footprint.centres(), sensor.footprint_radius(height), spacing)
