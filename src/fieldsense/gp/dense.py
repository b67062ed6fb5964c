"""The exact solver: Eqs. 4-7 from the kernel at the readings' quadrature nodes.

``Cov(v_l, v_m) = sum_q sum_r w_lq w_mr K(p_lq, p_mr)`` (Eq. 7 with quadrature weights) and
``Cov(v_l, X(p)) = sum_q w_lq K(p_lq, p)`` (Eq. 6). The Cholesky factor ``L`` of
``C = Cov(v) + diag(sigma_n^2 + tau^2)`` grows by one block per batch,

    L = [[L11, 0], [L21, L22]],  L21 = (L11^-1 C12)',  L22 = chol(C22 - L21 L21'),

so earlier readings are never refactorised; ``L^-1 u`` and ``L^-1 1`` grow the same way.
The factor is kept as row blocks ``(L21, L22)``, shared with the parent posterior: growing
by a batch allocates its rows and merges the last two blocks while the newer is at least as
tall and the merged block at most 1,024 rows (a binary counter below that height: about
``n / 1024 + log2`` of the batches many blocks, each row copied at most ``log2`` times,
where copying ``L`` whole would cost ``O(n^2)`` per batch); ``L^-1 k`` is solved block by
block (forward substitution).
Each batch is factorised once (``L22``, then triangular solves only); every reading's noise
variance is at least the stated floor of :mod:`fieldsense.gp.numerics`, and the pivots are
checked against it.

Tabulated footprints (:meth:`DensePosterior.tabled`). Eq. 7 costs ``q^2`` kernel values per
pair of readings (``q = 72`` nodes for the default infrared sensor: 10 s for 400 x 400
readings), so a 3,740-reading flight would take a quarter of an hour to cover. Readings of
one footprint shape (same height, nadir) have covariances that depend on their centres'
offset only; with ``tables`` set, the pairs of tabulated shapes are read from
:class:`~fieldsense.gp.tables.Tables` (their error measured against the exact sum and at
most ``tables.tol`` of the sill) and the others summed exactly. Conditioning stays exact on
every reading: the only approximation is the tables' stated error, which the solver line
prints. The noise floor is then ``TABLED_FLOOR * tol * sill`` (below it the tables' error,
not the readings, would shape the factor) and the variance bound allows ``tol * sill``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import solve_triangular

from fieldsense._typing import Array
from fieldsense.geometry.area import Area
from fieldsense.gp.covariance import CovarianceModel
from fieldsense.gp.numerics import JITTER, check_terms, cholesky, effective_noise, noise_floor
from fieldsense.gp.posterior import Posterior, Summary
from fieldsense.gp.tables import POINT, Tables, exact_pairs
from fieldsense.sensing.readings import Readings
from fieldsense.sensing.sensors import Footprint

_CHUNK = 4_000_000  # kernel entries per block (32 MB)
TABLED_TOL = 1e-3
"""Default tolerance (relative to the sill) of the tabulated dense solver's tables: above the
measured error of every kernel at the paper's footprint (Matern 3/2 8.2e-7, exponential 2.8e-4,
spherical 4.2e-4), so none of them falls back to the exact sums."""
TABLED_FLOOR = 0.1
"""The tabulated solver's noise floor relative to the tables' tolerance (times the sill)."""
Index = NDArray[np.int64]


def footprint_covariance(model: CovarianceModel, a: Footprint, b: Footprint) -> Array:
    """Prior covariance of noise-free readings, Eq. 7: ``(len(a), len(b))``."""
    qa, qb = a.weights.shape[1], b.weights.shape[1]
    pb = b.points.reshape(-1, 2)
    rows = max(1, _CHUNK // max(1, pb.shape[0] * qa))
    out = np.empty((len(a), len(b)))
    for s in range(0, len(a), rows):
        pa = a.points[s : s + rows].reshape(-1, 2)
        k = model.matrix(pa, pb).reshape(-1, qa, len(b), qb)
        out[s : s + rows] = np.einsum(
            "nq,nqmr,mr->nm", a.weights[s : s + rows], k, b.weights, optimize=True
        )
    return out


def point_covariance(model: CovarianceModel, xy: Array, b: Footprint) -> Array:
    """Prior covariance between the field at points ``(p, 2)`` and readings, Eq. 6."""
    qb = b.weights.shape[1]
    pb = b.points.reshape(-1, 2)
    rows = max(1, _CHUNK // max(1, pb.shape[0]))
    out = np.empty((xy.shape[0], len(b)))
    for s in range(0, xy.shape[0], rows):
        k = model.matrix(xy[s : s + rows], pb).reshape(-1, len(b), qb)
        out[s : s + rows] = np.einsum("pmr,mr->pm", k, b.weights, optimize=True)
    return out


@dataclass(frozen=True)
class DensePosterior(Posterior):
    """Exact posterior; see the module docstring.

    Build the prior with ``DensePosterior(model, mean, mean_std)``.
    """

    model: CovarianceModel
    mean: float = 0.0
    mean_std: float = 0.0
    summary: Summary = field(default_factory=Summary)
    footprint: Footprint = field(default_factory=lambda: Footprint.concat([]))
    blocks: tuple[Block, ...] = ()
    zu: Array = field(default_factory=lambda: np.zeros(0))
    z1: Array = field(default_factory=lambda: np.zeros(0))
    tables: Tables | None = None
    shapes: Index = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    centres: Array = field(default_factory=lambda: np.zeros((0, 2)))

    @classmethod
    def tabled(
        cls,
        model: CovarianceModel,
        lower: Array,
        upper: Array,
        *,
        mean: float = 0.0,
        mean_std: float = 0.0,
        tol: float = TABLED_TOL,
    ) -> DensePosterior:
        """The exact-conditioning prior over ``[lower, upper]`` (m) whose footprint
        covariances come from tables within ``tol`` of the sill (module docstring)."""
        d_max = float(np.linalg.norm(np.asarray(upper, float) - np.asarray(lower, float)))
        return cls(model, mean, mean_std, tables=Tables(model, 1.05 * d_max + 1e-9, tol))

    # -- covariances (tabulated or summed) ---------------------------------------------------
    def _shapes(self, fp: Footprint) -> tuple[Index, Array]:
        """Shape ids and centres of ``fp`` (empty without tables)."""
        if self.tables is None:
            return np.zeros(0, dtype=np.int64), np.zeros((0, 2))
        return self.tables.classify(fp), fp.centres()

    def _cov(
        self, a: Footprint, sa: tuple[Index, Array], b: Footprint, sb: tuple[Index, Array]
    ) -> Array:
        """Eq. 7 between ``a`` and ``b`` (with their :meth:`_shapes`)."""
        if self.tables is None:
            return footprint_covariance(self.model, a, b)
        out, todo = self.tables.matrix(sa[0], sa[1], sb[0], sb[1])
        if todo is not None and np.any(todo):
            ja, jb = np.nonzero(todo)
            out[ja, jb] = exact_pairs(self.model, a[ja], b[jb])
        return out

    def _stored(self) -> tuple[Index, Array]:
        return self.shapes, self.centres

    def _point_cov(self, xy: Array) -> Array:
        """Eq. 6 between the readings so far and the field at points ``(p, 2)``: ``(n, p)``."""
        if self.tables is None:
            return point_covariance(self.model, xy, self.footprint).T
        out = np.empty((len(self.footprint), xy.shape[0]))
        step = max(1, _CHUNK // max(1, len(self.footprint)))
        for s in range(0, xy.shape[0], step):
            pts = xy[s : s + step]
            fp = Footprint(pts[:, None, :], np.ones((pts.shape[0], 1)))
            point = (np.full(pts.shape[0], POINT, dtype=np.int64), pts)
            out[:, s : s + step] = self._cov(self.footprint, self._stored(), fp, point)
        return out

    def noise_floor(self) -> float:
        if self.tables is None:
            return noise_floor(self.model.sill)
        return max(TABLED_FLOOR * self.tables.tol, JITTER) * self.model.sill

    def _check(self, ku: Array, k1: Array, var: Array | None) -> None:
        slack = 1e-6 if self.tables is None else max(self.tables.tol, 1e-6)
        s = self.summary
        check_terms(ku, k1, var, self.model.sill, s.uu, s.oo, self._fix(), slack)

    def describe(self) -> str:
        """One line naming the solver and its accuracy (printed before the work)."""
        if self.tables is None:
            return f"solver: dense ({self.model.name}), exact (docs/solver.md)"
        return (
            f"solver: dense ({self.model.name}), exact conditioning on every reading; "
            f"footprint covariances from tables, measured error {self.tables.error:.1e} of "
            f"the sill (at most {self.tables.tol:g}; docs/solver.md)"
        )

    def condition(self, readings: Readings) -> DensePosterior:
        if len(readings) == 0:
            return self
        fp = readings.footprint
        new = self._shapes(fp)
        u = self._residuals(readings)
        r = effective_noise(readings.noise_var, self.model.nugget, self.noise_floor())
        c22 = self._cov(fp, new, fp, new)
        c22[np.diag_indices_from(c22)] += r
        n = len(self.z1)
        if n:
            c12 = self._cov(self.footprint, self._stored(), fp, new)
            l21 = np.ascontiguousarray(self._whiten(c12).T)
            c22 -= l21 @ l21.T
        else:
            l21 = np.zeros((len(fp), 0))
        # one factorisation per batch: L22 gives log|S| and both whitened innovations
        l22 = cholesky(c22, r, "dense solver")
        z1 = solve_triangular(l22, 1.0 - l21 @ self.z1, lower=True, check_finite=False)
        logdet = 2.0 * float(np.sum(np.log(np.diag(l22))))
        if u is None or not self.summary.has_values:
            zu = np.zeros(0)
            summary = self.summary.add(len(fp), logdet, None, None, float(z1 @ z1))
        else:
            zu = solve_triangular(l22, u - l21 @ self.zu, lower=True, check_finite=False)
            summary = self.summary.add(
                len(fp), logdet, float(zu @ zu), float(z1 @ zu), float(z1 @ z1)
            )
        return DensePosterior(
            self.model,
            self.mean,
            self.mean_std,
            summary,
            Footprint.concat([self.footprint, fp]),
            _grow(self.blocks, (l21, l22)),
            np.concatenate([self.zu, zu]) if zu.size else np.zeros(0),
            np.concatenate([self.z1, z1]),
            self.tables,
            np.concatenate([self.shapes, new[0]]),
            np.concatenate([self.centres, new[1]]),
        )

    @property
    def chol(self) -> Array:
        """The lower Cholesky factor ``L`` ``(n, n)`` of the readings' covariance (assembled
        from the blocks: a copy)."""
        n = len(self.z1)
        out = np.zeros((n, n))
        s = 0
        for l21, l22 in self.blocks:
            e = s + l22.shape[0]
            out[s:e, :s], out[s:e, s:e] = l21, l22
            s = e
        return out

    def _whiten(self, k: Array) -> Array:
        """``L^-1 k`` for cross-covariances ``k (n, ...)`` with the readings, by forward
        substitution over the batches."""
        if len(self.blocks) == 1:
            one: Array = solve_triangular(self.blocks[0][1], k, lower=True, check_finite=False)
            return one
        out = np.empty(k.shape, order="F")  # as LAPACK returns it (sums along axis 0 pairwise)
        s = 0
        for l21, l22 in self.blocks:
            e = s + l22.shape[0]
            rhs = k[s:e] - l21 @ out[:s] if s else k[s:e]
            out[s:e] = solve_triangular(l22, rhs, lower=True, check_finite=False)
            s = e
        return out

    def covariance(self, a: Footprint, b: Footprint | None = None) -> Array:
        b = a if b is None else b
        sa = self._shapes(a)
        sb = sa if b is a else self._shapes(b)
        prior = self._cov(a, sa, b, sb)
        if not len(self.z1):
            return prior
        wa = self._whiten(self._cov(self.footprint, self._stored(), a, sa))
        wb = wa if b is a else self._whiten(self._cov(self.footprint, self._stored(), b, sb))
        return prior - wa.T @ wb

    def variance(self, a: Footprint) -> Array:
        sa = self._shapes(a)
        if self.tables is None:
            prior = np.array(
                [
                    footprint_covariance(self.model, a[i : i + 1], a[i : i + 1])[0, 0]
                    for i in range(len(a))
                ]
            )
        else:
            prior, todo = self.tables.pairs(sa[0], sa[1], sa[0], sa[1])
            if todo is not None and np.any(todo):
                prior[todo] = exact_pairs(self.model, a[todo], a[todo])
        if not len(self.z1):
            return prior
        wa = self._whiten(self._cov(self.footprint, self._stored(), a, sa))
        out: Array = prior - np.sum(wa * wa, axis=0)
        return out

    def _point_terms(self, xy: Array) -> tuple[Array, Array, Array]:
        prior = np.full(xy.shape[0], self.model.sill)
        if not len(self.z1):
            zero = np.zeros(xy.shape[0])
            return zero, zero, prior
        w = self._whiten(self._point_cov(xy))
        ku = w.T @ self.zu if self.summary.has_values else np.full(xy.shape[0], np.nan)
        return ku, w.T @ self.z1, prior - np.sum(w * w, axis=0)

    def _grid_terms(self, area: Area) -> tuple[Array, Array, Array]:
        terms = self._point_terms(area.cells)
        ku, k1, var = (t.reshape(area.shape) for t in terms)
        return ku, k1, var


Block = tuple[Array, Array]
_BLOCK_ROWS = 1024
"""Tallest merged row block: merging stops there, so that growing never copies more than
this many rows (blocks of ~1,000 rows keep the block solves' products efficient)."""


def _grow(blocks: tuple[Block, ...], new: Block) -> tuple[Block, ...]:
    """``blocks`` with the row block ``new`` appended, the last two merged while the newer is
    at least as tall (module docstring); the given blocks are not modified."""
    out = [*blocks, new]
    while (
        len(out) >= 2
        and out[-2][1].shape[0] <= out[-1][1].shape[0]
        and out[-2][1].shape[0] + out[-1][1].shape[0] <= _BLOCK_ROWS
    ):
        (a21, a22), (b21, b22) = out[-2], out[-1]
        ra, s = a22.shape[0], a21.shape[1]
        l22 = np.zeros((ra + b22.shape[0], ra + b22.shape[0]))
        l22[:ra, :ra], l22[ra:, :ra], l22[ra:, ra:] = a22, b21[:, s:], b22
        out[-2:] = [(np.concatenate([a21, b21[:, :s]]), l22)]
    return tuple(out)
