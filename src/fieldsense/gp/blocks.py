"""Blocks of the nearest-neighbour solver: which readings a block sees, its factor kept, and
the readings and blocks shared along a lineage of posteriors (:class:`Store`, :class:`MapCache`).

A block is a square of targets (grid cells) conditioned exactly on a set ``S`` of readings
(:mod:`fieldsense.gp.local`). Readings are ranked for a block ``[lo, hi]`` by :func:`keys`:
outside the box by the squared gap to it, inside by the squared distance to its centre
(less the squared half-diagonal, so every reading inside comes first); ties by index. A
block's *nearest* readings are the ``m`` first in that order.

Along a flight (posteriors each conditioned on more readings than the last) a
:class:`Block` keeps its Cholesky factor and grows it instead of starting again:

* reading ``i`` *enters* the block when it is among the ``m`` nearest of readings
  ``0..i``; entering readings are appended to ``S`` (new rows of the factor, ``O(s^2)``
  each, instead of ``O(s^3)`` for a new factor);
* so ``S`` always contains the block's ``m`` nearest readings (a reading among them now was
  among them when it arrived, or at the last refresh), and conditioning on a superset can
  only lower the variance towards the exact one: the std is at most that of the ``m``
  nearest alone and never below the exact std, and the bounds of ``docs/solver.md`` hold;
* when ``S`` has grown by ``m / 2`` readings it is *refreshed* to the ``m`` nearest, a
  subset of ``S`` whose covariances are kept, so no covariance is computed twice.
"""

from __future__ import annotations

import operator
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import blas, lapack
from scipy.spatial import cKDTree

from fieldsense._typing import Array
from fieldsense.gp.numerics import NumericalError, check_pivots
from fieldsense.gp.tables import IRREGULAR, Tables
from fieldsense.sensing.readings import Readings
from fieldsense.sensing.sensors import Footprint

Index = NDArray[np.int64]
_TREE_TAIL = 1024  # readings after the Vecchia search tree before it is built again
Pairs = Callable[[Index, Index], Array]
"""``cov(ia, ib)``: the ``(len(ia), len(ib))`` prior covariances of readings with readings."""
Cross = Callable[[Index], Array]
"""``cross(ia)``: the ``(len(ia), cells)`` prior covariances of readings with the block."""


def keys(lo: Array, hi: Array, centres: Array) -> Array:
    """Rank of readings at ``centres (..., 2)`` for the boxes ``[lo, hi]`` (``(..., 2)``,
    broadcast against them), m^2, lower first."""
    x, y = centres[..., 0], centres[..., 1]
    gx = np.maximum(np.maximum(lo[..., 0] - x, x - hi[..., 0]), 0.0)
    gy = np.maximum(np.maximum(lo[..., 1] - y, y - hi[..., 1]), 0.0)
    out = gx * gx + gy * gy
    dx, dy = x - (lo[..., 0] + hi[..., 0]) / 2, y - (lo[..., 1] + hi[..., 1]) / 2
    hx, hy = (hi[..., 0] - lo[..., 0]) / 2, (hi[..., 1] - lo[..., 1]) / 2
    inner = dx * dx + dy * dy - (hx * hx + hy * hy)
    return np.asarray(np.where(out == 0.0, inner, out), dtype=np.float64)


def nearest(tree: cKDTree, centres: Array, lo: Array, hi: Array, m: int) -> tuple[Index, Array]:
    """The ``m`` readings first in the order of :func:`keys` and their keys, in that order
    (exactly: candidates by distance to the centre are widened until none left out can
    rank before the ``m``-th)."""
    n = len(centres)
    mid, h = (lo + hi) / 2, float(np.linalg.norm((hi - lo) / 2))
    k = min(n, 2 * m)
    while True:
        dist, cand = tree.query(mid, k=k)
        cand = np.atleast_1d(np.asarray(cand, dtype=np.int64))
        kc = keys(lo, hi, centres[cand])
        order = np.lexsort((cand, kc))[:m]
        if k == n:
            break
        r = float(np.atleast_1d(dist)[-1])  # every reading left out is at least this far
        bound = (r - h) ** 2 if r >= h else r * r - h * h
        if kc[order[-1]] < bound:
            break
        k = min(n, 2 * k)
    return cand[order], kc[order]


def entries(
    top: tuple[Array, Index], k_new: Array, i_new: Index, m: int
) -> tuple[NDArray[np.bool_], tuple[Array, Index]]:
    """Which of the consecutive new readings ``i_new`` (keys ``k_new``) enter a block whose
    ``m`` nearest so far are ``top`` (keys ascending, indices), and the new ``top``."""
    tk, ti = top
    enter = np.zeros(len(i_new), dtype=bool)
    cand = np.flatnonzero(k_new < tk[-1])  # only these can rank among the m first
    if cand.size == 0:
        return enter, top
    kc = k_new[cand]
    before = np.searchsorted(tk, kc, side="right")
    among = np.sum(np.tri(cand.size, k=-1, dtype=bool) & (kc[None, :] <= kc[:, None]), axis=1)
    enter[cand] = before + among < m
    allk, alli = np.concatenate([tk, kc]), np.concatenate([ti, i_new[cand]])
    order = np.lexsort((alli, allk))[:m]
    return enter, (allk[order], alli[order])


@dataclass
class Block:
    """One block's readings ``idx`` (``s`` of them), their covariance ``cc`` (noise
    included, ``[:s, :s]``) and its Cholesky factor ``C = L L'`` in two parts: ``l11``, the
    lower factor of the first ``s0 = len(l11)`` readings (contiguous: solves read it in
    place), and ``tail``, whose row ``i`` holds ``L[s0 + i, :s0 + i + 1]`` (the rows appended
    since). Rows of the cross covariances ``k`` and of ``wz = L^-1 [k, 1, u]`` (:attr:`w`,
    :attr:`z1`, :attr:`zu`); ``terms`` the three rows of Eqs. 4-5 at the block's cells;
    ``top`` its ``m`` nearest; ``base`` its size at the last refresh. Only the lower
    triangles of ``l11`` and of the tail's last columns are read."""

    idx: Index
    cc: Array
    l11: Array
    tail: Array
    k: Array
    wz: Array
    terms: Array
    top: tuple[Array, Index]
    base: int

    @property
    def size(self) -> int:
        return len(self.idx)

    @property
    def w(self) -> Array:
        """Rows of ``L^-1 k``."""
        return self.wz[:, :-2]

    @property
    def z1(self) -> Array:
        """``L^-1 1``."""
        return self.wz[:, -2]

    @property
    def zu(self) -> Array:
        """``L^-1 u`` (NaN without values)."""
        return self.wz[:, -1]

    def nbytes(self) -> int:
        parts = (self.cc, self.l11, self.tail, self.k, self.wz)
        return int(sum(a.nbytes for a in parts))

    @classmethod
    def build(
        cls,
        idx: Index,
        c: Array,
        kx: Array,
        r: Array,
        u: Array | None,
        prior_var: Array,
        top: tuple[Array, Index],
        what: tuple[str, str],
        cap: int | None = None,
    ) -> Block:
        """From the covariance ``c`` of readings ``idx`` (noise included) and ``kx`` with the
        cells; ``r`` their noise variances (pivots' floor), ``u`` residuals; room for ``cap``
        readings (at least ``s``; default half as many again: a block grows past it by
        reallocating)."""
        s, cells = len(idx), kx.shape[1]
        cap = max(cap, s) if cap is not None else s + max(16, s // 2)
        cc, k, wz = np.empty((cap, cap)), np.empty((cap, cells)), np.empty((cap, cells + 2))
        l11 = _cholesky(c, r, what)
        cc[:s, :s], k[:s] = c, kx
        wz[:s, :cells], wz[:s, cells] = kx, 1.0  # [kx, 1, u] solved in place (no copies)
        wz[:s, cells + 1] = np.nan if u is None else u
        out = blas.dtrsm(1.0, l11.T, wz[:s].T, side=1, lower=0, overwrite_b=1)
        if not np.shares_memory(out, wz):  # f2py copied instead of solving in place
            wz[:s] = out.T
        blk = cls(idx, cc, l11, np.empty((cap - s, cap)), k, wz, np.empty((3, cells)), top, s)
        blk.terms[2] = prior_var
        blk._add_terms(0, s)
        return blk

    def grow(
        self,
        new: Index,
        b: Array,
        d: Array,
        kx: Array,
        r: Array,
        u: Array | None,
        what: tuple[str, str],
    ) -> None:
        """Append readings ``new``: ``b (s, q)`` their covariances with ``idx``, ``d`` among
        them (noise included), ``kx`` with the cells; ``r``, ``u`` as in :meth:`build`."""
        s, q, s0 = self.size, len(new), len(self.l11)
        if s + q > len(self.cc):
            self._reserve(s + q + max(16, (s + q) // 2))
        l21 = self._lsolve(np.ascontiguousarray(b))
        schur = d - l21 @ l21.T
        rhs = _rhs(kx, u) - l21 @ self.wz[:s]
        l22 = _cholesky(schur, r, what)
        self.wz[s : s + q] = _solve_lower(l22, rhs)
        rows = self.tail[s - s0 : s - s0 + q]
        rows[:, :s], rows[:, s : s + q] = l21, l22
        cc = self.cc
        cc[:s, s : s + q], cc[s : s + q, :s], cc[s : s + q, s : s + q] = b, b.T, d
        self.k[s : s + q] = kx
        self.idx = np.concatenate([self.idx, new])
        self._add_terms(s, s + q)

    def refresh(
        self, keep: Index, r: Array, u: Array | None, prior_var: Array, what: tuple[str, str]
    ) -> None:
        """Condition on the readings at positions ``keep`` of ``idx`` alone (distinct), in
        that order: the factor's rows of the longest prefix ``0, 1, ...`` that ``keep``
        starts with stay as they are (they depend on those readings only), the rest are
        refactored from the kept covariances; ``r``, ``u`` of the kept readings."""
        n = len(keep)
        lead = np.flatnonzero(keep != np.arange(n))
        j = int(lead[0]) if lead.size else n
        l11 = np.empty((n, n))
        l11[:j, :j] = self._lower_rows(np.arange(j), j)
        rest = keep[j:]
        l21 = self._lower_rows(rest, j)
        rows = np.take(self.cc, rest, axis=0)  # the prefix's covariances stay in place
        cc = self.cc
        cc[j:n, :j] = rows[:, :j]
        cc[:j, j:n] = rows[:, :j].T
        cc[j:n, j:n] = np.take(rows, rest, axis=1)
        self.k[j:n] = self.k[rest]
        if j < n:
            schur = cc[j:n, j:n] - l21 @ l21.T
            rhs = _rhs(self.k[j:n], None if u is None else u[j:]) - l21 @ self.wz[:j]
            l22 = _cholesky(schur, r[j:], what)
            self.wz[j:n] = _solve_lower(l22, rhs)
            l11[j:, :j], l11[j:, j:] = l21, l22
        self.l11, self.idx = l11, self.idx[keep]
        if len(self.tail) < len(self.cc) - n:
            self.tail = np.empty((len(self.cc) - n, len(self.cc)))
        self.terms[2] = prior_var
        self._add_terms(0, n)
        self.base = n

    def _lsolve(self, b: Array) -> Array:
        """``(L^-1 b)'`` for ``b (s, q)`` (C order): blockwise forward substitution, ``l11``
        read in place (BLAS trsm from the right on transposes: no copy of it)."""
        s, s0 = len(b), len(self.l11)
        x = np.empty((b.shape[1], s))
        x[:, :s0] = blas.dtrsm(1.0, self.l11.T, b[:s0].T, side=1, lower=0)
        if s > s0:
            rows = self.tail[: s - s0]
            rest = b[s0:].T - x[:, :s0] @ rows[:, :s0].T
            x[:, s0:] = blas.dtrsm(1.0, rows[:, s0:s].T, rest, side=1, lower=0)
        return x

    def _lower_rows(self, pos: Index, cols: int) -> Array:
        """Rows ``pos`` of ``L``, columns ``:cols`` (each row's part on or below the
        diagonal is what a caller may read)."""
        s0 = len(self.l11)
        out = np.empty((len(pos), cols))
        head = pos < s0
        out[head, : min(cols, s0)] = self.l11[pos[head], : min(cols, s0)]
        out[~head] = self.tail[pos[~head] - s0, :cols]
        return out

    def _add_terms(self, a: int, b: int) -> None:
        """Add rows ``a:b`` of ``wz`` to the terms (``terms[2]`` holds the variance so far;
        ``a = 0`` starts the two others)."""
        w, z = self.wz[a:b, :-2], self.wz[a:b, -2:]
        if a == 0:
            self.terms[:2] = z.T[::-1] @ w
        else:
            self.terms[:2] += z.T[::-1] @ w
        self.terms[2] -= np.einsum("ij,ij->j", w, w)

    def _reserve(self, cap: int) -> None:
        s, s0 = self.size, len(self.l11)
        cc = np.empty((cap, cap))
        cc[:s, :s] = self.cc[:s, :s]
        tail = np.empty((cap - s0, cap))
        tail[: s - s0, :s] = self.tail[: s - s0, :s]
        self.cc, self.tail = cc, tail
        for name in ("k", "wz"):
            a = getattr(self, name)
            grown = np.empty((cap, a.shape[1]))
            grown[:s] = a[:s]
            setattr(self, name, grown)


def _rhs(kx: Array, u: Array | None) -> Array:
    """``[kx, 1, u]`` (NaN for ``u`` without values), the right-hand sides of a block."""
    q, cells = kx.shape
    out = np.empty((q, cells + 2))
    out[:, :cells], out[:, cells] = kx, 1.0
    out[:, cells + 1] = np.nan if u is None else u
    return out


def _solve_lower(low: Array, rhs: Array) -> Array:
    """``low^-1 rhs`` for a C-order lower factor (BLAS trsm from the right on transposes)."""
    out: Array = blas.dtrsm(1.0, low.T, rhs.T, side=1, lower=0).T
    return out


def _cholesky(a: Array, r: Array, what: tuple[str, str]) -> Array:
    """Lower Cholesky factor of the symmetric ``a``, its pivots at least ``r / 2`` (as
    :func:`fieldsense.gp.numerics.cholesky`; LAPACK called directly: these are small)."""
    c, info = lapack.dpotrf(np.ascontiguousarray(a).T, lower=0, clean=1)  # a = c' c
    if info != 0:
        raise NumericalError(
            f"{what[0]}: the readings' covariance is not positive definite in double "
            f"precision; {what[1]}"
        )
    low: Array = c.T
    check_pivots(np.diag(low), r, *what)
    return low


class Store:
    """The readings of one lineage of posteriors in growing arrays (centres, shape ids, noise
    variances, values) and a search tree over a prefix, so conditioning on a few more
    readings does not copy all of them. Appended in place only by the posterior whose
    ``parts`` it holds (the newest); any other gets a copy."""

    def __init__(self) -> None:
        self.parts: tuple[tuple[Readings, Index], ...] = ()
        self.n = 0
        self.centres, self.noise = np.zeros((0, 2)), np.zeros(0)
        self.shapes = np.zeros(0, dtype=np.int64)
        self.values: Array | None = np.zeros(0)
        self.tree: tuple[int, cKDTree] | None = None

    def extended(
        self, parts: tuple[tuple[Readings, Index], ...], new: Readings, sid: Index
    ) -> Store:
        """The store of ``parts`` plus ``(new, sid)``: this one if it holds ``parts``."""
        store = self
        if self.parts is not parts:
            store = Store()
            for r, s in parts:
                store = store.extended(store.parts, r, s)
        n, k = store.n, len(new)
        if n + k > len(store.noise):
            cap = max(n + k, 2 * len(store.noise), 1024)
            store._grow(cap)
        store.centres[n : n + k] = new.footprint.centres()
        store.shapes[n : n + k], store.noise[n : n + k] = sid, new.noise_var
        if store.values is not None and new.values is not None:
            store.values[n : n + k] = new.values
        else:
            store.values = None
        store.parts, store.n = (*parts, (new, sid)), n + k
        return store

    def reclassify(self, tables: Tables) -> None:
        """Shape ids for the readings stored as irregular whose shape has since a table."""
        odd = np.flatnonzero(self.shapes[: self.n] == IRREGULAR)
        if odd.size:
            fp = Footprint.concat([r.footprint for r, _ in self.parts])[odd]
            self.shapes[odd] = tables.classify(fp, register=False)

    def _grow(self, cap: int) -> None:
        n = self.n
        for name in ("centres", "noise", "shapes", "values"):
            a = getattr(self, name)
            if a is not None:
                b = np.zeros((cap, *a.shape[1:]), dtype=a.dtype)
                b[:n] = a[:n]
                setattr(self, name, b)

    def earlier_tree(self, s: int) -> tuple[int, cKDTree | None]:
        """A tree over readings ``0..t-1`` for some ``t <= s`` with ``s - t <= _TREE_TAIL``."""
        if s == 0:
            return 0, None
        if self.tree is None or self.tree[0] > s or s - self.tree[0] > _TREE_TAIL:
            self.tree = (s, cKDTree(self.centres[:s]))
        return self.tree


@dataclass
class MapCache:
    """Grid blocks of the posteriors of one lineage (each conditioned on more readings than
    the last), shared between them, so a map along a flight recomputes only what the new
    readings change: a :class:`~fieldsense.gp.blocks.Block` per block (its factor grown by
    the readings that enter it) when they fit in a memory budget, else the block's
    nearest readings and terms (kept while those readings are unchanged).

    Valid for a posterior whose ``parts`` extend ``parts`` (the same readings objects, so
    the same indices name the same readings) on the same grid and block layout; ``n``
    readings made the last map, whose terms are ``out``.
    """

    parts: tuple[tuple[Readings, Index], ...] = ()
    layout: tuple[object, ...] = ()
    blocks: dict[bytes, Block | tuple[Index, Array]] = field(default_factory=dict)
    n: int = 0
    out: Array | None = None
    groups: tuple[list[bytes], list[Index], Array, Array] | None = None

    def start(self, parts: tuple[tuple[Readings, Index], ...], layout: tuple[object, ...]) -> bool:
        """Keep the blocks if ``parts`` and ``layout`` continue the cached ones, else drop;
        true if the cached map is this one (no reading since)."""
        prefix = len(parts) >= len(self.parts) and all(map(operator.is_, self.parts, parts))
        if not prefix or layout != self.layout:
            self.blocks, self.n, self.out, self.groups = {}, 0, None, None
        same = prefix and layout == self.layout and len(parts) == len(self.parts)
        self.parts, self.layout = parts, layout
        return same and self.out is not None


def groups(centres: Array, side: float) -> tuple[list[bytes], list[Index], Array, Array]:
    """Blocks of side ``side`` (m) over targets at ``centres``: names, members (indices),
    boxes' corners."""
    key = np.floor(centres / side).astype(np.int64)
    _, block = np.unique(key, axis=0, return_inverse=True)
    block = block.reshape(-1)
    order = np.argsort(block, kind="stable")
    members = np.split(order, np.flatnonzero(np.diff(block[order])) + 1)
    lo = np.array([centres[g].min(axis=0) for g in members])
    hi = np.array([centres[g].max(axis=0) for g in members])
    return [key[g[0]].tobytes() for g in members], members, lo, hi


def block_bytes(m: int, cells: int) -> int:
    """Most memory a kept block of ``cells`` cells reaches: built on its ``m`` nearest with
    room for ``m / 2`` more (it is refreshed before it needs more), its covariance, factor
    (leading part and appended rows) and rows of :class:`Block`."""
    cap = m + max(16, m // 2)
    return 8 * (cap * cap + (cap - m) * cap + m * m + 2 * cap * (cells + 2))


__all__ = ["Block", "MapCache", "Store", "block_bytes", "entries", "groups", "keys", "nearest"]
