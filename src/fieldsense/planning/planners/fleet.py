"""Several mobile nodes sharing one posterior (``[platform] count``; docs/fleet.md).

Every drone has the platform's speed, budget, height and decision period, and its own
start. The greedy planners decide **synchronously and sequentially**: at each decision time
``t`` drone 1 chooses its next position as the single-drone planner would (same candidates,
same criterion), the readings it will take over ``(t, t + dt]`` condition the posterior,
then drone 2 chooses given them, and so on; the next period starts from the posterior given
every drone's readings (a sequential greedy over the drones, as in multi-robot informative
path planning). The fixed grid gives each drone one of ``count`` equal strips of the scored
region along x, and lays its lattice there as the single-drone grid does.

**Separation.** No two drones come closer than ``[platform] separation`` (m) at any time.
Between consecutive waypoints two drones move linearly in time, so their least distance
over an interval is the closest approach of two linearly moving points, computed exactly
(:func:`closest_approach`); :func:`min_separation` takes it over the union of both paths'
waypoint times (a path that has ended holds its last position). The greedy planners keep
only candidate moves that stay clear, over the whole period, of the moves already chosen
for this period and of the current positions of the drones still to choose; the drone's
current position (holding still) is therefore always clear, and is the move taken when no
candidate on the disk is (the plan counts these *holds*). By induction the separation holds
along the whole plan whenever the starts respect it (the configuration refuses starts that
do not). The grid's strips are checked, and a plan that violates the separation is refused.
With ``count = 1`` the single-drone planners run unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from fieldsense._typing import Array, Progress
from fieldsense.errors import InputError
from fieldsense.geometry.poses import Poses
from fieldsense.planning.information import best
from fieldsense.planning.planners.base import Plan, Problem
from fieldsense.planning.planners.greedy import GreedyPlanner, _segment_readings, greedy_gain
from fieldsense.planning.planners.grid import fit_lattice
from fieldsense.sensing.readings import Readings, observe
from fieldsense.sensing.sensors import Sensor

CLEAR_TOL = 1e-9
"""Slack (m) of the separation tests: rounding of a distance computed from positions."""


@dataclass(frozen=True)
class FleetPlan:
    """The plans of ``k`` drones flown at the same time from ``t = 0``.

    Attributes
    ----------
    plans
        One :class:`~fieldsense.planning.planners.base.Plan` per drone.
    holds
        Decisions at which a drone held still because no candidate move kept the
        separation (0 for the grid).
    """

    plans: tuple[Plan, ...]
    holds: int = 0

    def readings(self, sensor: Sensor, rate: float) -> tuple[Array, NDArray[np.intp], Readings]:
        """Every drone's readings merged in time order (drone order at equal times): their
        times (s), the drone index of each, and the readings (no values)."""
        parts = [plan.readings(sensor, rate) for plan in self.plans]
        times = np.concatenate([t for t, _ in parts])
        drone = np.concatenate(
            [np.full(len(t), i, dtype=np.intp) for i, (t, _) in enumerate(parts)]
        )
        order = np.argsort(times, kind="stable")
        merged = Readings.concat([r for _, r in parts])
        return times[order], drone[order], merged[order]


def closest_approach(a0: Array, a1: Array, b0: Array, b1: Array) -> Array:
    """Least distance (m) of two points moving linearly in time from ``a0`` to ``a1`` and
    from ``b0`` to ``b1`` over the same interval; arrays ``(..., d)`` broadcast together.

    With ``r(s) = r0 + s dr`` (``r0 = a0 - b0``, ``dr = (a1 - a0) - (b1 - b0)``, ``s`` in
    ``[0, 1]``) the minimum of ``|r(s)|`` is at ``s* = clip(-r0.dr / |dr|^2, 0, 1)``.
    """
    r0 = np.asarray(a0, dtype=float) - np.asarray(b0, dtype=float)
    dr = (np.asarray(a1, dtype=float) - a0) - (np.asarray(b1, dtype=float) - b0)
    dd = np.sum(dr * dr, axis=-1)
    safe = np.where(dd > 0, dd, 1.0)
    s = np.where(dd > 0, np.clip(-np.sum(r0 * dr, axis=-1) / safe, 0.0, 1.0), 0.0)
    return np.asarray(np.linalg.norm(r0 + s[..., None] * dr, axis=-1), dtype=np.float64)


def min_separation(plans: tuple[Plan, ...] | list[Plan]) -> tuple[float, int, int, float]:
    """``(distance (m), i, j, t (s))``: the closest two drones ever come, which two and when
    (exact for the piecewise-linear paths; ``inf`` for fewer than two drones)."""
    out = (float("inf"), -1, -1, float("nan"))
    for i in range(len(plans)):
        for j in range(i + 1, len(plans)):
            a, b = plans[i], plans[j]
            t = np.union1d(a.t, b.t)
            pa, pb = a.positions(t), b.positions(t)
            if len(t) == 1:
                d, k = np.linalg.norm(pa - pb, axis=1), np.zeros(1, dtype=np.intp)
            else:
                d = closest_approach(pa[:-1], pa[1:], pb[:-1], pb[1:])
                k = np.argsort(d, kind="stable")[:1]
            if float(d[k[0]]) < out[0]:
                out = (float(d[k[0]]), i, j, float(t[k[0]]))
    return out


def check_separation(plans: tuple[Plan, ...], separation: float, where: str) -> None:
    """Refuse (``InputError`` naming ``where``) plans in which two drones come closer than
    ``separation`` (m)."""
    d, i, j, t = min_separation(plans)
    if d < separation - CLEAR_TOL:
        raise InputError(
            f"{where}: drones {i + 1} and {j + 1} come {d:.3f} m apart (in the interval from "
            f"t = {t:.2f} s), closer than [platform].separation = {separation} m; choose "
            f"other starts, a smaller separation or fewer drones"
        )


@dataclass(frozen=True)
class FleetGreedy:
    """Sequential greedy maximum entropy (``"entropy"``) or mutual information (``"mi"``)
    over several drones (see the module docstring)."""

    criterion: Literal["entropy", "mi"] = "mi"

    @property
    def name(self) -> str:
        return self.criterion

    def plan(
        self,
        problem: Problem,
        starts: tuple[tuple[float, float], ...],
        separation: float,
        progress: Progress | None = None,
    ) -> FleetPlan:
        """The drones' paths from ``starts`` (m), at least ``separation`` (m) apart;
        ``progress(decisions made, decisions)`` counts every drone's decisions."""
        single = GreedyPlanner(self.criterion)
        p = problem.platform
        if self.criterion == "mi" and problem.lattice is None:
            raise ValueError("the MI planner needs the problem's candidate lattice")
        post = problem.prior
        lattice = problem.lattice
        post_all = post.condition(lattice.readings) if self.criterion == "mi" and lattice else None
        k = len(starts)
        here = [np.array(s, dtype=float) for s in starts]
        points: list[list[Array]] = [[h] for h in here]
        gains: list[list[float]] = [[] for _ in range(k)]
        times, t, holds, made = [0.0], 0.0, 0, 0
        decisions = k * int(np.ceil(p.budget_s / p.decision_period_s - 1e-9))
        while t < p.budget_s - 1e-9:
            step = min(p.decision_period_s, p.budget_s - t)
            nxt = list(here)  # drones still to choose hold still meanwhile
            for i in range(k):
                cand = single.candidates(problem, here[i], p.speed * step)
                clear = clear_moves(cand, here[i], [(here[j], nxt[j]) for j in range(k) if j != i])
                if np.any(clear >= separation - CLEAR_TOL):
                    cand = cand[clear >= separation - CLEAR_TOL]
                else:
                    cand, holds = here[i][None, :], holds + 1
                probe = observe(problem.sensor, Poses.nadir(cand, p.height))
                gain = greedy_gain(post, post_all, probe, lattice)
                c = best(gain)
                nxt[i] = cand[c]
                flown = _segment_readings(problem, here[i], nxt[i], t, step)
                post = post.condition(flown)
                if post_all is not None:
                    post_all = post_all.condition(flown)
                gains[i].append(float(gain[c]))
                made += 1
                if progress is not None:
                    progress(min(made, decisions), decisions)
            t += step
            here = nxt
            times.append(t)
            for i in range(k):
                points[i].append(here[i])
        tt = np.array(times)
        plans = tuple(
            Plan(tt, _at_height(np.array(points[i]), p.height), np.array(gains[i]), self.name)
            for i in range(k)
        )
        return FleetPlan(plans, holds)


def clear_moves(cand: Array, here: Array, others: list[tuple[Array, Array]]) -> Array:
    """For each candidate move ``here -> cand[c]`` (m), its least distance (m) over the
    period to the other drones moving ``(from, to)`` over the same period (``inf`` alone)."""
    out = np.full(len(cand), np.inf)
    for a, b in others:
        out = np.minimum(out, closest_approach(here[None, :], cand, a[None, :], b[None, :]))
    return out


@dataclass(frozen=True)
class FleetGrid:
    """The fixed grid over ``count`` equal strips of the scored region along x, one per
    drone (see the module docstring)."""

    name: str = "grid"

    def plan(
        self,
        problem: Problem,
        starts: tuple[tuple[float, float], ...],
        separation: float,
        progress: Progress | None = None,
    ) -> FleetPlan:
        """The drones' lawnmowers; refused (``InputError``) if they break the separation."""
        p = problem.platform
        flo, fhi = (np.asarray(b, dtype=float) for b in problem.area.bounds(region=True))
        slo, shi = problem.score_bounds()
        k = len(starts)
        edges = np.linspace(slo[0], shi[0], k + 1)
        plans = []
        for i, start in enumerate(starts):
            lo, hi = np.array([edges[i], slo[1]]), np.array([edges[i + 1], shi[1]])
            path = fit_lattice(lo, hi, flo, fhi, np.array(start, float), p.speed * p.budget_s)
            seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
            t = np.concatenate([[0.0], np.cumsum(seg) / p.speed])
            plans.append(Plan(t, _at_height(path, p.height), np.full(len(t) - 1, np.nan), "grid"))
        check_separation(tuple(plans), separation, "the grid planner's strips")
        return FleetPlan(tuple(plans))


def _at_height(xy: Array, height: float) -> Array:
    return np.column_stack([xy, np.full(len(xy), height)])
