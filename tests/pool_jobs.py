"""Jobs for a study's worker processes in tests (tests/test_study_pool.py): a spawned worker
finds them by name, since the test modules themselves are not importable there."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from fieldsense.io.tables import atomic_path


def write_slowly(path: Path, started: Path) -> None:
    """Begin writing ``path`` atomically, say so by creating ``started``, then take a
    minute to finish (the test stops the worker before)."""
    with atomic_path(path) as tmp:
        tmp.write_text("partial")
        started.touch()
        time.sleep(60.0)
        tmp.write_text("complete")


def square(x: int) -> int:
    """A job that ends at once."""
    return x * x


def big_result(started: Path, size: int) -> bytes:
    """Return ``size`` bytes, creating ``started`` just before: the worker then pickles and
    sends them through the result pipe (the test stops it meanwhile)."""
    out = bytes(size)
    started.touch()
    return out


class _GiveUpError(Exception):
    """What makes a caller leave the pool as a failure (or Ctrl-C) would."""


def stop_while_sending(started: Path, delay: float, size: int) -> list[int | None]:
    """Leave a one-worker pool on an exception ``delay`` s after its job began returning
    ``size`` bytes (so the stop may find the worker sending them); the workers' exit codes.
    Run in a process of its own: where the stop cuts a result in half, leaving the pool
    would wait for ever."""
    from fieldsense.study.pool import local_pool

    procs: list[Any] = []
    try:
        with local_pool(1, ("pool_jobs",)) as pool:
            pool.submit(big_result, started, size)
            while not started.exists():
                time.sleep(0.0005)
            time.sleep(delay)
            procs.extend(pool._pool._processes.values())
            raise _GiveUpError
    except _GiveUpError:
        pass
    return [p.exitcode for p in procs]
