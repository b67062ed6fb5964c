"""Reading records, and readings of a simulated field (Eq. 3).

A :class:`Readings` batch is what the posterior conditions on: the footprints (the linear
functionals of the field), each reading's noise variance and, when the readings were
actually taken, their values. Planning conditions on readings without values: the
posterior covariance does not depend on them (DESIGN section 5).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import sparse

from fieldsense._typing import Array
from fieldsense.geometry.area import Area
from fieldsense.geometry.poses import Poses
from fieldsense.sensing.sensors import Footprint, Sensor


@dataclass(frozen=True)
class Readings:
    """A batch of ``n`` readings.

    Attributes
    ----------
    footprint
        Ground quadrature of each reading.
    noise_var
        ``(n,)`` noise variances ``sigma_n^2`` (degC^2).
    values
        ``(n,)`` read values (degC), or ``None`` for readings still to be taken.
    """

    footprint: Footprint
    noise_var: Array
    values: Array | None = None

    def __post_init__(self) -> None:
        n = len(self.footprint)
        nv = np.broadcast_to(np.asarray(self.noise_var, dtype=float), (n,)).copy()
        object.__setattr__(self, "noise_var", nv)
        if self.values is not None:
            v = np.asarray(self.values, dtype=float).reshape(-1)
            if v.size != n:
                raise ValueError(f"{v.size} values for {n} readings")
            object.__setattr__(self, "values", v)

    def __len__(self) -> int:
        return len(self.footprint)

    def __getitem__(self, index: slice | NDArray[np.intp] | NDArray[np.bool_]) -> Readings:
        values = None if self.values is None else self.values[index]
        return Readings(self.footprint[index], self.noise_var[index], values)

    def with_values(self, values: ArrayLike) -> Readings:
        """The same readings with ``values`` (degC)."""
        return Readings(self.footprint, self.noise_var, np.asarray(values, dtype=float))

    @classmethod
    def concat(cls, parts: list[Readings]) -> Readings:
        """Readings of several batches, in order (values kept only if all batches have them)."""
        fp = Footprint.concat([p.footprint for p in parts])
        noise = np.concatenate([p.noise_var for p in parts]) if parts else np.zeros(0)
        have = bool(parts) and all(p.values is not None for p in parts)
        values = np.concatenate([p.values for p in parts if p.values is not None]) if have else None
        return cls(fp, noise, values)


def observe(sensor: Sensor, poses: Poses, values: ArrayLike | None = None) -> Readings:
    """Readings of ``sensor`` at ``poses`` (values optional)."""
    fp = sensor.footprint(poses)
    v = None if values is None else np.asarray(values, dtype=float)
    return Readings(fp, np.full(len(fp), sensor.noise_std**2), v)


def sampling_matrix(area: Area, footprint: Footprint) -> sparse.csr_matrix:
    """Sparse ``(n, ny * nx)`` map from a gridded field to noise-free readings (Eq. 3).

    Each quadrature node reads the field by bilinear interpolation between the four
    surrounding cell centres (constant beyond the outermost centres), weighted by the
    node's weight; ``matrix @ field.ravel()`` are the readings. Built once per set of
    poses, it reads any number of fields at the cost of a sparse product.
    """
    ny, nx = area.shape
    pts = footprint.points.reshape(-1, 2)
    w = footprint.weights.reshape(-1)
    fx = np.clip((pts[:, 0] - area.x[0]) / area.resolution, 0.0, nx - 1.0)
    fy = np.clip((pts[:, 1] - area.y[0]) / area.resolution, 0.0, ny - 1.0)
    ix = np.minimum(np.floor(fx).astype(np.intp), nx - 2)
    iy = np.minimum(np.floor(fy).astype(np.intp), ny - 2)
    tx, ty = fx - ix, fy - iy
    rows = np.repeat(np.arange(len(footprint)), footprint.weights.shape[1])
    cols = [iy * nx + ix, iy * nx + ix + 1, (iy + 1) * nx + ix, (iy + 1) * nx + ix + 1]
    vals = [(1 - tx) * (1 - ty), tx * (1 - ty), (1 - tx) * ty, tx * ty]
    data = np.concatenate([w * v for v in vals])
    matrix = sparse.coo_matrix(
        (data, (np.tile(rows, 4), np.concatenate(cols))), shape=(len(footprint), ny * nx)
    )
    return matrix.tocsr()


def field_values(field: Array, area: Area, footprint: Footprint) -> Array:
    """Noise-free readings of a gridded field ``(ny, nx)``: see :func:`sampling_matrix`."""
    return np.asarray(sampling_matrix(area, footprint) @ field.ravel(), dtype=float)


def simulate(field: Array, area: Area, readings: Readings, rng: np.random.Generator) -> Readings:
    """``readings`` with values read off ``field`` plus Gaussian noise of their variance."""
    clean = field_values(field, area, readings.footprint)
    noise = rng.standard_normal(clean.shape) * np.sqrt(readings.noise_var)
    return readings.with_values(clean + noise)
