"""The steps the command line and the studies chain together, from a configuration.

place static nodes -> condition the prior on them -> plan the mobile path -> read a field
along it -> estimate. Only this module and the command line know planners by name.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from fieldsense._typing import Array, Progress
from fieldsense.config import Config
from fieldsense.geometry.poses import Poses
from fieldsense.gp.posterior import Posterior
from fieldsense.gp.prior import area_from_config, prior_from_config, sensor_from_config
from fieldsense.planning.lattice import lattice_points, make_lattice
from fieldsense.planning.placement import Placement, place
from fieldsense.planning.planners.base import Plan, Planner, Problem
from fieldsense.planning.planners.greedy import GreedyPlanner
from fieldsense.planning.planners.grid import GridPlanner
from fieldsense.planning.planners.horizon import HorizonPlanner
from fieldsense.sensing.readings import Readings, observe

PLANNERS: dict[str, Callable[[], Planner]] = {
    "grid": GridPlanner,
    "entropy": lambda: GreedyPlanner("entropy"),
    "mi": lambda: GreedyPlanner("mi"),
    "horizon": HorizonPlanner,
}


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


def problem(cfg: Config, prior: Posterior) -> Problem:
    """The planning problem of ``cfg`` given a prior already conditioned on static nodes."""
    area = area_from_config(cfg)
    sensor = sensor_from_config(cfg)
    lattice = make_lattice(area, sensor, cfg.platform.height, cfg.static.candidate_spacing)
    box = cfg.study.score_region
    score = ((box[0][0], box[0][1]), (box[1][0], box[1][1])) if box else None
    return Problem(
        area, cfg.platform, cfg.planner, sensor, prior, cfg.sensor.rate_hz, lattice, score
    )


@dataclass(frozen=True)
class Mission:
    """A planned mission: static nodes, the mobile plan, and the readings it will take."""

    placement: Placement | None
    static: Readings
    plan: Plan
    times: Array
    mobile: Readings


def plan_mission(
    cfg: Config, planner: str, nodes: Poses | None = None, progress: Progress | None = None
) -> Mission:
    """Place static nodes (or take ``nodes``), then plan the mobile path.

    ``progress(steps done, steps)``: the steps are the nodes to place, then the planner's
    decisions.
    """
    prior = prior_from_config(cfg)
    placement = None
    placing = 0
    if nodes is None:
        placing = cfg.static.count

        def placed(done: int, total: int) -> None:
            if progress is not None:
                progress(done, total + _decisions(cfg))

        placement = place_static(cfg, prior=prior, progress=placed)
        nodes = placement.poses
    static = static_readings(cfg, nodes)
    prob = problem(cfg, prior.condition(static))

    def decided(done: int, total: int) -> None:
        if progress is not None:
            progress(placing + done, placing + total)

    plan = make_planner(planner).plan(prob, progress=decided)
    times, mobile = plan.readings(prob.sensor, prob.rate)
    return Mission(placement, static, plan, times, mobile)


def _decisions(cfg: Config) -> int:
    """Decisions of a greedy planner over the budget (the grid planner makes none)."""
    p = cfg.platform
    return math.ceil(p.budget_s / p.decision_period_s - 1e-9)
