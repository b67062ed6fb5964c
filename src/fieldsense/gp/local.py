"""The nearest-neighbour solver: any kernel, any number of readings (local kriging in blocks).

The grid (or any set of points) is cut into square blocks; each block is conditioned on the
``m`` readings nearest to it (``m = neighbours``, by centre distance to the block), and its
cells get the exact Eqs. 4-5 *given those readings*:

    k_b' C_NN^-1 u_N,   k_b' C_NN^-1 1,   K(0) - k_b' C_NN^-1 k_b.

Covariances come from :class:`~fieldsense.gp.tables.Tables` (footprint shapes tabulated
once, their error measured), so a block costs ``O(m^3 + cells m)`` whatever the kernel and
the number of readings; the maps cost ``O(cells m^2 / cells_per_block + cells m)``.

What this gives up, and what it keeps (see ``docs/solver.md``):

* the variance is the variance given a *subset* of the readings, so it is never below the
  exact one (conditioning on more readings cannot raise a Gaussian variance), up to the
  tables' measured error; the mean differs from the exact mean by a quantity whose prior
  variance is exactly the difference of the two variances (law of total variance);
* with ``n <= m`` readings every block sees all of them and the solver is exact;
* the sufficient scalars (:class:`~fieldsense.gp.posterior.Summary`, hence the mean level
  under any ``mean_std`` prior and the log likelihood) follow Vecchia's approximation
  (Vecchia 1988): each reading is conditioned on its ``VECCHIA`` nearest earlier readings,
  a proper joint density.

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
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
from numpy.typing import NDArray
from scipy import linalg
from scipy.spatial import cKDTree, distance

from fieldsense._typing import Array
from fieldsense.geometry.area import Area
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
TABLE_TOL = 3e-3  # covariance tables' error, relative to the sill (see gp.tables)
_VECCHIA_CHUNK = 1024  # readings per Vecchia batch (memory: chunk^2 doubles)
_BLOCK_POINTS = 4096  # most targets per solve (memory: targets x m doubles)
LOCAL_FLOOR = 0.1
"""The local solver's noise floor relative to the tables' tolerance (times the sill): below
it the tables' error, not the readings, would shape the blocks' factors."""
LOCAL_FIX = "raise [solver] neighbours, set [solver] method = 'dense' (exact), or " + FIX
"""What a refusal of the local solver's answer suggests changing."""


@dataclass(frozen=True)
class _Set:
    """Functionals: footprints, their centres ``(n, 2)`` and shape ids ``(n,)``."""

    footprint: Footprint
    centres: Array
    shapes: Index

    def __len__(self) -> int:
        return int(self.centres.shape[0])

    @classmethod
    def points(cls, xy: Array) -> _Set:
        fp = Footprint(xy[:, None, :], np.ones((xy.shape[0], 1)))
        return cls(fp, xy, np.full(xy.shape[0], POINT, dtype=np.int64))


@dataclass
class _MapCache:
    """Grid blocks' terms of the posteriors of one lineage (each conditioned on more readings
    than the last), shared between them: a block whose nearest readings are unchanged keeps
    its terms, so a map along a flight recomputes only the blocks near the new readings.

    Valid for a posterior whose ``parts`` extend ``parts`` (the same readings objects, so
    the same indices name the same readings) on the same grid and block layout.
    """

    parts: tuple[tuple[Readings, Index], ...] = ()
    layout: tuple[object, ...] = ()
    blocks: dict[bytes, tuple[Index, Array]] = field(default_factory=dict)

    def start(self, parts: tuple[tuple[Readings, Index], ...], layout: tuple[object, ...]) -> None:
        """Keep the blocks if ``parts`` and ``layout`` continue the cached ones, else drop."""
        prefix = len(parts) >= len(self.parts) and all(
            a is b for a, b in zip(self.parts, parts, strict=False)
        )
        if not prefix or layout != self.layout:
            self.blocks = {}
        self.parts, self.layout = parts, layout


@dataclass(frozen=True)
class LocalPosterior(Posterior):
    """Nearest-neighbour posterior; see the module docstring.

    Build the prior with :meth:`LocalPosterior.prior`. ``condition`` stores the readings
    and updates the Vecchia summary; the maps are computed when asked for.
    """

    model: CovarianceModel
    tables: Tables
    neighbours: int = NEIGHBOURS
    mean: float = 0.0
    mean_std: float = 0.0
    summary: Summary = field(default_factory=Summary)
    parts: tuple[tuple[Readings, Index], ...] = ()
    cache: _MapCache = field(default_factory=lambda: _MapCache(), compare=False, repr=False)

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
        shapes = self.tables.classify(readings.footprint)
        parts = (*self.parts, (readings, shapes))
        post = replace(self, parts=parts)
        if len(self) <= self.neighbours:  # exact summary so far (or none): start afresh
            return post._with_summary(0, Summary())
        return post._with_summary(len(self), self.summary)

    @cached_property
    def _all(self) -> tuple[_Set, Array, Array | None]:
        """All readings as one set, their noise variances (with the nugget) and residuals."""
        fp = Footprint.concat([r.footprint for r, _ in self.parts])
        shapes = np.concatenate([s for _, s in self.parts] + [np.zeros(0, dtype=np.int64)])
        noise = np.concatenate([r.noise_var for r, _ in self.parts] + [np.zeros(0)])
        have = bool(self.parts) and all(r.values is not None for r, _ in self.parts)
        u = (
            np.concatenate([r.values for r, _ in self.parts if r.values is not None]) - self.mean
            if have
            else None
        )
        r = effective_noise(noise, self.model.nugget, self.noise_floor())
        return _Set(fp, fp.centres(), shapes), r, u

    def _with_summary(self, start: int, summary: Summary) -> LocalPosterior:
        """The Vecchia summary extended by readings ``start:``, in batches."""
        obs, r, u = self._all
        n = len(obs)
        if n <= self.neighbours:
            idx = np.arange(n)
            c = self._cov(obs, idx[:, None], obs, idx[None, :])
            c[np.diag_indices_from(c)] += r
            summary = summary.extend(c, u, np.ones(n), r, LOCAL_FIX)
            return replace(self, summary=summary)
        for s in range(start, n, _VECCHIA_CHUNK):
            idx = np.arange(s, min(n, s + _VECCHIA_CHUNK))
            nb = _earlier(obs.centres, idx, n)
            summary = _vecchia(self, obs, r, u, idx, nb, summary)
        return replace(self, summary=summary)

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
        names a grid whose blocks the lineage's :class:`_MapCache` may keep."""
        n = len(self)
        if n == 0:
            zero = np.zeros(len(t))
            return zero, zero, prior_var
        obs, r, u = self._all
        if not self.summary.has_values:
            u = None
        m = min(self.neighbours, n)
        out = np.empty((3, len(t)))
        lo, hi = obs.centres.min(axis=0), obs.centres.max(axis=0)
        dens = n / max(float(np.prod(np.maximum(hi - lo, 1e-9))), 1e-18)
        side = 0.5 * math.sqrt(m / (math.pi * dens)) if m < n else math.inf
        if m < n:  # a power of two (m): the layout stays put while the readings grow
            side = 2.0 ** math.floor(math.log2(side))
        cache = self.cache if grid is not None and m < n else None
        if cache is not None:
            cache.start(self.parts, (grid, side, u is None))
        if m == n:
            out[:] = self._solve(obs, r, u, np.arange(n), t, prior_var)
        else:
            tree = cKDTree(obs.centres)
            keys = np.floor(t.centres / side).astype(np.int64)
            _, block = np.unique(keys, axis=0, return_inverse=True)
            block = block.reshape(-1)
            order = np.argsort(block, kind="stable")
            bounds = np.flatnonzero(np.diff(block[order])) + 1
            for members in np.split(order, bounds):
                nb = _nearest(tree, obs.centres, t.centres[members], m)
                key = keys[members[0]].tobytes()
                kept = cache.blocks.get(key) if cache is not None else None
                if kept is not None and np.array_equal(kept[0], nb):
                    out[:, members] = kept[1]
                    continue
                sub = _Set(t.footprint[members], t.centres[members], t.shapes[members])
                out[:, members] = self._solve(obs, r, u, nb, sub, prior_var[members])
                if cache is not None:
                    cache.blocks[key] = (nb, out[:, members])
        return out[0], out[1], out[2]

    def _prior_variance(self, t: _Set) -> Array:
        idx = np.arange(len(t))
        return self._cov(t, idx, t, idx)

    # -- the interface -------------------------------------------------------------------------
    def _target(self, fp: Footprint) -> _Set:
        shapes = self.tables.classify(fp)
        return _Set(fp, fp.centres(), shapes)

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
        nb = _nearest(cKDTree(obs.centres), obs.centres, both, min(n, 4 * self.neighbours))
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

    def describe(self) -> str:
        """One line naming the solver and its accuracy (printed before the work)."""
        return (
            f"solver: nearest-neighbour ({self.model.name}), each block of cells conditioned on "
            f"its {self.neighbours} nearest readings; std never below the exact one, "
            f"covariance tables within {self.tables.tol:g} of the sill (docs/solver.md)"
        )


def _earlier(centres: Array, idx: Index, n: int) -> Index:
    """``(len(idx), VECCHIA)`` the nearest readings before each of the consecutive readings
    ``idx`` (nearest first; ``n`` marks none), whatever the batches the readings came in."""
    s = int(idx[0])
    d = distance.cdist(centres[idx], centres[idx])
    d[np.triu_indices_from(d)] = np.inf  # within the chunk: only earlier readings
    cand, dist = idx[None, :] + np.zeros((len(idx), 1), dtype=np.int64), d
    if s:
        k = min(s, VECCHIA)
        dp, ip = cKDTree(centres[:s]).query(centres[idx], k=k)
        dp, ip = np.asarray(dp).reshape(len(idx), k), np.asarray(ip).reshape(len(idx), k)
        cand, dist = np.concatenate([ip, cand], axis=1), np.concatenate([dp, dist], axis=1)
    order = np.lexsort((cand, dist), axis=1)[:, :VECCHIA]
    nb, dn = np.take_along_axis(cand, order, axis=1), np.take_along_axis(dist, order, axis=1)
    out = np.where(np.isfinite(dn), nb, n)
    if out.shape[1] < VECCHIA:
        out = np.pad(out, ((0, 0), (0, VECCHIA - out.shape[1])), constant_values=n)
    return out.astype(np.int64)


def _nearest(tree: cKDTree, centres: Array, targets: Array, m: int) -> Index:
    """The ``m`` readings nearest to the box around ``targets``, sorted by index."""
    lo, hi = targets.min(axis=0), targets.max(axis=0)
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    k = min(len(centres), 2 * m)
    _, cand = tree.query(mid, k=k)
    cand = np.atleast_1d(np.asarray(cand))
    gap = np.maximum(np.abs(centres[cand] - mid) - half, 0.0)
    dist = np.sum(gap * gap, axis=1)
    return np.sort(cand[np.argsort(dist, kind="stable")[:m]]).astype(np.int64)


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
