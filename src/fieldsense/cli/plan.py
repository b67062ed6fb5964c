"""``fieldsense plan``: the mobile node's path as waypoints or a mission file."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from fieldsense.cli.common import add_quiet_option, command, load_config, progress_bar
from fieldsense.errors import InputError

HELP = "plan the mobile node's path and write its waypoints"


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
        help="fixed grid, greedy maximum entropy, greedy mutual information or receding-horizon "
        "MI ([planner] horizon decisions ahead) (default: mi)",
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
    add_quiet_option(c)


def run(args: argparse.Namespace) -> int:
    """Plan the path and write the mission."""
    import numpy as np

    from fieldsense.gp.prior import area_from_config, sensor_from_config
    from fieldsense.io.missions import MissionOptions, check_target, parse_origin, write_mission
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
    with progress_bar(args, f"plan ({args.planner}): steps") as progress:
        mission = plan_mission(cfg, args.planner, nodes, progress=progress)
    plan = mission.plan
    write_mission(args.out, plan.t, plan.path, origin, fmt, options=options)
    length = float(np.sum(np.linalg.norm(np.diff(plan.path, axis=0), axis=1)))
    print(
        f"{args.planner}: {len(plan.t)} waypoints, {length:.2f} m in {plan.t[-1]:.1f} s, "
        f"{len(mission.mobile)} readings at {cfg.sensor.rate_hz:g} Hz, "
        f"{len(mission.static)} static nodes; wrote {args.out}"
    )
    return 0
