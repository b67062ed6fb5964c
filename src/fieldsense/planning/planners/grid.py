"""The fixed-grid planner (DESIGN section 7): a boustrophedon over an even lattice.

The flight region ``W x H`` is divided into ``n_x x n_y`` equal cells and the lattice is
their centres; the path enters at the lattice corner nearest the start, sweeps the rows (or
the columns, whichever is shorter) back and forth at the maximum speed, and ends at the last
lattice point. Among the lattices whose path fits the budget, the one with the most points
is flown; ties go to the most nearly square cells, then to rows along x. Readings are taken
along the whole path, transit included, at the sensor rate; a path shorter than the budget
ends early.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fieldsense._typing import Array, Progress
from fieldsense.planning.planners.base import Plan, Problem

_MAX_LINES = 200


@dataclass(frozen=True)
class GridPlanner:
    """Lawnmower over the largest even lattice that the budget allows."""

    name: str = "grid"

    def plan(self, problem: Problem, progress: Progress | None = None) -> Plan:
        p = problem.platform
        lo, hi = (np.asarray(b, dtype=float) for b in problem.area.bounds(region=True))
        start = np.array(p.start, dtype=float)
        path = fit_lattice(lo, hi, start, p.speed * p.budget_s)
        seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
        t = np.concatenate([[0.0], np.cumsum(seg) / p.speed])
        xyz = np.column_stack([path, np.full(len(path), p.height)])
        return Plan(t, xyz, np.full(len(t) - 1, np.nan), self.name)


def fit_lattice(lo: Array, hi: Array, start: Array, reach: float) -> Array:
    """Path ``(k, 2)`` from ``start`` over the densest nearly square lattice within ``reach`` m.

    For ``n`` sweep lines the lattice has ``round(n * other side / line spacing side)``
    points per line, so that its cells are as square as integers allow.
    """
    width = hi - lo
    best_key: tuple[int, int] | None = None
    best: Array = start[None, :]
    for along_x in (True, False):
        side, across = (width[0], width[1]) if along_x else (width[1], width[0])
        for lines in range(1, _MAX_LINES + 1):
            per_line = max(1, round(lines * side / across))
            nx, ny = (per_line, lines) if along_x else (lines, per_line)
            path = boustrophedon(lo, hi, nx, ny, start, along_x)
            length = float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))
            if length > reach + 1e-9:
                break
            key = (nx * ny, int(along_x))
            if best_key is None or key > best_key:
                best_key, best = key, path
    return best


def boustrophedon_length(lo: Array, hi: Array, nx: int, ny: int) -> float:
    """Length (m) of the sweep itself, transit excluded, rows along x."""
    sx, sy = (hi - lo) / (nx, ny)
    return float(ny * (nx - 1) * sx + (ny - 1) * sy)


def boustrophedon(
    lo: Array, hi: Array, nx: int, ny: int, start: Array, rows_along_x: bool = True
) -> Array:
    """Turning points ``(k, 2)`` of the sweep over the ``nx x ny`` cell-centre lattice.

    The sweep starts at the lattice corner nearest ``start`` (the transit from ``start`` is
    the first segment of the returned path's use, not included here).
    """
    xs = lo[0] + (np.arange(nx) + 0.5) * (hi[0] - lo[0]) / nx
    ys = lo[1] + (np.arange(ny) + 0.5) * (hi[1] - lo[1]) / ny
    corners = [(fx, fy) for fx in (False, True) for fy in (False, True)]
    best: Array | None = None
    for flip_x, flip_y in corners:
        ax = xs[::-1] if flip_x else xs
        ay = ys[::-1] if flip_y else ys
        pts: list[tuple[float, float]] = []
        outer, inner = (ay, ax) if rows_along_x else (ax, ay)
        for i, o in enumerate(outer):
            line = inner if i % 2 == 0 else inner[::-1]
            ends = [line[0], line[-1]] if line.size > 1 else [line[0]]
            pts.extend((float(e), float(o)) if rows_along_x else (float(o), float(e)) for e in ends)
        path = np.array(pts, dtype=np.float64)
        if best is None or _gap(path[0], start) < _gap(best[0], start) - 1e-12:
            best = path
    assert best is not None
    return np.vstack([start, best])


def _gap(a: Array, b: Array) -> float:
    return float(np.linalg.norm(a - b))
