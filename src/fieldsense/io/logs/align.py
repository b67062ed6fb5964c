"""From a log's pose, attitude and temperature streams to the readings table.

Each reader gives three :class:`Stream` s on one clock of integer ticks (ROS: nanoseconds,
ULog and DataFlash: microseconds): positions in the log's local east-north-up frame (m),
attitudes as quaternions ``w, x, y, z`` rotating the forward-left-up body into that frame,
and readings (degC). :func:`assemble` puts them together:

- **Time.** ``t = 0`` is the first valid position sample; times are seconds on the pose clock,
  computed from integer ticks (so no precision is lost to large clock values) and the
  temperature stream's shifted by ``clock_offset_s``. The report keeps the clock value of
  ``t = 0`` (Unix time for ROS bags, time since boot for PX4 and ArduPilot).
- **Pose samples.** Non-finite samples and zero quaternions are rejected; the rest are sorted
  by time and, of samples sharing a time, the first is kept. Rejected samples are counted.
- **Interpolation.** Position linearly in time, attitude by spherical linear interpolation
  (:class:`scipy.spatial.transform.Slerp`, the shorter arc), each stream separately. Both are
  exact for motion at constant velocity and rotation at constant angular rate.
- **Drops**, counted in this order: a value that is NaN or outside ``[min_c, max_c]``; a
  reading outside the time span of the position or the attitude samples; a reading between
  two samples of either stream more than ``max_pose_gap_s`` apart (a reading at a sample's
  own time always has a pose); with an area, a position outside it.
- **Output.** Kept readings in time order (stable), positions minus ``local_origin``, facing
  the body's down axis rotated by the attitude, node ``''`` (the mobile node).

Autopilots (PX4, ArduPilot) log north-east-down positions and front-right-down body
attitudes; :func:`ned_to_enu` and :func:`ned_frd_to_enu_flu` convert them:
``x_east = y_ned, y_north = x_ned, z_up = -z_ned``, and
``R_enu_flu = T_enu_ned @ R_ned_frd @ T_frd_flu`` with ``T_enu_ned`` the axis swap above and
``T_frd_flu = diag(1, -1, -1)``. In Z-Y-X angles this keeps roll, negates pitch and turns
yaw into ``pi/2 - yaw`` (a heading clockwise from north into an angle counter-clockwise from
east).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from fieldsense._typing import Array
from fieldsense.errors import InputError
from fieldsense.geometry.area import Area
from fieldsense.geometry.poses import facing_from_attitude
from fieldsense.io.guard import unit_quaternions
from fieldsense.io.logs.options import LogOptions
from fieldsense.io.logs.resync import Damage
from fieldsense.io.readings import ReadingsTable

Ticks = NDArray[np.int64]

T_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
"""Maps north-east-down vectors to east-north-up (its own inverse)."""
T_FRD_FLU = np.diag([1.0, -1.0, -1.0])
"""Maps forward-left-up body vectors to front-right-down (its own inverse)."""

STREAMS = ("position", "attitude", "temperature")
"""The streams of :class:`LogStreams`, in report order."""

OK, OUTSIDE, GAP = 0, 1, 2
"""Coverage of a reading time by a stream of samples (see :func:`coverage`)."""


@dataclass(frozen=True)
class Stream:
    """Samples of one quantity on a log's clock.

    Parameters
    ----------
    ticks
        ``(m,)`` integer sample times in the log's clock ticks.
    values
        ``(m, ...)`` samples: positions ``(m, 3)`` m, quaternions ``(m, 4)`` or readings
        ``(m,)`` degC.
    source
        Where they came from, for the report (say ``"/mocap (geometry_msgs/msg/PoseStamped)"``).
    """

    ticks: Ticks
    values: Array
    source: str


def no_stream() -> Stream:
    """An empty readings stream, for a log whose readings come from a separate file."""
    return Stream(np.zeros(0, dtype=np.int64), np.zeros(0), "none")


@dataclass(frozen=True)
class LogStreams:
    """What a log reader found: three streams on one clock of ``ticks_per_s`` ticks a second,
    and what it left out of the file (a cut-off tail, damaged stretches)."""

    format: str
    ticks_per_s: int
    position: Stream
    attitude: Stream
    temperature: Stream
    damage: Damage = field(default_factory=Damage)
    missing: int = 0
    """Readings without a time (a separate values file's empty cells), dropped."""


@dataclass(frozen=True)
class LogReport:
    """What :func:`fieldsense.io.logs.read_log` did with a log.

    Parameters
    ----------
    path, format
        The log as named by the caller; ``'csv'``, ``'rosbag1'``, ``'rosbag2'``, ``'ulog'``
        or ``'dataflash'``.
    sources
        One line per stream read (position, attitude, temperature): topic or message, and
        field.
    read, kept
        Readings in the log and in the table.
    dropped_missing
        CSV files (readings, or a separate values file): rows with an empty or NaN cell.
    dropped_value
        Readings that are NaN or outside ``[min_c, max_c]`` degC.
    dropped_no_pose
        Readings outside the time span of the position or attitude samples.
    dropped_pose_gap
        Readings in a gap of more than ``max_pose_gap_s`` between pose or attitude samples.
    dropped_outside_area
        Readings whose position lies outside the area (when one is given).
    pose_samples, attitude_samples
        Valid samples used; ``rejected_samples`` counts the others (non-finite, zero
        quaternion, repeated time).
    time_origin_s
        The log's clock at ``t = 0``, seconds (CSV: 0, times are the file's).
    clock_offset_s
        The offset added to the readings' times.
    dropped_bytes, dropped_records
        Bytes of the file in no whole record (a cut-off tail, damaged stretches) and records
        lost with them (a lower bound; :class:`~fieldsense.io.logs.resync.Damage`).
    damage
        One line per stretch left out: byte offset, length, what it was.
    """

    path: str
    format: str
    sources: tuple[str, ...]
    read: int
    kept: int
    dropped_missing: int = 0
    dropped_value: int = 0
    dropped_no_pose: int = 0
    dropped_pose_gap: int = 0
    dropped_outside_area: int = 0
    pose_samples: int = 0
    attitude_samples: int = 0
    rejected_samples: int = 0
    time_origin_s: float = 0.0
    clock_offset_s: float = 0.0
    dropped_bytes: int = 0
    dropped_records: int = 0
    damage: tuple[str, ...] = ()

    def lines(self) -> list[str]:
        """The report as human-readable lines."""
        out = [f"{self.path} ({self.format}): {self.read} readings read, {self.kept} kept"]
        out += [f"  {s}" for s in self.sources]
        counts = [
            ("missing value (empty or NaN cell)", self.dropped_missing),
            ("value NaN or outside the valid range", self.dropped_value),
            ("outside the time span of the poses", self.dropped_no_pose),
            ("in a gap between pose samples", self.dropped_pose_gap),
            ("position outside the area", self.dropped_outside_area),
        ]
        out += [f"  dropped, {text}: {n}" for text, n in counts]
        if self.format != "csv":
            out.append(
                f"  pose samples {self.pose_samples}, attitude samples {self.attitude_samples}, "
                f"rejected {self.rejected_samples}; t = 0 at log time {self.time_origin_s:.6f} s, "
                f"clock offset {self.clock_offset_s:g} s"
            )
        if self.dropped_bytes or self.damage:
            out.append(
                f"  left out of the file: {self.dropped_bytes} bytes, {self.dropped_records} "
                f"record{'s' * (self.dropped_records != 1)} (--strict-log refuses such a file)"
            )
            out += [f"    {line}" for line in self.damage]
        return out


MAX_TIME_US = 2**62
"""Latest time (us on a log's clock) a sample may carry: beyond it the record is damaged
(``2**62`` us is 146,000 years, and leaves room for differences in int64)."""


def checked_ticks(raw: Array | NDArray[np.integer], per_unit: int = 1) -> Ticks:
    """Times ``raw`` in units of ``per_unit`` us as int64 us, with ``-1`` where a time is
    not a finite number in ``[0, MAX_TIME_US]`` (a damaged record; see :func:`timed`).
    Integer times are compared in their own type, so an unsigned 2**64 - 1 does not wrap."""
    raw = np.asarray(raw)
    if np.issubdtype(raw.dtype, np.integer):
        ok = (raw >= 0) & (raw <= MAX_TIME_US // per_unit)
    else:  # a float time column (a damaged format): NaN, inf and huge flagged
        ok = np.isfinite(raw) & (raw >= 0) & (raw <= MAX_TIME_US // per_unit)
    ticks = np.where(ok, raw, 0).astype(np.int64) * per_unit
    return np.asarray(np.where(ok, ticks, -1), dtype=np.int64)


def timed(ticks: Ticks, values: Array) -> tuple[Ticks, Array]:
    """``ticks`` and ``values`` with the rows of a damaged time (``-1``, from
    :func:`checked_ticks`) made NaN, so that they are rejected and counted like any
    non-finite sample."""
    out = np.array(values, dtype=float)
    out[ticks < 0] = np.nan
    return ticks, out


def ned_to_enu(p: Array) -> Array:
    """East-north-up positions ``(n, 3)`` of north-east-down ones ``(n, 3)``: ``T_ENU_NED``
    applied as the permutation and sign it is (no ``inf * 0``: a damaged infinite
    coordinate stays infinite, and is rejected downstream as non-finite)."""
    ned = np.asarray(p, dtype=float).reshape(-1, 3)
    return np.column_stack([ned[:, 1], ned[:, 0], -ned[:, 2]])


def ned_frd_to_enu_flu(q: Array) -> Array:
    """Quaternions ``(n, 4)`` (``w, x, y, z``) of FLU bodies in ENU from FRD bodies in NED.

    ``R_enu_flu = T_enu_ned @ R_ned_frd @ T_frd_flu`` (module docstring).
    """
    good, unit = unit_quaternions(q)  # as every reader: 1e215 entries are not lost
    out = np.full(unit.shape, np.nan)  # the unusable rows stay NaN, rejected downstream
    if good.any():
        ned_frd = Rotation.from_quat(unit[good][:, [1, 2, 3, 0]])
        enu_flu = Rotation.from_matrix(T_ENU_NED) * ned_frd * Rotation.from_matrix(T_FRD_FLU)
        out[good] = enu_flu.as_quat()[:, [3, 0, 1, 2]]
    return out


def euler_ned_frd_to_enu_flu(roll: Array, pitch: Array, yaw: Array) -> Array:
    """Quaternions ``(n, 4)`` of FLU-in-ENU from aerospace Z-Y-X angles (rad) of FRD in NED."""
    angles = np.column_stack([yaw, pitch, roll]).astype(float)
    out = np.full((angles.shape[0], 4), np.nan)
    good = np.all(np.isfinite(angles), axis=1)
    if good.any():
        ned_frd = Rotation.from_euler("ZYX", angles[good]).as_quat()[:, [3, 0, 1, 2]]
        out[good] = ned_frd_to_enu_flu(ned_frd)
    return out


def coverage(ts: Array, t: Array, max_gap: float) -> NDArray[np.int8]:
    """Whether sample times ``ts`` ``(m,)`` (increasing) cover each time of ``t`` ``(n,)``.

    Returns ``OK``, ``OUTSIDE`` (before the first or after the last sample) or ``GAP``
    (strictly between two samples more than ``max_gap`` seconds apart) for each reading.
    """
    status = np.full(t.shape, OK, dtype=np.int8)
    i = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, ts.size - 1)
    j = np.minimum(i + 1, ts.size - 1)
    gap = (ts[i] != t) & (ts[j] - ts[i] > max_gap)
    status[gap] = GAP
    status[(t < ts[0]) | (t > ts[-1])] = OUTSIDE
    return status


def lerp(ts: Array, values: Array, t: Array) -> Array:
    """Linear interpolation of ``values`` ``(m, k)`` at times ``t`` ``(n,)`` inside ``ts``."""
    return np.column_stack([np.interp(t, ts, values[:, j]) for j in range(values.shape[1])])


def slerp(ts: Array, quaternions: Array, t: Array) -> Array:
    """Rotation matrices ``(n, 3, 3)`` at times ``t`` inside ``ts``, by spherical interpolation.

    ``quaternions`` are ``(m, 4)`` ``w, x, y, z``; ``q`` and ``-q`` are the same rotation and
    the interpolation follows the shorter arc between neighbouring samples.
    """
    rotations = Rotation.from_quat(quaternions[:, [1, 2, 3, 0]])
    if t.size == 0:
        return np.zeros((0, 3, 3))
    if ts.size == 1:
        return np.repeat(rotations.as_matrix().reshape(1, 3, 3), t.size, axis=0)
    return np.asarray(Slerp(ts, rotations)(t).as_matrix(), dtype=float).reshape(-1, 3, 3)


def clean(stream: Stream, unit: bool) -> tuple[Ticks, Array, int]:
    """Valid samples of ``stream`` sorted by time, first of each time kept; and the rejected count.

    ``unit``: the values are quaternions; a zero or non-finite one is invalid, and the
    valid ones are returned unit (:func:`fieldsense.io.guard.unit_quaternions`).
    """
    values = stream.values.reshape(stream.ticks.size, -1)
    good = np.all(np.isfinite(values), axis=1)
    if unit:  # finite, non-zero norm without overflow; kept rows made unit
        good, values = unit_quaternions(values)
    ticks, values = stream.ticks[good], values[good]
    order = np.argsort(ticks, kind="stable")
    ticks, values = ticks[order], values[order]
    first = np.ones(ticks.size, dtype=bool)
    first[1:] = ticks[1:] != ticks[:-1]
    return ticks[first], values[first], int(stream.ticks.size - first.sum())


def _samples(path: str, name: str, stream: Stream, unit: bool) -> tuple[Ticks, Array, int]:
    """:func:`clean` samples, refusing a stream with none."""
    ticks, values, rejected = clean(stream, unit)
    if ticks.size == 0:
        raise InputError(
            f"{path}: no valid {name} sample in {stream.source} ({stream.ticks.size} "
            "samples, all non-finite or flagged invalid by the log); name another topic or "
            "message (--pose-topic, --attitude-topic)"
        )
    return ticks, values, rejected


def assemble(
    streams: LogStreams, options: LogOptions, path: str, area: Area | None = None
) -> tuple[ReadingsTable, LogReport]:
    """The readings table of a log's streams (rules in the module docstring).

    Raises
    ------
    InputError
        When a pose or attitude stream has no valid sample, or no reading is left.
    """
    p_ticks, p_values, p_rejected = _samples(path, "position", streams.position, unit=False)
    a_ticks, a_values, a_rejected = _samples(path, "attitude", streams.attitude, unit=True)
    origin, rate = int(p_ticks[0]), streams.ticks_per_s
    tp, ta = (p_ticks - origin) / rate, (a_ticks - origin) / rate
    t = (streams.temperature.ticks - origin) / rate + options.clock_offset_s
    value = np.asarray(streams.temperature.values, dtype=float).reshape(-1)
    valid = np.isfinite(value) & (value >= options.min_c) & (value <= options.max_c)
    gap = options.max_pose_gap_s
    status = np.maximum(coverage(tp, t, gap), coverage(ta, t, gap))
    posed = valid & (status == OK)
    position = lerp(tp, p_values, t[posed]) - np.asarray(options.local_origin, dtype=float)
    inside = np.ones(position.shape[0], bool) if area is None else area.contains(position[:, :2])
    keep = np.flatnonzero(posed)[inside]
    report = LogReport(
        path=path,
        format=streams.format,
        sources=tuple(f"{k}: {getattr(streams, k).source}" for k in STREAMS),
        read=int(value.size),
        kept=int(keep.size),
        dropped_missing=streams.missing,
        dropped_value=int((~valid).sum()),
        dropped_no_pose=int((valid & (status == OUTSIDE)).sum()),
        dropped_pose_gap=int((valid & (status == GAP)).sum()),
        dropped_outside_area=int((~inside).sum()),
        pose_samples=int(p_ticks.size),
        attitude_samples=int(a_ticks.size),
        rejected_samples=p_rejected + a_rejected,
        time_origin_s=origin / rate,
        clock_offset_s=options.clock_offset_s,
        dropped_bytes=streams.damage.bytes,
        dropped_records=streams.damage.records,
        damage=tuple(streams.damage.where),
    )
    refuse_empty(report)
    order = np.argsort(t[keep], kind="stable")
    facing = facing_from_attitude(slerp(ta, a_values, t[keep][order]))
    return ReadingsTable.from_arrays(
        t[keep][order], position[inside][order], value[keep][order], facing
    ), report


def refuse_empty(report: LogReport) -> None:
    """Refuse a log of which no reading is left, saying why in one line."""
    if report.kept:
        return
    raise InputError(
        f"{report.path}: no readings left: {report.read} read, {report.dropped_missing} "
        f"missing, {report.dropped_value} outside the valid range, {report.dropped_no_pose} "
        f"outside the poses' time span, {report.dropped_pose_gap} in pose gaps, "
        f"{report.dropped_outside_area} outside the area"
    )
