"""Refining a whole-flight plan against the rivals' best: local search on its waypoints.

The horizon planner's candidates (:mod:`fieldsense.planning.planners.hedge`) are greedy
rules and switches between them. A greedy path is a discontinuous function of its
criterion, so their scores (``max_t e(t) / b(t)``, the expected RMSE over the rivals'
pointwise best) scatter: relays whose switches are one decision apart score anywhere from
1.02 to 2.3 on the defaults (``benchmarks/hedge_switches.py --relays --step 2``). The
expected RMSE of a *fixed* path, though, moves little when the path moves a little. So the
best candidates are refined directly, each by a seeded local search on its waypoints:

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
   objective ``J = max_t r(t) + EXCESS mean_t max(r(t) - (1 - MARGIN), 0)``, ``r = e / b``:
   the score, plus the mean excess over ``1 - MARGIN`` of the rivals' best, which breaks the
   score's plateaus and buys a margin at the times where the plan is only level (the
   study's paired test over 200 fields calls a time level in expectation behind at 2 SE by
   chance, 2.3 % of the time; its standard error is 0.15-2.3 % of the best rival's RMSE).

Moves are scored on every ``SCREEN``-th reading with the noise variance divided by
``SCREEN`` (as the splices are screened), from the current path's posterior cached before
the move (every ``CACHE_EVERY`` decisions, within ``CACHE_BYTES``), and abandoned as soon
as ``r(t)`` exceeds the current ``J`` (which they could then not beat). The refined plan is then
evaluated exactly, and it is a candidate like the others: flown only where its exact score
is the best.

Under a spectral prior of known mean (the default) the screening works in the few
directions of the weights that carry the scored variance (:class:`_Directions`: 277-297 of
784 on the defaults, all but ``KEEP`` of the prior's scored mean variance; the curve is the
solver's to 4e-5), a reading's features follow from its centre alone where the footprint
is one pattern moved (:class:`_Template`: nadir readings at one height over flat ground,
checked), and the readings of ``CHUNK`` decisions are added with one Cholesky factor
(:func:`_updates`); what that costs, ``benchmarks/bench_horizon.py``. Other priors
condition their own posterior (:class:`_Exact`).

The same directions give the study's metric before flying (:class:`MeanRMSE`: the RMSE over
the scored cells averaged over fields drawn from the posterior, by Monte Carlo), by which
the horizon planner ranks its candidates; it refines a start against the rivals' best of it
by passing, as the curve to beat, that best divided by the start's Jensen factor.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterator
from concurrent.futures import Executor, Future
from dataclasses import dataclass, replace
from functools import partial
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from fieldsense._typing import Array
from fieldsense.geometry.poses import NADIR, Poses
from fieldsense.gp import nogil
from fieldsense.gp.numerics import effective_noise
from fieldsense.gp.posterior import Posterior
from fieldsense.gp.spectral import SpectralBasis, SpectralPosterior
from fieldsense.planning.planners.base import Plan, Problem
from fieldsense.sensing.readings import Readings, observe

SCREEN = 8
"""Moves are scored on every ``SCREEN``-th reading, with the noise variance / ``SCREEN``."""
BATCH = 2
"""Moves drawn and evaluated together; the best of them is kept if it improves."""
WINDOW = 10
"""Largest half-width of a move, in decision periods."""
EXCESS = 0.05
"""Weight of the mean excess over ``1 - MARGIN`` of the rivals' best in the objective."""
MARGIN = 0.01
"""The objective's mean excess counts from ``1 - MARGIN`` of the rivals' best: a level time
costs, a time 1 % ahead does not. Chosen on the default study (scratch runs with this
constant changed, not a repository benchmark): 0.01 and 0.02 gave the same plans; 0 left
the 20-node study (default seed) behind at 2 of the 120 s, at 22 s against entropy, where
that plan's mean-RMSE ratio was its worst, 1.003; with 0.01 it is never behind."""
CACHE_EVERY = 1
"""The current path's posterior is cached every this many decisions (or more sparsely, to
keep within ``CACHE_BYTES``): a move is scored from the last cached one before it."""
CACHE_BYTES = 256 * 2**20
"""At most this much memory for the cached posteriors of the current path."""
SEED = 0
"""The moves' random seed by default (the horizon planner passes ``[planner] refine_seed``,
also 0 by default); the Monte Carlo draws of :class:`MeanRMSE` always use it."""
KEEP = 1e-7
"""Under a spectral prior of known mean, moves are scored in the directions of the weights
that carry all but this share of the prior's mean variance over the scored cells."""
DRAWS = 4000
"""Monte Carlo draws of the squared error's chi-squares for the mean RMSE over fields
(:class:`MeanRMSE`; the same draws for every plan and time)."""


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
    metric: MeanRMSE | None = None,
) -> Refined:
    """``plan`` after ``iterations`` rounds of ``BATCH`` moves drawn from ``seed`` (module
    docstring), scored by ``scorer`` against the rivals' best ``best`` (degC, at ``times``,
    s); ``tick()`` after each round. ``metric``: one built for the same problem, scorer and
    times, whose scored directions are then not computed again."""
    search = Refinement(problem, scorer, times, best, plan, pool, tick, seed, metric)
    search.run(iterations)
    return search.result()


class Refinement:
    """A refinement in progress (:func:`refine`): :meth:`run` adds rounds. The moves are
    drawn from one generator, so rounds run in several calls are the rounds of one call."""

    def __init__(
        self,
        problem: Problem,
        scorer: Scorer,
        times: Array,
        best: Array,
        plan: Plan,
        pool: Executor,
        tick: Callable[[], None] | None = None,
        seed: int = SEED,
        metric: MeanRMSE | None = None,
    ) -> None:
        shared = None if metric is None else metric.search
        self.search = _Search(problem, scorer, times, best, shared)
        self.pool, self.tick = pool, tick
        self.path = self.search.flown(plan.path[:, :2], plan.planner)
        self.cache, self.curve = self.search.states(self.path)
        self.current = self.first = self.search.objective(self.curve)
        self.kept = self.rounds = 0
        self.rng = np.random.default_rng(seed)

    def run(self, rounds: int) -> None:
        """``rounds`` more rounds.

        Most rounds keep nothing (50 of 600 on the 20-node default), so while a round's
        moves are scored, the next round's are scored too, from the same path, in the same
        pool: they are the moves that round draws if this one keeps nothing, and are
        dropped if it keeps one. The rounds are those of one move batch after another:
        every draw is made in the same order (a move's centre is ``worst`` times a uniform
        draw, its half-width and shift are drawn as they are, so the next round's draws
        do not depend on this round's outcome), and a round's moves are scored from the
        same path, whichever round scored them.
        """
        search, rng = self.search, self.rng
        p = search.problem.platform
        times = search.times
        step = p.speed * p.decision_period_s
        # every round's draws, in the order the rounds take them: the centre's uniform
        # (scaled by the round's worst time), the half-width's, the shift's normals
        draws = [
            [(rng.random(), rng.random(), rng.standard_normal(2)) for _ in range(BATCH)]
            for _ in range(rounds)
        ]

        def scored(i: int) -> list[Future[tuple[float, Plan, int] | None]]:
            """Round ``i``'s moves, scored from the current path (under way)."""
            worst = float(times[1 + int(np.argmax(self.curve[1:] / search.best[1:]))])
            tried = partial(search.bent, self.path, self.cache, self.curve, self.current)
            moves = [
                (0.0 + worst * u, (1.0 + (WINDOW - 1.0) * v) * p.decision_period_s, step * z)
                for u, v, z in draws[i]
            ]
            return [self.pool.submit(tried, m) for m in moves]

        ahead = scored(0) if rounds else []
        for i in range(rounds):
            now, ahead = ahead, (scored(i + 1) if i + 1 < rounds else [])
            results = [r for r in (f.result() for f in now) if r is not None]
            if results:
                value, bent, k0 = min(results, key=lambda r: r[0])
                if value < self.current - 1e-12:
                    for f in ahead:  # scored from the path before this move
                        f.cancel()
                    self.path = bent
                    self.cache, self.curve = search.states(bent, (k0, self.cache, self.curve))
                    self.current = search.objective(self.curve)
                    self.kept += 1
                    ahead = scored(i + 1) if i + 1 < rounds else []
            self.rounds += 1
            if self.tick is not None:
                self.tick()

    def retarget(self, best: Array) -> None:
        """Scores the rounds to come against ``best`` (degC, at the decision times)."""
        self.search.best = best
        self.current = self.search.objective(self.curve)

    def release(self) -> None:
        """Frees the current path's cached posteriors: no more rounds will be run."""
        self.cache = {}

    def result(self) -> Refined:
        """The path so far."""
        return Refined(self.path, self.first, self.current, self.kept)


class _Search:
    """The refinement's problem: how a path is flown, screened and scored."""

    def __init__(
        self,
        problem: Problem,
        scorer: Scorer,
        times: Array,
        best: Array,
        shared: _Search | None = None,
    ) -> None:
        """``shared``: a search of the same problem, scorer and times, whose scored
        directions and footprint template are taken (they cost ``O(M^3)``) instead of being
        computed again."""
        self.problem, self.times, self.best = problem, times, best
        self.root: _Weights | _Exact
        self.template: _Template | None
        self.every: int
        if shared is not None:
            self.root, self.template, self.every = shared.root, shared.template, shared.every
            return
        prior = problem.prior
        # the scored directions need the weights' covariance and a known mean level
        known = isinstance(prior, SpectralPosterior) and prior.mean_std == 0
        if known and scorer.gram is not None:
            assert isinstance(prior, SpectralPosterior)
            self.root = _Weights.prior(prior, scorer.gram, int(scorer.mask.sum()))
        else:
            self.root = _Exact(prior, scorer)
        self.template = (
            _Template.of(problem, self.root.d.basis) if isinstance(self.root, _Weights) else None
        )
        room = max(1, CACHE_BYTES // max(self.root.nbytes, 1))
        self.every = max(CACHE_EVERY, math.ceil(len(times) / room))

    def flown(self, points: Array, name: str) -> Plan:
        p = self.problem.platform
        lo, hi = self.problem.area.bounds(region=True)
        return _flown(points, lo, hi, p.speed, p.budget_s, p.height, name)

    def readings(self, path: Plan, after: float | None = None) -> tuple[Array, _Screened]:
        """Every ``SCREEN``-th reading of ``path`` (noise variance / ``SCREEN``), and their
        times (s); with ``after``, only those later than ``after`` (s). Where the footprint
        is one pattern moved (:class:`_Template`), only their centres."""
        if self.template is not None:
            times = path.sample_times(self.problem.rate, SCREEN, after)
            centres = path.positions(times)[:, :2]
            noise = np.full(len(times), self.template.noise_var / SCREEN)
            return times, _Centres(centres, noise, self.template)
        times, r = path.readings(self.problem.sensor, self.problem.rate, SCREEN, after)
        return times, replace(r, noise_var=r.noise_var / SCREEN)

    def states(
        self, path: Plan, since: tuple[int, dict[int, _State], Array] | None = None
    ) -> tuple[dict[int, _State], Array]:
        """The screened curve of ``path`` and its posterior at every ``every``-th time;
        ``since = (k0, cache, curve)``: those of a path it equals up to ``times[k0]`` (``k0``
        a multiple of ``every``), kept up to there."""
        k0, cache, curve = since if since is not None else (0, {}, np.empty(len(self.times)))
        cache = {k: v for k, v in cache.items() if k <= k0} or {0: self.root}
        curve = curve.copy()
        curve[k0] = cache[k0].rmse()
        t, r = self.readings(path, float(self.times[k0]))
        last = len(self.times) - 1
        ends = np.searchsorted(t, self.times[k0 + 1 :] + 1e-9)
        walked: Iterator[_State] = cache[k0].walk(r, ends)
        for k, post in enumerate(walked, start=k0 + 1):
            curve[k] = post.rmse()
            if k % self.every == 0 or k == last:
                cache[k] = post
        return cache, curve

    def objective(self, curve: Array) -> float:
        r = curve[1:] / self.best[1:]
        return float(np.max(r) + EXCESS * np.mean(np.maximum(r - (1.0 - MARGIN), 0.0)))

    def bent(
        self, path: Plan, cache: dict[int, _State], curve: Array, limit: float, move: Move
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
        t, r = self.readings(bent, float(self.times[k0]))
        ends = np.searchsorted(t, self.times[k0 + 1 :] + 1e-9)
        out = curve.copy()
        for i, value in enumerate(_tail(cache[k0], r, ends)):
            out[k0 + 1 + i] = value
            if value > limit * self.best[k0 + 1 + i]:
                return None
        return self.objective(out), bent, k0


@dataclass(frozen=True)
class _Exact:
    """A posterior of any solver, scored by the planner's own scorer."""

    post: Posterior
    scorer: Scorer

    @property
    def nbytes(self) -> int:
        # the dense solvers' screened posteriors are small; the spectral one's is M x M
        return int(np.asarray(getattr(self.post, "sigma", np.zeros((1, 1)))).nbytes)

    def walk(self, r: _Screened, ends: NDArray[np.intp]) -> Iterator[_Exact]:
        """The posterior after each batch ``r[:ends[0]], r[ends[0]:ends[1]], ...``."""
        assert isinstance(r, Readings)  # only spectral priors' readings are centres
        post, a = self.post, 0
        for b in ends:
            if b > a:
                post, a = post.condition(r[a:b]), int(b)
            yield _Exact(post, self.scorer)

    def rmse(self) -> float:
        return self.scorer.rmse(self.post)


@dataclass(frozen=True)
class _Template:
    """The footprint of a nadir reading at the platform's height, as offsets from its
    centre: the same for every reading over flat ground, so that a reading's features follow
    from its centre's (:meth:`features`) without its quadrature points.

    With ``theta = pi (x - c + L) / (2 L)`` and ``psi = pi delta / (2 L)`` per axis, the sine
    factor of a point offset by ``delta`` is ``sin(j (theta + psi)) = sin(j theta) cos(j psi)
    + cos(j theta) sin(j psi)``: the quadrature sum of the offsets is four ``J_x x J_y``
    matrices (``P, Q, R, S`` of the cosines and sines of each axis), computed once.
    """

    sums: tuple[Array, Array, Array, Array]
    """``P, Q, R, S`` ``(J_x, J_y)`` (:func:`_sums`)."""
    span: Array
    """``(2, 2)``: the lowest and highest offsets of the quadrature points (m)."""
    noise_var: float
    """A reading's noise variance (degC^2)."""

    @classmethod
    def of(cls, problem: Problem, basis: SpectralBasis) -> _Template | None:
        """The template of ``problem``'s sensor at its platform's height in ``basis``, if the
        readings at the flight region's corners and centre have the same offsets (to 1e-12
        m), weights and noise; ``None`` otherwise."""
        lo, hi = problem.area.bounds(region=True)
        xy = np.array([lo, hi, [lo[0], hi[1]], [hi[0], lo[1]], 0.5 * (lo + hi)])
        z = np.full((len(xy), 1), problem.platform.height)
        r = observe(problem.sensor, Poses(np.hstack([xy, z]), np.tile(NADIR, (len(xy), 1))))
        fp = r.footprint
        offsets = fp.points - xy[:, None, :]
        same = (
            np.allclose(offsets, offsets[:1], rtol=0.0, atol=1e-12)
            and np.allclose(fp.weights, fp.weights[:1], rtol=0.0, atol=1e-15)
            and np.all(r.noise_var == r.noise_var[0])
        )
        if not same:
            return None
        inside = offsets[0][fp.weights[0] > 0]
        span = np.vstack([inside.min(axis=0), inside.max(axis=0)])
        return cls(_sums(basis, offsets[0], fp.weights[0]), span, float(r.noise_var[0]))

    def features(self, basis: SpectralBasis, centres: Array) -> Array:
        """Whitened features ``(n, M)`` of readings centred at ``centres`` ``(n, 2)`` (m), as
        :meth:`SpectralBasis.features` gives them for the readings' footprints."""
        n = len(centres)
        jx, jy = basis.modes
        if n == 0:
            return np.zeros((0, jx * jy))
        basis.check_inside(np.vstack([centres.min(axis=0), centres.max(axis=0)]) + self.span)
        sx, cx = _trig(basis, centres[:, 0], 0)
        sy, cy = _trig(basis, centres[:, 1], 1)
        p, q, r, s = self.sums
        h = sx[:, :, None] * (sy[:, None, :] * p + cy[:, None, :] * q)
        h += cx[:, :, None] * (sy[:, None, :] * r + cy[:, None, :] * s)
        return h.reshape(n, jx * jy)


def _sums(
    basis: SpectralBasis, offsets: Array, weights: Array
) -> tuple[Array, Array, Array, Array]:
    """``P, Q, R, S`` ``(J_x, J_y)``: the sums over the quadrature offsets ``(q, 2)`` (m),
    weighted by ``weights``, of ``cos cos, cos sin, sin cos, sin sin`` of ``j psi``, times
    the whitening scales and ``1 / sqrt(L_x L_y)``."""
    cpx, spx = _offset_trig(basis, offsets[:, 0], 0)
    cpy, spy = _offset_trig(basis, offsets[:, 1], 1)
    w = weights[:, None]
    scale = basis.scale.reshape(basis.modes) / math.sqrt(float(np.prod(basis.half_width)))
    return (
        scale * ((cpx * w).T @ cpy),
        scale * ((cpx * w).T @ spy),
        scale * ((spx * w).T @ cpy),
        scale * ((spx * w).T @ spy),
    )


def _trig(basis: SpectralBasis, coord: Array, dim: int) -> tuple[Array, Array]:
    """``sin(j theta), cos(j theta)`` ``(n, J)`` of the basis' axis ``dim`` at ``coord``."""
    lw = float(basis.half_width[dim])
    theta = np.pi * (coord - basis.centre[dim] + lw) / (2 * lw)
    jt = np.outer(theta, np.arange(1, basis.modes[dim] + 1))
    return np.sin(jt), np.cos(jt)


def _offset_trig(basis: SpectralBasis, delta: Array, dim: int) -> tuple[Array, Array]:
    """``cos(j psi), sin(j psi)`` ``(q, J)``, ``psi = pi delta / (2 L)``, of offsets
    ``delta`` along the basis' axis ``dim``."""
    psi = np.pi * delta / (2 * float(basis.half_width[dim]))
    jp = np.outer(psi, np.arange(1, basis.modes[dim] + 1))
    return np.cos(jp), np.sin(jp)


@dataclass(frozen=True)
class _Centres:
    """Screened readings by their centres (m), where the footprint is a template's."""

    centres: Array
    noise_var: Array
    template: _Template

    def __len__(self) -> int:
        return len(self.centres)

    def __getitem__(self, index: slice) -> _Centres:
        return _Centres(self.centres[index], self.noise_var[index], self.template)


_Screened = Readings | _Centres
"""Screened readings: whole, or by their centres."""


@dataclass(frozen=True)
class _Directions:
    """A spectral prior's weights in the directions that carry its mean variance over the
    scored cells: ``w = T z``, ``z ~ N(0, I_k)``.

    With ``Sigma_p = A A'`` (``A = U Lambda^1/2``, its eigendecomposition) and the scored
    cells' Gram matrix ``W``, the mean variance is ``tr(A' W A) / cells``; the eigenvectors
    ``E`` of ``A' W A / cells`` with the largest eigenvalues ``lam``, all but ``KEEP`` of
    their sum, give ``T = A E_k``. A reading of whitened features ``h`` reads ``(h T) z``,
    the dropped directions ignored; the scored mean variance of ``z ~ N(0, S)`` is
    ``sum(lam diag(S))`` plus the dropped eigenvalues (``tail``, at their prior value).
    """

    basis: SpectralBasis
    T: Array
    lam: Array
    tail: float
    nugget: float
    floor: float

    def features(self, r: _Screened) -> Array:
        """Readings' features ``(n, k)`` in the kept directions."""
        if isinstance(r, _Centres):
            h = r.template.features(self.basis, r.centres)
        else:
            h = self.basis.features(r.footprint)
        return np.asarray(h @ self.T, dtype=np.float64)

    def noise(self, r: _Screened) -> Array:
        """The solver's noise variances of ``r`` (the nugget and its floor)."""
        return effective_noise(r.noise_var, self.nugget, self.floor)


@dataclass(frozen=True)
class _Weights:
    """A posterior in :class:`_Directions`: the covariance ``S`` ``(k, k)`` of ``z``."""

    d: _Directions
    sigma: Array

    @classmethod
    def prior(cls, prior: SpectralPosterior, gram: Array, cells: int) -> _Weights:
        w, u = np.linalg.eigh(prior.sigma)
        a = u * np.sqrt(np.clip(w, 0.0, None))
        lam, e = np.linalg.eigh(a.T @ gram @ a / cells)
        lam, e = np.clip(lam[::-1], 0.0, None), e[:, ::-1]
        share = np.cumsum(lam[::-1])[::-1] / max(float(lam.sum()), 1e-300)  # share from i on
        k = max(1, int(np.count_nonzero(share > KEEP)))
        d = _Directions(
            prior.basis,
            np.ascontiguousarray(a @ e[:, :k]),
            lam[:k],
            float(lam[k:].sum()),
            prior.model.nugget,
            prior.noise_floor(),
        )
        return cls(d, np.eye(k))

    @property
    def nbytes(self) -> int:
        return int(self.sigma.nbytes)

    def walk(self, r: _Screened, ends: NDArray[np.intp]) -> Iterator[_Weights]:
        """The posterior after each batch ``r[:ends[0]], r[ends[0]:ends[1]], ...``."""
        noise, sigma = self.d.noise(r), self.sigma
        for lo, hi, chunk in _chunks(ends):
            h = self.d.features(r[lo:hi])
            v = _updates(sigma @ h.T, h, noise[lo:hi])
            for a, b in chunk:
                vb = v[:, a - lo : b - lo]
                sigma = sigma - vb @ vb.T
                yield _Weights(self.d, sigma)

    def rmse(self) -> float:
        return math.sqrt(max(float(self.d.lam @ np.diag(self.sigma)) + self.d.tail, 0.0))


_State = _Weights | _Exact
"""What a move is scored from: a posterior in the scored directions, or any solver's."""


def _tail(post: _State, r: _Screened, ends: NDArray[np.intp]) -> Iterator[float]:
    """Expected RMSE (degC) after each batch ``r[:ends[0]], r[ends[0]:ends[1]], ...`` added
    to ``post``."""
    if isinstance(post, _Weights):
        return _low_rank(post, r, ends)
    return (p.rmse() for p in post.walk(r, ends))


CHUNK = 20
"""Decisions whose readings are added together: their features, their products with the
covariance and one Cholesky factor (a move's curve is checked against its bound after each
chunk)."""


def _chunks(ends: NDArray[np.intp]) -> Iterator[tuple[int, int, list[tuple[int, int]]]]:
    """The readings ``[lo, hi)`` of each ``CHUNK`` of batches ``[:ends[0]], [ends[0]:ends[1]],
    ...``, with each batch's ``(start, end)``."""
    bounds = np.concatenate([[0], ends]).astype(int)
    for c in range(0, len(ends), CHUNK):
        pairs = [(int(bounds[i]), int(bounds[i + 1])) for i in range(c, min(c + CHUNK, len(ends)))]
        yield pairs[0][0], pairs[-1][1], pairs


def _updates(b: Array, h: Array, noise: Array) -> Array:
    """The columns ``V = B L^-T`` that readings of features ``h`` ``(n, k)`` and noise
    variances ``noise`` take off a covariance ``S`` one after another, ``S - V V'``, given
    ``B = S h'``: ``L`` is the Cholesky factor of ``h B + R``, and conditioning on the first
    ``j`` readings takes off the first ``j`` columns (the factor of a leading block is the
    leading block of the factor)."""
    if len(noise) == 0:
        return np.zeros((len(b), 0))
    c = h @ b
    c[np.diag_indices_from(c)] += noise
    return np.asarray(nogil.solve_triangular(np.linalg.cholesky(c), b.T, lower=True).T)


def _low_rank(post: _Weights, r: _Screened, ends: NDArray[np.intp]) -> Iterator[float]:
    """:func:`_tail` in the scored directions, without forming a covariance per batch.

    ``post``'s covariance ``S_0`` is kept and the readings' updates stacked beside it,
    ``S = S_0 - V V'``: a chunk of features ``H`` has ``B = S H' = S_0 H' - V (V' H')`` and
    adds :func:`_updates` ``(B, H, R)`` to ``V``; the mean variance drops by ``lam v o v``
    with each column ``v``. A chunk costs ``O(k^2 n + k n_V n)`` for its ``n`` readings and
    the ``n_V`` before, not the ``O(k^2)`` per batch of a covariance. The same noise as
    :meth:`SpectralPosterior.condition` (the nugget and the solver's floor).
    """
    d, sigma0 = post.d, post.sigma
    var = float(d.lam @ np.diag(sigma0)) + d.tail
    total = int(ends[-1]) if len(ends) else 0
    v = np.empty((len(sigma0), max(total, 1)))  # V: the updates so far
    noise = d.noise(r)
    for lo, hi, chunk in _chunks(ends):
        h = d.features(r[lo:hi])
        b = sigma0 @ h.T - v[:, :lo] @ (v[:, :lo].T @ h.T)
        v[:, lo:hi] = _updates(b, h, noise[lo:hi])
        drops = np.cumsum(d.lam @ np.square(v[:, lo:hi]))
        for _, end in chunk:
            yield math.sqrt(max(var - (float(drops[end - lo - 1]) if end > lo else 0.0), 0.0))
        var -= float(drops[-1]) if hi > lo else 0.0


class MeanRMSE:
    """The study's metric before flying: the RMSE over the scored cells of a field drawn
    from the posterior, averaged over fields (``E[RMSE]``, degC), at each decision time of a
    plan, and the root of its mean square (``sqrt(E[MSE])``, the expected RMSE), both from
    every reading of the plan in the scored directions (:class:`_Directions`).

    The squared error over the scored cells is ``z' diag(lam) z``, ``z ~ N(0, S)``: a sum
    of chi-squares weighted by the eigenvalues of ``diag(lam)^1/2 S diag(lam)^1/2`` (plus
    the dropped directions' share), so ``E[RMSE]`` is the mean of its root over ``DRAWS``
    draws of ``k`` chi-squares, drawn once (seeded): every plan and time is evaluated on the
    same draws, so their ratios are far more precise than each mean: each mean's relative
    standard error is about 5e-3 at 4,000 draws, while ``benchmarks/hedge_jensen.py``'s
    independent 20,000 draws reproduce the flown plans' worst ratios on the defaults to
    1e-4. ``E[RMSE]`` is smaller than ``sqrt(E[MSE])`` by Jensen's gap, by a different
    amount for each plan; the study measures ``E[RMSE]``.
    """

    def __init__(self, search: _Search) -> None:
        root = search.root
        if not isinstance(root, _Weights):
            raise ValueError("the mean RMSE over fields needs a spectral prior of known mean")
        self.search, self.root = search, root
        draws = np.random.default_rng(SEED).standard_normal((DRAWS, len(root.sigma)))
        self.chi2 = draws**2
        self._done: dict[int, tuple[Plan, tuple[Array, Array]]] = {}

    @classmethod
    def of(cls, problem: Problem, scorer: Scorer, times: Array) -> MeanRMSE | None:
        """The metric for ``problem`` at ``times`` (s), or ``None`` where there are no scored
        directions (another solver, or an unknown mean)."""
        search = _Search(problem, scorer, times, np.ones(len(times)))
        return cls(search) if isinstance(search.root, _Weights) else None

    def curves(self, plan: Plan, pool: Executor | None = None) -> tuple[Array, Array]:
        """``sqrt(E[MSE])`` and ``E[RMSE]`` (degC) of ``plan`` at each decision time (each
        plan object's once: the planner asks again for the starts it refines). ``pool``:
        threads for the eigenvalues, each time's taken as its posterior comes (the same
        numbers); not one of whose tasks this call is part of."""
        done = self._done.get(id(plan))
        if done is not None and done[0] is plan:
            return done[1]
        out = self._curves(plan, pool)
        self._done[id(plan)] = (plan, out)  # the plan is kept, so its id is not reused
        return out

    def _curves(self, plan: Plan, pool: Executor | None) -> tuple[Array, Array]:
        search, root = self.search, self.root
        t = plan.sample_times(search.problem.rate)
        r: _Screened
        if search.template is not None:
            noise = np.full(len(t), search.template.noise_var)
            r = _Centres(plan.positions(t)[:, :2], noise, search.template)
        else:
            r = plan.readings(search.problem.sensor, search.problem.rate)[1]
        ends = np.searchsorted(t, search.times[1:] + 1e-9)
        lam = np.sqrt(root.d.lam)

        def weights(post: _Weights) -> Array:
            return np.clip(nogil.eigvalsh(lam[:, None] * post.sigma * lam[None, :]), 0, None)

        # the weighted chi-squares' weights at every time (in ``pool`` while the walk goes
        # on), then every time's draws in one product (one pass over the draws, not one
        # per time)
        posts = itertools.chain([root], root.walk(r, ends))
        each = map(weights, posts) if pool is None else pool.map(weights, posts)
        ev = np.column_stack(list(each))
        tail = root.d.tail
        mean_sq = np.sqrt(ev.sum(axis=0) + tail)
        mean = np.mean(np.sqrt(self.chi2 @ ev + tail), axis=0)
        return np.asarray(mean_sq, dtype=np.float64), np.asarray(mean, dtype=np.float64)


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
