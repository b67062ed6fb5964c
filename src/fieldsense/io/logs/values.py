"""A thermometer's readings logged apart from the poses: a ``t,value`` CSV file.

A payload thermometer often has its own logger (a serial logger, a single-board computer).
Its file is joined to a flight log by time: poses come from the log, readings from the file,
and :mod:`fieldsense.io.logs.align` puts them together under the same rules as a log's own
readings (interpolated poses, drops counted, ``clock_offset_s`` added to the file's times).

- Columns ``t`` (s) and ``value`` (degC); other columns are ignored. ``t`` is on the flight
  log's clock, in seconds: Unix time for ROS bags, time since boot for PX4 and ArduPilot;
  a logger with another clock is put on it with ``clock_offset_s`` (seconds added to ``t``).
- A row with an empty ``t`` is dropped and counted (``dropped_missing``); an empty or NaN
  ``value`` is dropped and counted with the values outside the valid range.
- Times become the log's integer ticks rounded to the nearest tick (1 ns for bags: a Unix
  time in float64 is itself resolved to about 0.2 us; 1 us for ULog and DataFlash).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fieldsense.errors import InputError
from fieldsense.io.logs.align import Stream
from fieldsense.io.tables import read_csv


def read_values(path: Path, ticks_per_s: int) -> tuple[Stream, int]:
    """The readings stream of a ``t,value`` file on a clock of ``ticks_per_s``, and the
    number of rows dropped for an empty time.

    Raises
    ------
    InputError
        A missing or malformed file, a missing column, a cell that is not a number.
    """
    table = read_csv(path)
    table.require("t", "value")
    t = table.numbers("t", allow_missing=True)
    value = table.numbers("value", allow_missing=True)
    timed = np.isfinite(t)
    if not timed.any():
        raise InputError(f"{path}: no row has a time in column 't'")
    ticks = np.rint(t[timed] * ticks_per_s)
    if np.any(np.abs(ticks) >= 2.0**63):
        raise InputError(f"{path}: times in column 't' are too large for the log's clock")
    stream = Stream(ticks.astype(np.int64), value[timed], f"{path} (values CSV), column 'value'")
    return stream, int((~timed).sum())
