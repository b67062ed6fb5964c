"""Receding-horizon mutual information over straight path segments (a horizon candidate).

The ``horizon`` planner (:mod:`fieldsense.planning.planners.hedge`) plans this path as one
of its candidates when ``[planner] horizon > 1``.

Greedy MI (:mod:`fieldsense.planning.planners.greedy`) looks one decision ahead: once the
readings around it are spent it wanders among low gains while unexplored ground lies a few
metres away (with no static nodes its error stalls at about 1.8 degC for half a minute).
This planner looks ``horizon`` decisions ahead along straight segments. Each decision takes
the greedy planner's candidate moves ``c_i`` (the disk of radius ``speed * dt``) and
continues each of them straight on, ``p_ih = here + h (c_i - here)`` for ``h = 1 ..
horizon``, stopping at the first point outside the flight region and at the decisions the
budget has left. Every point is scored by the MI gain of one reading there given the
readings so far (Eq. 11, :func:`fieldsense.planning.information.mi_gain`), and a segment by
its best *rate*, the largest mean gain over its prefixes,

    score_i = max_{1 <= k <= K_i} (1 / k) sum_{h <= k} MI(p_ih)        (nats per decision),

so that a run of high gains a few steps away beats a low gain next door, while a high gain
next door still wins outright. The node then flies one decision towards the best segment,
its readings condition the posterior, and the next decision looks again (receding
horizon). Ties go to the first candidate, as in greedy MI; with ``horizon = 1`` the score
is the gain of the first move and the plan is greedy MI's, decision for decision.

The points of a segment are scored against the same posterior (the readings a segment would
take are not conditioned on each other), which counts overlapping information twice;
segments in different directions overlap alike, so their ranking suffers little, and the
cost stays one MI evaluation of ``horizon x candidates`` readings per decision.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fieldsense._typing import Array, Progress
from fieldsense.geometry.poses import Poses
from fieldsense.gp.posterior import Posterior
from fieldsense.planning.information import mi_gain
from fieldsense.planning.planners.base import Plan, Problem
from fieldsense.planning.planners.greedy import fly
from fieldsense.sensing.readings import observe


@dataclass(frozen=True)
class HorizonPlanner:
    """Receding-horizon MI: look ``horizon`` decisions ahead along straight segments
    (``None``: the problem's ``[planner] horizon``)."""

    horizon: int | None = None

    def __post_init__(self) -> None:
        if self.horizon is not None and self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")

    @property
    def name(self) -> str:
        return "receding-mi"

    def plan(
        self,
        problem: Problem,
        progress: Progress | None = None,
        *,
        visit: Callable[[float, Posterior], None] | None = None,
    ) -> Plan:
        """The path; ``visit(t, posterior)`` (if given) after each decision, with the
        posterior given every reading up to ``t`` (s)."""
        lattice = problem.lattice
        if lattice is None:
            raise ValueError("the horizon planner needs the problem's candidate lattice")
        depth = problem.planner.horizon if self.horizon is None else self.horizon

        def rates(
            post: Posterior, post_all: Posterior | None, here: Array, cand: Array, left: int
        ) -> Array:
            assert post_all is not None
            pts, owner = self.segments(problem, here, cand, min(depth, left))
            readings = observe(problem.sensor, Poses.nadir(pts, problem.platform.height))
            return segment_rates(mi_gain(post, post_all, readings, lattice), owner)

        post_all = problem.prior.condition(lattice.readings)
        return fly(problem, rates, post_all, self.name, progress, visit)

    @staticmethod
    def segments(problem: Problem, here: Array, cand: Array, depth: int) -> tuple[Array, Array]:
        """The segments' points ``(n, 2)`` (m) and the candidate each belongs to ``(n,)``.

        Candidate ``i``'s segment is ``here + h (cand_i - here)`` for ``h = 1 .. depth``, up
        to (not including) its first point outside the flight region; ``h = 1`` (the
        candidate itself) is always kept. Points are ordered by candidate, then by ``h``,
        so the first ``len(cand)`` rows of a depth-1 call are ``cand`` itself.
        """
        h = np.arange(1, depth + 1, dtype=float)
        ray = here + h[None, :, None] * (cand - here)[:, None, :]  # (k, depth, 2)
        inside = problem.area.contains(ray.reshape(-1, 2), region=True).reshape(ray.shape[:2])
        inside[:, 0] = True
        keep = np.cumprod(inside, axis=1).astype(bool)
        owner = np.broadcast_to(np.arange(len(cand))[:, None], keep.shape)
        return np.asarray(ray[keep], dtype=np.float64), np.asarray(owner[keep], dtype=np.intp)


def segment_rates(gain: Array, owner: Array) -> Array:
    """Each segment's best prefix mean of ``gain`` (nats per decision).

    ``gain`` and ``owner`` are ordered as :meth:`HorizonPlanner.segments` returns them
    (by segment, then along it); the result has one value per segment.
    """
    count = int(owner[-1]) + 1
    out = np.empty(count)
    starts = np.searchsorted(owner, np.arange(count + 1))
    for i in range(count):
        g = gain[starts[i] : starts[i + 1]]
        out[i] = float(np.max(np.cumsum(g) / np.arange(1, len(g) + 1)))
    return out
