"""Subcommands that live in their own modules.

Each module defines ``add_parser(subparsers) -> None`` (argparse; it must set
``func=run`` with ``set_defaults``) and ``run(args) -> int``. Modules import nothing heavy
at import time: the parser is built on every call of the command line.
"""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from fieldsense.config import Config
    from fieldsense.io.logs import LogOptions

EPILOG = "Units: metres, seconds, degC. `fieldsense config` prints every key with its unit."

MODULES = (
    "fieldsense.cli.config",
    "fieldsense.cli.place",
    "fieldsense.cli.plan",
    "fieldsense.cli.estimate",
    "fieldsense.cli.simulate",
    "fieldsense.cli.groundtruth",
    "fieldsense.cli.variogram",
    "fieldsense.cli.fit",
    "fieldsense.cli.psf",
)


def add_config_argument(parser: argparse.ArgumentParser) -> None:
    """The optional positional CONFIG every configured command takes."""
    parser.add_argument(
        "config",
        nargs="?",
        type=Path,
        default=None,
        help="TOML configuration (default: the built-in defaults)",
    )


def write_with_plot(out: Path, text: str, plot: Path | None, draw: Callable[[Path], None]) -> None:
    """Write ``text`` to ``out`` and, with ``plot``, a figure drawn by ``draw(temporary
    path)``; both appear together or, on any failure, neither is touched."""
    from fieldsense.errors import InputError
    from fieldsense.io.tables import atomic_path

    if plot is not None and plot.resolve() == out.resolve():
        raise InputError(f"--plot {plot}: must differ from --out")
    with contextlib.ExitStack() as stack:
        tmp = stack.enter_context(atomic_path(out))
        if plot is not None:
            draw(stack.enter_context(atomic_path(plot)))
        tmp.write_text(text, encoding="utf-8")


def command(sub: Any, name: str, help: str, *, config: bool = True) -> argparse.ArgumentParser:
    """A subcommand's parser, with the shared epilog and (unless ``config=False``) CONFIG."""
    c: argparse.ArgumentParser = sub.add_parser(name, help=help, description=help, epilog=EPILOG)
    if config:
        add_config_argument(c)
    return c


def load_config(args: argparse.Namespace) -> Config:
    """The configuration the CONFIG argument names (defaults when absent)."""
    from fieldsense import config

    return config.load(args.config)


def add_log_options(c: argparse.ArgumentParser) -> None:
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
