"""The nearest-neighbour solver: any kernel, any number of readings (local kriging in blocks).

The grid (or any set of points) is cut into square blocks of ``b x b`` cells (``b`` from
the cost model: a block's factor, ``m^3 / 3`` flops, costs what its cells' own solves do,
``m^2`` each, when it has about ``m / 3`` cells; at most half the kernel's range from the
block's centre to its corners), whatever the readings' spread. Each block is conditioned on
the ``m`` readings nearest to it (``m = neighbours``; the order of
:func:`fieldsense.gp.blocks.keys`), and its cells get the exact Eqs. 4-5 *given those
readings*:

    k_b' C_NN^-1 u_N,   k_b' C_NN^-1 1,   K(0) - k_b' C_NN^-1 k_b.

Covariances come from :class:`~fieldsense.gp.tables.Tables` (footprint shapes tabulated
once, their error measured), so a block costs ``O(m^3 + cells m)`` whatever the kernel and
the number of readings. Maps along a flight keep each block's factor and grow it by the
readings that enter its nearest (:mod:`fieldsense.gp.blocks`): each block is then
conditioned on a superset of its ``m`` nearest readings.

What this gives up, and what it keeps (see ``docs/solver.md``):

* the variance is the variance given a *subset* of the readings, so it is never below the
  exact one (conditioning on more readings cannot raise a Gaussian variance), up to the
  tables' measured error; the mean differs from the exact mean by a quantity whose prior
  variance is exactly the difference of the two variances (law of total variance);
* with ``n <= 2 m`` readings (:data:`EXACT_FACTOR`) every target is conditioned on all of
  them, one factor for all, and the solver is exact;
* the sufficient scalars (:class:`~fieldsense.gp.posterior.Summary`, hence the mean level
  under any ``mean_std`` prior and the log likelihood) follow Vecchia's approximation
  (Vecchia 1988) beyond ``2 m`` readings: each reading is conditioned on its ``VECCHIA``
  nearest earlier readings, a proper joint density.

The numerical checks of :mod:`fieldsense.gp.numerics` apply where their identities hold:
each block's Cholesky pivots are at least half the readings' noise variances, and each
block's terms obey the Cauchy-Schwarz bounds in *that block's* ``C_NN^-1`` inner product
(``uu_N = u_N' C_NN^-1 u_N``, ``oo_N``), with the known-mean variance allowed below zero by
at most the tables' stated tolerance times the sill (their error, not rounding); the
Vecchia conditional variances are pivots too, and the GLS level bound holds for the
Vecchia summary exactly (it is a sum of squares). Readings are fused with at least
:data:`LOCAL_FLOOR` times the tables' tolerance times the sill.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
from numpy.typing import NDArray
from scipy import linalg
from scipy.spatial import cKDTree, distance

from fieldsense._typing import Array
from fieldsense.geometry.area import Area
from fieldsense.gp.blocks import Block, MapCache, Store, block_bytes, entries, groups, keys, nearest
from fieldsense.gp.covariance import CovarianceModel
from fieldsense.gp.numerics import (
    FIX,
    JITTER,
    check_pivots,
    check_terms,
    cholesky,
    effective_noise,
    floor_note,
)
from fieldsense.gp.posterior import Posterior, Summary
from fieldsense.gp.tables import IRREGULAR, POINT, Tables, exact_pairs
from fieldsense.sensing.readings import Readings
from fieldsense.sensing.sensors import Footprint

Index = NDArray[np.int64]
NEIGHBOURS = 256
VECCHIA = 32
EXACT_FACTOR = 2
"""With at most this many times ``neighbours`` readings the solver conditions every target on
every reading (:attr:`LocalPosterior.exact_up_to`)."""
TABLE_TOL = 3e-3  # covariance tables' error, relative to the sill (see gp.tables)
_VECCHIA_CHUNK = 1024  # readings per Vecchia batch (memory: chunk^2 doubles)
_BLOCK_POINTS = 1024  # most targets per solve (memory: targets x m doubles, cache-sized)
_CACHE_BYTES = 1 << 30  # most memory for the factors a map cache keeps (estimated up front)
"""Bytes: a lineage's grid blocks keep their factors when the estimate fits."""
LOCAL_FLOOR = 0.1
"""The local solver's noise floor relative to the tables' tolerance (times the sill): below
it the tables' error, not the readings, would shape the blocks' factors."""
LOCAL_FIX = "raise [solver] neighbours, set [solver] method = 'dense' (exact), or " + FIX
"""What a refusal of the local solver's answer suggests changing."""
_WHAT = ("local solver", LOCAL_FIX)


@dataclass(frozen=True)
class _Set:
    """Functionals: centres ``(n, 2)``, shape ids ``(n,)`` and their footprints (built when
    first needed: only pairs without a table read them)."""

    centres: Array
    shapes: Index
    make: Callable[[], Footprint]

    def __len__(self) -> int:
        return int(self.centres.shape[0])

    @cached_property
    def footprint(self) -> Footprint:
        return self.make()

    def take(self, rows: Index) -> _Set:
        return _Set(self.centres[rows], self.shapes[rows], lambda: self.footprint[rows])

    @classmethod
    def points(cls, xy: Array) -> _Set:
        shapes = np.full(xy.shape[0], POINT, dtype=np.int64)
        return cls(xy, shapes, lambda: Footprint(xy[:, None, :], np.ones((xy.shape[0], 1))))


@dataclass(frozen=True)
class LocalPosterior(Posterior):
    """Nearest-neighbour posterior; see the module docstring.

    Build the prior with :meth:`LocalPosterior.prior`. ``condition`` stores the readings;
    the maps and the Vecchia :attr:`summary` are computed when asked for (``pending``: the
    summary of the first readings it extends, kept from an ancestor; ``count`` readings).
    """

    model: CovarianceModel
    tables: Tables
    neighbours: int = NEIGHBOURS
    mean: float = 0.0
    mean_std: float = 0.0
    pending: tuple[int, Summary] = (0, Summary())
    parts: tuple[tuple[Readings, Index], ...] = ()
    count: int = 0
    cache: MapCache = field(default_factory=lambda: MapCache(), compare=False, repr=False)
    store: Store = field(default_factory=lambda: Store(), compare=False, repr=False)

    @classmethod
    def prior(
        cls,
        model: CovarianceModel,
        lower: Array,
        upper: Array,
        *,
        neighbours: int = NEIGHBOURS,
        tol: float = TABLE_TOL,
        mean: float = 0.0,
        mean_std: float = 0.0,
    ) -> LocalPosterior:
        """The unconditioned GP over the rectangle ``[lower, upper]`` (m); ``tol`` is the
        covariance tables' tolerance (relative to the sill; a tiny one sums every footprint
        pair exactly), ``mean_std`` the prior std of the constant ``mean`` (degC)."""
        d_max = float(np.linalg.norm(np.asarray(upper, float) - np.asarray(lower, float)))
        return cls(model, Tables(model, 1.05 * d_max + 1e-9, tol), neighbours, mean, mean_std)

    @property
    def exact_up_to(self) -> int:
        """Up to this many readings (:data:`EXACT_FACTOR` times ``neighbours``) every reading
        conditions every target, one factor for all: the solver is then exact. One factor of
        ``n`` readings costs ``n^3 / 3 + cells n^2`` flops, the blocks ``m^3 / 3`` each plus
        ``cells m^2``; at ``n = 2 m`` the first is at most about twice the second, and it
        saves the blocks' own overhead (500 point readings on the 80 x 80 grid: 0.12-0.14 s
        with 256 neighbours, one factor, against 0.20-0.23 s in blocks with 249;
        ``benchmarks/bench_neighbours.py --sizes 500 --neighbours 249,256``)."""
        return EXACT_FACTOR * self.neighbours

    def noise_floor(self) -> float:
        """:data:`LOCAL_FLOOR` times the tables' tolerance times the sill (at least the dense
        floor)."""
        return max(LOCAL_FLOOR * self.tables.tol, JITTER) * self.model.sill

    def floor_note(self, noise_std: float) -> str | None:
        reason = (
            f"the local solver's covariance tables are within {self.tables.tol:g} x [field] "
            f"sill; set [solver] method = 'dense' to fuse at {JITTER:g} x sill"
        )
        return floor_note(noise_std, self.model.nugget, self.noise_floor(), reason)

    def _fix(self) -> str:
        return LOCAL_FIX

    def _check(self, ku: Array, k1: Array, var: Array | None) -> None:
        """Nothing left to check here: every block's terms were checked against that
        block's own bounds when computed (:meth:`_solve`); the Vecchia summary's ``uu`` and
        ``oo`` do not bound a block's terms."""

    # -- readings ---------------------------------------------------------------------------
    def condition(self, readings: Readings) -> LocalPosterior:
        if len(readings) == 0:
            return self
        known = len(self.tables.shapes)
        shapes = self.tables.classify(readings.footprint)
        store = self.store.extended(self.parts, readings, shapes)
        if len(self.tables.shapes) > known:  # a shape counted over batches got its table
            store.reclassify(self.tables)
        if self.count <= self.exact_up_to:  # exact summary so far (or none): start afresh
            pending = (0, Summary())
        elif "summary" in self.__dict__:  # computed here: extend it
            pending = (self.count, self.summary)
        else:
            pending = self.pending
        count = self.count + len(readings)
        return replace(self, parts=store.parts, store=store, count=count, pending=pending)

    def __len__(self) -> int:
        return self.count

    @cached_property
    def summary(self) -> Summary:  # type: ignore[override]
        """The sufficient scalars (exact up to :attr:`exact_up_to` readings, else Vecchia's),
        computed when first needed: a map with a known mean does not need them."""
        return self._with_summary(*self.pending)

    @property
    def has_values(self) -> bool:
        """Whether every reading has a value (as ``summary.has_values``, without it)."""
        return self.count == 0 or self.store.values is not None or self._all[2] is not None

    def _require_values(self) -> None:
        if not self.has_values:
            raise ValueError("some readings have no values: only covariances are defined")

    def level(self) -> tuple[float, float]:
        if self.mean_std == 0:  # known: no summary needed
            return self.mean, 0.0
        return super().level()

    def level_std(self) -> float:
        return 0.0 if self.mean_std == 0 else super().level_std()

    @cached_property
    def _all(self) -> tuple[_Set, Array, Array | None]:
        """All readings as one set, their noise variances (with the nugget) and residuals."""
        st, parts = self.store, self.parts
        if st.parts is not parts:  # a store another posterior extended: copy (rare)
            st = Store()
            for rd, sid in parts:
                st = st.extended(st.parts, rd, sid)
        n = st.n

        def footprints() -> Footprint:
            return Footprint.concat([r.footprint for r, _ in parts])

        r = effective_noise(st.noise[:n], self.model.nugget, self.noise_floor())
        u = st.values[:n] - self.mean if st.values is not None and n else None
        return _Set(st.centres[:n], st.shapes[:n], footprints), r, u

    def _with_summary(self, start: int, summary: Summary) -> Summary:
        """``summary`` (of readings ``:start``) extended by readings ``start:``, in batches
        (the exact summary up to :attr:`exact_up_to` readings)."""
        obs, r, u = self._all
        n = len(obs)
        if n <= self.exact_up_to:
            idx = np.arange(n)
            c = self._cov(obs, idx[:, None], obs, idx[None, :])
            c[np.diag_indices_from(c)] += r
            return summary.extend(c, u, np.ones(n), r, LOCAL_FIX)
        for s in range(start, n, _VECCHIA_CHUNK):
            idx = np.arange(s, min(n, s + _VECCHIA_CHUNK))
            nb = _earlier(obs.centres, idx, n, self.store.earlier_tree(s))
            summary = _vecchia(self, obs, r, u, idx, nb, summary)
        return summary

    # -- covariances --------------------------------------------------------------------------
    def _cov(self, a: _Set, ia: Index, b: _Set, ib: Index) -> Array:
        """Prior covariances of the pairs ``(a[ia], b[ib])`` (broadcast index arrays); a
        column ``ia (n, 1)`` with a row ``ib (1, m)`` is the ``(n, m)`` matrix."""
        if ia.ndim == 2 and ib.ndim == 2 and ia.shape[1] == 1 and ib.shape[0] == 1:
            ra, rb = ia[:, 0], ib[0]
            out, todo = self.tables.matrix(a.shapes[ra], a.centres[ra], b.shapes[rb], b.centres[rb])
            if todo is not None and np.any(todo):
                ja, jb = np.nonzero(todo)
                out[ja, jb] = exact_pairs(self.model, a.footprint[ra[ja]], b.footprint[rb[jb]])
            return out
        out, todo = self.tables.pairs(a.shapes[ia], a.centres[ia], b.shapes[ib], b.centres[ib])
        if todo is not None and np.any(todo):
            ia, ib = np.broadcast_arrays(ia, ib)
            ja, jb = ia[todo], ib[todo]
            out[todo] = exact_pairs(self.model, a.footprint[ja], b.footprint[jb])
        return out

    def _solve(
        self, obs: _Set, r: Array, u: Array | None, nb: Index, t: _Set, prior_var: Array
    ) -> Array:
        """``(3, len(t))`` rows ``k' C^-1 u``, ``k' C^-1 1`` and the known-mean variance
        ``prior_var - k' C^-1 k`` given the readings ``nb``, checked against the block's own
        bounds (see the module docstring)."""
        c = self._cov(obs, nb[:, None], obs, nb[None, :])
        c[np.diag_indices_from(c)] += r[nb]
        chol = cholesky(c, r[nb], "local solver", LOCAL_FIX)
        z1 = linalg.solve_triangular(chol, np.ones(len(nb)), lower=True, check_finite=False)
        zu = (
            linalg.solve_triangular(chol, u[nb], lower=True, check_finite=False)
            if u is not None
            else np.full(len(nb), math.nan)
        )
        out = np.empty((3, len(t)))
        for s in range(0, len(t), _BLOCK_POINTS):
            it = np.arange(s, min(len(t), s + _BLOCK_POINTS))
            k = self._cov(obs, nb[:, None], t, it[None, :])
            w = linalg.solve_triangular(chol, k, lower=True, check_finite=False)
            out[0, it], out[1, it] = zu @ w, z1 @ w
            out[2, it] = prior_var[it] - np.einsum("ij,ij->j", w, w)
        uu = float(zu @ zu) if u is not None else math.nan
        slack = max(self.tables.tol, 1e-6)  # the tables' stated error, relative to the sill
        check_terms(out[0], out[1], out[2], self.model.sill, uu, float(z1 @ z1), LOCAL_FIX, slack)
        return out

    def _terms(
        self, t: _Set, prior_var: Array, grid: tuple[object, ...] | None = None
    ) -> tuple[Array, Array, Array]:
        """The three terms of Eqs. 4-5 at the functionals ``t``, block by block; ``grid``
        names a grid whose blocks the lineage's :class:`MapCache` may keep."""
        n = len(self)
        if n == 0:
            zero = np.zeros(len(t))
            return zero, zero, prior_var
        obs, r, u = self._all
        if not self.has_values:
            u = None
        m = n if n <= self.exact_up_to else self.neighbours
        cache = self.cache if grid is not None else None
        if m == n:  # every reading conditions every target
            cap = self.exact_up_to  # the lineage's one factor never holds more readings
            if cache is None or 16 * cap * (len(t) + 2 + cap) > _CACHE_BYTES:
                out = self._solve(obs, r, u, np.arange(n), t, prior_var)
            else:
                shapes = len(self.tables.shapes)  # a new table: covariances computed afresh
                out = self._whole(cache, (grid, u is None, self.mean, shapes), t, prior_var, cap)
            return out[0], out[1], out[2]
        side = self._side(t, grid)
        if cache is not None:
            if cache.start(self.parts, (grid, side, u is None, self.mean, m)):
                assert cache.out is not None
                return cache.out[0], cache.out[1], cache.out[2]
            if cache.groups is None:
                cache.groups = groups(t.centres, side)
            layout = cache.groups
        else:
            layout = groups(t.centres, side)
        names, members_of, lo, hi = layout
        big = max(len(g) for g in members_of)
        keep = cache is not None and len(names) * block_bytes(m, big) <= _CACHE_BYTES
        if keep and cache is not None and cache.out is not None and len(cache.blocks) == len(names):
            out = self._advance_all(cache, t, prior_var, m)
            cache.n, cache.out = n, out
            return out[0], out[1], out[2]
        out = np.empty((3, len(t)))
        tree = cKDTree(obs.centres)
        for b, members in enumerate(members_of):
            sub, pv = t.take(members), prior_var[members]
            name = names[b]
            nb, nk = nearest(tree, obs.centres, lo[b], hi[b], m)
            if cache is not None and keep:
                blk = cache.blocks[name] = self._build(nb, (nk, nb), sub, pv)
                out[:, members] = blk.terms
                continue
            kept = cache.blocks.get(name) if cache is not None else None
            nb = np.sort(nb)
            if isinstance(kept, tuple) and np.array_equal(kept[0], nb):
                out[:, members] = kept[1]
                continue
            out[:, members] = self._solve(obs, r, u, nb, sub, pv)
            if cache is not None:
                cache.blocks[name] = (nb, out[:, members])
        if cache is not None:
            cache.n, cache.out = n, out
        return out[0], out[1], out[2]

    def _advance_all(self, cache: MapCache, t: _Set, prior_var: Array, m: int) -> Array:
        """The cached map given readings ``cache.n:`` too: only blocks that some of them
        enter are touched (module ``gp.blocks``)."""
        assert cache.out is not None
        assert cache.groups is not None
        obs = self._all[0]
        names, members_of, lo, hi = cache.groups
        out = cache.out.copy()
        new = np.arange(cache.n, len(obs))
        if new.size == 0:
            return out
        kk = keys(lo[:, None, :], hi[:, None, :], obs.centres[new][None, :, :])
        kept = [cache.blocks[name] for name in names]
        kth = np.array([blk.top[0][-1] for blk in kept if isinstance(blk, Block)])
        obs, r, u = self._uses_values()
        touched, grows = [], []
        for b in np.flatnonzero(np.any(kk < kth[:, None], axis=1)):
            blk = kept[b]
            assert isinstance(blk, Block)
            enter, blk.top = entries(blk.top, kk[b], new, m)
            add = new[enter]
            if add.size == 0:
                continue
            refresh = blk.size + add.size >= blk.base + m // 2
            if refresh:  # the m nearest alone (those held keep their covariances)
                add = self._refresh(blk, r, u, prior_var[members_of[b]])
            touched.append((b, blk, refresh))
            if add.size:
                grows.append((b, blk, add))
        self._grow_all(grows, members_of, t, r, u)
        for b, blk, refresh in touched:
            if refresh:
                blk.base = blk.size
            out[:, members_of[b]] = self._checked(blk).terms
        return out

    def _refresh(self, blk: Block, r: Array, u: Array | None, prior_var: Array) -> Index:
        """Condition ``blk`` on its held readings among its ``m`` nearest (``blk.top``); the
        rows of its factor before the first reading dropped are kept, the other held
        readings follow nearest first. Returns the others of the ``m`` nearest, to append."""
        top = blk.top[1]
        sorter = np.argsort(blk.idx)
        at = np.minimum(np.searchsorted(blk.idx, top, sorter=sorter), blk.size - 1)
        held = blk.idx[sorter[at]] == top
        pos = sorter[at[held]]  # positions of the held ones, nearest first
        gone = np.ones(blk.size, dtype=bool)
        gone[pos] = False
        j = int(np.argmax(gone)) if gone.any() else blk.size  # rows before j all stay
        keep = np.concatenate([np.arange(j), pos[pos >= j]])
        ids = blk.idx[keep]
        blk.refresh(keep, r[ids], None if u is None else u[ids], prior_var, _WHAT)
        return np.asarray(top[~held], dtype=np.int64)

    def _grow_all(
        self,
        grows: list[tuple[int, Block, Index]],
        members_of: list[Index],
        t: _Set,
        r: Array,
        u: Array | None,
    ) -> None:
        """Append readings ``add`` to each block ``blk`` of ``grows`` (``(b, blk, add)``),
        their covariances computed once for all: every held or added reading with every
        added one, and the added ones with their blocks' cells."""
        if not grows:
            return
        obs = self._all[0]
        adds = np.unique(np.concatenate([add for _, _, add in grows]))
        held = np.unique(np.concatenate([blk.idx for _, blk, _ in grows] + [adds]))
        g = self._cov(obs, held[:, None], obs, adds[None, :])
        cells = np.concatenate([members_of[b] for b, _, _ in grows])
        kx_all = self._cov(obs, adds[:, None], t, cells[None, :])
        done = 0
        for b, blk, add in grows:
            at = np.searchsorted(adds, add)
            mine = np.arange(done, done + len(members_of[b]))
            done += len(members_of[b])
            s = blk.size
            rows = np.searchsorted(held, np.concatenate([blk.idx, add]))
            bd = g[np.ix_(rows, at)]
            d = bd[s:]
            d.ravel()[:: add.size + 1] += r[add]  # d: contiguous rows of bd
            kx = kx_all[np.ix_(at, mine)]
            blk.grow(add, bd[:s], d, kx, r[add], None if u is None else u[add], _WHAT)

    def _side(self, t: _Set, grid: tuple[object, ...] | None) -> float:
        """Block side (m): ``b x b`` cells, ``b`` the largest power of two up to
        ``sqrt(m / 3)``, at which a block's factor (``m^3 / 3`` flops) costs what its cells'
        own solves do (``m^2`` each), and at most such that the block's half-diagonal is half
        the kernel's range; for points other than a grid, their spacing stands for the cell."""
        b = 2.0 ** math.floor(math.log2(max(math.sqrt(self.neighbours / 3.0), 1.0)))
        if grid is not None:
            cell = float(grid[1])  # type: ignore[arg-type]
        elif len(t) < 2:
            return math.inf
        else:
            ext = t.centres.max(axis=0) - t.centres.min(axis=0)
            cell = max(math.sqrt(float(np.prod(ext)) / len(t)), float(np.max(ext)) / len(t))
            if cell <= 0:
                return math.inf
        fit = self.model.range / math.sqrt(2.0) / cell
        return cell * (min(b, 2.0 ** math.floor(math.log2(fit))) if fit >= 1 else 1.0)

    def _build(
        self,
        nb: Index,
        top: tuple[Array, Index],
        t: _Set,
        prior_var: Array,
        cap: int | None = None,
    ) -> Block:
        """A kept block conditioned on readings ``nb``, checked (see :meth:`_solve`)."""
        obs, r, u = self._uses_values()
        c = self._cov(obs, nb[:, None], obs, nb[None, :])
        c[np.diag_indices_from(c)] += r[nb]
        kx = self._cov(obs, nb[:, None], t, np.arange(len(t))[None, :])
        uu = None if u is None else u[nb]
        blk = Block.build(nb, c, kx, r[nb], uu, prior_var, top, _WHAT, cap)
        return self._checked(blk)

    def _whole(
        self, cache: MapCache, layout: tuple[object, ...], t: _Set, prior_var: Array, cap: int
    ) -> Array:
        """The terms at every target given every reading (at most :attr:`exact_up_to`):
        one :class:`Block` of all targets, kept along the lineage and grown by the readings
        since the last map (room for ``cap`` readings)."""
        n = len(self)
        if cache.start(self.parts, layout):
            assert cache.out is not None
            return cache.out
        blk = cache.blocks.get(b"")
        if isinstance(blk, Block) and 0 < cache.n == blk.size < n:
            _, r, u = self._uses_values()
            self._grow_all([(0, blk, np.arange(cache.n, n))], [np.arange(len(t))], t, r, u)
            self._checked(blk)
        else:
            none = (np.zeros(0), np.zeros(0, dtype=np.int64))
            blk = cache.blocks[b""] = self._build(np.arange(n), none, t, prior_var, cap)
        cache.n, cache.out = n, blk.terms.copy()
        return cache.out

    def _uses_values(self) -> tuple[_Set, Array, Array | None]:
        obs, r, u = self._all
        return obs, r, u if self.has_values else None

    def _checked(self, blk: Block) -> Block:
        """``blk`` once its terms pass the bounds in its own ``C^-1`` inner product."""
        s = blk.size
        zu, z1 = blk.zu[:s], blk.z1[:s]
        uu = float(zu @ zu) if np.all(np.isfinite(zu)) else math.nan
        slack = max(self.tables.tol, 1e-6)
        t = blk.terms
        check_terms(t[0], t[1], t[2], self.model.sill, uu, float(z1 @ z1), LOCAL_FIX, slack)
        return blk

    def _prior_variance(self, t: _Set) -> Array:
        idx = np.arange(len(t))
        return self._cov(t, idx, t, idx)

    # -- the interface -------------------------------------------------------------------------
    def _target(self, fp: Footprint) -> _Set:
        shapes = self.tables.classify(fp)
        return _Set(fp.centres(), shapes, lambda: fp)

    def variance(self, a: Footprint) -> Array:
        t = self._target(a)
        return self._terms(t, self._prior_variance(t))[2]

    def covariance(self, a: Footprint, b: Footprint | None = None) -> Array:
        ta = self._target(a)
        tb = ta if b is None else self._target(b)
        prior = self._cov(ta, np.arange(len(ta))[:, None], tb, np.arange(len(tb))[None, :])
        n = len(self)
        if n == 0:
            return prior
        obs, r, _ = self._all
        both = np.concatenate([ta.centres, tb.centres])
        lo, hi = both.min(axis=0), both.max(axis=0)
        m = min(n, 4 * self.neighbours)
        nb = np.sort(nearest(cKDTree(obs.centres), obs.centres, lo, hi, m)[0])
        c = self._cov(obs, nb[:, None], obs, nb[None, :])
        c[np.diag_indices_from(c)] += r[nb]
        chol = cholesky(c, r[nb], "local solver", LOCAL_FIX)
        wa = linalg.solve_triangular(
            chol, self._cov(obs, nb[:, None], ta, np.arange(len(ta))[None, :]), lower=True
        )
        wb = (
            wa
            if b is None
            else linalg.solve_triangular(
                chol, self._cov(obs, nb[:, None], tb, np.arange(len(tb))[None, :]), lower=True
            )
        )
        return np.asarray(prior - wa.T @ wb, dtype=np.float64)

    def _point_terms(self, xy: Array) -> tuple[Array, Array, Array]:
        return self._terms(_Set.points(xy), np.full(xy.shape[0], self.model.sill))

    def _grid_terms(self, area: Area) -> tuple[Array, Array, Array]:
        grid = (area.shape, area.resolution, tuple(area.size))
        sill = np.full(area.cells.shape[0], self.model.sill)
        terms = self._terms(_Set.points(area.cells), sill, grid)
        ku, k1, var = (t.reshape(area.shape) for t in terms)
        return ku, k1, var

    def reach_note(self, centres: Array) -> str | None:
        """How far each block's ``neighbours`` readings reach among readings at ``centres``
        ``(n, 2)`` (m), and the correlation left there: what lies beyond is what the
        approximation leaves out (docs/solver.md), so callers print it before the work.
        ``None`` when every reading conditions every cell (at most :attr:`exact_up_to`
        readings: the maps are exact) or when the
        correlation at the reach is below 5 % (the practical range: little is left out).

        The reach is the median distance from a reading to its ``neighbours``-th nearest,
        over up to 200 readings spread through the table (not a bound: blocks lie among the
        readings or beyond them)."""
        n, m = len(centres), self.neighbours
        if n <= self.exact_up_to:
            return None
        probe = centres[np.linspace(0, n - 1, min(n, 200)).astype(np.intp)]
        dist, _ = cKDTree(centres).query(probe, k=[m])
        reach = float(np.median(dist))
        rho = float(self.model.correlation(np.array([reach / self.model.range]))[0])
        if rho < 0.05:
            return None
        return (
            f"nearest-neighbour: {n} readings, each block's {m} nearest reach about "
            f"{reach:.2g} m ({reach / self.model.range:.2g} of the range), where the correlation "
            f"is still {rho:.2g}: what the readings beyond know is left out, so the std is above "
            f"the exact one and the mean's error grows with the readings' density (docs/"
            f"solver.md: 0.16 degC at 20,000 point readings, a reach of 0.4 ranges, under the "
            f"exponential and Matern 3/2 kernels); [solver] method = 'dense' is exact"
        )

    def describe(self) -> str:
        """One line naming the solver and its accuracy (printed before the work)."""
        return (
            f"solver: nearest-neighbour ({self.model.name}), each block of cells conditioned on "
            f"its {self.neighbours} nearest readings (on every reading, exact, up to "
            f"{self.exact_up_to}); std never below the exact one, "
            f"covariance tables within {self.tables.tol:g} of the sill (docs/solver.md)"
        )


def _earlier(
    centres: Array, idx: Index, n: int, tree: tuple[int, cKDTree | None] = (0, None)
) -> Index:
    """``(len(idx), VECCHIA)`` the nearest readings before each of the consecutive readings
    ``idx`` (nearest first; ``n`` marks none), whatever the batches the readings came in;
    ``tree`` searches readings ``0..t-1`` (``t`` at most ``idx[0]``), the rest are compared
    directly."""
    s = int(idx[0])
    t, search = tree if tree[1] is not None and tree[0] <= s else (0, None)
    d = distance.cdist(centres[idx], centres[t : idx[-1] + 1])
    d[:, s - t :][np.triu_indices(len(idx))] = np.inf  # within the chunk: only earlier readings
    cand = np.broadcast_to(np.arange(t, idx[-1] + 1), d.shape)
    if d.shape[1] > VECCHIA:  # the VECCHIA nearest of these (ties at the cut: either)
        sel = np.argpartition(d, VECCHIA - 1, axis=1)[:, :VECCHIA]
        cand, d = np.take_along_axis(cand, sel, axis=1), np.take_along_axis(d, sel, axis=1)
    dist = d
    if t:
        assert search is not None
        k = min(t, VECCHIA)
        dp, ip = search.query(centres[idx], k=k)
        dp, ip = np.asarray(dp).reshape(len(idx), k), np.asarray(ip).reshape(len(idx), k)
        cand, dist = np.concatenate([ip, cand], axis=1), np.concatenate([dp, dist], axis=1)
    order = np.lexsort((cand, dist), axis=1)[:, :VECCHIA]
    nb, dn = np.take_along_axis(cand, order, axis=1), np.take_along_axis(dist, order, axis=1)
    out = np.where(np.isfinite(dn), nb, n)
    if out.shape[1] < VECCHIA:
        out = np.pad(out, ((0, 0), (0, VECCHIA - out.shape[1])), constant_values=n)
    return out.astype(np.int64)


def _vecchia(
    post: LocalPosterior,
    obs: _Set,
    r: Array,
    u: Array | None,
    idx: Index,
    nb: Index,
    summary: Summary,
) -> Summary:
    """Summary increments of readings ``idx`` given their earlier neighbours ``nb``
    (``(k, v)``, ``n`` marks none): ``d_i = C_ii - c_iN C_NN^-1 c_Ni``, innovations
    ``u_i - c_iN C_NN^-1 u_N``; ``log|C| ~ sum log d_i``."""
    n = len(obs)
    valid = nb < n
    nbc = np.where(valid, nb, 0)
    c = post._cov(obs, nbc[:, :, None], obs, nbc[:, None, :])
    both = valid[:, :, None] & valid[:, None, :]
    eye = np.eye(nb.shape[1])[None]
    c = np.where(both, c, eye) + eye * np.where(valid, r[nbc], 0.0)[:, :, None]
    ci = np.where(valid, post._cov(obs, idx[:, None], obs, nbc), 0.0)
    b = np.linalg.solve(c, ci[..., None])[..., 0]
    d = post._cov(obs, idx, obs, idx) + r[idx] - np.sum(b * ci, axis=1)
    check_pivots(np.sqrt(np.maximum(d, 0.0)), r[idx], "local solver (Vecchia)", LOCAL_FIX)
    e1 = 1.0 - np.sum(np.where(valid, b, 0.0), axis=1)
    logdet = float(np.sum(np.log(d)))
    oo = float(np.sum(e1 * e1 / d))
    if u is None or not summary.has_values:
        return summary.add(len(idx), logdet, None, None, oo)
    eu = u[idx] - np.sum(b * np.where(valid, u[nbc], 0.0), axis=1)
    return summary.add(len(idx), logdet, float(np.sum(eu * eu / d)), float(np.sum(eu * e1 / d)), oo)


__all__ = ["IRREGULAR", "NEIGHBOURS", "VECCHIA", "LocalPosterior"]
