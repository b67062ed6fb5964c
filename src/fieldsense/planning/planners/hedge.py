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
allows: a budget-aware coverage of what is left. The ``STARTS`` best candidates are then
refined (:mod:`.refine`: a local search on their waypoints): each for ``TRIAL`` of the
``[planner] refine`` rounds, then only the one whose search objective is lowest for the
rest (the others are kept as they stand). Of all candidates it flies the one with the
smallest worst ratio to the rivals' best (under the study's metric where there is one,
below),

    score = max_{t > 0} e(t) / b(t)                                  (1: never behind),

where scores within ``TIE`` of the smallest (and not above the best rival's) count as equal
and the smallest mean ratio ``mean_{t > 0} e(t) / b(t)`` decides among them; remaining ties
go to the first in the order greedy MI, entropy, grid, receding MI, then the splices by
base, switch time and ``f``, then the relays, then the refined plans.

*Relays* (``RELAYS``, the first ``[planner] relays`` of them; with receding MI only) hand
the flight from one greedy rule to another: greedy MI up to a switch (a quarter to a third
of the budget), greedy entropy for a short leg (a twelfth of the budget, or none), then
receding-horizon MI to the end. Static nodes leave the variance in bands along the edges
and in the gaps between them; greedy MI leads while it clears the gaps near it, a short
entropy leg takes the drone to the band that entropy itself would clear first, and receding
MI sweeps what is left. Each is planned from the posterior and the pose where the previous
rule stopped; its curve is the legs' own posteriors after each decision, exact, as the
rivals' are (evaluated on the whole plan's readings instead where a switch is not a
reading time). Each costs one receding-MI continuation (about half a flight's planning);
they are planned in rounds of ``RELAY_ROUND``, and a relay is abandoned as soon as its
exact curve is behind the best score of the rivals, the splices and the rounds before
(rounds, not threads, fix that bound, so the plan does not depend on the thread count).

The rivals' curves are exact (the greedy planners report their
posterior after each decision; the grid's is conditioned decision by decision). Splices are
screened on every ``SCREEN``-th reading with the noise variance divided by ``SCREEN`` (the
same information per metre of path, an approximation), and the ``CONFIRM`` best screened
are then evaluated exactly; only exactly evaluated candidates can be flown, so the flown
plan's score is exact and at most the best rival's (every rival's score is >= 1).

The rivals are planned concurrently, and so are the splices of each base, in ``threads``
threads (by default one per core, at most four) under the spectral solver, with one BLAS
thread whatever the count (through threadpoolctl, where it is installed): each is
deterministic and independent of the others, so the plan does not depend on the thread
count, to the last bit (tested); the numerical work runs in BLAS, LAPACK and numpy with the
interpreter's lock released (scipy's wrappers and ``numpy.linalg.eigvalsh`` hold it; the
solves, products and eigenvalues go through :mod:`fieldsense.gp.nogil` instead, the same
routines). Independent work is queued so that no thread waits while another could run:
the metric's scored directions while the rivals are planned, the splices of greedy MI and
entropy while receding MI still is, the candidates' mean RMSE behind the first relays, both
starts' trial rounds side by side, each round's successor while the round is scored
(:meth:`.refine.Refinement.run`), the lead's eigenvalues as its posteriors come, and the
two refined plans' exact scores together. Other solvers plan in one thread (their
covariance tables grow as readings come).

Every candidate keeps the speed, budget and flight region: the rivals do, a splice's prefix
is a rival's, and its continuation is the grid planner's from the prefix's end with the
budget left; a relay's legs are greedy planners' from where the last one stopped.

The expected curve is exact for the known mean; with ``[field] mean_std > 0`` it includes
the mean's share of Eq. 5, and it is the expectation under the model, not the RMSE of one
field.

*The flown criterion.* The study averages each field's RMSE, ``E[RMSE]``, which is smaller
than ``e(t) = sqrt(E[MSE])`` by Jensen's gap, by a different amount for each plan (1-5 %;
``benchmarks/hedge_jensen.py``). Where the prior is spectral with a known mean, every
exact candidate is therefore also scored by its ``E[RMSE]`` curve (``Candidate.mean``;
:class:`.refine.MeanRMSE`: a Monte Carlo mean over ``refine.DRAWS`` common draws, in the
scored directions) against the rivals' pointwise best ``E[RMSE]``, and that score
(``mean_score``) is what is minimised (``Candidate.rank``), the refinement included (it
holds its screened ``e(t)`` below the rivals' best ``E[RMSE]`` divided by the path's own
Jensen factor, which is measured again every ``RETARGET`` rounds as the path moves); the
generation (the splices' screening, the relays' pruning) still uses ``e(t)``. Other priors
rank by ``score``.
"""

from __future__ import annotations

import math
import os
import threading
from concurrent.futures import Future, ThreadPoolExecutor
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
from fieldsense.planning.planners.refine import DRAWS, MeanRMSE, Refinement

SCREEN = 8
"""Splices are screened on every ``SCREEN``-th reading (noise variance / ``SCREEN``)..."""
SCREEN_EVERY = 5
"""... and at every ``SCREEN_EVERY``-th decision time only (the end of the budget kept)."""
CONFIRM = 3
"""Screened splices evaluated exactly before the choice."""
RIVALS = ("mi", "entropy", "grid")
"""The labels of the rivals whose pointwise best the candidates are scored against."""
MAX_THREADS = 4
"""At most this many threads by default: there are four rivals."""
SWITCHES = (0.5, 0.7, 0.9)
"""Switch times of the splices, as fractions of the budget."""
FRACTIONS = (0.0, 0.3)
"""Variance fractions ``f`` of the cells a splice's coverage must still cover."""
RELAYS: tuple[tuple[float, float], ...] = (
    (1 / 3, 1 / 12),
    (1 / 3, 0.0),
    (7 / 24, 1 / 12),
    (1 / 4, 0.0),
)
"""Relays ``(switch, leg)`` as fractions of the budget, in the order ``[planner] relays``
takes them: greedy MI up to ``switch``, then greedy entropy for ``leg`` (none when 0), then
receding-horizon MI to the end of the budget."""
RELAY_ROUND = 2
"""Relays planned together; a round's relays are abandoned once behind the best candidate
of the rounds before (and of the rivals and splices)."""
TIE = 1e-3
"""Ranks within this of the smallest (and no larger than the best rival's) are ties, broken
by the smallest mean ratio to the rivals' best over the flight: the plan most ahead on
average. Smaller differences decide nothing: the study's 200 fields resolve a few tenths of
a per cent at best, and the criterion is a Monte Carlo mean (``refine.DRAWS``)."""
STARTS = 2
"""The best candidates refined (:mod:`.refine`): the search's outcome depends on where it
starts (a greedy path is a discontinuous function of its criterion), and the second best
often refines to the better plan."""
RETARGET = 100
"""Rounds after which the refinement that goes on measures its path's Jensen factor again
(:func:`_search`); a path refined for hundreds of rounds is no longer its start. Aiming all
the rounds at the start's factor left the 20-node default's flown mean-RMSE score at
1.003 / 1.015 / 1.014 for the seeds 0 / 1 / 2; re-measured (and with ``refine.MARGIN``),
1.0002 / 1.0030 / 1.0039 (``benchmarks/hedge_relays.py --seeds 0,1,2``)."""
TRIAL = 1 / 3
"""Share of the ``[planner] refine`` rounds for which every start is refined; then only the
one whose search objective is lowest goes on, to the full count."""


@dataclass
class Candidate:
    """A whole-flight plan, its expected RMSE (degC) at each decision time, and its score.

    ``base`` and ``switch`` (s) name a splice's rival and switch time (``None`` for a
    rival); ``relay`` is a relay's switch and the end of its entropy leg (s); ``refined``
    whether it is the best other candidate after local search (:mod:`.refine`); ``exact``
    is whether ``curve`` was evaluated on every reading.
    """

    plan: Plan
    curve: Array
    label: str
    score: float = math.inf
    base: int | None = None
    switch: float | None = None
    exact: bool = True
    relay: tuple[float, float] | None = None
    refined: bool = False
    mean: Array | None = None
    """The study's metric at each decision time, ``E[RMSE]`` over fields (degC;
    :class:`.refine.MeanRMSE`), where the prior has scored directions and the candidate is
    exact; ``None`` otherwise."""
    mean_score: float | None = None
    """``max_t mean(t) / mean_best(t)`` against the rivals' pointwise best ``E[RMSE]``."""

    @property
    def rank(self) -> float:
        """What the planner minimises: ``mean_score`` where there is one, else ``score``."""
        return self.score if self.mean_score is None else self.mean_score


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
    relays: int | None = None
    """The first this many of ``RELAYS`` are candidates (``None``: the problem's
    ``[planner] relays``); none without receding-horizon MI (horizon 1)."""
    refine: int | None = None
    """Rounds of local search on the best candidates (:mod:`.refine`; ``TRIAL`` of them on
    each of ``STARTS``, the rest on the one ahead; ``None``: the problem's ``[planner]
    refine``; 0: none)."""
    seed: int | None = None
    """The refinement's random seed (``None``: the problem's ``[planner] refine_seed``; the
    plan is a function of the problem and this)."""

    def __post_init__(self) -> None:
        if self.horizon is not None and self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")
        if self.threads is not None and self.threads < 1:
            raise ValueError(f"threads must be >= 1, got {self.threads}")
        if self.relays is not None and not 0 <= self.relays <= len(RELAYS):
            raise ValueError(f"relays must be in [0, {len(RELAYS)}], got {self.relays}")
        if self.refine is not None and self.refine < 0:
            raise ValueError(f"refine must be >= 0, got {self.refine}")
        if self.seed is not None and self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")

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
        cands = self.candidates(problem, progress)
        chosen = cands[0]
        p = problem.platform
        times = decision_times(p.budget_s, p.decision_period_s)
        if chosen.mean is not None:
            curve, best = chosen.mean, means_best(cands)
            what = "mean RMSE over fields"
            how = f"; by Monte Carlo over {DRAWS} draws"
        else:
            curve, best = chosen.curve, rivals_best(cands)
            what, how = "expected RMSE", ""
        worst = float(times[1 + int(np.argmax(curve[1:] / best[1:]))])
        note = (
            f"flies {spoken(chosen.label)}: {what} at most {chosen.rank:.3f} x the best of "
            f"greedy MI, entropy and the grid at every decision time (worst at {worst:g} s; "
            f"{curve[-1]:.3f} degC at the end, the best of them {best[-1]:.3f}{how})"
        )
        return replace(chosen.plan, planner=self.name, note=note)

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
        count_relays = problem.planner.relays if self.relays is None else self.relays
        relays = _relay_times(times, RELAYS[:count_relays]) if depth > 1 else []
        relay_switches = tuple(sorted({t1 for t1, _ in relays} - set(switches)))
        total = len(greedy) * (len(times) - 1) + 1
        total += sum(len(times) - 1 - int(np.searchsorted(times, t1 - 1e-9)) for t1, _ in relays)
        rounds = problem.planner.refine if self.refine is None else self.refine
        seed = problem.planner.refine_seed if self.seed is None else self.seed
        total += (STARTS - 1) * trial_rounds(rounds, STARTS) + rounds
        count = [0]
        lock = threading.Lock()

        def tick(_: int, __: int) -> None:
            with lock:
                count[0] += 1
                if progress is not None:
                    progress(min(count[0], total - 1), total)

        def rival(planner: GreedyPlanner | HorizonPlanner) -> tuple[Plan, _Recorder]:
            rec = _Recorder(expected, switches + relay_switches, [expected.rmse(problem.prior)])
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
            # the study's metric, E[RMSE] over fields (its scored directions cost O(M^3))
            measure = pool.submit(MeanRMSE.of, problem, expected, times)
            results = [futures[i].result() for i in (0, 1)]  # greedy MI and entropy
            rivals = [
                Candidate(plan, np.array(rec.curve), label)
                for (label, _), (plan, rec) in zip(greedy[:2], results, strict=True)
            ]
            rivals.append(gridded.result())
            best = rivals_best(rivals)

            def screen(b: int, base: Candidate) -> Future[list[Candidate]]:
                args = (problem, expected, times, best, base, b, results[b][1], switches)
                return pool.submit(_screened, *args)

            # the splices of greedy MI and entropy are screened while receding MI is planned
            screening = [screen(b, rivals[b]) for b in (0, 1)]
            if len(greedy) > 2:
                results.append(futures[2].result())
                plan, rec = results[2]
                rivals.append(Candidate(plan, np.array(rec.curve), greedy[2][0]))
                screening.append(screen(2, rivals[3]))
            bases = [c for c in rivals if c.label != "grid"]
            records = [rec for _, rec in results]
            for c in rivals:
                c.score = worst_ratio(c.curve, best)
            splices = _confirmed(expected, times, best, bases, records, screening, pool)
            # relays in rounds of RELAY_ROUND, each abandoned once behind the best score so
            # far (rounds, not threads, set that bound: the plan is the thread count's)
            bound = min(c.score for c in rivals + splices)
            relayed: list[Candidate] = []
            last = (HorizonPlanner(depth), f"receding MI (H = {depth})")
            mi = (results[0][0], records[0])
            # E[RMSE] of every exact candidate, queued behind the first relays so that it
            # fills the threads a relay leaves idle
            metric = measure.result()
            means: list[tuple[Candidate, Future[tuple[Array, Array]]]] = []
            for r in range(0, len(relays), RELAY_ROUND):

                def run(t12: tuple[float, float], limit: float = bound) -> Candidate | None:
                    t1, t2 = t12
                    return _relay(problem, expected, times, best, limit, mi, t1, t2, last, tick)

                running = pool.map(run, relays[r : r + RELAY_ROUND])
                if r == 0 and metric is not None:
                    means += _measured(metric, rivals + splices, pool)
                done = [c for c in running if c is not None]
                relayed += done
                bound = min([bound] + [c.score for c in done])
            generated = rivals + splices + relayed
            mean_best = None
            if metric is not None:
                # the relays' (and the rivals' and splices', where no relay queued them)
                means += _measured(metric, relayed if relays else generated, pool)
                mean_best = _means(means)
            refined = []
            if rounds > 0:
                ranked = sorted(generated, key=lambda c: c.rank)
                tops = [c for c in ranked if math.isfinite(c.rank)][:STARTS]
                bests = (best, mean_best)
                trial = trial_rounds(rounds, len(tops))

                def tried(top: Candidate) -> Refinement:
                    job = _search(problem, expected, times, bests, top, pool, tick, seed, metric)
                    job.run(trial)
                    return job

                # every start for the trial's rounds, side by side (each drives its own moves
                # through the pool, so neither waits on the other's serial steps); then the
                # one furthest ahead for the rest
                with ThreadPoolExecutor(max(1, len(tops))) as drivers:
                    jobs = list(drivers.map(tried, tops))
                lead = min(jobs, key=lambda j: j.current)
                for job in jobs:
                    if job is not lead:
                        job.release()
                for ran in range(trial, rounds, RETARGET):
                    lead.retarget(_aim(best, mean_best, metric, lead.result().plan, pool))
                    lead.run(min(RETARGET, rounds - ran))

                def scored(top_job: tuple[Candidate, Refinement]) -> Candidate:
                    return _refined(problem, expected, times, bests, *top_job, metric)

                refined = list(pool.map(scored, zip(tops, jobs, strict=True)))
        if progress is not None:
            progress(total, total)
        ranked = sorted(generated + refined, key=lambda c: c.rank)  # stable
        # never above the best rival's: the flown plan is at worst that rival
        cap = min(ranked[0].rank + TIE, min(c.rank for c in rivals))
        near = [c for c in ranked if c.rank <= cap]
        chosen = min(near, key=lambda c: _mean_ratio(c, best, mean_best))
        return [chosen] + [c for c in ranked if c is not chosen]


def trial_rounds(rounds: int, starts: int) -> int:
    """The rounds every one of ``starts`` refined starts gets before only the one furthest
    ahead goes on (``TRIAL`` of ``rounds``; all of them for a single start)."""
    return rounds if starts <= 1 else math.ceil(TRIAL * rounds)


def _search(
    problem: Problem,
    expected: Expected,
    times: Array,
    bests: tuple[Array, Array | None],
    top: Candidate,
    pool: ThreadPoolExecutor,
    tick: Progress,
    seed: int,
    metric: MeanRMSE | None,
) -> Refinement:
    """The refinement of ``top`` (:class:`.refine.Refinement`, moves drawn from ``seed``).
    ``bests``: the rivals' pointwise best expected RMSE and ``E[RMSE]`` (degC; the latter
    ``None`` without ``metric``). With ``metric`` the search aims at the rivals' best
    ``E[RMSE]``: its screened expected RMSE ``e(t)`` is held below ``mean_best(t) / g(t)``,
    ``g = E[RMSE] / sqrt(E[MSE])`` the Jensen factor of ``top``'s own path (a move changes
    it little), so that its objective reads as a mean-RMSE rank, comparable across starts."""
    target = _aim(*bests, metric, top.plan)
    return Refinement(
        problem, expected, times, target, top.plan, pool, lambda: tick(0, 0), seed, metric
    )


def _aim(
    best: Array,
    mean_best: Array | None,
    metric: MeanRMSE | None,
    plan: Plan,
    pool: ThreadPoolExecutor | None = None,
) -> Array:
    """The curve a refinement of ``plan`` holds its screened expected RMSE below: the
    rivals' best ``E[RMSE]`` over ``plan``'s Jensen factor ``E[RMSE] / sqrt(E[MSE])``, or
    the rivals' best expected RMSE ``best`` without ``metric`` (degC); ``pool``: threads
    for the metric, when the caller is not one of their tasks."""
    if metric is None or mean_best is None:
        return best
    mean_sq, mean = metric.curves(plan, pool)
    return np.asarray(mean_best * mean_sq / mean, dtype=np.float64)


def _refined(
    problem: Problem,
    expected: Expected,
    times: Array,
    bests: tuple[Array, Array | None],
    top: Candidate,
    run: Refinement,
    metric: MeanRMSE | None,
) -> Candidate:
    """``top`` refined by ``run``, scored exactly (``bests`` as for :func:`_search`)."""
    best, mean_best = bests
    out = run.result()
    curve = expected.curve(out.plan, times, problem.prior, 0.0)
    label = f"{top.label}, refined ({out.kept} of {run.rounds} rounds kept)"
    c = Candidate(out.plan, curve, label, worst_ratio(curve, best), refined=True)
    if metric is not None and mean_best is not None:
        c.mean = metric.curves(out.plan)[1]
        c.mean_score = worst_ratio(c.mean, mean_best)
    return c


def _measured(
    metric: MeanRMSE, cands: list[Candidate], pool: ThreadPoolExecutor
) -> list[tuple[Candidate, Future[tuple[Array, Array]]]]:
    """Every exact candidate of finite score among ``cands``, with its metric's curves
    (:meth:`.refine.MeanRMSE.curves`) under way in ``pool``."""
    exact = [c for c in cands if c.exact and math.isfinite(c.score)]
    return [(c, pool.submit(metric.curves, c.plan)) for c in exact]


def _means(measured: list[tuple[Candidate, Future[tuple[Array, Array]]]]) -> Array:
    """Sets ``mean`` and ``mean_score`` of the candidates of ``measured`` (:func:`_measured`)
    and returns the rivals' pointwise best ``E[RMSE]`` (degC)."""
    for c, curves in measured:
        c.mean = curves.result()[1]
    exact = [c for c, _ in measured]
    mean_best = means_best(exact)
    for c in exact:
        assert c.mean is not None
        c.mean_score = worst_ratio(c.mean, mean_best)
    return mean_best


def means_best(candidates: list[Candidate]) -> Array:
    """The pointwise best of the rivals' ``E[RMSE]`` among ``candidates`` (degC)."""
    return np.asarray(
        np.min([c.mean for c in candidates if c.label in RIVALS and c.mean is not None], axis=0)
    )


def _mean_ratio(c: Candidate, best: Array, mean_best: Array | None) -> float:
    """``c``'s mean ratio over the flight to the rivals' best, under the planner's metric."""
    if c.mean is not None and mean_best is not None:
        return float(np.mean(c.mean[1:] / mean_best[1:]))
    return float(np.mean(c.curve[1:] / best[1:]))


def rivals_best(candidates: list[Candidate]) -> Array:
    """The pointwise best of the rivals' curves among ``candidates`` (``RIVALS``; degC)."""
    return np.asarray(np.min([c.curve for c in candidates if c.label in RIVALS], axis=0))


def spoken(label: str) -> str:
    """A candidate's label for a user: ``mi`` is greedy MI, ``entropy`` greedy entropy."""
    if label == "grid":
        return "the grid"
    for short, long in (("mi", "greedy MI"), ("entropy", "greedy entropy")):
        if label == short or label.startswith((f"{short} ", f"{short},")):
            return long + label[len(short) :]
    return label


def _relay_times(
    times: Array, relays: tuple[tuple[float, float], ...]
) -> list[tuple[float, float]]:
    """Each relay's ``(switch, end of its entropy leg)`` (s) on the decision times ``times``
    (the nearest to its fractions of the budget), strictly inside the budget; duplicates and
    relays that would not fly a decision of receding MI are dropped."""
    budget = float(times[-1])
    out: list[tuple[float, float]] = []
    for switch, leg in relays:
        t1 = float(times[int(np.argmin(np.abs(times - switch * budget)))])
        t2 = float(times[int(np.argmin(np.abs(times - (switch + leg) * budget)))])
        if 0.0 < t1 <= t2 < budget and (t1, t2) not in out:
            out.append((t1, t2))
    return out


class _BehindError(Exception):
    """A relay's curve went over its bound: it cannot be flown."""


def _relay(
    problem: Problem,
    expected: Expected,
    times: Array,
    best: Array,
    limit: float,
    base: tuple[Plan, _Recorder],
    t1: float,
    t2: float,
    last: tuple[HorizonPlanner, str],
    tick: Progress,
) -> Candidate | None:
    """Greedy MI (``base``: its plan and recorder) up to ``t1`` (s), greedy entropy from
    there up to ``t2`` (none when equal), then ``last`` (the planner and its label) to the
    end of the budget, scored against the rivals' best ``best``; ``None`` once its exact
    curve is over ``limit`` times ``best`` at some time (where the switches are reading
    times: the legs' curves are then exact)."""
    plan, rec = base
    k1 = int(np.searchsorted(times, t1 - 1e-9))
    post = at_t1 = rec.states[t1]
    curve = list(rec.curve[: k1 + 1])
    aligned = all(_aligned(t, problem.rate) for t in (t1, t2))
    bound = limit * best if aligned else None
    if bound is not None and worst_ratio(np.array(curve), best[: len(curve)]) > limit:
        return None
    label = f"mi to {t1:g} s"
    try:
        if t2 > t1:
            entropy = GreedyPlanner("entropy")
            plan, post, part = _leg(problem, expected, plan, t1, post, entropy, t2, tick, bound, k1)
            curve += part
            label += f", entropy to {t2:g} s"
        k2 = int(np.searchsorted(times, t2 - 1e-9))
        plan, post, part = _leg(problem, expected, plan, t2, post, last[0], None, tick, bound, k2)
    except _BehindError:
        return None
    curve += part
    exact = np.array(curve)
    if len(exact) != len(times) or not aligned:
        # readings of a continuation are on its own clock: evaluate them on the plan's
        exact = np.concatenate([exact[: k1 + 1], expected.curve(plan, times[k1 + 1 :], at_t1, t1)])
    score = worst_ratio(exact, best)
    return Candidate(plan, exact, f"{label}, then {last[1]}", score, relay=(t1, t2))


def _aligned(t: float, rate: float) -> bool:
    """Whether ``t`` (s) is a reading time ``k / rate``: a continuation from ``t`` then reads
    where the whole plan does."""
    return abs(t * rate - round(t * rate)) < 1e-6


def _leg(
    problem: Problem,
    expected: Expected,
    base: Plan,
    s: float,
    post: Posterior,
    planner: GreedyPlanner | HorizonPlanner,
    until: float | None,
    tick: Progress,
    bound: Array | None = None,
    k: int = 0,
) -> tuple[Plan, Posterior, list[float]]:
    """``base`` up to ``s`` (s), then ``planner`` from there up to ``until`` (``None``: the
    end of the budget) with ``post`` (the posterior at ``s``) as its prior: the plan, the
    posterior at its end and the expected RMSE after each of the leg's decisions. Raises
    ``_BehindError`` once that RMSE exceeds ``bound`` (degC, at each decision time; ``s`` is the
    ``k``-th), if given."""
    end = problem.platform.budget_s if until is None else until
    curve: list[float] = []
    last: list[Posterior] = [post]

    def visit(_: float, q: Posterior) -> None:
        curve.append(expected.rmse(q))
        last[0] = q
        at = k + len(curve)
        if bound is not None and at < len(bound) and curve[-1] > bound[at]:
            raise _BehindError

    cont = planner.plan(_from(problem, base, s, post, end), tick, visit=visit)
    return _joined(base, s, cont), last[0], curve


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


def _screened(
    problem: Problem,
    expected: Expected,
    times: Array,
    best: Array,
    base: Candidate,
    b: int,
    rec: _Recorder,
    switches: tuple[float, ...],
) -> list[Candidate]:
    """Every splice of ``base`` (the ``b``-th base, planned with ``rec``) at each of
    ``switches`` (s), screened against the rivals' best ``best``."""
    out = []
    for s in (s for s in switches if s in rec.states):
        post = rec.states[s]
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


def _confirmed(
    expected: Expected,
    times: Array,
    best: Array,
    bases: list[Candidate],
    records: list[_Recorder],
    screening: list[Future[list[Candidate]]],
    pool: ThreadPoolExecutor,
) -> list[Candidate]:
    """The splices of ``bases`` (:func:`_screened`, under way in ``screening``, a base per
    task), with the ``CONFIRM`` best evaluated exactly (the others' scores are then set to
    infinity: they are never flown)."""

    def confirm(c: Candidate) -> None:
        assert c.base is not None
        assert c.switch is not None
        k = int(np.searchsorted(times, c.switch + 1e-9))
        post = records[c.base].states[c.switch]
        rest = expected.curve(c.plan, times[k:], post, c.switch)
        c.curve = np.concatenate([bases[c.base].curve[:k], rest])
        c.score, c.exact = worst_ratio(c.curve, best), True

    out = [c for job in screening for c in job.result()]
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
    sub = _from(problem, base, s, post, problem.platform.budget_s)
    if region is not None:
        sub = replace(sub, score_region=region)
    cont = planner.plan(sub)
    if len(cont.t) < min_waypoints:
        return None
    return _joined(base, s, cont)


def _from(problem: Problem, base: Plan, s: float, post: Posterior, end: float) -> Problem:
    """``problem`` from where ``base`` is at ``s`` (s) to ``end`` (s), with ``post`` (the
    posterior at ``s``) as its prior."""
    here = base.positions(np.array([s]))[0]
    p = problem.platform
    rest = replace(p, start=(float(here[0]), float(here[1])), budget_s=end - s)
    return replace(problem, prior=post, platform=rest)


def _joined(base: Plan, s: float, cont: Plan) -> Plan:
    """``base`` up to ``s`` (s), then ``cont`` (planned from there, its clock from 0)."""
    keep = base.t < s - 1e-9
    here = base.positions(np.array([s]))[0]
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
