"""The fixed-grid planner (DESIGN section 7): a boustrophedon over an even lattice.

The lattice spreads the samples evenly over the *scored* region (the cells RMSE is computed
on, ``[study] score_region``, by default the whole area): ``n`` sweep lines at the cell
centres of that region, i.e. half a line spacing inside each of its edges, and
``round(n x line length / region width)`` points per line so that the cells are nearly
square (at least two on a single line). Lines (and line ends) that would fall outside the
flight region are clamped onto its edge, and the lines between are then spread evenly
over the clamped span. The path
enters at the lattice corner nearest the start, sweeps the rows (or the columns) back and
forth at the maximum speed, and ends at the last lattice point. Among the lattices whose
path fits the budget, the one with the most points is flown; ties go to rows along x.
Readings are taken along the whole path, transit included, at the sensor rate; a path
shorter than the budget ends early.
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
        flo, fhi = (np.asarray(b, dtype=float) for b in problem.area.bounds(region=True))
        slo, shi = problem.score_bounds()
        start = np.array(p.start, dtype=float)
        path = fit_lattice(slo, shi, flo, fhi, start, p.speed * p.budget_s)
        seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
        t = np.concatenate([[0.0], np.cumsum(seg) / p.speed])
        xyz = np.column_stack([path, np.full(len(path), p.height)])
        return Plan(t, xyz, np.full(len(t) - 1, np.nan), self.name)


def lattice_lines(lo: float, hi: float, n: int, flo: float, fhi: float) -> Array:
    """``n`` line positions (m) at the cell centres of ``[lo, hi]``, clamped into the
    flight interval ``[flo, fhi]`` (end lines onto its edge, the others spread evenly
    between them)."""
    half = (hi - lo) / (2 * n)
    a = float(np.clip(lo + half, flo, fhi))
    b = float(np.clip(hi - half, flo, fhi))
    return np.linspace(a, b, n) if n > 1 else np.array([0.5 * (a + b)])


def fit_lattice(lo: Array, hi: Array, flo: Array, fhi: Array, start: Array, reach: float) -> Array:
    """Path ``(k, 2)`` from ``start`` over the densest nearly square lattice laid over the
    scored box ``[lo, hi]`` and clamped into the flight box ``[flo, fhi]``, within
    ``reach`` m.

    For ``n`` sweep lines the lattice has ``round(n * line length / region width)``
    points per line, so that its cells are as square as integers allow (and a single
    line has at least its two ends: a budget too short for two lines sweeps one).
    """
    width = hi - lo
    best_key: tuple[int, int] | None = None
    best: Array = start[None, :]
    for along_x in (True, False):
        side, across = (width[0], width[1]) if along_x else (width[1], width[0])
        for lines in range(1, _MAX_LINES + 1):
            per_line = max(2 if lines == 1 else 1, round(lines * side / across))
            nx, ny = (per_line, lines) if along_x else (lines, per_line)
            xs = lattice_lines(lo[0], hi[0], nx, flo[0], fhi[0])
            ys = lattice_lines(lo[1], hi[1], ny, flo[1], fhi[1])
            path = boustrophedon(xs, ys, start, along_x)
            length = float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))
            if length > reach + 1e-9:
                break
            key = (nx * ny, int(along_x))
            if best_key is None or key > best_key:
                best_key, best = key, path
    return best


def boustrophedon(xs: Array, ys: Array, start: Array, rows_along_x: bool = True) -> Array:
    """Turning points ``(k, 2)`` of the sweep over the lattice ``xs x ys`` (m), after
    ``start``.

    The sweep starts at the lattice corner nearest ``start``; the returned path begins
    with ``start`` itself (the transit is its first segment).
    """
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
