"""The steps the command line and the studies chain together, from a configuration.

place static nodes -> condition the prior on them -> plan the mobile path -> read a field
along it -> estimate. Only this module and the command line know planners by name.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fieldsense._typing import Array, Progress
from fieldsense.config import Config, fleet_starts
from fieldsense.geometry.poses import Poses
from fieldsense.gp.fusion import condition_in_chunks
from fieldsense.gp.posterior import Posterior
from fieldsense.gp.prior import area_from_config, prior_from_config, sensor_from_config
from fieldsense.planning.lattice import lattice_points, make_lattice
from fieldsense.planning.placement import Placement, place
from fieldsense.planning.planners.base import Plan, Planner, Problem
from fieldsense.planning.planners.fleet import FleetGreedy, FleetGrid, FleetPlan
from fieldsense.planning.planners.greedy import GreedyPlanner
from fieldsense.planning.planners.grid import GridPlanner
from fieldsense.planning.planners.hedge import HedgePlanner
from fieldsense.sensing.readings import Readings, observe

PLANNERS: dict[str, Callable[[], Planner]] = {
    "grid": GridPlanner,
    "entropy": lambda: GreedyPlanner("entropy"),
    "mi": lambda: GreedyPlanner("mi"),
    "horizon": HedgePlanner,
}


FLEET_PLANNERS: dict[str, Callable[[], FleetGreedy | FleetGrid]] = {
    "grid": FleetGrid,
    "entropy": lambda: FleetGreedy("entropy"),
    "mi": lambda: FleetGreedy("mi"),
}
"""The planners that plan several drones jointly (``[platform] count > 1``)."""


def make_planner(name: str) -> Planner:
    """The planner called ``name`` (``grid``, ``entropy``, ``mi`` or ``horizon``)."""
    try:
        return PLANNERS[name]()
    except KeyError:
        raise ValueError(f"unknown planner {name!r}; choose from {sorted(PLANNERS)}") from None


def static_candidates(cfg: Config, offset: tuple[float, float] = (0.0, 0.0)) -> Poses:
    """Candidate static-node poses: nadir at ``static.height`` on the candidate lattice
    (shifted by ``offset``, m)."""
    return Poses.nadir(
        lattice_points(area_from_config(cfg), cfg.static.candidate_spacing, offset),
        cfg.static.height,
    )


def place_static(
    cfg: Config,
    count: int | None = None,
    prior: Posterior | None = None,
    progress: Progress | None = None,
    offset: tuple[float, float] = (0.0, 0.0),
) -> Placement:
    """Greedy-MI placement of ``count`` (default ``static.count``) static nodes over the
    candidate lattice shifted by ``offset`` (m); ``progress(nodes placed, count)``."""
    prior = prior_from_config(cfg) if prior is None else prior
    poses = static_candidates(cfg, offset)
    sensor = sensor_from_config(cfg)
    n = cfg.static.count if count is None else count
    return place(prior, poses, observe(sensor, poses), n, progress=progress)


def static_readings(cfg: Config, poses: Poses) -> Readings:
    """One reading per static node (no values), with the configured sensor."""
    return observe(sensor_from_config(cfg), poses)


def problem(cfg: Config, prior: Posterior, shift: tuple[float, float] = (0.0, 0.0)) -> Problem:
    """The planning problem of ``cfg`` given a prior already conditioned on static nodes;
    ``shift``: MI's quadrature lattice offset, as a fraction of its cell
    (:func:`fieldsense.planning.lattice.make_lattice`)."""
    area = area_from_config(cfg)
    sensor = sensor_from_config(cfg)
    lattice = make_lattice(
        area,
        sensor,
        cfg.platform.height,
        cfg.static.candidate_spacing,
        cfg.field.nugget,
        shift=shift,
    )
    box = cfg.study.score_region
    score = ((box[0][0], box[0][1]), (box[1][0], box[1][1])) if box else None
    return Problem(
        area, cfg.platform, cfg.planner, sensor, prior, cfg.sensor.rate_hz, lattice, score
    )


@dataclass(frozen=True)
class Mission:
    """A planned mission: static nodes, the mobile plans, and the readings they will take.

    ``plan`` is the first drone's (the only one's with ``[platform] count = 1``); ``plans``
    every drone's; ``times`` and ``mobile`` are every drone's readings in time order, and
    ``drone`` the index of the drone taking each; ``holds`` counts the joint planner's
    decisions held still to keep the separation.
    """

    placement: Placement | None
    static: Readings
    plan: Plan
    times: Array
    mobile: Readings
    plans: tuple[Plan, ...] = ()
    drone: NDArray[np.intp] | None = None
    holds: int = 0


def plan_mission(
    cfg: Config,
    planner: str,
    nodes: Poses | None = None,
    progress: Progress | None = None,
    *,
    prior: Posterior | None = None,
    flown: Readings | None = None,
) -> Mission:
    """Place static nodes (or take ``nodes``), then plan the mobile path.

    ``progress(steps done, steps)``: the steps are the nodes to place, then the planner's
    decisions. ``prior``: the GP to plan with (default: the configuration's; static nodes
    are placed with the configuration's either way, as they were before the flight);
    ``flown``: readings already taken, conditioned on before planning (with ``[platform]
    start`` and ``budget_s`` where the flight stands: ``fieldsense plan --from-log``).
    """
    base = prior_from_config(cfg)
    placement = None
    placing = 0
    if nodes is None:
        placing = cfg.static.count

        def placed(done: int, total: int) -> None:
            if progress is not None:
                progress(done, total + _decisions(cfg))

        placement = place_static(cfg, prior=base, progress=placed)
        nodes = placement.poses
    static = static_readings(cfg, nodes)
    post = (base if prior is None else prior).condition(static)
    if flown is not None:
        post = condition_in_chunks(post, flown)
    prob = problem(cfg, post)

    def decided(done: int, total: int) -> None:
        if progress is not None:
            progress(placing + done, placing + total)

    fleet = plan_fleet(cfg, prob, planner, progress=decided)
    times, drone, mobile = fleet_readings(fleet, prob)
    return Mission(
        placement, static, fleet.plans[0], times, mobile, fleet.plans, drone, fleet.holds
    )


def plan_fleet(
    cfg: Config, prob: Problem, planner: str, progress: Progress | None = None
) -> FleetPlan:
    """The ``[platform] count`` drones' plans for ``prob``: the single-drone planner itself
    for one drone, else the joint planner (:mod:`fieldsense.planning.planners.fleet`)."""
    p = cfg.platform
    if p.count == 1:
        return FleetPlan((make_planner(planner).plan(prob, progress=progress),))
    if planner not in FLEET_PLANNERS:
        make_planner(planner)  # an unknown name is refused as such
        raise ValueError(
            f"planner {planner!r} plans one drone; with [platform] count = {p.count} choose "
            f"from {sorted(FLEET_PLANNERS)}"
        )
    joint = FLEET_PLANNERS[planner]()
    return joint.plan(prob, fleet_starts(cfg), p.separation, progress=progress)


def fleet_readings(fleet: FleetPlan, prob: Problem) -> tuple[Array, NDArray[np.intp], Readings]:
    """Reading times (s), drone index and readings of every drone, in time order (for one
    drone exactly :meth:`Plan.readings`)."""
    if len(fleet.plans) == 1:
        times, mobile = fleet.plans[0].readings(prob.sensor, prob.rate)
        return times, np.zeros(len(times), dtype=np.intp), mobile
    return fleet.readings(prob.sensor, prob.rate)


def _decisions(cfg: Config) -> int:
    """Decisions of the greedy planners over the budget, every drone's counted (the grid
    planner makes none)."""
    p = cfg.platform
    return p.count * math.ceil(p.budget_s / p.decision_period_s - 1e-9)
