"""The ``fieldsense`` command line (DESIGN section 10): a thin layer over the library.

Exit status: 0 on success, 2 on bad input (one line on standard error naming what and
where), 1 when an output cannot be written (or on another ``OSError``, or out of memory),
130 when interrupted (Ctrl-C at any moment); each with one line, without a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
import threading
from collections.abc import Sequence

from fieldsense._version import __version__
from fieldsense.cli.common import EPILOG, MODULES
from fieldsense.errors import InputError, OutputError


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
    """Entry point of the ``fieldsense`` command: the exit status of its run.

    Exit status and the one line on standard error: 2 for bad input
    (:class:`~fieldsense.errors.InputError`), 1 for an output that cannot be written
    (:class:`~fieldsense.errors.OutputError`), any other ``OSError`` or a lack of memory,
    130 for a Ctrl-C at any moment, the building of the parser included.
    """
    command = ""
    try:
        args = _parser().parse_args(argv)
        command = f" {args.command}"
        return int(args.func(args) or 0)
    except InputError as exc:
        return _fail(command, str(exc), 2)
    except OutputError as exc:
        return _fail(command, str(exc), 1)
    except OSError as exc:
        where = f"{exc.filename}: " if exc.filename else ""
        return _fail(command, f"{where}{exc.strerror or exc}", 1)
    except MemoryError:
        return _fail(command, "out of memory (a smaller configuration may fit)", 1)
    except KeyboardInterrupt:
        return _fail(command, "interrupted", 130)


def _fail(command: str, message: str, status: int) -> int:
    """Print ``fieldsense<command>: <message>`` as one line (a second Ctrl-C meanwhile is
    ignored) and return ``status``."""
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if _main_thread() else None
    try:
        print(f"fieldsense{command}: {' '.join(message.split())}", file=sys.stderr)
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    return status


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
