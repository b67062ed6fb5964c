"""Small CSV tables the command line exchanges, and the CSV machinery they share.

Files
-----
Waypoints
    ``t,x,y,z``: time (s) and position (m) of a planned path, time non-decreasing.
Static nodes (``nodes.csv``)
    ``node,x,y,z`` (id, position in m), optional attitude ``qw,qx,qy,qz`` or
    ``roll,pitch,yaw`` (rad; absent = nadir) and optional ``mi_gain`` (nats), the mutual
    information each node added when it was placed. ``read_nodes`` ignores ``mi_gain``.

Rules shared with :mod:`fieldsense.io.readings`
------------------------------------------------
- UTF-8 text (a byte-order mark is accepted), one header line, then one row per line.
  Blank lines are skipped; extra columns are ignored; a row with more or fewer cells than the
  header, a duplicated column name, an empty file or a header without rows is refused.
- Numbers are parsed with Python's ``float``; a cell that is not a number, or is infinite,
  is refused with its line and column. In these two tables an empty or NaN cell is refused
  too (a planned pose or a node without a position is an error, not something to drop).
- Attitude is all of ``qw,qx,qy,qz``, all of ``roll,pitch,yaw``, or neither: a partial set,
  or both sets at once, is refused. Angles are :mod:`fieldsense.geometry.poses`'s Z-Y-X angles of
  the body frame (x forward, y left, z up) in the world frame (x east, y north, z up); roll
  or pitch beyond pi in magnitude is refused as probably degrees. The facing is the body's
  down axis rotated by the attitude; a zero quaternion is refused.
- Heights ``z`` below 0 m (under the ground) are refused.
- Writers write numbers with ``repr`` (shortest text that reads back to the same float) and
  attitude as the shortest rotation taking the body's down axis to the facing (the spin about
  the sensor's own axis is not part of a facing), into a temporary file renamed over the
  target only when complete (:func:`atomic_path`, the writer of every output).
"""

from __future__ import annotations

import csv
import math
import os
import secrets
import stat
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fieldsense._typing import Array
from fieldsense.errors import InputError, OutputError
from fieldsense.geometry.area import Area
from fieldsense.geometry.poses import (
    NADIR,
    Poses,
    euler_to_matrix,
    facing_from_attitude,
    quaternion_to_matrix,
)

if TYPE_CHECKING:
    from matplotlib.figure import Figure

PathLike = str | os.PathLike[str]

QUATERNION = ("qw", "qx", "qy", "qz")
EULER = ("roll", "pitch", "yaw")


@contextmanager
def atomic_path(path: PathLike) -> Iterator[Path]:
    """A temporary path beside ``path``, renamed over it when the ``with`` body succeeds.

    The one writer of every output: the body must create the file; it is flushed to disk
    (``fsync``) and renamed over ``path`` only when complete, so ``path`` holds either its
    old contents or the new ones, never part of them.

    Raises
    ------
    InputError
        Before the body runs, when ``path`` exists and is not a regular file (a folder, a
        device such as ``/dev/full``, a FIFO, a socket): a rename would replace it.
    OutputError
        When the file cannot be written: any ``OSError`` (full disk, read-only folder, a
        name too long, a path under a file) or an HDF error of netCDF4. The temporary file
        is removed and ``path`` is left as it was. Other exceptions of the body pass
        through, with the same clean-up.
    """
    target = Path(path)
    refuse_special(target)
    tmp = target.with_name(_temporary_name(target.name))
    try:
        yield tmp
        with tmp.open("rb+") as fh:
            os.fsync(fh.fileno())
        refuse_special(target)  # appeared while writing
        os.replace(tmp, target)
    except OSError as exc:
        raise OutputError(f"{path}: cannot be written ({exc.strerror or exc})") from None
    except RuntimeError as exc:
        if "HDF" not in str(exc) and "NetCDF" not in str(exc):
            raise
        raise OutputError(f"{path}: cannot be written ({exc}; {_free(target)})") from None
    finally:
        with suppress(OSError):
            tmp.unlink()


def refuse_special(path: Path) -> None:
    """Refuse an existing ``path`` that is not a regular file (after symbolic links)."""
    try:
        mode = path.stat().st_mode
    except OSError:
        return  # absent (or unreachable: the write will say why)
    if not stat.S_ISREG(mode):
        kind = (
            "a folder"
            if stat.S_ISDIR(mode)
            else "a device"
            if stat.S_ISCHR(mode) or stat.S_ISBLK(mode)
            else "a FIFO"
            if stat.S_ISFIFO(mode)
            else "not a regular file"
        )
        raise InputError(f"{path}: is {kind}; outputs are written to regular files only")


def _temporary_name(name: str) -> str:
    """``.NAME.RANDOM.tmp``, shortened to fit a 255-byte file name."""
    token = secrets.token_hex(6)
    head = name
    while len(f".{head}.{token}.tmp".encode()) > 255:
        head = head[: len(head) // 2]
    return f".{head}.{token}.tmp"


def _free(path: Path) -> str:
    """How much room is left where ``path`` is written, for an HDF error's message."""
    try:
        st = os.statvfs(path.parent if str(path.parent) else ".")
    except OSError:
        return "free space unknown"
    free = st.f_bavail * st.f_frsize
    return "the disk is full" if free < 2**20 else f"{free / 2**20:.0f} MiB free there"


def save_figure(figure: Figure, path: PathLike, **savefig: Any) -> None:
    """Save a Matplotlib figure atomically (:func:`atomic_path`); ``savefig`` keywords pass on.

    Without ``format`` the type follows ``path``'s suffix (PNG when it has none).
    """
    fmt = savefig.pop("format", None) or (Path(path).suffix[1:].lower() or "png")
    with atomic_path(path) as tmp:
        figure.savefig(tmp, format=fmt, **savefig)


def atomic_write_text(path: PathLike, text: str) -> None:
    """Write UTF-8 ``text`` to ``path`` atomically (see :func:`atomic_path`)."""
    with atomic_path(path) as tmp, tmp.open("x", encoding="utf-8") as fh:
        fh.write(text)


def write_csv(path: PathLike, header: Sequence[str], columns: Sequence[Sequence[str]]) -> None:
    """Write text columns under ``header`` atomically (see :func:`atomic_path`)."""
    with atomic_path(path) as tmp, tmp.open("x", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(header)
        writer.writerows(zip(*columns, strict=True))


def number_text(values: ArrayLike) -> list[str]:
    """Numbers as the shortest text that reads back to the same float."""
    return [repr(float(v)) for v in np.asarray(values, dtype=float).ravel()]


@dataclass(frozen=True)
class CsvTable:
    """The cells of a CSV file with a header, and the line each row came from."""

    name: str
    columns: tuple[str, ...]
    cells: tuple[tuple[str, ...], ...]
    lines: tuple[int, ...]

    def __len__(self) -> int:
        return len(self.cells)

    def has(self, column: str) -> bool:
        """Whether the header names ``column``."""
        return column in self.columns

    def error(self, row: int, problem: str) -> InputError:
        """An :class:`InputError` naming the file and the line of data row ``row``."""
        return InputError(f"{self.name} line {self.lines[row]}: {problem}")

    def require(self, *columns: str) -> None:
        """Refuse a file whose header lacks any of ``columns``."""
        missing = [c for c in columns if c not in self.columns]
        if missing:
            raise InputError(
                f"{self.name}: missing required column{'s' * (len(missing) > 1)} "
                f"{', '.join(map(repr, missing))} (header: {', '.join(self.columns)})"
            )

    def ids(self, column: str, what: str) -> list[str]:
        """The cells of ``column`` as identifiers: none empty, none twice (``what`` names
        them in the error, e.g. ``"node id"``)."""
        ids = [str(s) for s in self.text(column)]
        seen: set[str] = set()
        for i, name in enumerate(ids):
            if not name:
                raise self.error(i, f"column {column!r} is empty ({what}s need a name)")
            if name in seen:
                raise self.error(i, f"{what} {name!r} appears twice")
            seen.add(name)
        return ids

    def text(self, column: str) -> NDArray[np.str_]:
        """The stripped cells of ``column``."""
        j = self.columns.index(column)
        return np.array([row[j].strip() for row in self.cells], dtype=str)

    def numbers(self, column: str, *, allow_missing: bool) -> Array:
        """The cells of ``column`` as floats; empty or NaN cells give NaN if ``allow_missing``."""
        j = self.columns.index(column)
        out = np.empty(len(self.cells))
        for i, row in enumerate(self.cells):
            cell = row[j].strip()
            try:
                value = float(cell) if cell else math.nan
            except ValueError:
                raise self.error(i, f"column {column!r} is not a number ({cell!r})") from None
            if math.isinf(value):
                raise self.error(i, f"column {column!r} is not a finite number ({cell!r})")
            if math.isnan(value) and not allow_missing:
                raise self.error(i, f"column {column!r} is empty or NaN ({cell!r})")
            out[i] = value
        return out


def read_csv(path: PathLike) -> CsvTable:
    """Read a CSV file with a header into a :class:`CsvTable` (rules in the module docstring)."""
    name = str(path)
    header: tuple[str, ...] | None = None
    rows: list[tuple[str, ...]] = []
    lines: list[int] = []
    try:
        with Path(path).open(newline="", encoding="utf-8-sig") as fh:
            reader = csv.reader(fh)
            try:
                for row in reader:
                    if not row or (len(row) == 1 and not row[0].strip()):
                        continue
                    if header is None:
                        header = tuple(c.strip() for c in row)
                        _check_header(name, reader.line_num, header)
                    elif len(row) != len(header):
                        raise InputError(
                            f"{name} line {reader.line_num}: {len(row)} cells, "
                            f"but the header has {len(header)}"
                        )
                    else:
                        rows.append(tuple(row))
                        lines.append(reader.line_num)
            except csv.Error as exc:
                raise InputError(f"{name} line {reader.line_num}: not valid CSV ({exc})") from None
    except FileNotFoundError:
        raise InputError(f"{name}: no such file") from None
    except UnicodeDecodeError as exc:
        raise InputError(f"{name}: not UTF-8 text (byte {exc.start} of a block)") from None
    except OSError as exc:
        raise InputError(f"{name}: cannot be read ({exc.strerror or exc})") from None
    if header is None:
        raise InputError(f"{name}: the file is empty (expected a header line and rows)")
    if not rows:
        raise InputError(f"{name}: no data rows after the header")
    return CsvTable(name, header, tuple(rows), tuple(lines))


def _check_header(name: str, line: int, header: tuple[str, ...]) -> None:
    for j, column in enumerate(header):
        if not column:
            raise InputError(f"{name} line {line}: header cell {j + 1} is empty")
        if column in header[:j]:
            raise InputError(f"{name} line {line}: column {column!r} appears twice in the header")


def attitude_kind(table: CsvTable) -> str:
    """``'quaternion'``, ``'euler'`` or ``'none'``: which attitude columns ``table`` has."""
    found = {}
    for kind, full in (("quaternion", QUATERNION), ("euler", EULER)):
        have = [c for c in full if table.has(c)]
        if have and len(have) < len(full):
            lack = [c for c in full if c not in have]
            raise InputError(
                f"{table.name}: attitude column{'s' * (len(have) > 1)} "
                f"{', '.join(have)} without {', '.join(lack)}; give all of "
                f"{','.join(full)} or none"
            )
        found[kind] = bool(have)
    if found["quaternion"] and found["euler"]:
        raise InputError(
            f"{table.name}: both qw,qx,qy,qz and roll,pitch,yaw are given; keep one attitude"
        )
    return next((k for k, v in found.items() if v), "none")


def attitude_facing(table: CsvTable, kind: str, *, allow_missing: bool) -> Array:
    """Facing directions ``(n, 3)`` from the attitude columns; NaN rows where one is missing."""
    n = len(table)
    if kind == "none":
        return np.tile(NADIR, (n, 1))
    names = QUATERNION if kind == "quaternion" else EULER
    a = np.column_stack([table.numbers(c, allow_missing=allow_missing) for c in names])
    ok = np.all(np.isfinite(a), axis=1)
    if kind == "quaternion":
        zero = np.flatnonzero(ok & np.all(a == 0, axis=1))
        if zero.size:
            raise table.error(int(zero[0]), "quaternion qw, qx, qy, qz is zero")
        rotation = quaternion_to_matrix(a[ok])
    else:
        for j, name in enumerate(names[:2]):
            bad = np.flatnonzero(ok & (np.abs(a[:, j]) > math.pi + 1e-9))
            if bad.size:
                raise table.error(
                    int(bad[0]),
                    f"{name} {float(a[bad[0], j])!r} is beyond pi in "
                    "magnitude: attitude angles are in radians",
                )
        rotation = euler_to_matrix(*a[ok].T)
    facing = np.full((n, 3), np.nan)
    facing[ok] = facing_from_attitude(rotation)
    return facing


def facing_to_quaternion(facing: ArrayLike) -> Array:
    """Quaternions ``(n, 4)`` (``qw, qx, qy, qz``) turning the body's down axis onto ``facing``.

    The shortest such rotation: about the horizontal axis ``down x facing``, by the angle
    between them (a half turn about x for a sensor facing straight up).

    Examples
    --------
    Nadir is the identity; facing east (+x) is a quarter turn about -y (the body's right):

    >>> facing_to_quaternion([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]).round(4)
    array([[ 1.    ,  0.    ,  0.    ,  0.    ],
           [ 0.7071,  0.    , -0.7071,  0.    ]])
    """
    f = np.atleast_2d(np.asarray(facing, dtype=float))
    f = f / np.linalg.norm(f, axis=1, keepdims=True)
    sin = np.hypot(f[:, 0], f[:, 1])
    half = np.arctan2(sin, -f[:, 2]) / 2
    safe = np.where(sin > 0, sin, 1.0)
    axis = np.where(
        (sin > 0)[:, None], np.column_stack([f[:, 1], -f[:, 0]]) / safe[:, None], [1.0, 0.0]
    )
    s = np.sin(half)
    return np.column_stack([np.cos(half), axis * s[:, None], np.zeros(len(f))])


def attitude_columns(facing: Array) -> tuple[list[str], list[list[str]]]:
    """Header and text columns ``qw..qz`` for ``facing``, or nothing when all are nadir."""
    if np.all(facing == NADIR):
        return [], []
    q = facing_to_quaternion(facing)
    return list(QUATERNION), [number_text(q[:, j]) for j in range(4)]


def refuse_below_ground(table: CsvTable, z: Array) -> None:
    """Refuse the first row whose height ``z`` is below the ground (NaN passes)."""
    below = np.flatnonzero(z < 0)
    if below.size:
        i = int(below[0])
        raise table.error(i, f"column 'z' is {float(z[i])!r} m, below the ground (z must be >= 0)")


def refuse_time_decrease(table: CsvTable, t: Array, rows: NDArray[np.intp], who: str) -> None:
    """Refuse the first of ``rows`` (in order) whose time is earlier than the previous one's."""
    back = np.flatnonzero(np.diff(t[rows]) < 0)
    if back.size:
        i, j = int(rows[back[0]]), int(rows[back[0] + 1])
        raise table.error(
            j,
            f"time {float(t[j])!r} s is earlier than {float(t[i])!r} s on line "
            f"{table.lines[i]}{who}; times must not decrease",
        )


def write_waypoints(path: PathLike, t: ArrayLike, xyz: ArrayLike) -> None:
    """Write waypoints: times ``t`` (s, shape ``(n,)``) and positions ``xyz`` (m, ``(n, 3)``)."""
    times = np.asarray(t, dtype=float)
    points = np.asarray(xyz, dtype=float)
    if times.ndim != 1 or points.shape != (times.size, 3):
        raise InputError(
            f"{path}: waypoints need t (n,) and xyz (n, 3), got {times.shape} and {points.shape}"
        )
    columns = [number_text(times)] + [number_text(points[:, j]) for j in range(3)]
    write_csv(path, ["t", "x", "y", "z"], columns)


def read_waypoints(path: PathLike) -> tuple[Array, Array]:
    """Read waypoints: ``(t, xyz)`` with times ``(n,)`` in s and positions ``(n, 3)`` in m."""
    table = read_csv(path)
    table.require("t", "x", "y", "z")
    t, x, y, z = (table.numbers(c, allow_missing=False) for c in ("t", "x", "y", "z"))
    refuse_below_ground(table, z)
    refuse_time_decrease(table, t, np.arange(len(table)), "")
    return t, np.column_stack([x, y, z])


def write_nodes(
    path: PathLike, ids: Sequence[str], poses: Poses, gains: ArrayLike | None = None
) -> None:
    """Write static nodes: ids, poses (m; attitude columns only when some node is tilted)
    and, optionally, each node's mutual-information gain (nats) from the placement."""
    names = [str(i) for i in ids]
    if len(names) != len(poses):
        raise InputError(f"{path}: {len(names)} node ids for {len(poses)} poses")
    for name in names:
        if not name or name != name.strip():
            raise InputError(f"{path}: node id {name!r} must be non-empty, without outer spaces")
    if len(set(names)) != len(names):
        raise InputError(f"{path}: node ids must be distinct")
    header = ["node", "x", "y", "z"]
    columns = [names] + [number_text(poses.position[:, j]) for j in range(3)]
    att_header, att_columns = attitude_columns(poses.facing)
    header += att_header
    columns += att_columns
    if gains is not None:
        g = np.asarray(gains, dtype=float)
        if g.shape != (len(poses),):
            raise InputError(f"{path}: {g.shape} gains for {len(poses)} nodes")
        header.append("mi_gain")
        columns.append(number_text(g))
    write_csv(path, header, columns)


def read_nodes(path: PathLike, area: Area | None = None) -> tuple[list[str], Poses]:
    """Read static nodes: ``(ids, poses)``; with ``area``, a node outside it is refused."""
    table = read_csv(path)
    table.require("node", "x", "y", "z")
    kind = attitude_kind(table)
    ids = table.ids("node", "node id")
    position = np.column_stack([table.numbers(c, allow_missing=False) for c in ("x", "y", "z")])
    refuse_below_ground(table, position[:, 2])
    if area is not None:
        outside = np.flatnonzero(~area.contains(position[:, :2]))
        if outside.size:
            i = int(outside[0])
            raise table.error(
                i,
                f"node {ids[i]!r} at (x, y) = ({float(position[i, 0])!r}, "
                f"{float(position[i, 1])!r}) m lies outside the area "
                f"[0, {area.size[0]}] x [0, {area.size[1]}] m",
            )
    facing = attitude_facing(table, kind, allow_missing=False)
    return ids, Poses(position, facing)
