"""Sensor models: pose -> ground quadrature points and weights (DESIGN section 4, Eqs. 1-3).

A reading is a linear functional of the continuous field,

    v = int N(theta; 0, sigma_s) x(g(omega)) d omega / int N(theta; 0, sigma_s) d omega

over the directions ``omega`` of the cone ``theta <= theta_s`` around the facing direction
``f_s`` (Eq. 1 with the solid-angle measure ``d omega = sin(theta) d theta d phi``), where
``g(omega)`` is the ground point that direction's ray hits. The integral is evaluated by a
product rule in direction space: Gauss-Legendre nodes in ``theta`` on ``[0, theta_s]`` and
equally spaced azimuths ``phi`` (exact for trigonometric polynomials). The weights of Eq. 1
thus carry each node's solid angle, so tilted sensors and wide fields of view stay right, and
nothing depends on the output grid. Directions that miss the ground (above the horizon)
see no field and are dropped; the remaining weights are renormalised (Eq. 3 normalises).

The point sensor is the limit ``sigma_s -> 0``: one node where the facing ray meets the
ground.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from fieldsense._typing import Array
from fieldsense.geometry.poses import Poses


@dataclass(frozen=True)
class Footprint:
    """Quadrature of ``n`` readings on the ground.

    Attributes
    ----------
    points
        ``(n, q, 2)`` ground points ``(x, y)`` in metres.
    weights
        ``(n, q)`` non-negative weights; each row sums to 1.
    """

    points: Array
    weights: Array

    def __len__(self) -> int:
        return int(self.weights.shape[0])

    def centres(self) -> Array:
        """Weighted centre ``(n, 2)`` of each footprint (m)."""
        return np.asarray(np.einsum("nq,nqk->nk", self.weights, self.points), dtype=np.float64)

    def __getitem__(self, index: slice | NDArray[np.intp] | NDArray[np.bool_]) -> Footprint:
        return Footprint(self.points[index], self.weights[index])

    @classmethod
    def concat(cls, parts: list[Footprint]) -> Footprint:
        """Footprints of several batches in order; nodes are padded with zero weights."""
        q = max((p.weights.shape[1] for p in parts), default=1)

        def pad(p: Footprint) -> tuple[Array, Array]:
            extra = q - p.weights.shape[1]
            if extra == 0:
                return p.points, p.weights
            return (
                np.pad(p.points, ((0, 0), (0, extra), (0, 0)), mode="edge"),
                np.pad(p.weights, ((0, 0), (0, extra))),
            )

        padded = [pad(p) for p in parts]
        if not padded:
            return cls(np.zeros((0, q, 2)), np.zeros((0, q)))
        return cls(np.concatenate([a for a, _ in padded]), np.concatenate([w for _, w in padded]))


class Sensor(Protocol):
    """What the rest of the package needs of a sensor."""

    @property
    def noise_std(self) -> float:
        """Reading noise standard deviation (degC)."""
        ...

    def footprint(self, poses: Poses) -> Footprint:
        """Ground quadrature of readings taken at ``poses``."""
        ...

    def footprint_radius(self, height: float) -> float:
        """Radius (m) of a nadir footprint from ``height`` metres."""
        ...


@dataclass(frozen=True)
class InfraredSensor:
    """Single-pixel radiometer with a truncated Gaussian PSF (Eq. 1).

    Parameters
    ----------
    fov_deg
        Full field of view ``2 theta_s`` in degrees.
    sigma_deg
        PSF standard deviation ``sigma_s`` in degrees.
    noise_std
        Reading noise ``sigma_n`` (degC).
    n_theta, n_phi
        Quadrature nodes in polar angle and azimuth.

    Examples
    --------
    >>> s = InfraredSensor()
    >>> fp = s.footprint(Poses.nadir([[2.0, 2.0]], 1.8))
    >>> fp.points.shape, round(float(fp.weights.sum()), 12)
    ((1, 72, 2), 1.0)
    >>> round(s.footprint_radius(1.8), 4)   # 1.8 tan(5 deg)
    0.1575
    """

    fov_deg: float = 10.0
    sigma_deg: float = 2.5
    noise_std: float = 0.5
    n_theta: int = 6
    n_phi: int = 12

    def __post_init__(self) -> None:
        if not 0 < self.fov_deg < 180:
            raise ValueError(f"fov_deg must be in (0, 180), got {self.fov_deg}")
        if self.sigma_deg <= 0 or self.noise_std <= 0 or self.n_theta < 1 or self.n_phi < 1:
            raise ValueError("sigma_deg and noise_std must be > 0, n_theta and n_phi >= 1")

    @property
    def theta_s(self) -> float:
        """Half field of view in radians."""
        return math.radians(self.fov_deg / 2)

    def footprint_radius(self, height: float) -> float:
        return float(height) * math.tan(self.theta_s)

    def _directions(self) -> tuple[Array, Array]:
        """Local unit directions ``(q, 3)`` around +z and their weights ``(q,)`` (Eq. 1)."""
        x, gw = np.polynomial.legendre.leggauss(self.n_theta)
        theta = (x + 1) * self.theta_s / 2
        wt = gw * self.theta_s / 2
        sigma = math.radians(self.sigma_deg)
        psf = np.exp(-0.5 * (theta / sigma) ** 2)  # N(theta; 0, sigma_s) up to a constant
        phi = (np.arange(self.n_phi) + 0.5) * (2 * math.pi / self.n_phi)
        th, ph = np.meshgrid(theta, phi, indexing="ij")
        weight = (psf * np.sin(theta) * wt)[:, None] * np.full(self.n_phi, 2 * math.pi / self.n_phi)
        dirs = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1)
        return dirs.reshape(-1, 3), weight.ravel()

    def footprint(self, poses: Poses) -> Footprint:
        local, weight = self._directions()
        frames = _frames(poses.facing)  # (n, 3, 3): columns e1, e2, f
        rays = np.einsum("nij,qj->nqi", frames, local)
        return _intersect(poses.position, rays, np.broadcast_to(weight, rays.shape[:2]))


@dataclass(frozen=True)
class PointSensor:
    """A sensor that reads the field at the point its facing ray hits (``sigma_s -> 0``)."""

    noise_std: float = 0.5

    def footprint_radius(self, height: float) -> float:
        return 0.0

    def footprint(self, poses: Poses) -> Footprint:
        rays = poses.facing[:, None, :]
        return _intersect(poses.position, rays, np.ones(rays.shape[:2]))


def _frames(facing: Array) -> Array:
    """Orthonormal frames whose third column is ``facing``; deterministic, smooth near nadir."""
    f = facing / np.linalg.norm(facing, axis=1, keepdims=True)
    helper = np.where(np.abs(f[:, [0]]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    e1 = helper - np.sum(helper * f, axis=1, keepdims=True) * f
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(f, e1)
    return np.stack([e1, e2, f], axis=2)


def _intersect(position: Array, rays: Array, weight: Array) -> Footprint:
    """Ground points of ``rays (n, q, 3)`` from ``position (n, 3)``; rays missing z = 0 drop."""
    dz = rays[..., 2]
    hits = dz < -1e-12
    low = np.flatnonzero(~(position[:, 2] > 0))
    if low.size:
        i = int(low[0])
        raise ValueError(
            f"reading {i}: the sensor is at z = {position[i, 2]:.6g} m, not above the ground "
            f"(z > 0); {low.size} of {position.shape[0]} readings are not"
        )
    scale = np.where(hits, -position[:, None, 2] / np.where(hits, dz, -1.0), 0.0)
    points = position[:, None, :2] + scale[..., None] * rays[..., :2]
    w = np.where(hits, weight, 0.0)
    total = w.sum(axis=1, keepdims=True)
    if np.any(total <= 0):
        bad = int(np.flatnonzero(total[:, 0] <= 0)[0])
        raise ValueError(f"reading {bad}: the field of view does not meet the ground")
    points = np.where(hits[..., None], points, position[:, None, :2])
    return Footprint(points, w / total)
