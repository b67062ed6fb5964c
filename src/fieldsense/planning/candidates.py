"""The candidates' covariance in the form greedy placement needs (DESIGN section 6).

Greedy MI placement over candidate readings ``V`` needs, of their covariance ``S`` (Eq. 7
plus each reading's noise), the diagonal, single columns ``S[:, a]``, the diagonal of the
precision ``P = S^-1`` and single columns ``P[:, a]`` (:mod:`fieldsense.planning.placement`
updates every conditional variance from these by rank-one steps). Two exact forms:

* :class:`MatrixCovariance`: ``S`` as a matrix (any candidates, any solver's covariance);
  ``P`` through its Cholesky factor ``L`` and ``L^-1`` (``dpotrf``, ``dtrtri``): ``diag P``
  are the squared column norms of ``L^-1``, ``P[:, a] = L^-T (L^-1 e_a)``. ``2/3 n^3`` flops.
* :class:`LatticeCovariance`: readings of an unconditioned prior that are translates of one
  footprint over a full regular ``n_x x n_y`` lattice, with equal noise. Then
  ``S[l, m] = T(|i_l - i_m|, |j_l - j_m|) + r [l = m]``, where ``T`` is one row of ``S``
  (from the kernel, Eq. 7; ``T`` depends on ``|di|`` and ``|dj|`` only when the footprint is
  mirror-symmetric in x and in y, which is checked). ``S`` then commutes with both mirror
  images of the lattice, and in the orthonormal basis of even and odd pairs
  ``(e_i +- e_{m-1-i}) / sqrt 2`` along each axis (``e_mid`` alone for an odd length) it is
  block diagonal with four blocks of about ``n / 4``. A block entry is a sum of four table
  values (``t(|k - k'|) +- t(m - 1 - k - k')`` per axis, the Toeplitz-plus-Hankel form of
  a symmetric Toeplitz matrix in that basis). Factorising the blocks costs ``n^3 / 24``
  flops instead of ``2/3 n^3`` and ``n^2 / 4`` numbers of memory instead of ``n^2``, with
  no approximation: 16 and 4 times less. The table ``T`` costs ``n q^2`` kernel
  evaluations (``q`` quadrature nodes a footprint), half of that when the steps are equal
  and the footprint is its own image under exchanging x and y (``T(di, dj) = T(dj, di)``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import lapack
from scipy.spatial import distance

from fieldsense._typing import Array
from fieldsense.gp.covariance import CovarianceModel
from fieldsense.gp.dense import footprint_covariance
from fieldsense.gp.numerics import FIX, NumericalError, check_pivots
from fieldsense.sensing.sensors import Footprint

_ROWS = 16  # footprints per kernel block of T: 16 x 72 x 72 x 8 B = 0.7 MB, stays in cache


def _factor(s: Array, r: Array, what: str) -> tuple[float, Array]:
    """``log |s|`` and ``L^-1`` of ``s`` (Fortran order, destroyed), the pivots of ``L``
    checked against the noise variances ``r``."""
    chol, info = lapack.dpotrf(s, lower=1, clean=1, overwrite_a=1)
    if info != 0:
        raise NumericalError(
            f"{what}: the candidates' covariance is not positive definite in double "
            f"precision; {FIX}"
        )
    pivots = np.diag(chol).copy()
    check_pivots(pivots, r, what)
    inv, info = lapack.dtrtri(chol, lower=1, overwrite_c=1)
    if info != 0:  # pragma: no cover - a checked factor has a non-zero diagonal
        raise NumericalError(f"{what}: the Cholesky factor is singular; {FIX}")
    return 2.0 * float(np.sum(np.log(pivots))), np.asarray(inv, dtype=np.float64)


@dataclass
class MatrixCovariance:
    """``S`` given as a matrix ``(n, n)``; ``noise`` ``(n,)`` the readings' noise variances
    (degC^2) included on its diagonal (they bound the pivots from below)."""

    matrix: Array
    noise: Array
    what: str = "placement"
    _inv: Array | None = field(default=None, repr=False)
    _logdet: float = math.nan

    @property
    def n(self) -> int:
        """Number of candidates."""
        return int(self.matrix.shape[0])

    def diagonal(self) -> Array:
        """``diag S`` (degC^2)."""
        return np.array(np.diag(self.matrix), dtype=np.float64)

    def column(self, a: int) -> Array:
        """``S[:, a]`` (degC^2)."""
        return np.array(self.matrix[:, a], dtype=np.float64)

    def factorise(self) -> None:
        """Take ``L^-1`` (once)."""
        if self._inv is None:
            self._logdet, self._inv = _factor(
                np.array(self.matrix, order="F"), self.noise, self.what
            )

    def precision_diagonal(self) -> Array:
        """``diag S^-1`` (degC^-2): squared column norms of ``L^-1``."""
        self.factorise()
        assert self._inv is not None
        return np.asarray(np.einsum("ij,ij->j", self._inv, self._inv), dtype=np.float64)

    def precision_column(self, a: int) -> Array:
        """``S^-1[:, a] = L^-T (L^-1 e_a)`` (degC^-2)."""
        self.factorise()
        assert self._inv is not None
        return np.asarray(self._inv[a:, :].T @ self._inv[a:, a], dtype=np.float64)

    def logdet(self) -> float:
        """``log |S|``."""
        self.factorise()
        return self._logdet


@dataclass(frozen=True)
class Grid:
    """Lattice indices of translated footprints: candidate ``l`` sits at ``(i[l], j[l])``
    of an ``nx x ny`` lattice (x index, y index); ``swap``: the steps are equal and the
    footprint is its own image under exchanging x and y, so ``T(di, dj) = T(dj, di)``."""

    nx: int
    ny: int
    i: NDArray[np.intp]
    j: NDArray[np.intp]
    swap: bool = False


def find_grid(fp: Footprint, noise: Array) -> tuple[Grid | None, str]:
    """The lattice of ``fp`` when :class:`LatticeCovariance` applies, else ``None``; and a
    few words saying which (why not, when not)."""
    pts, w = fp.points, fp.weights
    n = len(fp)
    if n == 0:
        return None, "no candidates"
    span = float(np.ptp(pts.reshape(-1, 2), axis=0).max()) if pts.size else 0.0
    tol = 1e-9 * max(1.0, span)
    if not np.all(np.abs(noise - noise[0]) <= 1e-12 * abs(noise[0])):
        return None, "the candidates' noise differs"
    if not np.all(np.abs(w - w[0]) <= 1e-12):
        return None, "the candidates' footprints differ"
    shift = pts[:, 0, :] - pts[0, 0, :]
    if not np.all(np.abs(pts - shift[:, None, :] - pts[0][None]) <= tol):
        return None, "the candidates' footprints are not translates of one another"
    axes = []
    for d in (0, 1):
        idx = _axis_index(shift[:, d], tol)
        if idx is None:
            return None, "the candidates are not on a regular lattice"
        axes.append(idx)
    (i, nx, sx), (j, ny, sy) = axes
    if n != nx * ny or np.unique(j * nx + i).size != n:
        return None, "the candidates do not fill a full lattice"
    if not all(_symmetric(pts[0], w[0], flip, tol) for flip in ("x", "y")):
        return None, "the footprint is not mirror-symmetric in x and y"
    swap = nx > 1 and ny > 1 and abs(sx - sy) <= tol and _symmetric(pts[0], w[0], "xy", tol)
    why = f"exact, a {nx} x {ny} lattice in four mirror-symmetric blocks"
    return Grid(nx, ny, i, j, swap), why


def _axis_index(v: Array, tol: float) -> tuple[NDArray[np.intp], int, float] | None:
    """Indices ``k`` with ``v = v_min + k step`` (to ``tol``), their count and the step
    (m; 0 for one level), or ``None``."""
    s = np.sort(v)
    levels = s[np.concatenate([[True], np.diff(s) > tol])]
    m = levels.size
    if m == 1:
        return np.zeros(v.size, dtype=np.intp), 1, 0.0
    step = (levels[-1] - levels[0]) / (m - 1)
    if not np.all(np.abs(levels - (levels[0] + step * np.arange(m))) <= tol):
        return None
    k = np.rint((v - levels[0]) / step).astype(np.intp)
    if not np.all(np.abs(v - (levels[0] + step * k)) <= tol):
        return None
    return k, m, float(step)


def _symmetric(points: Array, weights: Array, flip: str, tol: float) -> bool:
    """Whether the footprint (nodes ``(q, 2)``, weights ``(q,)``) is its own image under
    ``flip`` about its centre: ``"x"`` mirrors x, ``"y"`` mirrors y, ``"xy"`` exchanges
    them."""
    keep = weights > 0
    p, w = points[keep], weights[keep]
    c = w @ p
    d = p - c
    image = c + {"x": d * [-1.0, 1.0], "y": d * [1.0, -1.0], "xy": d[:, ::-1]}[flip]
    dist = distance.cdist(image, p)
    near = np.argmin(dist, axis=1)
    return bool(
        np.all(dist[np.arange(len(p)), near] <= tol)
        and np.unique(near).size == len(p)
        and np.all(np.abs(w[near] - w) <= 1e-12)
    )


def _axis_blocks(m: int) -> list[tuple[Array, Array, Array, Array, NDArray[np.intp], Array]]:
    """Per parity (even, odd) of an axis of ``m`` points: the weights and distances of the
    two table terms between basis rows ``(W1, D1, W2, D2)``, and each point's row and
    coefficient in that parity's basis (coefficient 0: no component)."""
    h, odd = m // 2, m % 2
    pos = np.arange(m)
    k = np.minimum(pos, m - 1 - pos)
    mid = (pos == h) & (odd == 1)
    out = []
    for sign in (1.0, -1.0):
        rows = np.arange(h + odd if sign > 0 else h)
        f = np.where((rows == h) & (odd == 1), 1 / math.sqrt(2), 1.0)
        ff = np.outer(f, f)
        d1 = np.abs(rows[:, None] - rows[None, :])
        d2 = (m - 1) - rows[:, None] - rows[None, :]
        if sign > 0:
            coef = np.where(mid, 1.0, 1 / math.sqrt(2))
        else:
            coef = np.where(mid, 0.0, np.where(pos == k, 1.0, -1.0) / math.sqrt(2))
        out.append((ff, d1, sign * ff, d2, k.astype(np.intp), coef))
    return out


@dataclass
class _Block:
    local: NDArray[np.intp]  # (n,) each candidate's row in the block
    coef: Array  # (n,) its coefficient (0: none)
    inv: Array  # L^-1 of the block
    logdet: float


class LatticeCovariance:
    """``S`` of readings on a :class:`Grid` (see the module docstring), exact.

    Parameters
    ----------
    model
        The covariance model (the prior must be unconditioned).
    footprint
        The candidates' footprints.
    noise
        ``(n,)`` equal noise variances (degC^2) added on the diagonal.
    grid
        Their lattice, from :func:`find_grid`.
    """

    def __init__(
        self, model: CovarianceModel, footprint: Footprint, noise: Array, grid: Grid
    ) -> None:
        self.grid = grid
        self.noise = np.asarray(noise, dtype=np.float64)
        self.r = float(noise[0])
        corner = footprint[np.flatnonzero((grid.i == 0) & (grid.j == 0))[:1]]
        # T[dj, di] = Cov(corner, candidate at (di, dj)); with the x-y exchange symmetry,
        # those with di < dj < nx are T[di, dj] (half the kernel evaluations)
        direct = (grid.i >= grid.j) | (grid.j >= grid.nx) | (not grid.swap)
        rows = np.flatnonzero(direct)
        self.table = np.empty((grid.ny, grid.nx))
        for s in range(0, rows.size, _ROWS):
            part = rows[s : s + _ROWS]
            cov = footprint_covariance(model, corner, footprint[part])[0]
            self.table[grid.j[part], grid.i[part]] = cov
        if grid.swap:
            low = np.flatnonzero(~direct)
            self.table[grid.j[low], grid.i[low]] = self.table[grid.i[low], grid.j[low]]
        self._blocks: list[_Block] | None = None

    @property
    def n(self) -> int:
        """Number of candidates."""
        return int(self.grid.i.size)

    def diagonal(self) -> Array:
        """``diag S`` (degC^2)."""
        return np.full(self.n, self.table[0, 0] + self.r)

    def column(self, a: int) -> Array:
        """``S[:, a]`` (degC^2) from the table."""
        g = self.grid
        out = self.table[np.abs(g.j - g.j[a]), np.abs(g.i - g.i[a])]
        out[a] += self.r
        return np.asarray(out, dtype=np.float64)

    def factorise(self) -> None:
        """Build and factorise the four mirror-symmetric blocks (once)."""
        if self._blocks is not None:
            return
        g = self.grid
        blocks = []
        for py in _axis_blocks(g.ny):
            for px in _axis_blocks(g.nx):
                my, mx = py[0].shape[0], px[0].shape[0]
                if my == 0 or mx == 0:
                    continue
                # x first: u[dy, c, c'] = sum_b wx_b T[dy, dx_b], then y: four table terms
                u = px[0] * self.table[:, px[1]] + px[2] * self.table[:, px[3]]
                b = np.empty((my, mx, my, mx))
                for r in range(my):  # row r of the y factor: (mx, my, mx) at a time
                    w1, w2 = py[0][r][:, None, None], py[2][r][:, None, None]
                    b[r] = (w1 * u[py[1][r]] + w2 * u[py[3][r]]).transpose(1, 0, 2)
                s = b.reshape(my * mx, my * mx)
                s[np.diag_indices_from(s)] += self.r
                # s is symmetric: its transpose is the same matrix in Fortran order (no copy)
                logdet, inv = _factor(s.T, np.full(my * mx, self.r), "placement")
                coef = py[5][g.j] * px[5][g.i]
                local = np.where(coef != 0.0, py[4][g.j] * mx + px[4][g.i], 0)
                blocks.append(_Block(local, coef, inv, logdet))
        self._blocks = blocks

    def precision_diagonal(self) -> Array:
        """``diag S^-1`` (degC^-2): ``sum_b coef_b^2 (B_b^-1)_vv``."""
        self.factorise()
        assert self._blocks is not None
        out = np.zeros(self.n)
        for b in self._blocks:
            d = np.einsum("ij,ij->j", b.inv, b.inv)
            out += b.coef**2 * d[b.local]
        return out

    def precision_column(self, a: int) -> Array:
        """``S^-1[:, a] = Q' B^-1 Q e_a`` (degC^-2)."""
        self.factorise()
        assert self._blocks is not None
        out = np.zeros(self.n)
        for b in self._blocks:
            if b.coef[a] == 0.0:
                continue
            v = int(b.local[a])
            col = b.inv[v:, :].T @ b.inv[v:, v]
            out += b.coef * (b.coef[a] * col[b.local])
        return out

    def logdet(self) -> float:
        """``log |S|`` (the basis change is orthogonal)."""
        self.factorise()
        assert self._blocks is not None
        return float(sum(b.logdet for b in self._blocks))
