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

MODULES = (
    "fieldsense.cli.simulate",
    "fieldsense.cli.groundtruth",
    "fieldsense.cli.variogram",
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
