"""The ``fieldsense`` command line (DESIGN section 10): a thin layer over the library.

Exit status: 0 on success, 2 on bad input (one line on standard error naming what and
where), 1 on any other failure, 130 when interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from fieldsense._version import __version__
from fieldsense.cli.common import MODULES, add_config_argument
from fieldsense.errors import InputError

if TYPE_CHECKING:
    from fieldsense.io.logs import LogOptions

EPILOG = "Units: metres, seconds, degC. `fieldsense config` prints every key with its unit."


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="fieldsense",
        description=(
            "Estimate environmental fields with a drone-borne infrared thermometer and static "
            "sensor nodes: plan where to measure, fuse readings by Gaussian-process regression."
        ),
        epilog=EPILOG,
    )
    p.add_argument("--version", action="version", version=f"fieldsense {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name: str, help: str) -> argparse.ArgumentParser:
        c = sub.add_parser(name, help=help, description=help, epilog=EPILOG)
        if name != "config":
            add_config_argument(c)
        return c

    c = command("config", "print the full default configuration as TOML, with units")
    c.add_argument("--out", type=Path, help="write it to this file instead of standard output")

    c = command("place", "place static nodes by lazy greedy mutual information")
    c.add_argument("--count", type=int, help="number of nodes (default: [static].count)")
    c.add_argument("--out", type=Path, required=True, help="nodes CSV: node,x,y,z,mi_gain")

    _plan_options(command("plan", "plan the mobile node's path and write its waypoints"))
    _estimate_options(command("estimate", "fuse readings into mean and std maps (NetCDF)"))

    for name in MODULES:
        importlib.import_module(name).add_parser(sub)

    return p


def _plan_options(c: argparse.ArgumentParser) -> None:
    c.add_argument(
        "--planner",
        choices=["grid", "entropy", "mi"],
        default="mi",
        help="fixed grid, greedy maximum entropy or greedy mutual information (default: mi)",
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


def _estimate_options(c: argparse.ArgumentParser) -> None:
    c.add_argument(
        "--readings",
        type=Path,
        required=True,
        help="readings CSV: t (s), x, y, z (m), value (degC), optional attitude, node; or a "
        "flight log: ROS 1/2 bag, PX4 ULog (.ulg), ArduPilot DataFlash (.bin)",
    )
    c.add_argument(
        "--nodes", type=Path, help="static nodes CSV: poses for readings whose `node` is set"
    )
    c.add_argument("--truth", type=Path, help="truth field (NetCDF) to score against (RMSE)")
    c.add_argument(
        "--out",
        required=True,
        help="output NetCDF with mean and std; or a folder (ending in / or "
        "existing) to score the flight over time against --truth: "
        "estimate.nc, rmse.csv and figures",
    )
    c.add_argument(
        "--start",
        type=float,
        metavar="S",
        help="scoring: time (s) of the first evaluation (default: the first mobile reading)",
    )
    _log_options(c)


def _log_options(c: argparse.ArgumentParser) -> None:
    """Options of the flight-log readers (``fieldsense.io.logs.LogOptions``)."""
    g = c.add_argument_group("flight logs (defaults suit each format; see docs/data.md)")
    g.add_argument("--pose-topic", help="ROS topic / ULog topic / DataFlash message of positions")
    g.add_argument("--attitude-topic", help="ULog topic / DataFlash message of attitudes")
    g.add_argument("--temperature-topic", help="topic or message of the readings")
    g.add_argument("--temperature-field", help="field of the readings (degC)")
    g.add_argument("--temperature-instance", type=int, help="instance of the temperature stream")
    g.add_argument(
        "--clock-offset",
        type=float,
        metavar="S",
        help="seconds added to the readings' times (default 0)",
    )
    g.add_argument(
        "--valid-range",
        type=float,
        nargs=2,
        metavar=("MIN", "MAX"),
        help="valid readings in degC (default -70 380, the Phidgets 1045's range)",
    )
    g.add_argument(
        "--max-pose-gap",
        type=float,
        metavar="S",
        help="largest gap between pose samples a reading may fall in (default 0.5 s)",
    )
    g.add_argument("--time-source", choices=["header", "receive"], help="ROS stamps to use")
    g.add_argument(
        "--geodetic-origin",
        type=float,
        nargs=3,
        metavar=("LAT", "LON", "ALT"),
        help="origin of the local frame for GPS positions (deg, deg, m)",
    )
    g.add_argument(
        "--local-origin",
        type=float,
        nargs=3,
        metavar=("X", "Y", "Z"),
        help="subtracted from logged positions (m)",
    )


def log_options(args: argparse.Namespace) -> LogOptions:
    """The flight-log options the command line asked for."""
    from fieldsense.io.logs import LogOptions

    given = {
        "pose_topic": args.pose_topic,
        "attitude_topic": args.attitude_topic,
        "temperature_topic": args.temperature_topic,
        "temperature_field": args.temperature_field,
        "temperature_instance": args.temperature_instance,
        "clock_offset_s": args.clock_offset,
        "max_pose_gap_s": args.max_pose_gap,
        "time_source": args.time_source,
        "geodetic_origin": tuple(args.geodetic_origin) if args.geodetic_origin else None,
        "local_origin": tuple(args.local_origin) if args.local_origin else None,
    }
    if args.valid_range:
        given |= {"min_c": args.valid_range[0], "max_c": args.valid_range[1]}
    return LogOptions(**{k: v for k, v in given.items() if v is not None})


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``fieldsense`` command."""
    args = _parser().parse_args(argv)
    try:
        run = getattr(args, "func", None) or _COMMANDS[args.command]
        return int(run(args) or 0)
    except InputError as exc:
        print(f"fieldsense {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"fieldsense {args.command}: interrupted", file=sys.stderr)
        return 130


def _config(args: argparse.Namespace) -> int:
    from fieldsense.config import render

    text = render()
    if args.out:
        from fieldsense.io.tables import atomic_write_text

        atomic_write_text(args.out, text)
    else:
        sys.stdout.write(text)
    return 0


def _load(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    from fieldsense import config

    return config.load(args.config)


def _place(args: argparse.Namespace) -> int:
    from fieldsense.io.tables import write_nodes
    from fieldsense.planning.mission import place_static, static_candidates

    cfg = _load(args)
    count = cfg.static.count if args.count is None else args.count
    n = len(static_candidates(cfg))
    if not 0 <= count <= n:
        raise InputError(f"--count: must be between 0 and the {n} candidate poses, got {count}")
    placement = place_static(cfg, count)
    ids = [f"s{i + 1}" for i in range(count)]
    write_nodes(args.out, ids, placement.poses, placement.gains)
    print(
        f"placed {count} static nodes among {n} candidates; mutual information reached "
        f"I(A; V\\A) = {placement.mutual_information:.3f} nats; wrote {args.out}"
    )
    return 0


def _plan(args: argparse.Namespace) -> int:
    import numpy as np

    from fieldsense.gp.prior import area_from_config
    from fieldsense.io.missions import MissionOptions, check_target, parse_origin, write_mission
    from fieldsense.io.tables import read_nodes
    from fieldsense.planning.mission import plan_mission

    cfg = _load(args)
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
    mission = plan_mission(cfg, args.planner, nodes)
    plan = mission.plan
    write_mission(args.out, plan.t, plan.path, origin, fmt, options=options)
    length = float(np.sum(np.linalg.norm(np.diff(plan.path, axis=0), axis=1)))
    print(
        f"{args.planner}: {len(plan.t)} waypoints, {length:.2f} m in {plan.t[-1]:.1f} s, "
        f"{len(mission.mobile)} readings at {cfg.sensor.rate_hz:g} Hz, "
        f"{len(mission.static)} static nodes; wrote {args.out}"
    )
    return 0


def _estimate(args: argparse.Namespace) -> int:
    import os

    from fieldsense.cli.estimate import estimate_from_files, score_from_files

    cfg = _load(args)
    out = Path(args.out)
    if args.out.endswith(("/", os.sep)) or out.is_dir():
        if args.truth is None:
            raise InputError(f"--truth: scoring into the folder {out} needs the truth field")
        lines = score_from_files(
            cfg,
            args.readings,
            out,
            truth=args.truth,
            nodes=args.nodes,
            log=log_options(args),
            start=args.start,
        )
    else:
        if args.start is not None:
            raise InputError("--start: only for scoring into a folder (--out DIR/)")
        lines = estimate_from_files(
            cfg, args.readings, out, nodes=args.nodes, truth=args.truth, log=log_options(args)
        ).lines()
    for line in lines:
        print(line)
    return 0


_COMMANDS = {
    "config": _config,
    "place": _place,
    "plan": _plan,
    "estimate": _estimate,
}


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
