"""The area and its field grid.

Conventions (DESIGN section 2): metres; right-handed world frame with x east, y north and
z up; the ground is the plane z = 0. Grids are indexed ``(y, x)``, row 0 at the smallest y,
and their points are the cell centres ``resolution / 2, 3 resolution / 2, ...``.

Attitudes rotate body-frame vectors into the world frame. The body frame is aligned with
the world frame when the attitude is the identity (x forward, y left, z up), so a level
vehicle's down axis ``(0, 0, -1)`` maps to the nadir direction. Roll, pitch and yaw are the
aerospace Z-Y-X sequence: ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fieldsense._typing import Array


@dataclass(frozen=True)
class Area:
    """A rectangular area ``[0, size_x] x [0, size_y]`` and its field grid.

    Parameters
    ----------
    size
        Extent ``(size_x, size_y)`` in metres.
    resolution
        Grid spacing in metres; cell centres lie at ``resolution / 2 + k resolution``.
    flight_region
        ``((x_min, y_min), (x_max, y_max))`` in metres: the part of the area the mobile node
        may visit.

    Examples
    --------
    >>> area = Area()
    >>> area.shape
    (80, 80)
    >>> float(area.x[0]), float(area.x[-1])
    (0.025, 3.975)
    """

    size: tuple[float, float] = (4.0, 4.0)
    resolution: float = 0.05
    flight_region: tuple[tuple[float, float], tuple[float, float]] = field(
        default=((0.0, 0.0), (4.0, 4.0))
    )

    @cached_property
    def x(self) -> Array:
        """Cell-centre x coordinates (m), shape ``(nx,)``."""
        return _centres(self.size[0], self.resolution)

    @cached_property
    def y(self) -> Array:
        """Cell-centre y coordinates (m), shape ``(ny,)``."""
        return _centres(self.size[1], self.resolution)

    @property
    def shape(self) -> tuple[int, int]:
        """Grid shape ``(ny, nx)``."""
        return (self.y.size, self.x.size)

    @cached_property
    def cells(self) -> Array:
        """Cell centres as ``(ny * nx, 2)`` points ``(x, y)`` in row-major ``(y, x)`` order."""
        xx, yy = np.meshgrid(self.x, self.y)
        return np.column_stack([xx.ravel(), yy.ravel()])

    def contains(self, xy: ArrayLike, region: bool = False, tol: float = 1e-9) -> NDArray[np.bool_]:
        """Whether points ``(..., 2)`` lie in the area (or, with ``region``, the flight region)."""
        p = np.asarray(xy, dtype=float)
        lo, hi = self.bounds(region)
        return np.asarray(np.all((p >= lo - tol) & (p <= hi + tol), axis=-1), dtype=np.bool_)

    def bounds(self, region: bool = False) -> tuple[Array, Array]:
        """``(lower, upper)`` corners of the area or of the flight region, in metres."""
        if region:
            return np.array(self.flight_region[0]), np.array(self.flight_region[1])
        return np.zeros(2), np.array(self.size, dtype=float)


def _centres(length: float, resolution: float) -> Array:
    n = round(length / resolution)
    return np.asarray((np.arange(n) + 0.5) * resolution, dtype=np.float64)
