"""Sensor poses and attitude conversions.

Conventions (DESIGN section 2): metres; right-handed world frame with x east, y north and
z up; the ground is the plane z = 0.

Attitudes rotate body-frame vectors into the world frame. The body frame is aligned with
the world frame when the attitude is the identity (x forward, y left, z up), so a level
vehicle's down axis ``(0, 0, -1)`` maps to the nadir direction. Roll, pitch and yaw are the
aerospace Z-Y-X sequence: ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fieldsense._typing import Array

NADIR = np.array([0.0, 0.0, -1.0])
BODY_DOWN = NADIR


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
