"""The candidate lattice: evenly spaced poses over the area, shared by placement and MI."""

from __future__ import annotations

import math

import numpy as np

from fieldsense._typing import Array
from fieldsense.geometry.area import Area
from fieldsense.geometry.poses import Poses
from fieldsense.planning.information import Lattice
from fieldsense.sensing.readings import Readings, observe
from fieldsense.sensing.sensors import Sensor


def lattice_shape(area: Area, spacing: float) -> tuple[int, int]:
    """``(nx, ny)``: points of the lattice at ``spacing`` (m) along x and y."""
    return max(1, round(area.size[0] / spacing)), max(1, round(area.size[1] / spacing))


def lattice_points(area: Area, spacing: float, offset: tuple[float, float] = (0.0, 0.0)) -> Array:
    """Cell-centred lattice ``(m, 2)`` (m) over the whole area, row by row from the lowest y.

    ``offset`` (m, each within half a cell) shifts every point; a study re-draws its static
    layouts this way (``[study] layouts``)."""
    nx, ny = lattice_shape(area, spacing)
    xs = (np.arange(nx) + 0.5) * area.size[0] / nx + offset[0]
    ys = (np.arange(ny) + 0.5) * area.size[1] / ny + offset[1]
    xx, yy = np.meshgrid(xs, ys)
    return np.column_stack([xx.ravel(), yy.ravel()])


def make_lattice(
    area: Area,
    sensor: Sensor,
    height: float,
    spacing: float,
    nugget: float = 0.0,
    scale: float | None = None,
    shift: tuple[float, float] = (0.0, 0.0),
    quadrature: float | None = None,
) -> Lattice:
    """The MI criterion's candidate readings: nadir poses at ``height`` on the lattice.

    ``S`` stands for the whole field read at a fixed density: one reading of the sensor's
    noise per ``pi scale^2`` of ground, each lattice reading standing for its cell of area
    ``c``, so its total noise variance (sensor noise plus the ``nugget``, degC^2) is
    ``(sigma_n^2 + nugget) pi scale^2 / c``; the soft exclusion's width ``rho`` is
    ``scale`` (m), by default the footprint radius at ``height`` (DESIGN section 6).

    The lattice is a quadrature, laid at ``scale`` whatever ``spacing`` (the static nodes'
    ``static.candidate_spacing``): there the criterion is within 1 % of its definition on
    a 0.05 m lattice, and a finer one costs about 6x per decision without making the
    greedy path better defined (docs/design.md, "MI's quadrature"). A point sensor has no
    scale: there the lattice is at ``spacing``, the taper is the spacing and each lattice
    point one reading of the sensor's noise (the discrete criterion).

    ``shift`` moves the lattice by that fraction ``u`` of a cell (each component within
    ``[-1/2, 1/2]``); the cells at the area's edges are clipped to it (``1 + u`` and
    ``1 - u`` cells wide), their points at their centres and their readings' noise
    following their areas, so the cells still tile the area and MI stays within the
    quadrature's error (0.7 % at the edges, tests/test_information.py). A study re-draws
    it per block of runs (``[study] layouts``). ``quadrature`` (m) lays the lattice at
    another spacing, to measure the quadrature (``benchmarks/mi_quadrature_paths.py``).
    """
    radius = sensor.footprint_radius(height)
    rho = scale if scale is not None else radius
    quad = quadrature if quadrature is not None else rho if rho > 0 else spacing
    nx, ny = lattice_shape(area, quad)
    if not all(-0.5 <= u <= 0.5 for u in shift):
        raise ValueError(f"lattice shift {shift} is not within half a cell")
    xs, wx = _shifted_axis(nx, shift[0], area.size[0])
    ys, wy = _shifted_axis(ny, shift[1], area.size[1])
    xx, yy = np.meshgrid(xs, ys)
    pts = np.column_stack([xx.ravel(), yy.ravel()])  # row by row from the lowest y
    cell = np.outer(wy, wx).ravel()
    base = observe(sensor, Poses.nadir(pts, height))
    # cell <= ~1.5^2 scale^2 < pi scale^2, so the total exceeds the nugget: the noise stays
    # positive
    per_reading = math.pi * rho**2 if rho > 0 else cell
    if rho <= 0:
        rho = spacing
    total = (base.noise_var + nugget) * per_reading / cell
    readings = Readings(base.footprint, total - nugget)
    return Lattice(readings, readings.footprint.centres(), radius, quad, rho)


def _shifted_axis(n: int, u: float, length: float) -> tuple[Array, Array]:
    """Points (m) and widths (m) of the ``n`` cells of an axis ``length`` long shifted by
    ``u`` cells: the interior points move by ``u`` cells; each end cell is clipped to the
    axis (``1 + u`` and ``1 - u`` cells wide) and its point sits at its centre, so that the
    points stand for the axis as a midpoint rule (unshifted: :func:`lattice_points`, to
    the last bit)."""
    c = length / n
    x = (np.arange(n) + 0.5) * length / n + u * c
    w = np.full(n, c)
    if u != 0.0 and n > 1:
        w[0], w[-1] = (1.0 + u) * c, (1.0 - u) * c
        x[0], x[-1] = w[0] / 2, length - w[-1] / 2
    elif n == 1:
        x[0] = 0.5 * length
    return x, w
