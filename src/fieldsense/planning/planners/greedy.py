"""Greedy information-theoretic planners (DESIGN section 7; paper Section IV-D).

Each decision period ``dt`` the mobile node enumerates candidate positions on the disk of
radius ``speed * dt`` around itself (``planner.candidates`` directions on each of
``planner.rings`` rings, the outermost first, each ring from east counter-clockwise),
keeps those inside the flight region, scores the reading it would take at each, and flies
straight to the best; the readings taken along the way (at the sensor rate) condition the
posterior before the next decision. A candidate is scored by one reading at its position:
``H(y | A)`` for maximum entropy and ``H(y | A) - H(y | A u S_y)`` for mutual information
(:mod:`fieldsense.planning.information`). Ties go to the first candidate in that order. If no
candidate lies inside the region (a disk larger than the region), candidates are moved to
their nearest point in it, which keeps the speed limit (projection onto a convex set does
not increase distances).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from fieldsense._typing import Array, Progress
from fieldsense.geometry.poses import Poses
from fieldsense.gp.posterior import Posterior
from fieldsense.planning.information import Lattice, best, entropy_gain, mi_gain
from fieldsense.planning.planners.base import Plan, Problem
from fieldsense.sensing.readings import Readings, observe


@dataclass(frozen=True)
class GreedyPlanner:
    """Greedy maximum entropy (``criterion="entropy"``) or mutual information (``"mi"``)."""

    criterion: Literal["entropy", "mi"] = "mi"

    @property
    def name(self) -> str:
        return self.criterion

    def plan(
        self,
        problem: Problem,
        progress: Progress | None = None,
        *,
        visit: Callable[[float, Posterior], None] | None = None,
    ) -> Plan:
        """The greedy path; ``visit(t, posterior)`` (if given) after each decision, with the
        posterior given every reading up to ``t`` (s)."""
        lattice = problem.lattice
        if self.criterion == "mi" and lattice is None:
            raise ValueError("the MI planner needs the problem's candidate lattice")

        def gains(
            post: Posterior, post_all: Posterior | None, _here: Array, cand: Array, _left: int
        ) -> Array:
            return greedy_gain(post, post_all, _nadir(problem, cand), lattice)

        mi = self.criterion == "mi" and lattice is not None
        post_all = problem.prior.condition(lattice.readings) if mi and lattice else None  # S
        return fly(problem, gains, post_all, self.name, progress, visit)

    @staticmethod
    def candidates(problem: Problem, here: Array, radius: float) -> Array:
        """Candidate positions ``(k, 2)`` (m) on the disk around ``here``, inside the region."""
        cfg = problem.planner
        angles = 2 * np.pi * np.arange(cfg.candidates) / cfg.candidates
        rings = radius * np.arange(cfg.rings, 0, -1) / cfg.rings
        pts = here + np.concatenate(
            [r * np.column_stack([np.cos(angles), np.sin(angles)]) for r in rings]
        )
        inside = problem.area.contains(pts, region=True)
        if np.any(inside):
            return np.asarray(pts[inside], dtype=np.float64)
        lo, hi = problem.area.bounds(region=True)
        return np.unique(np.clip(pts, lo, hi), axis=0)


Score = Callable[[Posterior, "Posterior | None", Array, Array, int], Array]
"""A decision's scores: ``(posterior, posterior given the lattice too or None, here (2,),
candidate positions (k, 2), decisions left)`` to one score per candidate (m, nats)."""


def fly(
    problem: Problem,
    score: Score,
    post_all: Posterior | None,
    name: str,
    progress: Progress | None = None,
    visit: Callable[[float, Posterior], None] | None = None,
) -> Plan:
    """The decision loop of the greedy planners and receding-horizon MI: each period, score
    the candidate moves (:meth:`GreedyPlanner.candidates`), fly straight to the best (ties
    to the first), and condition the posterior, and ``post_all`` if given (the posterior
    given every lattice reading too), on the readings taken along the way."""
    p = problem.platform
    post = problem.prior
    here = np.array(p.start, dtype=float)
    times, points, gains = [0.0], [here], []
    t = 0.0
    decisions = math.ceil(p.budget_s / p.decision_period_s - 1e-9)
    while t < p.budget_s - 1e-9:
        step = min(p.decision_period_s, p.budget_s - t)
        left = math.ceil((p.budget_s - t) / p.decision_period_s - 1e-9)
        cand = GreedyPlanner.candidates(problem, here, p.speed * step)
        gain = score(post, post_all, here, cand, left)
        k = best(gain)
        nxt = cand[k]
        flown = _segment_readings(problem, here, nxt, t, step)
        post = post.condition(flown)
        if post_all is not None:
            post_all = post_all.condition(flown)
        t += step
        here = nxt
        times.append(t)
        points.append(nxt)
        gains.append(float(gain[k]))
        if visit is not None:
            visit(t, post)
        if progress is not None:
            progress(min(len(gains), decisions), decisions)
    path = np.column_stack([np.array(points), np.full(len(points), p.height)])
    return Plan(np.array(times), path, np.array(gains), name)


def greedy_gain(
    post: Posterior, post_all: Posterior | None, readings: Readings, lattice: Lattice | None
) -> Array:
    """Greedy MI's gain of each reading given ``post_all`` (the posterior given every
    lattice reading too), or entropy's when there is none (nats)."""
    if post_all is None or lattice is None:
        return entropy_gain(post, readings)
    return mi_gain(post, post_all, readings, lattice)


def _nadir(problem: Problem, xy: Array) -> Readings:
    """One nadir reading at each position ``(k, 2)`` (m) at the platform's height."""
    return observe(problem.sensor, Poses.nadir(xy, problem.platform.height))


def _segment_readings(
    problem: Problem, start: Array, end: Array, t0: float, step: float
) -> Readings:
    """Readings at the sensor rate in ``(t0, t0 + step]`` flying straight from start to end."""
    rate = problem.rate
    k0 = int(np.floor(t0 * rate + 1e-9)) + 1
    k1 = int(np.floor((t0 + step) * rate + 1e-9))
    times = np.arange(k0, k1 + 1) / rate
    frac = ((times - t0) / step)[:, None]
    return _nadir(problem, start + frac * (end - start))
