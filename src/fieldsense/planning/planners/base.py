"""What every mobile planner shares: the problem, the plan and the readings along it.

A plan is a piecewise-linear path through waypoints ``(t, x, y, z)``, flown at or below the
maximum speed. Readings are taken along it at the sensor's rate: at ``t = k / rate`` for
``k = 1, 2, ...`` up to the end of the path (no reading at ``t = 0``), each from the pose
interpolated linearly in time, looking straight down.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from fieldsense._typing import Array, Progress
from fieldsense.config import PlannerConfig, PlatformConfig
from fieldsense.geometry.area import Area
from fieldsense.geometry.poses import NADIR, Poses
from fieldsense.gp.posterior import Posterior
from fieldsense.planning.information import Lattice
from fieldsense.sensing.readings import Readings, observe
from fieldsense.sensing.sensors import Sensor


@dataclass(frozen=True)
class Problem:
    """Everything a planner may use: statistics only, never the field's values.

    Attributes
    ----------
    area
        The area; the mobile node stays inside ``area.flight_region``.
    platform
        Start, height, speed, budget and decision period.
    planner
        Candidate layout of the greedy planners.
    sensor
        The mobile node's sensor.
    prior
        The GP before the flight, already conditioned on the static nodes (if any).
    rate
        Readings per second along the path (Hz).
    lattice
        Candidate readings ``S`` of the MI criterion (``None`` when not needed).
    score_region
        ``((x_min, y_min), (x_max, y_max))`` (m): the cells the estimate is scored on
        (``[study] score_region``); ``None`` is the whole area.
    """

    area: Area
    platform: PlatformConfig
    planner: PlannerConfig
    sensor: Sensor
    prior: Posterior
    rate: float
    lattice: Lattice | None = None
    score_region: tuple[tuple[float, float], tuple[float, float]] | None = None

    def score_bounds(self) -> tuple[Array, Array]:
        """``(lower, upper)`` corners (m) of the scored region."""
        if self.score_region is None:
            return self.area.bounds()
        return np.array(self.score_region[0], dtype=float), np.array(
            self.score_region[1], dtype=float
        )


@dataclass(frozen=True)
class Plan:
    """A planned path.

    Attributes
    ----------
    t
        ``(k,)`` waypoint times (s), starting at 0.
    path
        ``(k, 3)`` waypoints (m).
    gains
        ``(k - 1,)`` criterion value of each decision (nats); NaN for the fixed grid.
    planner
        Name of the planner that made it.
    note
        What the planner chose, in a line, where it chose among plans (``""``: nothing to
        say).
    """

    t: Array
    path: Array
    gains: Array
    planner: str
    note: str = ""

    def sample_times(self, rate: float, every: int = 1, after: float | None = None) -> Array:
        """Reading times ``k / rate`` (s), ``k >= 1``, up to the end of the path; with
        ``every > 1``, every ``every``-th of them from the first; with ``after``, only those
        later than ``after`` (s)."""
        n = int(np.floor(self.t[-1] * rate + 1e-9))
        times = np.arange(1, n + 1, every) / rate
        return times if after is None else times[times > after + 1e-9]

    def positions(self, times: Array) -> Array:
        """Positions ``(n, 3)`` (m) at ``times``, linear between waypoints."""
        return np.column_stack([np.interp(times, self.t, self.path[:, i]) for i in range(3)])

    def readings(
        self, sensor: Sensor, rate: float, every: int = 1, after: float | None = None
    ) -> tuple[Array, Readings]:
        """Reading times (s) and the readings along the path (no values); with ``every >
        1``, every ``every``-th of them from the first; with ``after``, only those later
        than ``after`` (s)."""
        times = self.sample_times(rate, every, after)
        xyz = self.positions(times)
        return times, observe(sensor, Poses(xyz, np.tile(NADIR, (len(times), 1))))


class Planner(Protocol):
    """A mobile planner: ``plan(problem) -> Plan``."""

    @property
    def name(self) -> str:
        """The planner's configuration name."""
        ...

    def plan(self, problem: Problem, progress: Progress | None = None) -> Plan:
        """The path for ``problem``; ``progress(decisions made, decisions)`` as it goes."""
        ...
