"""Jobs for a study's worker processes in tests (tests/test_study_pool.py): a spawned worker
finds them by name, since the test modules themselves are not importable there."""

from __future__ import annotations

import time
from pathlib import Path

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
