"""The ``fieldsense`` command line (DESIGN section 10): a thin layer over the library.

Exit status: 0 on success, 2 on bad input (one line on standard error naming what and
where), 1 on any other failure, 130 when interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from fieldsense._version import __version__
from fieldsense.cli.common import EPILOG, MODULES
from fieldsense.errors import InputError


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

    for name in MODULES:
        importlib.import_module(name).add_parser(sub)

    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``fieldsense`` command."""
    args = _parser().parse_args(argv)
    try:
        run = args.func
        return int(run(args) or 0)
    except InputError as exc:
        print(f"fieldsense {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"fieldsense {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
