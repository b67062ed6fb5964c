"""``fieldsense plan``: the mobile nodes' paths as waypoints or mission files.

With ``[platform] count = k > 1`` one file per drone is written, ``NAME.drone1.EXT`` to
``NAME.dronek.EXT`` (:func:`fieldsense.io.missions.drone_path`). ``--from-log FLIGHT``
plans the rest of the budget from a flight log (docs/fleet.md, "Replanning from a log"):
the log's mobile readings are conditioned on, the start is the last logged position
(moved onto the flight region if it lies outside it, the transit deducted from the
budget), and the budget left is ``budget_s`` minus the logged time (the last mobile
reading's ``t``, the logs' clocks starting at the first position sample). With
``[planner] learn = true`` the statistics are refitted from the logged readings first
(:func:`fieldsense.calibration.online.fit_once`), so the plan depends on their values.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fieldsense.cli.common import (
    add_log_options,
    add_quiet_option,
    command,
    load_config,
    log_options,
    progress_bar,
)
from fieldsense.config import Config
from fieldsense.errors import InputError

if TYPE_CHECKING:
    from fieldsense.gp.posterior import Posterior
    from fieldsense.sensing.readings import Readings

HELP = "plan the mobile nodes' paths and write their waypoints"


def add_parser(sub: Any) -> None:
    """Register the subcommand."""
    c = command(sub, "plan", HELP)
    _options(c)
    c.set_defaults(func=run)


def _options(c: argparse.ArgumentParser) -> None:
    c.add_argument(
        "--planner",
        choices=["grid", "entropy", "mi", "horizon"],
        default="mi",
        help="fixed grid, greedy maximum entropy, greedy mutual information or the "
        "whole-flight hedge of them, horizon (default: mi)",
    )
    c.add_argument(
        "--nodes",
        type=Path,
        help="static nodes CSV (default: place [static].count nodes by greedy MI)",
    )
    c.add_argument(
        "--out",
        type=Path,
        required=True,
        help="waypoints: .csv (t (s), x, y, z (m)), .plan (QGroundControl), "
        ".waypoints or .txt (QGC WPL 110), .geojson",
    )
    c.add_argument(
        "--format",
        choices=["csv", "plan", "waypoints", "geojson"],
        help="file format (default: from the --out extension)",
    )
    c.add_argument(
        "--origin",
        metavar="LAT,LON,ALT",
        help="WGS 84 latitude, longitude (deg) and altitude (m) of the local origin "
        "(0, 0, 0), the area's corner on the ground; needed for .plan, "
        ".waypoints, .txt and .geojson",
    )
    c.add_argument(
        "--acceptance-radius",
        type=float,
        default=0.1,
        metavar="M",
        help="waypoint acceptance radius (m, default 0.1)",
    )
    c.add_argument(
        "--finish",
        choices=["land", "hover"],
        default="land",
        help="land at the last waypoint, or hold there (default: land)",
    )
    c.add_argument(
        "--firmware",
        choices=["px4", "ardupilot", "generic"],
        default="px4",
        help=".plan firmwareType (default: px4)",
    )
    c.add_argument(
        "--no-takeoff",
        action="store_true",
        help="no NAV_TAKEOFF item (the vehicle is already airborne)",
    )
    c.add_argument(
        "--from-log",
        type=Path,
        metavar="FLIGHT",
        help="plan the rest of the budget from the pose and readings of this flight log "
        "(readings CSV, ROS bag, ULog, DataFlash; one mobile node)",
    )
    add_quiet_option(c)
    add_log_options(c)


def run(args: argparse.Namespace) -> int:
    """Plan the path and write the mission."""
    import numpy as np

    from fieldsense.gp.prior import area_from_config, sensor_from_config
    from fieldsense.io.missions import MissionOptions, check_target, parse_origin, write_fleet
    from fieldsense.io.tables import read_nodes
    from fieldsense.planning.mission import plan_mission

    cfg = load_config(args)
    origin = parse_origin(args.origin) if args.origin else None
    fmt = check_target(args.out, args.format, origin)  # before planning: fail fast
    if args.acceptance_radius <= 0:
        raise InputError(f"--acceptance-radius: must be > 0 (m), got {args.acceptance_radius}")
    options = MissionOptions(
        speed_m_s=cfg.platform.speed,
        acceptance_radius_m=args.acceptance_radius,
        takeoff=not args.no_takeoff,
        finish=args.finish,
        firmware=args.firmware,
    )
    nodes = read_nodes(args.nodes, area_from_config(cfg))[1] if args.nodes else None
    if nodes is not None:
        try:  # the configured sensor must see the ground from every node
            sensor_from_config(cfg).footprint(nodes)
        except ValueError as exc:
            raise InputError(f"--nodes {args.nodes}: {exc}") from None
    if args.from_log is None:
        from fieldsense.io.logs import LogOptions

        if log_options(args) != LogOptions():
            raise InputError("flight-log options (--pose-topic, ...) need --from-log FLIGHT")
    resume = _resume(cfg, args) if args.from_log is not None else None
    plan_cfg = resume.config if resume is not None else cfg
    with progress_bar(args, f"plan ({args.planner}): steps") as progress:
        try:
            mission = plan_mission(
                plan_cfg,
                args.planner,
                nodes,
                progress=progress,
                prior=resume.prior if resume else None,
                flown=resume.readings if resume else None,
            )
        except ValueError as exc:  # a planner that cannot plan this fleet
            if isinstance(exc, InputError):
                raise
            raise InputError(f"--planner {args.planner}: {exc}") from None
    paths = write_fleet(args.out, mission.plans, origin, fmt, options=options)
    for k, (plan, path) in enumerate(zip(mission.plans, paths, strict=True)):
        length = float(np.sum(np.linalg.norm(np.diff(plan.path, axis=0), axis=1)))
        who = f" drone {k + 1}" if len(paths) > 1 else ""
        readings = int(np.sum(mission.drone == k)) if mission.drone is not None else 0
        print(
            f"{args.planner}{who}: {len(plan.t)} waypoints, {length:.2f} m in "
            f"{plan.t[-1]:.1f} s, {readings} readings at {cfg.sensor.rate_hz:g} Hz, "
            f"{len(mission.static)} static nodes; wrote {path}"
        )
    if len(mission.plans) == 1 and mission.plans[0].note:
        print(f"{args.planner}: {mission.plans[0].note}")
    if mission.holds:
        print(f"{args.planner}: {mission.holds} decisions held still to keep the separation")
    return 0


@dataclass(frozen=True)
class Resume:
    """Where a logged flight stands: the configuration of the rest (start, budget), the
    prior to plan with (``None``: the configuration's) and the readings flown."""

    config: Config
    prior: Posterior | None
    readings: Readings


def _resume(cfg: Config, args: argparse.Namespace) -> Resume:
    """Read ``--from-log`` and state where the flight stands (see the module docstring)."""
    import math

    import numpy as np

    from fieldsense.gp.fusion import observations
    from fieldsense.gp.prior import area_from_config, planning_extent
    from fieldsense.io.logs import read_log

    log = args.from_log
    p = cfg.platform
    if p.count != 1:
        raise InputError(
            f"--from-log {log}: replans one mobile node; [platform] count is {p.count}"
        )
    table, report = read_log(log, log_options(args))
    mobile = table.mobile()
    if len(mobile) == 0:
        raise InputError(f"--from-log {log}: no mobile readings ({'; '.join(report.lines())})")
    from fieldsense.cli.estimate import refuse_below_ground

    refuse_below_ground(mobile, log, report.format)
    area = area_from_config(cfg)
    last = mobile.position[-1, :2]
    if not area.contains(last[None, :], tol=1e-9)[0]:
        raise InputError(
            f"--from-log {log}: the last logged position ({last[0]:.3f}, {last[1]:.3f}) m "
            f"lies outside the area [0, {cfg.area.size[0]}] x [0, {cfg.area.size[1]}] m"
        )
    lo, hi = area.bounds(region=True)
    start = np.clip(last, lo, hi)
    transit = math.dist(last, start) / p.speed
    flown = float(mobile.t[-1] - min(float(mobile.t[0]), 0.0))
    left = p.budget_s - flown - transit
    if left <= 1e-9:
        raise InputError(
            f"--from-log {log}: {flown:.2f} s flown (and {transit:.2f} s to re-enter the flight "
            f"region) leave nothing of [platform].budget_s = {p.budget_s} s"
        )
    if transit > 0:
        print(
            f"plan: the last logged position ({last[0]:.3f}, {last[1]:.3f}) m is outside "
            f"[area].flight_region; the plan starts at ({start[0]:.3f}, {start[1]:.3f}) m "
            f"and its {transit:.2f} s transit is deducted from the budget",
            file=sys.stderr,
        )
    obs = observations(mobile.poses(), mobile.value, cfg, f"--from-log {log}")
    lower, upper = planning_extent(cfg)
    fp = obs.footprint
    seen = np.where(fp.weights[..., None] > 0, fp.points, 0.5 * (lower + upper))
    inside = np.all((seen >= lower) & (seen <= upper), axis=(1, 2))
    obs = obs[np.flatnonzero(inside)]
    print(
        f"plan: from {log}: {len(mobile)} mobile readings over {flown:.2f} s, {len(obs)} "
        f"seeing the area conditioned on; {left:.2f} s of {p.budget_s} s left from "
        f"({start[0]:.3f}, {start[1]:.3f}) m",
        file=sys.stderr,
    )
    rest = cfg.with_values(platform={"start": [float(v) for v in start], "budget_s": left})
    prior = _learned_prior(cfg, obs) if cfg.planner.learn else None
    return Resume(rest, prior, obs)


def _learned_prior(cfg: Config, obs: Readings) -> Posterior:
    """The prior of the statistics refitted from the logged readings (``learn = true``)."""
    from fieldsense.calibration import online
    from fieldsense.gp.prior import make_prior, model_from_config, planning_extent

    lower, upper = planning_extent(cfg)
    noise_var = cfg.sensor.noise_std**2
    print(
        f"plan: refitting [field] from {len(obs)} logged readings ([planner] learn = true)",
        file=sys.stderr,
    )
    try:
        state = online.fit_once(
            model_from_config(cfg),
            noise_var,
            cfg.field.mean,
            lower,
            upper,
            float(max(cfg.area.size)),
            obs,
            not cfg.field.estimate_mean,
        )
    except ValueError as exc:
        raise InputError(f"--from-log: the statistics cannot be refitted ({exc})") from None
    f = state.fit
    print(
        f"plan: learned {f.model} sill {f.sill:.4g} degC^2, range {f.range:.4g} m, "
        f"white {f.white:.4g} degC^2, mean {f.mean:.4g} degC",
        file=sys.stderr,
    )
    s = cfg.solver
    return make_prior(
        online.fitted_model(state, noise_var),
        lower,
        upper,
        mean=f.mean,
        mean_std=cfg.field.mean_std,
        method=s.method,
        tolerance=s.tolerance,
        max_modes=s.max_modes,
    )
