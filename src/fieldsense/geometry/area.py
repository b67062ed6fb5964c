"""Area, field grid, poses and attitude conversions.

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

Array = NDArray[np.float64]

NADIR = np.array([0.0, 0.0, -1.0])
BODY_DOWN = NADIR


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
        default=((0.5, 0.5), (3.5, 3.5))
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
        return np.all((p >= lo - tol) & (p <= hi + tol), axis=-1)

    def bounds(self, region: bool = False) -> tuple[Array, Array]:
        """``(lower, upper)`` corners of the area or of the flight region, in metres."""
        if region:
            return np.array(self.flight_region[0]), np.array(self.flight_region[1])
        return np.zeros(2), np.array(self.size, dtype=float)


def _centres(length: float, resolution: float) -> Array:
    n = round(length / resolution)
    return np.asarray((np.arange(n) + 0.5) * resolution, dtype=np.float64)


@dataclass(frozen=True)
class Poses:
    """A batch of sensor poses.

    Parameters
    ----------
    position
        ``(n, 3)`` sensor positions ``p_s`` in metres.
    facing
        ``(n, 3)`` unit facing directions ``f_s``; nadir is ``(0, 0, -1)``.
    """

    position: Array
    facing: Array

    def __post_init__(self) -> None:
        p = np.atleast_2d(np.asarray(self.position, dtype=float))
        f = np.atleast_2d(np.asarray(self.facing, dtype=float))
        if p.shape[-1] != 3 or f.shape != p.shape:
            raise ValueError(
                f"poses need (n, 3) positions and facings, got {p.shape} and {f.shape}"
            )
        norm = np.linalg.norm(f, axis=1, keepdims=True)
        if np.any(norm == 0):
            raise ValueError("facing directions must be non-zero")
        object.__setattr__(self, "position", p)
        object.__setattr__(self, "facing", f / norm)

    def __len__(self) -> int:
        return int(self.position.shape[0])

    def __getitem__(self, index: int | slice | NDArray[np.intp] | NDArray[np.bool_]) -> Poses:
        return Poses(self.position[index].reshape(-1, 3), self.facing[index].reshape(-1, 3))

    @classmethod
    def nadir(cls, xy: ArrayLike, height: float) -> Poses:
        """Poses looking straight down from ``height`` metres over ground points ``(n, 2)``."""
        p = np.atleast_2d(np.asarray(xy, dtype=float))
        position = np.column_stack([p, np.full(p.shape[0], float(height))])
        return cls(position, np.tile(NADIR, (p.shape[0], 1)))

    @classmethod
    def concat(cls, parts: list[Poses]) -> Poses:
        """Poses of several batches, in order."""
        if not parts:
            return cls(np.zeros((0, 3)), np.zeros((0, 3)))
        return cls(
            np.concatenate([q.position for q in parts]), np.concatenate([q.facing for q in parts])
        )


def quaternion_to_matrix(q: ArrayLike) -> Array:
    """Rotation matrices ``(n, 3, 3)`` from quaternions ``(n, 4)`` ordered ``qw, qx, qy, qz``.

    Quaternions are normalised first; ``q`` and ``-q`` give the same rotation.

    Examples
    --------
    >>> R = quaternion_to_matrix([0.0, 1.0, 0.0, 0.0])   # half turn about x
    >>> R[0] @ [0.0, 0.0, 1.0]
    array([ 0.,  0., -1.])
    """
    quat = np.atleast_2d(np.asarray(q, dtype=float))
    quat = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    w, x, y, z = quat.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def euler_to_matrix(roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike) -> Array:
    """Rotation matrices ``(n, 3, 3)`` for aerospace Z-Y-X angles in radians.

    ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
    """
    r, p, y = (np.atleast_1d(np.asarray(a, dtype=float)) for a in (roll, pitch, yaw))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack(
        [
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
            np.stack([-sp, cp * sr, cp * cr], -1),
        ],
        axis=1,
    )


def facing_from_attitude(rotation: Array) -> Array:
    """Facing directions ``(n, 3)``: the body's down axis rotated into the world frame."""
    return np.asarray(rotation @ BODY_DOWN, dtype=float)
