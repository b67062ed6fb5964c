"""Footprint shapes and tabulated footprint covariances for the nearest-neighbour solver.

Readings taken in the same attitude from the same height have the same footprint up to a
translation: the same node offsets ``o_q`` from the centre ``c`` and the same weights
``w_q`` (Eq. 1). For two such *shapes* ``s`` and ``t`` the covariance of Eq. 7 depends on
the centres' offset only,

    g_st(c_i - c_j) = sum_q sum_r w_sq w_tr K(c_i - c_j + o_sq - o_tr),

and the covariance with the field at a point (Eq. 6) is ``g_s0`` with the point shape
``0`` (one node, weight 1). :class:`Tables` evaluates ``g_st`` once, as a function of the
distance ``d = |c_i - c_j|`` averaged over directions, on a fine grid of distances, and
then reads any pair by linear interpolation: ``O(1)`` per pair instead of ``O(q^2)`` (a
:class:`Lookup`: the segment found from a uniform index of the distances, not by a search).

Both approximations (interpolation and the direction average, which ignores the small
anisotropy of a footprint that is not a disc) are *measured*: each table is checked against
the exact sum at random offsets and directions, and a pair whose error exceeds the
tolerance is not tabulated (its pairs are summed exactly, node by node). Readings whose
shape is rare (tilted, from a changing height) are *irregular* and always summed exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy import interpolate
from scipy.spatial import distance

from fieldsense._typing import Array
from fieldsense.gp.covariance import CovarianceModel
from fieldsense.sensing.sensors import Footprint

IRREGULAR = -1
POINT = 0
MIN_COUNT = 32  # readings of one shape before it is worth a table
MAX_SHAPES = 8
_SEEN = 4096  # most unregistered shapes counted (rare shapes: tilted readings)
_QUANTUM = 1e-7  # m: node offsets equal to this are the same shape
_DIRECTIONS = 4
_CHECKS = 400
_CHUNK = 1 << 18  # elements per temporary of the exact sums (cache-sized)


@dataclass(frozen=True)
class Shape:
    """Node offsets ``(q, 2)`` (m) from the weighted centre and weights ``(q,)``."""

    offsets: Array
    weights: Array

    @property
    def radius(self) -> float:
        """Largest node offset (m)."""
        return float(np.max(np.linalg.norm(self.offsets, axis=1), initial=0.0))


@dataclass
class Tables:
    """Registry of shapes and their covariance tables over distances up to ``d_max`` (m).

    Shared by every posterior derived from one prior (shapes are only ever appended, so the
    ids stored with readings stay valid). A shape gets an id once :data:`MIN_COUNT` readings
    of it have been classified, in any number of batches (``seen`` counts them). ``error``
    is the largest measured table error in units of the sill; pairs whose error would exceed
    ``tol`` are in ``exact``.
    """

    model: CovarianceModel
    d_max: float
    tol: float = 1e-6
    shapes: list[Shape] = field(default_factory=list)
    keys: dict[bytes, int] = field(default_factory=dict)
    tables: dict[tuple[int, int], Lookup] = field(default_factory=dict)
    exact: set[tuple[int, int]] = field(default_factory=set)
    error: float = 0.0
    seen: dict[bytes, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.shapes:
            self.shapes.append(Shape(np.zeros((1, 2)), np.ones(1)))
            self.keys[_key(np.zeros((1, 2)), np.ones((1, 1)))[0].tobytes()] = POINT

    def classify(self, fp: Footprint, register: bool = True) -> NDArray[np.int64]:
        """Shape id ``(n,)`` of each reading; common new shapes are registered (unless not
        ``register``: then shapes are only looked up)."""
        n = len(fp)
        if n == 0:
            return np.zeros(0, dtype=np.int64)
        centres = fp.centres()
        w = fp.weights
        off = np.where((w > 0)[..., None], fp.points - centres[:, None, :], 0.0)
        key = _key(off.reshape(n, -1), w)
        if np.array_equal(key, np.broadcast_to(key[0], key.shape)):  # one shape (common)
            uniq, inverse, counts = key[:1], np.zeros(n, dtype=np.intp), np.array([n])
        else:
            uniq, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
        inverse = inverse.reshape(-1)
        sid_of = np.full(len(uniq), IRREGULAR, dtype=np.int64)
        first = np.full(len(uniq), n, dtype=np.int64)
        np.minimum.at(first, inverse, np.arange(n))
        for u in np.argsort(-counts, kind="stable"):
            k = uniq[u].tobytes()
            sid = self.keys.get(k)
            room = register and len(self.shapes) <= MAX_SHAPES
            if sid is None and room and (k in self.seen or len(self.seen) < _SEEN):
                self.seen[k] = self.seen.get(k, 0) + int(counts[u])  # in any batches so far
            if sid is None and room and self.seen.get(k, 0) >= MIN_COUNT:
                keep = w[first[u]] > 0
                self.shapes.append(Shape(off[first[u]][keep], w[first[u]][keep]))
                sid = self.keys[k] = len(self.shapes) - 1
            if sid is not None:
                sid_of[u] = sid
        return sid_of[inverse]

    def pairs(
        self, sa: NDArray[np.int64], ca: Array, sb: NDArray[np.int64], cb: Array
    ) -> tuple[Array, NDArray[np.bool_] | None]:
        """Covariances of pairs of functionals (broadcast shape ids and centres ``(..., 2)``)
        and a mask of the pairs that must be summed exactly (``None``: no such pair)."""
        dx, dy = ca[..., 0] - cb[..., 0], ca[..., 1] - cb[..., 1]
        d = np.sqrt(dx * dx + dy * dy)
        ua, ub = _distinct(sa), _distinct(sb)
        if ua.size == 1 and ub.size == 1:
            v = self._values(int(ua[0]), int(ub[0]), d)
            return (np.zeros(d.shape), np.ones(d.shape, dtype=bool)) if v is None else (v, None)
        sa, sb = np.broadcast_arrays(sa, sb)
        out = np.zeros(d.shape)
        todo = np.zeros(d.shape, dtype=bool)
        for s in ua:
            for t in ub:
                m = (sa == s) & (sb == t)
                v = self._values(int(s), int(t), d[m])
                if v is None:
                    todo |= m
                else:
                    out[m] = v
        return out, todo

    def matrix(
        self, sa: NDArray[np.int64], ca: Array, sb: NDArray[np.int64], cb: Array
    ) -> tuple[Array, NDArray[np.bool_] | None]:
        """As :meth:`pairs` for every pair of ``a (n,)`` with ``b (m,)``: ``(n, m)``."""
        d = distance.cdist(ca, cb)
        ua, ub = _distinct(sa), _distinct(sb)
        if ua.size == 1 and ub.size == 1:
            v = self._values(int(ua[0]), int(ub[0]), d)
            return (np.zeros(d.shape), np.ones(d.shape, dtype=bool)) if v is None else (v, None)
        out = np.zeros(d.shape)
        todo = np.zeros(d.shape, dtype=bool)
        for s in ua:
            rows = np.flatnonzero(sa == s)
            for t in ub:
                cols = np.flatnonzero(sb == t)
                v = self._values(int(s), int(t), d[np.ix_(rows, cols)])
                if v is None:
                    todo[np.ix_(rows, cols)] = True
                else:
                    out[np.ix_(rows, cols)] = v
        return out, todo

    def _values(self, s: int, t: int, d: Array) -> Array | None:
        """``g_st(d)``, or ``None`` when those pairs must be summed exactly."""
        s, t = min(s, t), max(s, t)
        if s == IRREGULAR:
            return None
        if s == POINT and t == POINT:
            return self.model.smooth_covariance(d)
        if (s, t) in self.exact or not self._ensure(s, t):
            return None
        return self.tables[(s, t)](d)

    def _ensure(self, s: int, t: int) -> bool:
        """Build the table of ``(s, t)`` if needed; false if it misses the tolerance."""
        if (s, t) in self.tables:
            return True
        a, b = self.shapes[s], self.shapes[t]
        nodes, grid = _zones(self.model, a, b, self.d_max)
        phi = (np.arange(_DIRECTIONS) + 0.5) * math.pi / _DIRECTIONS
        at = self._sum(a, b, nodes, np.broadcast_to(phi, (nodes.size, _DIRECTIONS)))
        values = interpolate.CubicSpline(nodes, at)(grid)
        rng = np.random.default_rng(len(self.tables) + 17 * s + t)
        near = rng.uniform(
            0.0, min(self.d_max, 4 * (a.radius + b.radius) + self.model.range), _CHECKS // 2
        )
        far = rng.uniform(0.0, self.d_max, _CHECKS // 2)
        d = np.concatenate([near, far])
        exact = self._sum(a, b, d, rng.uniform(0.0, 2 * math.pi, (d.size, 1)))
        table = Lookup.build(grid, values)
        err = float(np.max(np.abs(table(d) - exact))) / self.model.sill
        if err > self.tol:
            self.exact.add((s, t))
            return False
        self.error = max(self.error, err)
        self.tables[(s, t)] = table
        return True

    def _sum(self, a: Shape, b: Shape, d: Array, angles: Array) -> Array:
        """``g_ab`` at distances ``d (k,)``, averaged over the directions ``angles (k, A)``."""
        diff = (a.offsets[:, None, :] - b.offsets[None, :, :]).reshape(-1, 2)
        w = np.outer(a.weights, b.weights).ravel()
        out = np.empty(d.size)
        rows = max(1, _CHUNK // (diff.shape[0] * angles.shape[1]))
        for k in range(0, d.size, rows):
            dk = d[k : k + rows, None, None]
            x = dk * np.cos(angles[k : k + rows])[:, :, None] + diff[:, 0]
            y = dk * np.sin(angles[k : k + rows])[:, :, None] + diff[:, 1]
            r = np.sqrt(x * x + y * y)
            out[k : k + rows] = np.mean(self.model.smooth_covariance(r) @ w, axis=1)
        return out


@dataclass(frozen=True)
class Lookup:
    """Linear interpolation in a table ``values`` at increasing nodes ``grid`` (m), as
    ``np.interp`` (clamped at the ends) but without its binary search: distance ``d`` falls in
    bucket ``floor((d - grid[0]) / h)`` of a uniform index whose step ``h`` is below the
    nodes' smallest spacing, so the bucket's first segment or the next holds ``d``. Equal to
    ``np.interp`` to rounding (a node's two segments agree there). The arrays carry one entry
    past the last node (slope 0), which a distance at the last node reads."""

    grid: Array
    values: Array
    slope: Array
    step: float
    first: NDArray[np.intp]
    after: Array

    @classmethod
    def build(cls, grid: Array, values: Array) -> Lookup:
        """The lookup of the nodes ``grid`` (at least two, increasing) and ``values``."""
        grid, values = np.asarray(grid, dtype=float), np.asarray(values, dtype=float)
        gaps = np.diff(grid)
        step = float(np.min(gaps)) * (1.0 - 1e-9)
        buckets = np.arange(math.floor((grid[-1] - grid[0]) / step) + 3) * step + grid[0]
        first = np.clip(np.searchsorted(grid, buckets, side="right") - 1, 0, len(grid) - 2)
        slope = np.append(np.diff(values) / gaps, 0.0)
        after = np.append(grid[1:], [np.inf, np.inf])  # after[i] = grid[i + 1]
        return cls(
            np.append(grid, np.inf), np.append(values, values[-1]), slope, step, first, after
        )

    def __call__(self, d: Array) -> Array:
        """The interpolated values at distances ``d`` (any shape; below ``grid[0]`` read as
        ``grid[0]``, beyond the last node as the last node)."""
        g = self.grid
        if g[0] == 0.0 and not np.any(d < 0.0):  # distances: no lower clamp, no shift
            x = np.minimum(d, g[-2])
            b = x * (1.0 / self.step)
        else:
            x = np.clip(d, g[0], g[-2])
            b = (x - g[0]) * (1.0 / self.step)
        i = self.first[b.astype(np.intp)]
        i += x >= self.after[i]
        out: Array = x - g[i]
        out *= self.slope[i]
        out += self.values[i]
        return out


def _distinct(ids: NDArray[np.int64]) -> NDArray[np.int64]:
    """The distinct shape ids (one comparison when all are equal, the common case)."""
    if ids.size and ids.min() == ids.max():
        return np.array([ids.flat[0]], dtype=np.int64)
    return np.unique(ids)


def _key(offsets: Array, weights: Array) -> Array:
    """Rows identifying a shape: offsets and weights on a ``_QUANTUM`` lattice (-0 as 0)."""
    return np.concatenate([np.round(offsets / _QUANTUM), np.round(weights / _QUANTUM)], 1) + 0.0


def _zones(model: CovarianceModel, a: Shape, b: Shape, d_max: float) -> tuple[Array, Array]:
    """Exact-sum nodes and interpolation nodes (m): fine within a few footprints, where
    the kernel's kink is felt, coarser beyond. The table is a cubic spline through the
    exact sums, sampled finely for linear interpolation; its error is measured after."""
    size = max(a.radius + b.radius, 1e-3 * model.range)
    near = min(d_max, 4 * size + 0.1 * model.range)
    step = min(size, model.range)
    exact = np.concatenate(
        [
            np.linspace(0.0, near, math.ceil(near / step * 100) + 2),
            np.linspace(near, max(d_max, near), math.ceil((d_max - near) / model.range * 50) + 2)[
                1:
            ],
        ]
    )
    fine = np.concatenate(
        [
            np.linspace(0.0, near, math.ceil(near / step * 400) + 2),
            np.linspace(near, max(d_max, near), math.ceil((d_max - near) / model.range * 400) + 2)[
                1:
            ],
        ]
    )
    return exact, fine


def exact_pairs(model: CovarianceModel, fa: Footprint, fb: Footprint) -> Array:
    """Eq. 7 for pairs ``(fa[k], fb[k])`` of equally many footprints, summed node by node."""
    n, qa, qb = len(fa), fa.weights.shape[1], fb.weights.shape[1]
    out = np.empty(n)
    rows = max(1, _CHUNK // (qa * qb))
    for k in range(0, n, rows):
        pa, pb = fa.points[k : k + rows], fb.points[k : k + rows]
        r = np.sqrt(np.sum((pa[:, :, None, :] - pb[:, None, :, :]) ** 2, axis=-1))
        kern = model.smooth_covariance(r)
        out[k : k + rows] = np.einsum(
            "nq,nqr,nr->n", fa.weights[k : k + rows], kern, fb.weights[k : k + rows]
        )
    return out
