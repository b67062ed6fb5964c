"""Subcommands that live in their own modules.

Each module defines ``add_parser(subparsers) -> None`` (argparse; it must set
``func=run`` with ``set_defaults``) and ``run(args) -> int``. Modules import nothing heavy
at import time: the parser is built on every call of the command line.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from collections.abc import Iterator

    from fieldsense._typing import Progress
    from fieldsense.config import Config
    from fieldsense.geometry.geodesy import GeodeticOrigin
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
    "fieldsense.cli.testbed",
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
    parser.add_argument(
        "--max-memory",
        metavar="SIZE",
        help="refuse, before any work, a configuration whose estimated memory exceeds SIZE "
        "(e.g. 8G, 512M; default: the machine's physical memory)",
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
    """The configuration the CONFIG argument names (defaults when absent), checked against
    the memory and step budgets of ``args.command`` (``fieldsense.budgets``) before any work."""
    from fieldsense import budgets, config

    cfg = config.load(args.config)
    budgets.check(cfg, args.command, max_memory(args))
    note = noise_note(cfg)
    if note is not None and args.command != "estimate":  # estimate states the exact floor
        print(f"fieldsense {args.command}: {note}", file=sys.stderr)
    return cfg


def noise_note(cfg: Config) -> str | None:
    """The line stating the noise floor readings of ``cfg`` are fused with, if it applies:
    the dense floor, or the spectral solver's (at most its tolerance times the sill)."""
    from fieldsense.gp.numerics import JITTER, SPECTRAL_FLOOR, dense_reason, floor_note

    s, f = cfg.sensor, cfg.field
    if cfg.solver.method == "dense":
        return floor_note(s.noise_std, f.nugget, JITTER * f.sill, dense_reason())
    return floor_note(
        s.noise_std,
        f.nugget,
        max(SPECTRAL_FLOOR * cfg.solver.tolerance, JITTER) * f.sill,
        f"up to this with the spectral solver, whose kernel error, at most [solver] tolerance "
        f"x [field] sill, bounds the noise it resolves to {SPECTRAL_FLOOR:g} of it; "
        f"[solver] method = 'dense' fuses at {JITTER:g} x sill",
    )


def max_memory(args: argparse.Namespace) -> int | None:
    """Bytes of the ``--max-memory`` option (``None``: the machine's physical memory)."""
    from fieldsense.budgets import parse_size

    text = getattr(args, "max_memory", None)
    return None if text is None else parse_size(text)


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
    g.add_argument(
        "--strict-log",
        action="store_true",
        default=None,
        help="refuse a log with a cut-off tail or a damaged stretch (default: read its whole "
        "records and report what was left out)",
    )
    g.add_argument(
        "--pose-frame",
        metavar="PARENT:CHILD",
        help="ROS: the pose of frame CHILD in frame PARENT, chained through /tf and /tf_static",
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
        "strict": args.strict_log,
        "pose_frame": _frame_pair(args.pose_frame) if args.pose_frame else None,
    }
    if args.valid_range:
        given |= {"min_c": args.valid_range[0], "max_c": args.valid_range[1]}
    return LogOptions(**{k: v for k, v in given.items() if v is not None})


def _frame_pair(text: str) -> tuple[str, str]:
    """``PARENT:CHILD`` as a pair of frame ids."""
    from fieldsense.errors import InputError

    parent, sep, child = text.partition(":")
    if not sep or not parent or not child or ":" in child:
        raise InputError(f"--pose-frame {text}: expected PARENT:CHILD, say map:ir_sensor")
    return parent, child


def add_origin_option(c: argparse.ArgumentParser) -> None:
    """``--origin LAT,LON,ALT``: the geodetic position of the area's corner, for GIS outputs."""
    c.add_argument(
        "--origin",
        metavar="LAT,LON,ALT",
        help="WGS 84 latitude, longitude (deg) and altitude (m) of the area's corner (0, 0): "
        "the outputs then carry its CRS (a local transverse Mercator, x east, y north)",
    )


def origin_of(args: argparse.Namespace) -> GeodeticOrigin | None:
    """The ``--origin`` the command line gave, or None."""
    if getattr(args, "origin", None) is None:
        return None
    from fieldsense.io.missions import parse_origin

    return parse_origin(args.origin)


def add_quiet_option(c: argparse.ArgumentParser) -> None:
    """``--quiet``: no progress bar."""
    c.add_argument("--quiet", action="store_true", help="no progress bar on standard error")


@contextlib.contextmanager
def progress_bar(args: argparse.Namespace, what: str) -> Iterator[Progress | None]:
    """A ``progress(done, total)`` callback drawing a tqdm bar on standard error, or None
    (no bar) with ``--quiet``, when standard error is not a terminal, or without tqdm."""
    import sys

    if getattr(args, "quiet", False) or not sys.stderr.isatty():
        yield None
        return
    try:
        from tqdm import tqdm
    except ImportError:
        yield None
        return
    bar = tqdm(desc=what, total=0, file=sys.stderr, leave=False, dynamic_ncols=True)

    def update(done: int, total: int) -> None:
        if bar.total != total:
            bar.reset(total=total)
        bar.n = done
        bar.refresh()

    try:
        yield update
    finally:
        bar.close()
