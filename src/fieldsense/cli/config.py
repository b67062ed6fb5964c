"""``fieldsense config``: print the full default configuration as TOML, with units."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from fieldsense.cli.common import command
from fieldsense.errors import InputError

HELP = "print the full default configuration as TOML, with units"


def add_parser(sub: Any) -> None:
    """Register the subcommand."""
    c = command(sub, "config", HELP, config=False)
    c.add_argument("--out", type=Path, help="write it to this file instead of standard output")
    c.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Print or write the default configuration."""
    from fieldsense.config import render

    text = render()
    if args.out is not None and str(args.out) in ("", "."):
        raise InputError(f"--out: must name a file, got {str(args.out)!r}")
    if args.out:
        from fieldsense.io.tables import atomic_write_text

        atomic_write_text(args.out, text)
    else:
        sys.stdout.write(text)
    return 0
