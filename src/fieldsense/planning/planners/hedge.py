"""The whole-flight hedging planner (``--planner horizon``): plan the rivals, splice, pick.

The paper's planners trade off: greedy MI leads early, the grid or entropy ends best, and
none is best at every time. The planner knows the prior, so before flying it can compute
each candidate plan's *expected* RMSE over the scored cells at every decision time ``t``,

    e(t) = sqrt( mean over the scored cells of the posterior variance given the readings
                 up to t )                                           (degC; Eq. 5),

the root-mean-square RMSE over fields drawn from the prior when the mean is known (no
Monte Carlo). It plans the rivals itself (greedy MI, greedy entropy, the grid, and
receding-horizon MI when ``[planner] horizon > 1``), takes their pointwise best
``b(t) = min_rival e_rival(t)``, and adds *splices*: a greedy rival's path up to a switch
time ``T`` (``SWITCHES``: 30 %, 40 %, ..., 90 % of the budget), then, from where it stands,
the grid planner's lawnmower over the bounding box of the scored cells whose posterior
variance at ``T`` still exceeds a fraction ``f`` (``FRACTIONS``) of the prior's largest
there (``f = 0``: the whole scored region), on the densest lattice the remaining budget
allows: a budget-aware coverage of what is left. Of all candidates it flies the one with
the smallest worst ratio to the rivals' best,

    score = max_{t > 0} e(t) / b(t)                                  (1: never behind),

ties to the first in the order greedy MI, entropy, grid, receding MI, then the splices by
base, switch time and ``f``. The rivals' curves are exact (the greedy planners report their
posterior after each decision; the grid's is conditioned decision by decision). Splices are
screened on every ``SCREEN``-th reading with the noise variance divided by ``SCREEN`` (the
same information per metre of path, an approximation), and the ``CONFIRM`` best screened
are then evaluated exactly; only exactly evaluated candidates can be flown, so the flown
plan's score is exact and at most the best rival's (every rival's score is >= 1).

The rivals are planned concurrently, and so are the splices of each base, in ``threads``
threads (by default one per core, at most four) under the spectral solver, with one BLAS
thread whatever the count (through threadpoolctl, where it is installed): each is
deterministic and independent of the others, so the plan does not depend on the thread
count, to the last bit (tested); the numerical work runs in BLAS and numpy, which release
the interpreter's lock. Other solvers plan in one thread (their covariance tables grow as
readings come).

Every candidate keeps the speed, budget and flight region: the rivals do, a splice's prefix
is a rival's, and its continuation is the grid planner's from the prefix's end with the
budget left. The expected curve is exact for the known mean; with ``[field] mean_std > 0``
it includes the mean's share of Eq. 5, and it is the expectation under the model, not the
RMSE of one field.
"""

from __future__ import annotations

import math
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from fieldsense._typing import Array, Progress
from fieldsense.gp.posterior import Posterior
from fieldsense.gp.spectral import SpectralPosterior
from fieldsense.planning.planners.base import Plan, Planner, Problem
from fieldsense.planning.planners.greedy import GreedyPlanner
from fieldsense.planning.planners.grid import GridPlanner
from fieldsense.planning.planners.horizon import HorizonPlanner

SCREEN = 8
"""Splices are screened on every ``SCREEN``-th reading (noise variance / ``SCREEN``)..."""
SCREEN_EVERY = 5
"""... and at every ``SCREEN_EVERY``-th decision time only (the end of the budget kept)."""
CONFIRM = 3
"""Screened splices evaluated exactly before the choice."""
MAX_THREADS = 4
"""At most this many threads by default: there are four rivals."""
SWITCHES = (0.5, 0.7, 0.9)
"""Switch times of the splices, as fractions of the budget."""
FRACTIONS = (0.0, 0.3)
"""Variance fractions ``f`` of the cells a splice's coverage must still cover."""


@dataclass
class Candidate:
    """A whole-flight plan, its expected RMSE (degC) at each decision time, and its score.

    ``base`` and ``switch`` (s) name a splice's rival and switch time (``None`` for a
    rival); ``exact`` is whether ``curve`` was evaluated on every reading.
    """

    plan: Plan
    curve: Array
    label: str
    score: float = math.inf
    base: int | None = None
    switch: float | None = None
    exact: bool = True


class Expected:
    """Expected RMSE (degC) of posteriors over the problem's scored cells."""

    def __init__(self, problem: Problem) -> None:
        self.problem = problem
        area = problem.area
        lo, hi = problem.score_bounds()
        p = area.cells
        inside = area.contains(p, tol=0.0) & np.all((p >= lo) & (p <= hi), axis=1)
        self.mask: NDArray[np.bool_] = np.asarray(inside.reshape(area.shape), dtype=bool)
        if not self.mask.any():
            raise ValueError("the score region holds no cell of the area")
        basis = getattr(problem.prior, "basis", None)
        self.gram: Array | None = None if basis is None else basis.gram(area, self.mask)

    def rmse(self, post: Posterior) -> float:
        """``sqrt`` of the posterior variance averaged over the scored cells (degC)."""
        return math.sqrt(max(post.mean_variance(self.problem.area, self.mask, self.gram), 0.0))

    def curve(self, plan: Plan, at: Array, post: Posterior, t0: float, thin: int = 1) -> Array:
        """Expected RMSE at times ``at`` (s) of ``plan``'s readings after ``t0`` (s) added to
        ``post`` (the posterior at ``t0``); ``thin > 1`` keeps every ``thin``-th reading
        with its noise variance divided by ``thin``."""
        times, readings = plan.readings(self.problem.sensor, self.problem.rate)
        keep = np.flatnonzero(times > t0 + 1e-9)[::thin]
        times, readings = times[keep], readings[keep]
        if thin > 1:
            readings = replace(readings, noise_var=readings.noise_var / thin)
        ends = np.searchsorted(times, np.asarray(at) + 1e-9, side="right")
        out, start = np.empty(len(ends)), 0
        for i, end in enumerate(ends):
            if end > start:
                post, start = post.condition(readings[start:end]), int(end)
            out[i] = self.rmse(post)
        return out


@dataclass
class _Recorder:
    """A greedy rival's expected RMSE after every decision, and its posterior at switches."""

    expected: Expected
    switches: tuple[float, ...]
    curve: list[float]
    states: dict[float, Posterior] = field(default_factory=dict)

    def __call__(self, t: float, post: Posterior) -> None:
        self.curve.append(self.expected.rmse(post))
        for s in self.switches:
            if abs(t - s) < 1e-9 * max(1.0, s):
                self.states[s] = post


def decision_times(budget_s: float, period_s: float) -> Array:
    """``0, dt, 2 dt, ...`` and the end of the budget (s): where the curves are compared."""
    t = np.arange(0.0, budget_s + 1e-9, period_s, dtype=np.float64)
    return t if abs(t[-1] - budget_s) < 1e-9 else np.append(t, budget_s).astype(np.float64)


def worst_ratio(curve: Array, best: Array) -> float:
    """``max_{t > 0} curve(t) / best(t)``: 1 when never behind the best."""
    return float(np.max(curve[1:] / best[1:])) if len(curve) > 1 else 1.0


@dataclass(frozen=True)
class HedgePlanner:
    """Plans the rivals and splices of them, and flies the plan whose expected RMSE is
    nearest the rivals' best at its worst time (``horizon``: the MI rival's lookahead,
    ``None``: the problem's ``[planner] horizon``; 1 is greedy MI alone)."""

    horizon: int | None = None
    threads: int | None = None
    """Threads planning the rivals and splices (``None``: one per core, at most
    ``MAX_THREADS``); the plan is the same whatever the count."""

    def __post_init__(self) -> None:
        if self.horizon is not None and self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")
        if self.threads is not None and self.threads < 1:
            raise ValueError(f"threads must be >= 1, got {self.threads}")

    @property
    def name(self) -> str:
        return "horizon"

    def thread_count(self, problem: Problem) -> int:
        """The threads this planner uses for ``problem``: ``threads``, or one per core up to
        ``MAX_THREADS``; one unless the prior is spectral (the other solvers' covariance
        tables grow as readings come, which is not safe across threads)."""
        if not isinstance(problem.prior, SpectralPosterior):
            return 1
        if self.threads is not None:
            return self.threads
        return max(1, min(MAX_THREADS, os.cpu_count() or 1))

    def plan(self, problem: Problem, progress: Progress | None = None) -> Plan:
        chosen = self.candidates(problem, progress)[0]
        return replace(chosen.plan, planner=self.name)

    def candidates(self, problem: Problem, progress: Progress | None = None) -> list[Candidate]:
        """Every candidate, scored, best first (ties in the order of the module docstring);
        screened splices not confirmed come last with an infinite score."""
        if problem.lattice is None:
            raise ValueError("the horizon planner needs the problem's candidate lattice")
        p = problem.platform
        depth = problem.planner.horizon if self.horizon is None else self.horizon
        expected = Expected(problem)
        times = decision_times(p.budget_s, p.decision_period_s)
        switches = tuple(
            float(t)
            for t in times[1:-1]
            if min(abs(t - f * p.budget_s) for f in SWITCHES) < 0.5 * p.decision_period_s
        )
        greedy: list[tuple[str, GreedyPlanner | HorizonPlanner]] = [
            ("mi", GreedyPlanner("mi")),
            ("entropy", GreedyPlanner("entropy")),
        ]
        if depth > 1:
            greedy.append((f"receding MI (H = {depth})", HorizonPlanner(depth)))
        total = len(greedy) * (len(times) - 1) + 1
        count = [0]
        lock = threading.Lock()

        def tick(_: int, __: int) -> None:
            with lock:
                count[0] += 1
                if progress is not None:
                    progress(min(count[0], total - 1), total)

        def rival(planner: GreedyPlanner | HorizonPlanner) -> tuple[Plan, _Recorder]:
            rec = _Recorder(expected, switches, [expected.rmse(problem.prior)])
            return drop_still_legs(planner.plan(problem, tick, visit=rec)), rec

        def grid() -> Candidate:
            plan = drop_still_legs(GridPlanner().plan(problem))
            return Candidate(plan, expected.curve(plan, times, problem.prior, 0.0), "grid")

        threads = self.thread_count(problem)
        with ThreadPoolExecutor(threads) as pool, _blas_pinned():
            # the longest first (receding MI, then greedy MI), so that the threads end together
            order = [2, 0, 1] if len(greedy) > 2 else [0, 1]
            futures = {i: pool.submit(rival, greedy[i][1]) for i in order}
            gridded = pool.submit(grid)
            results = [futures[i].result() for i in range(len(greedy))]
            rivals = [
                Candidate(plan, np.array(rec.curve), label)
                for (label, _), (plan, rec) in zip(greedy, results, strict=True)
            ]
            records = [rec for _, rec in results]
            rivals.insert(2, gridded.result())
            best = np.min([c.curve for c in rivals[:3]], axis=0)
            for c in rivals:
                c.score = worst_ratio(c.curve, best)
            bases = [c for c in rivals if c.label != "grid"]
            splices = _splices(problem, expected, times, best, bases, records, pool)
        if progress is not None:
            progress(total, total)
        return sorted(rivals + splices, key=lambda c: c.score)  # stable: ties keep the order


def _blas_pinned() -> AbstractContextManager[object]:
    """One BLAS thread, whatever the planner's own thread count (its threads share the
    cores, and the same BLAS threads give the same rounding: the plan, to the last bit,
    does not depend on the count), where threadpoolctl is installed; otherwise nothing."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - the distributed extra brings it
        return nullcontext()
    limits: AbstractContextManager[object] = threadpool_limits(1)
    return limits


def _splices(
    problem: Problem,
    expected: Expected,
    times: Array,
    best: Array,
    bases: list[Candidate],
    records: list[_Recorder],
    pool: ThreadPoolExecutor,
) -> list[Candidate]:
    """Every splice of ``bases`` (screened, a base per task in ``pool``), and the
    ``CONFIRM`` best evaluated exactly (the others' scores are then set to infinity: they are
    never flown)."""

    def screened(b: int) -> list[Candidate]:
        base, rec, out = bases[b], records[b], []
        for s, post in rec.states.items():
            k = int(np.searchsorted(times, s + 1e-9))
            for f in FRACTIONS:
                plan = splice(problem, base.plan, s, post, f, expected.mask)
                if plan is None:
                    continue
                at = np.unique(np.append(times[k::SCREEN_EVERY], times[-1]))
                rest = expected.curve(plan, at, post, s, SCREEN)
                curve = np.concatenate([base.curve[:k], rest])
                best_at = np.concatenate([best[:k], best[np.searchsorted(times, at)]])
                label = f"{base.label} to {s:g} s, then cover f = {f:g}"
                score = worst_ratio(curve, best_at)
                out.append(Candidate(plan, curve, label, score, b, s, False))
        return out

    def confirm(c: Candidate) -> None:
        assert c.base is not None
        assert c.switch is not None
        k = int(np.searchsorted(times, c.switch + 1e-9))
        post = records[c.base].states[c.switch]
        rest = expected.curve(c.plan, times[k:], post, c.switch)
        c.curve = np.concatenate([bases[c.base].curve[:k], rest])
        c.score, c.exact = worst_ratio(c.curve, best), True

    out = [c for cs in pool.map(screened, range(len(bases))) for c in cs]
    list(pool.map(confirm, sorted(out, key=lambda c: c.score)[:CONFIRM]))
    for c in out:
        if not c.exact:
            c.score = math.inf
    return out


def splice(
    problem: Problem, base: Plan, s: float, post: Posterior, f: float, mask: NDArray[np.bool_]
) -> Plan | None:
    """``base`` up to ``s`` (s), then the grid planner's lawnmower from there with the budget
    left over the bounding box of the scored cells (``mask``) whose variance under ``post``
    exceeds ``f`` times the prior's largest over them; ``None`` when no cell does or the
    budget left flies no line."""
    area = problem.area
    hot = mask
    if f > 0:
        var = post.prior_std(area) ** 2
        top = float(np.max(problem.prior.prior_std(area)[mask])) ** 2
        hot = mask & (var > f * top)
    if not hot.any():
        return None
    iy, ix = np.nonzero(hot)
    half = 0.5 * area.resolution
    box = (
        (float(area.x[ix.min()] - half), float(area.y[iy.min()] - half)),
        (float(area.x[ix.max()] + half), float(area.y[iy.max()] + half)),
    )
    return continuation(problem, base, s, post, GridPlanner(), min_waypoints=3, region=box)


def continuation(
    problem: Problem,
    base: Plan,
    s: float,
    post: Posterior,
    planner: Planner,
    min_waypoints: int = 2,
    region: tuple[tuple[float, float], tuple[float, float]] | None = None,
) -> Plan | None:
    """``base`` up to ``s`` (s), then ``planner``'s plan from where ``base`` is at ``s``, with
    the budget left and ``post`` (the posterior at ``s``) as its prior, scored over
    ``region`` (``None``: the problem's own); ``None`` when that plan has fewer than
    ``min_waypoints`` waypoints."""
    p = problem.platform
    here = base.positions(np.array([s]))[0]
    rest = replace(p, start=(float(here[0]), float(here[1])), budget_s=p.budget_s - s)
    sub = replace(problem, prior=post, platform=rest)
    if region is not None:
        sub = replace(sub, score_region=region)
    cont = planner.plan(sub)
    if len(cont.t) < min_waypoints:
        return None
    keep = base.t < s - 1e-9
    t = np.concatenate([base.t[keep], [s], s + cont.t[1:]])
    path = np.vstack([base.path[keep], here[None, :], cont.path[1:]])
    gains = np.concatenate([base.gains[: int(keep.sum())], np.full(len(cont.t) - 1, np.nan)])
    return drop_still_legs(Plan(t, path, gains, base.planner))


def drop_still_legs(plan: Plan) -> Plan:
    """``plan`` without its zero-duration legs (the grid planner's lattice clamped onto one
    point in a narrow flight region repeats a waypoint): the same path, readings and times."""
    moves = np.concatenate([[True], np.diff(plan.t) > 1e-12])
    if np.all(moves):
        return plan
    return Plan(plan.t[moves], plan.path[moves], plan.gains[moves[1:]], plan.planner)
