"""The readings table (DESIGN section 9): CSV in and out.

A readings file is CSV with a header. Required columns: ``t`` (s), ``x``, ``y``, ``z`` (m),
``value`` (degC). Optional: attitude as ``qw,qx,qy,qz`` or ``roll,pitch,yaw`` (rad; absent
means nadir, facing ``(0, 0, -1)``), and ``node``, the static node's id (empty for the mobile
node). Other columns are ignored. The general CSV and attitude rules are those of
:mod:`fieldsense.io.tables`.

Decisions
---------
Refused, with an :class:`~fieldsense.errors.InputError` naming the file and the line or the
column:

- an empty file, or a header without rows; a missing required column; a partial attitude
  set (say ``qw,qx,qy`` without ``qz``) or both sets at once;
- a cell that is not a number, or is infinite, in a column in use;
- a height ``z`` below 0 m (the sensor is above the ground);
- time decreasing for one node: the mobile node and each static id are checked separately
  over every row with a time, so interleaved nodes are fine but a log out of order is not;
- a file in which no row is left after the drops below.

Dropped and counted in the :class:`ReadingsReport`:

- a row with an empty or NaN cell in ``t``, ``x``, ``y``, ``z``, ``value`` or, when present,
  an attitude column (a reading without a value or a pose cannot be used);
- when an area is given, a row whose ``(x, y)`` lies outside ``[0, size_x] x [0, size_y]``
  (the whole area, not the flight region: static nodes and take-off or landing legs may lie
  outside the flight region and still see the field).

Attitudes are :mod:`fieldsense.geometry.poses`'s: Z-Y-X angles of the body (x forward, y left, z up)
in the world (x east, y north, z up). Angles from a north-east-down autopilot log (PX4,
ArduPilot) are not in this frame: roll is the same, pitch changes sign and yaw becomes
``pi/2 - yaw``; log readers must convert before writing this table.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fieldsense._typing import Array
from fieldsense.errors import InputError
from fieldsense.geometry.area import Area
from fieldsense.geometry.poses import NADIR, Poses
from fieldsense.io.tables import (
    CsvTable,
    PathLike,
    attitude_columns,
    attitude_facing,
    attitude_kind,
    number_text,
    read_csv,
    refuse_below_ground,
    refuse_time_decrease,
    write_csv,
)

REQUIRED = ("t", "x", "y", "z", "value")
FACING_ATOL = 1e-12
"""Tolerance on facing components in :meth:`ReadingsTable.__eq__` (a facing travels through a
quaternion in the file, exact only to rounding)."""

_ATTITUDE_TEXT = {
    "quaternion": "quaternion qw, qx, qy, qz",
    "euler": "roll, pitch, yaw (rad)",
    "none": "none (nadir)",
}


@dataclass(frozen=True, eq=False)
class ReadingsTable:
    """Readings of the mobile node and the static nodes, one row each.

    Parameters
    ----------
    t
        ``(n,)`` times in seconds.
    position
        ``(n, 3)`` sensor positions in metres.
    facing
        ``(n, 3)`` unit facing directions (normalised here); nadir is ``(0, 0, -1)``.
    value
        ``(n,)`` readings in degC.
    node
        ``(n,)`` static node ids; ``''`` marks the mobile node.

    Arrays are copied and made read-only. Two tables are equal when their times, positions,
    values and nodes are equal and their facings agree within :data:`FACING_ATOL`.
    """

    t: Array
    position: Array
    facing: Array
    value: Array
    node: NDArray[np.str_]

    def __post_init__(self) -> None:
        t = np.array(self.t, dtype=float)
        n = t.shape[0] if t.ndim == 1 else -1
        arrays = {
            "t": t,
            "position": np.array(self.position, dtype=float),
            "facing": np.array(self.facing, dtype=float),
            "value": np.array(self.value, dtype=float),
            "node": np.array(self.node, dtype=str),
        }
        shapes = {"t": (n,), "position": (n, 3), "facing": (n, 3), "value": (n,), "node": (n,)}
        if n < 0 or any(arrays[k].shape != shapes[k] for k in arrays):
            got = ", ".join(f"{k} {a.shape}" for k, a in arrays.items())
            raise ValueError(
                f"readings need t (n,), position and facing (n, 3), value and node (n,); got {got}"
            )
        norm = np.linalg.norm(arrays["facing"], axis=1, keepdims=True)
        if np.any(norm == 0):
            raise ValueError("facing directions must be non-zero")
        arrays["facing"] = arrays["facing"] / norm
        for name, array in arrays.items():
            array.setflags(write=False)
            object.__setattr__(self, name, array)

    @classmethod
    def from_arrays(
        cls,
        t: ArrayLike,
        position: ArrayLike,
        value: ArrayLike,
        facing: ArrayLike | None = None,
        node: ArrayLike | None = None,
    ) -> ReadingsTable:
        """A table with nadir facings and mobile-node rows unless ``facing``/``node`` given."""
        n = np.size(t)
        return cls(
            np.asarray(t, dtype=float),
            np.asarray(position, dtype=float),
            np.tile(NADIR, (n, 1)) if facing is None else np.asarray(facing, dtype=float),
            np.asarray(value, dtype=float),
            np.full(n, "") if node is None else np.asarray(node, dtype=str),
        )

    def __len__(self) -> int:
        return int(self.t.size)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ReadingsTable):
            return NotImplemented
        return (
            len(self) == len(other)
            and np.array_equal(self.t, other.t, equal_nan=True)
            and np.array_equal(self.position, other.position, equal_nan=True)
            and np.array_equal(self.value, other.value, equal_nan=True)
            and np.array_equal(self.node, other.node)
            and bool(np.all(np.abs(self.facing - other.facing) <= FACING_ATOL))
        )

    def __repr__(self) -> str:
        span = f", t in [{self.t.min():g}, {self.t.max():g}] s" if len(self) else ""
        static = self.node[self.node != ""]
        return (
            f"ReadingsTable({len(self)} readings: {len(self) - static.size} mobile, "
            f"{static.size} from {np.unique(static).size} static nodes{span})"
        )

    def poses(self) -> Poses:
        """The sensor poses of the readings."""
        return Poses(self.position, self.facing)

    def take(self, rows: NDArray[np.bool_] | NDArray[np.intp]) -> ReadingsTable:
        """The sub-table of ``rows`` (a boolean mask or indices), in their order."""
        return ReadingsTable(
            self.t[rows], self.position[rows], self.facing[rows], self.value[rows], self.node[rows]
        )

    def mobile(self) -> ReadingsTable:
        """The mobile node's readings."""
        return self.take(self.node == "")

    def static(self) -> ReadingsTable:
        """The static nodes' readings."""
        return self.take(self.node != "")


@dataclass(frozen=True)
class ReadingsReport:
    """What :func:`read_readings` did with the rows of a file.

    Parameters
    ----------
    path
        The file as named by the caller.
    read
        Data rows in the file.
    kept
        Rows in the returned table (``read - dropped_missing - dropped_outside``).
    dropped_missing
        Rows dropped for an empty or NaN cell in a numeric column in use.
    dropped_outside
        Rows with every value present but ``(x, y)`` outside the area.
    attitude
        ``'quaternion'``, ``'euler'`` or ``'none'``: the attitude columns found.
    """

    path: str
    read: int
    kept: int
    dropped_missing: int
    dropped_outside: int
    attitude: str = "none"

    def lines(self) -> list[str]:
        """The report as human-readable lines."""
        return [
            f"{self.path}: {self.read} rows read, {self.kept} kept",
            f"  dropped, missing value (empty or NaN): {self.dropped_missing}",
            f"  dropped, position outside the area: {self.dropped_outside}",
            f"  attitude: {_ATTITUDE_TEXT.get(self.attitude, self.attitude)}",
        ]


def read_readings(path: PathLike, area: Area | None = None) -> tuple[ReadingsTable, ReadingsReport]:
    """Read a readings CSV file (rules and decisions in the module docstring).

    Parameters
    ----------
    path
        The CSV file.
    area
        When given, rows whose ``(x, y)`` (m) lie outside the area are dropped.

    Returns
    -------
    table, report
        The readings kept, in file order, and the counts of what was dropped.

    Raises
    ------
    InputError
        On any of the refusals of the module docstring.
    """
    table = read_csv(path)
    table.require(*REQUIRED)
    kind = attitude_kind(table)
    t, x, y, z, value = (table.numbers(c, allow_missing=True) for c in REQUIRED)
    node = table.text("node") if table.has("node") else np.full(len(table), "")
    refuse_below_ground(table, z)
    facing = attitude_facing(table, kind, allow_missing=True)
    _refuse_time_decrease(table, t, node)
    position = np.column_stack([x, y, z])
    present = (
        np.isfinite(t)
        & np.isfinite(value)
        & np.all(np.isfinite(position), axis=1)
        & np.all(np.isfinite(facing), axis=1)
    )
    inside = np.ones(len(table), bool) if area is None else area.contains(position[:, :2])
    keep = present & inside
    report = ReadingsReport(
        path=str(path),
        read=len(table),
        kept=int(keep.sum()),
        dropped_missing=int((~present).sum()),
        dropped_outside=int((present & ~inside).sum()),
        attitude=kind,
    )
    if not report.kept:
        raise InputError(
            f"{path}: no readings left: {report.read} rows read, "
            f"{report.dropped_missing} with a missing value, "
            f"{report.dropped_outside} outside the area"
        )
    kept = ReadingsTable(t[keep], position[keep], facing[keep], value[keep], node[keep])
    return kept, report


def _refuse_time_decrease(table: CsvTable, t: Array, node: NDArray[np.str_]) -> None:
    """Refuse the earliest line where a node's time goes back (NaN times are skipped)."""
    first: tuple[int, str] | None = None
    for key in np.unique(node):
        rows = np.flatnonzero((node == key) & np.isfinite(t))
        back = np.flatnonzero(np.diff(t[rows]) < 0)
        if back.size and (first is None or rows[back[0] + 1] < first[0]):
            first = (int(rows[back[0] + 1]), str(key))
    if first is not None:
        key = first[1]
        rows = np.flatnonzero((node == key) & np.isfinite(t))
        who = " (mobile node)" if key == "" else f" (node {key!r})"
        refuse_time_decrease(table, t, rows[rows <= first[0]], who)


def write_readings(path: PathLike, table: ReadingsTable) -> None:
    """Write ``table`` so that :func:`read_readings` gives it back.

    Columns ``t,x,y,z,value``, then ``qw,qx,qy,qz`` only if some facing is not nadir, then
    ``node`` only if some reading comes from a static node. The write is atomic.
    """
    header = list(REQUIRED)
    columns = [number_text(table.t)] + [number_text(table.position[:, j]) for j in range(3)]
    columns.append(number_text(table.value))
    att_header, att_columns = attitude_columns(table.facing)
    header += att_header
    columns += att_columns
    if np.any(table.node != ""):
        header.append("node")
        columns.append([str(s) for s in table.node])
    write_csv(path, header, columns)
