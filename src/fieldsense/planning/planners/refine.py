"""Refining a whole-flight plan against the rivals' best: local search on its waypoints.

The horizon planner's candidates (:mod:`fieldsense.planning.planners.hedge`) are greedy
rules and switches between them. A greedy path is a discontinuous function of its
criterion, so their scores (``max_t e(t) / b(t)``, the expected RMSE over the rivals'
pointwise best) scatter: relays whose switches are one decision apart score anywhere from
1.02 to 2.3 on the defaults (``benchmarks/hedge_switches.py --relays --step 2``). The
expected RMSE of a *fixed* path, though, moves little when the path moves a little. So the
best candidate is refined directly, by a seeded local search on its waypoints:

1. A *move* bends the path around a time ``t_c`` (uniform over the flight up to the current
   worst time, where a change can lower it): the waypoints within ``w`` of ``t_c``
   (uniform in ``[1, WINDOW]`` decision periods) are displaced by ``(1 - |t - t_c| / w) d``,
   ``d`` normal with standard deviation one decision's move (``speed x dt``) per axis;
   the start stays where it is.
2. The bent polyline is clipped to the flight region (a box: clipping is a projection and
   keeps it inside) and flown at the full speed along its length, each leg timed by
   ``length / speed``, and cut at the end of the budget (or, when shorter, flown on
   straight ahead from its end, sliding along a wall, to the end of the budget: more readings
   never raise the posterior variance): speed, budget and region hold by construction.
3. ``BATCH`` moves are drawn and evaluated (in the planner's threads; the batch does not
   depend on their number, so neither does the plan); the best is kept if it lowers the
   objective ``J = max_t r(t) + EXCESS mean_t max(r(t) - 1, 0)``, ``r = e / b``: the score,
   with the mean excess over the rivals' best to break its plateaus.

Moves are scored on every ``SCREEN``-th reading with the noise variance divided by
``SCREEN`` (as the splices are screened), from the current path's posterior cached before
the move (every ``CACHE_EVERY`` decisions, within ``CACHE_BYTES``), and abandoned as soon
as ``r(t)`` exceeds the current ``J`` (which they could then not beat). The refined plan is then
evaluated exactly, and it is a candidate like the others: flown only where its exact score
is the best.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from concurrent.futures import Executor
from dataclasses import dataclass, replace
from functools import partial
from typing import Protocol

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import solve_triangular

from fieldsense._typing import Array
from fieldsense.gp.numerics import effective_noise
from fieldsense.gp.posterior import Posterior
from fieldsense.gp.spectral import SpectralPosterior
from fieldsense.planning.planners.base import Plan, Problem
from fieldsense.sensing.readings import Readings

SCREEN = 8
"""Moves are scored on every ``SCREEN``-th reading, with the noise variance / ``SCREEN``."""
BATCH = 2
"""Moves drawn and evaluated together; the best of them is kept if it improves."""
WINDOW = 10
"""Largest half-width of a move, in decision periods."""
EXCESS = 0.05
"""Weight of the mean excess over the rivals' best in the objective."""
CACHE_EVERY = 10
"""The current path's posterior is cached every this many decisions (or more sparsely, to
keep within ``CACHE_BYTES``): a move is scored from the last cached one before it."""
CACHE_BYTES = 256 * 2**20
"""At most this much memory for the cached posteriors of the current path."""
SEED = 0
"""The moves' random seed: the refined plan is a function of the problem alone."""


@dataclass(frozen=True)
class Refined:
    """The refined plan, its screened objective before and after, and the moves kept."""

    plan: Plan
    start: float
    end: float
    kept: int


class Scorer(Protocol):
    """The expected RMSE over the scored cells (``hedge.Expected`` is one)."""

    mask: NDArray[np.bool_]
    """The scored cells of the area's grid."""
    gram: Array | None
    """Their Gram matrix in the spectral basis (``None``: the prior is not spectral)."""

    def rmse(self, post: Posterior) -> float:
        """Expected RMSE (degC) over the scored cells under ``post``."""
        ...


Move = tuple[float, float, Array]
"""A move: its centre and half-width (s) and the displacement at the centre ``(2,)`` (m)."""


def refine(
    problem: Problem,
    scorer: Scorer,
    times: Array,
    best: Array,
    plan: Plan,
    iterations: int,
    pool: Executor,
    tick: Callable[[], None] | None = None,
    seed: int = SEED,
) -> Refined:
    """``plan`` after ``iterations`` rounds of ``BATCH`` moves drawn from ``seed`` (module
    docstring), scored by ``scorer`` against the rivals' best ``best`` (degC, at ``times``,
    s); ``tick()`` after each round."""
    search = _Search(problem, scorer, times, best)
    path = search.flown(plan.path[:, :2], plan.planner)
    cache, curve = search.states(path)
    current = first = search.objective(curve)
    kept = 0
    rng = np.random.default_rng(seed)
    step = problem.platform.speed * problem.platform.decision_period_s
    for _ in range(iterations):
        worst = float(times[1 + int(np.argmax(curve[1:] / best[1:]))])
        moves = [
            (
                rng.uniform(0.0, worst),
                rng.uniform(1.0, WINDOW) * problem.platform.decision_period_s,
                rng.normal(0.0, step, 2),
            )
            for _ in range(BATCH)
        ]
        tried = partial(search.bent, path, cache, curve, current)
        results = [r for r in pool.map(tried, moves) if r is not None]
        if results:
            value, bent, k0 = min(results, key=lambda r: r[0])
            if value < current - 1e-12:
                path = bent
                cache, curve = search.states(path, (k0, cache, curve))
                current = search.objective(curve)
                kept += 1
        if tick is not None:
            tick()
    return Refined(path, first, current, kept)


class _Search:
    """The refinement's problem: how a path is flown, screened and scored."""

    def __init__(self, problem: Problem, scorer: Scorer, times: Array, best: Array) -> None:
        self.problem, self.times, self.best = problem, times, best
        self.rmse = scorer.rmse
        self.cells = int(scorer.mask.sum())
        prior = problem.prior
        # the low-rank evaluation needs the weights' covariance and a known mean level
        known = isinstance(prior, SpectralPosterior) and prior.mean_std == 0
        self.gram = scorer.gram if known else None
        size = int(np.asarray(getattr(problem.prior, "sigma", np.zeros((1, 1)))).nbytes)
        room = max(1, CACHE_BYTES // max(size, 1))
        self.every = max(CACHE_EVERY, math.ceil(len(times) / room))

    def flown(self, points: Array, name: str) -> Plan:
        p = self.problem.platform
        lo, hi = self.problem.area.bounds(region=True)
        return _flown(points, lo, hi, p.speed, p.budget_s, p.height, name)

    def readings(self, path: Plan) -> tuple[Array, Readings]:
        """Every ``SCREEN``-th reading of ``path`` (noise variance / ``SCREEN``), and their
        times (s)."""
        times, r = path.readings(self.problem.sensor, self.problem.rate, SCREEN)
        return times, replace(r, noise_var=r.noise_var / SCREEN)

    def states(
        self, path: Plan, since: tuple[int, dict[int, Posterior], Array] | None = None
    ) -> tuple[dict[int, Posterior], Array]:
        """The screened curve of ``path`` and its posterior at every ``every``-th time;
        ``since = (k0, cache, curve)``: those of a path it equals up to ``times[k0]`` (``k0``
        a multiple of ``every``), kept up to there."""
        t, r = self.readings(path)
        k0, cache, curve = since if since is not None else (0, {}, np.empty(len(self.times)))
        cache = {k: v for k, v in cache.items() if k <= k0} or {0: self.problem.prior}
        curve = curve.copy()
        post = cache[k0]
        curve[k0] = self.rmse(post)
        ends = np.searchsorted(t, self.times + 1e-9)
        for k in range(k0, len(self.times) - 1, self.every):
            stop = min(k + self.every, len(self.times) - 1)
            curve[k + 1 : stop + 1] = list(
                self._tail(post, r, int(ends[k]), ends[k + 1 : stop + 1])
            )
            post = post.condition(r[int(ends[k]) : int(ends[stop])])
            cache[stop] = post
        return cache, curve

    def _tail(
        self, post: Posterior, r: Readings, start: int, ends: NDArray[np.intp]
    ) -> Iterator[float]:
        """Expected RMSE after each batch of ``r`` from ``start`` to each of ``ends``."""
        if self.gram is not None and isinstance(post, SpectralPosterior):
            return _low_rank(post, self.gram, self.cells, r, start, ends)
        return self._conditioned(post, r, start, ends)

    def objective(self, curve: Array) -> float:
        r = curve[1:] / self.best[1:]
        return float(np.max(r) + EXCESS * np.mean(np.maximum(r - 1.0, 0.0)))

    def bent(
        self, path: Plan, cache: dict[int, Posterior], curve: Array, limit: float, move: Move
    ) -> tuple[float, Plan, int] | None:
        """``path`` bent by ``move``, its objective and the index of the last decision time
        (a multiple of ``every``) up to which it is ``path``; ``None`` once its curve is over
        ``limit`` times the rivals' best (it cannot then beat ``limit``)."""
        centre, half, shift = move
        weight = np.clip(1.0 - np.abs(path.t - centre) / half, 0.0, None)
        weight[0] = 0.0  # the start is fixed
        moved = np.flatnonzero(weight > 0)
        if len(moved) == 0:
            return None
        bent = self.flown(path.path[:, :2] + weight[:, None] * shift, path.planner)
        # the path is unchanged up to the waypoint before the first moved one
        same = float(path.t[moved[0] - 1])
        k0 = int(np.searchsorted(self.times, same + 1e-9)) - 1
        k0 -= k0 % self.every
        t, r = self.readings(bent)
        start = int(np.searchsorted(t, self.times[k0] + 1e-9))
        ends = np.searchsorted(t, self.times[k0 + 1 :] + 1e-9)
        out = curve.copy()
        post = cache[k0]
        for i, value in enumerate(self._tail(post, r, start, ends)):
            out[k0 + 1 + i] = value
            if value > limit * self.best[k0 + 1 + i]:
                return None
        return self.objective(out), bent, k0

    def _conditioned(
        self, post: Posterior, r: Readings, start: int, ends: NDArray[np.intp]
    ) -> Iterator[float]:
        """Expected RMSE (degC) after each batch ``r[start:ends[0]], r[ends[0]:ends[1]],
        ...`` added to ``post``, by conditioning (any solver)."""
        for end in ends:
            if end > start:
                post, start = post.condition(r[start:end]), int(end)
            yield self.rmse(post)


CHUNK = 10
"""Decisions whose readings' products with ``Sigma_0`` and ``W`` are formed together."""


def _low_rank(
    post: SpectralPosterior,
    gram: Array,
    cells: int,
    r: Readings,
    start: int,
    ends: NDArray[np.intp],
) -> Iterator[float]:
    """Expected RMSE (degC) after each batch ``r[start:ends[0]], r[ends[0]:ends[1]], ...``
    added to ``post`` (a spectral posterior of known mean), over the ``cells`` scored cells
    whose Gram matrix is ``gram`` (``W``).

    ``post``'s weight covariance ``Sigma_0`` is kept and each batch's update stacked beside
    it, ``Sigma = Sigma_0 - V V'``: a batch ``H`` (whitened features, noise ``R``) has ``B =
    Sigma H' = Sigma_0 H' - V (V' H')``, ``S = H B + R = L L'``, and adds ``B L^-T`` to
    ``V``; the mean variance ``vdot(Sigma, W) / cells`` drops by ``sum(V_b o W V_b) /
    cells`` (``V_b`` the batch's columns). The products with ``Sigma_0`` and ``W`` are formed
    ``CHUNK`` decisions at a time (a move's curve is usually abandoned before its end), so a
    batch costs ``O(M n_V)`` beyond them, not the ``O(M^2)`` of a full update. The same
    noise as :meth:`SpectralPosterior.condition` (the nugget and the solver's floor).
    """
    sigma0 = post.sigma
    var = float(np.vdot(sigma0, gram)) / cells
    total = int(ends[-1]) - start if len(ends) else 0
    m = sigma0.shape[0]
    v = np.empty((m, max(total, 1)))  # V, then W V: the updates so far
    wv = np.empty((m, max(total, 1)))
    used = 0
    noise = effective_noise(r.noise_var, post.model.nugget, post.noise_floor())
    for c0 in range(0, len(ends), CHUNK):
        lo = start if c0 == 0 else int(ends[c0 - 1])
        hi = int(ends[min(c0 + CHUNK, len(ends)) - 1])
        h = post.basis.features(r.footprint[lo:hi]) if hi > lo else np.zeros((0, m))
        p0 = sigma0 @ h.T  # Sigma_0 H'
        q0 = gram @ p0  # W Sigma_0 H'
        a = lo
        for end in ends[c0 : c0 + CHUNK]:
            b = int(end)
            if b > a:
                hb = h[a - lo : b - lo]
                g = v[:, :used].T @ hb.T  # V' H'
                bb = p0[:, a - lo : b - lo] - v[:, :used] @ g
                wb = q0[:, a - lo : b - lo] - wv[:, :used] @ g
                s = hb @ bb
                s[np.diag_indices_from(s)] += noise[a:b]
                low = np.linalg.cholesky(s)
                vb = solve_triangular(low, bb.T, lower=True).T
                wvb = solve_triangular(low, wb.T, lower=True).T
                v[:, used : used + b - a] = vb
                wv[:, used : used + b - a] = wvb
                used += b - a
                var -= float(np.sum(vb * wvb)) / cells
                a = b
            yield math.sqrt(max(var, 0.0))


def _flown(
    points: Array, lo: Array, hi: Array, speed: float, budget: float, height: float, name: str
) -> Plan:
    """The polyline ``points`` (m) clipped to the box ``[lo, hi]``, flown at ``speed`` (m/s)
    and cut at ``budget`` (s); legs of zero length are dropped. A polyline shorter than the
    budget is flown on straight ahead from its end, sliding along a wall it meets, until the
    budget (or a corner) is reached: more readings never raise the posterior variance."""
    xy = np.clip(points, lo, hi)
    legs = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    moving = np.concatenate([[True], legs > 1e-12])
    xy, legs = xy[moving], legs[legs > 1e-12]
    t = np.concatenate([[0.0], np.cumsum(legs) / speed])
    if t[-1] > budget:
        k = int(np.searchsorted(t, budget))
        f = (budget - t[k - 1]) / (t[k] - t[k - 1])
        xy = np.vstack([xy[:k], xy[k - 1] + f * (xy[k] - xy[k - 1])])
        t = np.append(t[:k], budget)
    elif len(xy) > 1:
        xy, t = _flown_on(xy, t, lo, hi, speed, budget)
    path = np.column_stack([xy, np.full(len(t), height)])
    return Plan(t, path, np.full(len(t) - 1, np.nan), name)


def _flown_on(
    xy: Array, t: Array, lo: Array, hi: Array, speed: float, budget: float
) -> tuple[Array, Array]:
    """``xy`` at times ``t`` (s) flown on from its end along its last leg's heading, at
    ``speed``, inside ``[lo, hi]`` (sliding along a wall it meets), up to ``budget`` (s)."""
    points, times = list(xy), list(t)
    heading = xy[-1] - xy[-2]
    for _ in range(3):  # straight on; along a wall; stopped by a corner
        left = (budget - times[-1]) * speed
        norm = float(np.linalg.norm(heading))
        if left <= 1e-12 or norm <= 1e-12:
            break
        d = heading / norm
        here = points[-1]
        room = [
            ((hi[i] if d[i] > 0 else lo[i]) - here[i]) / d[i] for i in range(2) if abs(d[i]) > 1e-12
        ]
        run = min([left, *room])
        if run > 1e-12:
            points.append(np.clip(here + run * d, lo, hi))
            times.append(times[-1] + run / speed if run < left else budget)
        heading = np.where(np.abs(points[-1] - lo) < 1e-12, np.maximum(d, 0.0), d)
        heading = np.where(np.abs(points[-1] - hi) < 1e-12, np.minimum(heading, 0.0), heading)
    return np.array(points), np.array(times)
