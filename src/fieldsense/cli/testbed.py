"""``fieldsense testbed``: heater floors as NetCDF fields, and optionally a realistic flight
over each (docs/testbed.md)."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fieldsense.cli.common import EPILOG, add_config_argument
from fieldsense.errors import InputError

if TYPE_CHECKING:
    from fieldsense._typing import Array
    from fieldsense.config import Config

HELP = "draw heater floors ([testbed] table) as NetCDF fields, and fly a plan over each"


def add_parser(sub: Any) -> None:
    """Register the subcommand."""
    c = sub.add_parser(
        "testbed",
        help=HELP,
        description=HELP + ". Floor k is DIR/field_00k.nc (variable truth, degC, on the area's "
        "grid) with its heaters in DIR/heaters.csv; it is the floor of run k of "
        "`fieldsense simulate --world testbed` with the same seed. With --fly, the mobile "
        "node flies the planner's path (static nodes first, [static].count) over each floor "
        "with the non-idealities of [testbed], and DIR/flight_00k.csv is its log in the "
        "readings format, which `fieldsense estimate --readings` reads.",
        epilog=EPILOG,
    )
    add_config_argument(c)
    c.add_argument("--fields", type=int, required=True, metavar="N", help="floors to draw")
    c.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    c.add_argument(
        "--fly",
        choices=["grid", "entropy", "mi", "horizon"],
        help="also fly this planner's path over each floor (planned on [field])",
    )
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    c.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Draw the floors (and fly them) and write the files."""
    import numpy as np

    from fieldsense import config
    from fieldsense.gp.prior import area_from_config
    from fieldsense.io.rasters import write_fields
    from fieldsense.io.tables import write_csv
    from fieldsense.study.runner import print_progress
    from fieldsense.study.testbed import FIELD_STREAM
    from fieldsense.testbed import draw_fields

    cfg = config.load(args.config)
    if args.fields < 1:
        raise InputError(f"--fields: must be an integer >= 1, got {args.fields}")
    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    area = area_from_config(cfg)
    fly = _flyer(cfg, args.fly) if args.fly else None
    progress = None if args.quiet else print_progress()
    rows: list[list[str]] = []
    lo, hi = math.inf, -math.inf
    width = max(3, len(str(args.fields - 1)))
    for k in range(args.fields):
        floors, drawn = draw_fields(cfg, np.array([k]), FIELD_STREAM)
        floor, heaters = floors[0], drawn[0]
        lo, hi = min(lo, float(floor.min())), max(hi, float(floor.max()))
        attrs = {
            "heaters": "; ".join(
                f"({h.x:.4f} m, {h.y:.4f} m, {math.degrees(h.heading):.2f} deg)" for h in heaters
            ),
            "config": config.render(cfg),
        }
        write_fields(out / f"field_{k:0{width}d}.nc", area, {"truth": floor}, attrs=attrs)
        rows += [
            [str(k), str(i), repr(h.x), repr(h.y), repr(math.degrees(h.heading))]
            for i, h in enumerate(heaters)
        ]
        if fly is not None:
            fly(floor, k, out / f"flight_{k:0{width}d}.csv")
        if progress:
            progress(k + 1, args.fields)
    write_csv(
        out / "heaters.csv",
        ["field", "heater", "x", "y", "heading_deg"],
        [list(col) for col in zip(*rows, strict=True)] if rows else [[]] * 5,
    )
    print(
        f"wrote {args.fields} floors ({cfg.testbed.heaters} heaters each; {lo:.4g} to "
        f"{hi:.4g} degC) to {out}" + (f", with flights of {args.fly}" if fly else "")
    )
    return 0


def _flyer(cfg: Config, planner: str) -> Callable[[Array, int, Path], None]:
    """``fly(floor, k, path)``: fly ``planner``'s plan over floor ``k`` and write the log."""
    import numpy as np

    from fieldsense.geometry.poses import Poses
    from fieldsense.gp.prior import area_from_config, sensor_from_config
    from fieldsense.io.readings import write_readings
    from fieldsense.planning.mission import plan_mission
    from fieldsense.sensing.readings import field_values
    from fieldsense.study.cells import PLANNER_INDEX
    from fieldsense.study.testbed import FLIGHT_STREAM, STATIC_STREAM
    from fieldsense.study.testbed_report import log_table
    from fieldsense.testbed import Nonidealities, Vehicle, fly_and_read

    if cfg.platform.count > 1:
        raise InputError(
            f"--fly: the software testbed flies one drone; [platform] count is {cfg.platform.count}"
        )
    mission = plan_mission(cfg, planner)
    nodes = mission.placement.poses if mission.placement is not None else Poses.concat([])
    area, sensor = area_from_config(cfg), sensor_from_config(cfg)
    seed, count, s = cfg.study.seed, cfg.static.count, mission.static

    def fly(floor: Array, k: int, path: Path) -> None:
        rng = np.random.default_rng([seed, FLIGHT_STREAM, count, PLANNER_INDEX[planner], k])
        log = fly_and_read(
            mission.plan,
            floor,
            area,
            sensor,
            cfg.sensor.rate_hz,
            Vehicle.from_config(cfg),
            Nonidealities.from_config(cfg),
            cfg.testbed.ambient_c,
            rng,
        )
        noise = np.random.default_rng([seed, STATIC_STREAM, count, k]).standard_normal(len(s))
        static = field_values(floor, area, s.footprint) + noise * np.sqrt(s.noise_var)
        write_readings(path, log_table(nodes, static, log))

    return fly
