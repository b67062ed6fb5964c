"""Missions an autopilot can fly: QGroundControl plans, MAVLink waypoint files, GeoJSON.

A planned path is waypoints ``(t, x, y, z)`` in the local frame (s; m, x east, y north,
z up above the ground). :func:`write_mission` writes it in the format its file name ends
with (or the one named):

``.plan``
    QGroundControl plan (JSON): ``fileType "Plan"``, ``version 1``, ``groundStation
    "QGroundControl"``, a ``mission`` (version 2) of ``SimpleItem`` items, empty ``geoFence``
    and ``rallyPoints`` (https://docs.qgroundcontrol.com/master/en/qgc-dev-guide/file_formats/
    plan.html). Opened by QGroundControl and uploaded to PX4 or ArduPilot.
``.waypoints`` / ``.txt``
    MAVLink plain-text mission ``QGC WPL 110`` (https://mavlink.io/en/file_formats/): one
    tab-separated line per item, ``index, current, frame, command, param1..4, lat, lon, alt,
    autocontinue``; line 0 is the home position (frame 0, absolute altitude). Read by Mission
    Planner, MAVProxy, QGroundControl and pymavlink's ``MAVWPLoader``.
``.geojson``
    GeoJSON (RFC 7946) ``FeatureCollection``: a ``LineString`` of the path and one ``Point``
    per waypoint with its time and local position as properties. Positions are
    ``[lon, lat, alt]`` (RFC 7946 order).
``.csv``
    The local ``t,x,y,z`` table of :func:`fieldsense.io.tables.write_waypoints` (no origin
    needed).

The geodetic formats need a :class:`~fieldsense.geometry.geodesy.GeodeticOrigin`, the WGS 84
position
of the local frame's ``(0, 0, 0)`` (the area's corner, on the ground); positions are
converted exactly by :mod:`fieldsense.geometry.geodesy` and written with every digit, so that they
convert back to the local frame within rounding (below 1e-8 m). An autopilot stores mission
positions as integers of 1e-7 degree (MAVLink ``MISSION_ITEM_INT``), about 1.1 cm, which is
what it can fly to anyway.

Decisions
---------
- **Items** (both mission formats): ``NAV_TAKEOFF`` (22) to the first waypoint's height at
  its position; then ``NAV_WAYPOINT`` (16) for each waypoint, params ``[hold (s), acceptance
  radius (m), pass radius 0 (fly through), yaw, lat, lon, alt]``; then ``NAV_LAND`` (21) at
  the last waypoint (``finish="land"``, the default: a return-to-launch would climb to the
  autopilot's return altitude, unsafe indoors) or nothing (``finish="hover"``: the vehicle
  normally holds at the last waypoint; check the autopilot's end-of-mission setting). The
  acceptance radius is a request: an autopilot may apply its own setting instead (multicopter
  firmware often does). Navigation items use
  frame 3 (``MAV_FRAME_GLOBAL_RELATIVE_ALT``): altitude is the height above home, and home
  is expected on the area's ground, so it is the local ``z`` (exactly: the ellipsoidal height
  above the origin, which differs from ``z`` by ``d^2 / 2R``, 1.3 micrometres at 4 m).
- **Speed**: before each waypoint whose incoming leg is flown at a speed different (by more
  than :data:`SPEED_TOL`) from the last one commanded, a ``DO_CHANGE_SPEED`` (178, frame 2)
  with params ``[1 (ground speed), speed (m/s), -1 (throttle unchanged), 0, 0, 0, 0]`` sets
  the leg's planned speed ``distance / duration`` (rounded to 1e-6 m/s). The first one
  follows the first waypoint.
- **Holds**: consecutive waypoints at the same position (within :data:`POSITION_TOL`) are
  merged into one whose hold time (param 1) is the time spent there. Two different positions
  at the same time are refused (the leg would need infinite speed).
- **Yaw** is not planned (the sensor is a nadir-looking single pixel): NaN ("keep the current
  heading") in the ``.plan`` (written as ``null``, as QGroundControl does), ``0`` in the
  ``.waypoints`` file (ArduPilot multicopters ignore it; not every reader accepts ``nan``).
- **.plan**: ``firmwareType`` from ``firmware`` (px4 12, ardupilot 3, generic 0), vehicle
  type 2 (quadrotor), ``cruiseSpeed`` and ``hoverSpeed`` the platform speed (default: the
  fastest leg), ``plannedHomePosition`` the origin ``[lat, lon, alt]``; items at frame 3
  carry ``AltitudeMode 1`` (relative), ``Altitude`` and ``AMSLAltAboveTerrain null``, as
  QGroundControl saves them.
- **GeoJSON** altitudes are ``alt_m`` of the origin plus the height above it; they are heights
  above the WGS 84 ellipsoid (as RFC 7946 asks) if ``alt_m`` was. A single waypoint gives no
  ``LineString`` (RFC 7946 needs two positions). Points carry ``index``, ``t_s``, ``x_m``,
  ``y_m``, ``z_m``.
- **Several drones** (:func:`write_fleet`): one file per drone, ``NAME.drone1.EXT`` ...
  (the name given for a single drone); every drone's waypoints are checked (and its mission
  items built) before the first file is written.
- Refused with one line naming the file: waypoints that are not ``t (n,)`` and ``xyz (n, 3)``
  finite with ``n >= 1``, times that decrease, heights below the ground, an unknown format,
  and a geodetic format without an origin (``--origin LAT,LON,ALT``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from fieldsense.errors import InputError
from fieldsense.geometry.geodesy import GeodeticOrigin, enu_to_geodetic
from fieldsense.io.tables import PathLike, atomic_write_text, write_waypoints

__all__ = [
    "FORMATS",
    "GeodeticOrigin",
    "MissionItem",
    "MissionOptions",
    "check_target",
    "drone_path",
    "mission_format",
    "mission_items",
    "parse_origin",
    "write_fleet",
    "write_mission",
]

from fieldsense._typing import Array

FORMATS = {".plan": "plan", ".waypoints": "waypoints", ".txt": "waypoints"}
FORMATS |= {".geojson": "geojson", ".csv": "csv"}
"""File name endings and the format each means."""
GEODETIC = ("plan", "waypoints", "geojson")

NAV_WAYPOINT, NAV_LAND, NAV_TAKEOFF, DO_CHANGE_SPEED = 16, 21, 22, 178
"""MAVLink ``MAV_CMD`` values (https://mavlink.io/en/messages/common.html#mav_commands)."""
FRAME_GLOBAL, FRAME_MISSION, FRAME_GLOBAL_RELATIVE_ALT = 0, 2, 3
"""MAVLink ``MAV_FRAME`` values."""
FIRMWARE = {"px4": 12, "ardupilot": 3, "generic": 0}
"""``MAV_AUTOPILOT`` values for the ``.plan`` ``firmwareType``."""
MAV_TYPE_QUADROTOR = 2
SPEED_TOL = 1e-3
"""m/s: legs whose speeds differ by less share one ``DO_CHANGE_SPEED``."""
POSITION_TOL = 1e-9
"""m: consecutive waypoints closer than this are the same place (a hold)."""


@dataclass(frozen=True)
class MissionOptions:
    """How a path becomes a mission (see the module docstring's decisions).

    Attributes
    ----------
    speed_m_s
        Cruise and hover speed of the ``.plan`` (m/s); ``None``: the fastest leg.
    acceptance_radius_m
        Waypoint acceptance radius (m), param 2 of each ``NAV_WAYPOINT``.
    takeoff
        Start with a ``NAV_TAKEOFF`` to the first waypoint's height.
    finish
        ``"land"`` (``NAV_LAND`` at the last waypoint) or ``"hover"`` (nothing).
    firmware
        ``"px4"``, ``"ardupilot"`` or ``"generic"`` (the ``.plan`` ``firmwareType``).
    """

    speed_m_s: float | None = None
    acceptance_radius_m: float = 0.1
    takeoff: bool = True
    finish: str = "land"
    firmware: str = "px4"

    def __post_init__(self) -> None:
        if self.speed_m_s is not None and not (
            math.isfinite(self.speed_m_s) and self.speed_m_s > 0
        ):
            raise InputError(f"mission speed must be > 0 m/s, got {self.speed_m_s!r}")
        r = self.acceptance_radius_m
        if not (math.isfinite(r) and r > 0):
            raise InputError(f"mission acceptance radius must be > 0 m, got {r!r}")
        if self.finish not in ("land", "hover"):
            raise InputError(f"mission finish must be 'land' or 'hover', got {self.finish!r}")
        if self.firmware not in FIRMWARE:
            raise InputError(
                f"mission firmware must be one of {', '.join(FIRMWARE)}, got {self.firmware!r}"
            )


@dataclass(frozen=True)
class MissionItem:
    """One MAVLink mission item: ``command``, ``frame`` and its seven params."""

    command: int
    frame: int
    params: tuple[float, float, float, float, float, float, float]


def parse_origin(text: str, option: str = "--origin") -> GeodeticOrigin:
    """The origin of ``"LAT,LON,ALT"`` (degrees, degrees, metres; ALT may be left out: 0).

    Raises
    ------
    InputError
        Text that is not two or three finite numbers in range, naming ``option``.
    """
    parts = [p.strip() for p in str(text).split(",")]
    try:
        values = [float(p) for p in parts]
        if len(values) not in (2, 3):
            raise ValueError(f"{len(values)} values")
        return GeodeticOrigin(*values)
    except ValueError as exc:
        raise InputError(
            f"{option}: expected LAT,LON,ALT (degrees north, degrees east, metres), "
            f"e.g. 46.5191,6.5668,372, got {text!r} ({exc})"
        ) from None


def mission_format(path: PathLike, format: str | None = None) -> str:
    """The format of ``path``: ``format`` if given, else from the file name's ending."""
    if format is not None:
        if format not in set(FORMATS.values()):
            raise InputError(
                f"{path}: unknown mission format {format!r}; "
                f"choose from {', '.join(sorted(set(FORMATS.values())))}"
            )
        return format
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        raise InputError(
            f"{path}: cannot tell the mission format from {suffix or 'no extension'!r}; "
            f"use one of {', '.join(FORMATS)}"
        )
    return FORMATS[suffix]


def check_target(path: PathLike, format: str | None, origin: GeodeticOrigin | None) -> str:
    """The format of ``path`` (see :func:`mission_format`), refusing a geodetic format
    without an origin; call it before planning to fail early."""
    fmt = mission_format(path, format)
    if fmt in GEODETIC and origin is None:
        raise InputError(
            f"{path}: a {fmt} mission needs the geodetic origin of the local frame; "
            f"give --origin LAT,LON,ALT (degrees, degrees, metres)"
        )
    return fmt


def write_mission(
    path: PathLike,
    t: ArrayLike,
    xyz: ArrayLike,
    origin: GeodeticOrigin | None = None,
    format: str | None = None,
    *,
    options: MissionOptions | None = None,
) -> str:
    """Write waypoints as a mission file, atomically; returns the format written.

    Parameters
    ----------
    path
        The file; its ending chooses the format unless ``format`` is given.
    t
        ``(n,)`` waypoint times (s), non-decreasing.
    xyz
        ``(n, 3)`` waypoints in the local frame (m; x east, y north, z up, z >= 0).
    origin
        WGS 84 position of the local origin; required by ``plan``, ``waypoints``, ``geojson``.
    format
        ``"plan"``, ``"waypoints"``, ``"geojson"`` or ``"csv"``.
    options
        Speeds, acceptance radius, take-off and finish (default :class:`MissionOptions`).

    Raises
    ------
    InputError
        See the module docstring; ``path`` is then left as it was.
    """
    fmt = check_target(path, format, origin)
    times, points = _checked(path, t, xyz)
    if fmt == "csv":
        write_waypoints(path, times, points)
        return fmt
    assert origin is not None  # check_target refused otherwise
    opts = options or MissionOptions()
    if fmt == "geojson":
        text = _dumps(_geojson(times, points, origin))
    else:
        items = mission_items(times, points, origin, opts, where=str(path))
        text = _dumps(_plan(items, origin, opts)) if fmt == "plan" else _wpl(items, origin)
    atomic_write_text(path, text)
    return fmt


def drone_path(path: PathLike, drone: int, count: int) -> Path:
    """The file of drone ``drone`` (0-based) of ``count``: ``path`` itself for one drone,
    else ``NAME.drone<drone + 1>.EXT`` beside it (``mi.plan`` -> ``mi.drone2.plan``)."""
    p = Path(path)
    if count == 1:
        return p
    return p.with_name(f"{p.stem}.drone{drone + 1}{p.suffix}")


def write_fleet(
    path: PathLike,
    plans: Sequence[Any],
    origin: GeodeticOrigin | None = None,
    format: str | None = None,
    *,
    options: MissionOptions | None = None,
) -> list[Path]:
    """Write each plan (objects with ``t (n,)`` and ``path (n, 3)``) as a mission file,
    named by :func:`drone_path`; every plan is checked before the first file is written.
    Returns the files written."""
    fmt = check_target(path, format, origin)
    targets = [drone_path(path, k, len(plans)) for k in range(len(plans))]
    opts = options or MissionOptions()
    for target, plan in zip(targets, plans, strict=True):
        times, points = _checked(target, plan.t, plan.path)
        if fmt in GEODETIC and fmt != "geojson":
            assert origin is not None
            mission_items(times, points, origin, opts, where=str(target))
    for target, plan in zip(targets, plans, strict=True):
        write_mission(target, plan.t, plan.path, origin, fmt, options=opts)
    return targets


def _checked(path: PathLike, t: ArrayLike, xyz: ArrayLike) -> tuple[Array, Array]:
    times = np.asarray(t, dtype=float)
    points = np.asarray(xyz, dtype=float)
    if times.ndim != 1 or times.size == 0 or points.shape != (times.size, 3):
        raise InputError(
            f"{path}: waypoints need t (n,) and xyz (n, 3) with n >= 1, "
            f"got {times.shape} and {points.shape}"
        )
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(points))):
        raise InputError(f"{path}: waypoints must be finite numbers")
    back = np.flatnonzero(np.diff(times) < 0)
    if back.size:
        k = int(back[0]) + 1
        raise InputError(
            f"{path}: waypoint {k} at t = {times[k]!r} s is earlier than the one before"
        )
    low = np.flatnonzero(points[:, 2] < 0)
    if low.size:
        raise InputError(
            f"{path}: waypoint {int(low[0])} has z = {points[low[0], 2]!r} m, below ground"
        )
    return times, points


def _stops(times: Array, points: Array, where: str) -> tuple[list[int], list[float], list[float]]:
    """Indices of the distinct waypoints, each one's hold (s) and incoming leg speed (m/s)."""
    keep, hold, speed = [0], [0.0], [math.nan]
    for k in range(1, len(times)):
        dist = float(np.linalg.norm(points[k] - points[keep[-1]]))
        dt = float(times[k] - times[k - 1])
        if dist <= POSITION_TOL:
            hold[-1] += dt
            continue
        if dt <= 0:
            raise InputError(
                f"{where}: waypoints {k - 1} and {k} are {dist:.3g} m apart at the same time"
            )
        keep.append(k)
        hold.append(0.0)
        speed.append(dist / dt)
    return keep, hold, speed


def _item(command: int, frame: int, params: Sequence[float]) -> MissionItem:
    p = [float(v) for v in params]
    return MissionItem(command, frame, (p[0], p[1], p[2], p[3], p[4], p[5], p[6]))


def mission_items(
    t: ArrayLike,
    xyz: ArrayLike,
    origin: GeodeticOrigin,
    options: MissionOptions | None = None,
    where: str = "mission",
) -> list[MissionItem]:
    """The MAVLink items (home excluded) that fly ``(t, xyz)``; see the module decisions.

    Parameters
    ----------
    t, xyz
        ``(n,)`` waypoint times (s) and ``(n, 3)`` local positions (m).
    origin
        WGS 84 position of the local origin.
    options
        See :class:`MissionOptions`.
    where
        Name of the target, for error messages.
    """
    opts = options or MissionOptions()
    times, points = _checked(where, t, xyz)
    keep, hold, speed = _stops(times, points, where)
    lat, lon, h = enu_to_geodetic(points[keep], origin)
    alt = h - origin.alt_m
    nan, rel = math.nan, FRAME_GLOBAL_RELATIVE_ALT
    items: list[MissionItem] = []
    if opts.takeoff:
        items.append(_item(NAV_TAKEOFF, rel, (0, 0, 0, nan, lat[0], lon[0], alt[0])))
    current = math.nan
    for j in range(len(keep)):
        if j > 0 and not abs(speed[j] - current) <= SPEED_TOL:
            current = round(speed[j], 6)
            items.append(_item(DO_CHANGE_SPEED, FRAME_MISSION, (1, current, -1, 0, 0, 0, 0)))
        radius = opts.acceptance_radius_m
        items.append(_item(NAV_WAYPOINT, rel, (hold[j], radius, 0, nan, lat[j], lon[j], alt[j])))
    if opts.finish == "land":
        items.append(_item(NAV_LAND, rel, (0, 0, 0, nan, lat[-1], lon[-1], 0)))
    return items


def _json_number(v: float) -> float | None:
    return None if math.isnan(v) else float(v)


def _plan(
    items: Sequence[MissionItem], origin: GeodeticOrigin, opts: MissionOptions
) -> dict[str, Any]:
    """The QGroundControl plan document."""
    speeds = [i.params[1] for i in items if i.command == DO_CHANGE_SPEED]
    cruise = opts.speed_m_s if opts.speed_m_s is not None else max(speeds, default=1.0)
    saved = []
    for seq, item in enumerate(items, start=1):
        entry: dict[str, Any] = {
            "type": "SimpleItem",
            "autoContinue": True,
            "command": item.command,
            "doJumpId": seq,
            "frame": item.frame,
            "params": [_json_number(p) for p in item.params],
        }
        if item.frame == FRAME_GLOBAL_RELATIVE_ALT:
            entry |= {"AltitudeMode": 1, "Altitude": item.params[6], "AMSLAltAboveTerrain": None}
        saved.append(entry)
    mission = {
        "version": 2,
        "firmwareType": FIRMWARE[opts.firmware],
        "vehicleType": MAV_TYPE_QUADROTOR,
        "cruiseSpeed": cruise,
        "hoverSpeed": cruise,
        "globalPlanAltitudeMode": 1,
        "plannedHomePosition": [origin.lat_deg, origin.lon_deg, origin.alt_m],
        "items": saved,
    }
    return {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "QGroundControl",
        "mission": mission,
        "geoFence": {"version": 2, "circles": [], "polygons": []},
        "rallyPoints": {"version": 2, "points": []},
    }


def _wpl_number(v: float) -> str:
    return "0" if math.isnan(v) else repr(float(v))


def _wpl(items: Sequence[MissionItem], origin: GeodeticOrigin) -> str:
    """The ``QGC WPL 110`` text: home on line 0, then the items."""
    home = _item(
        NAV_WAYPOINT, FRAME_GLOBAL, (0, 0, 0, 0, origin.lat_deg, origin.lon_deg, origin.alt_m)
    )
    lines = ["QGC WPL 110"]
    for seq, item in enumerate([home, *items]):
        cells = [str(seq), "1" if seq == 0 else "0", str(item.frame), str(item.command)]
        cells += [_wpl_number(p) for p in item.params]
        cells.append("1")
        lines.append("\t".join(cells))
    return "\n".join(lines) + "\n"


def _geojson(times: Array, points: Array, origin: GeodeticOrigin) -> dict[str, Any]:
    """The GeoJSON FeatureCollection of the path and its waypoints."""
    lat, lon, h = enu_to_geodetic(points, origin)
    coords = [[float(lon[k]), float(lat[k]), float(h[k])] for k in range(len(times))]
    features: list[dict[str, Any]] = []
    if len(coords) >= 2:
        length = float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))
        features.append(
            {
                "type": "Feature",
                "geometry": {"type": "LineString", "coordinates": coords},
                "properties": {
                    "name": "planned path",
                    "duration_s": float(times[-1] - times[0]),
                    "length_m": length,
                    "origin_lat_deg": origin.lat_deg,
                    "origin_lon_deg": origin.lon_deg,
                    "origin_alt_m": origin.alt_m,
                },
            }
        )
    for k, c in enumerate(coords):
        x, y, z = (float(v) for v in points[k])
        features.append(
            {
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": c},
                "properties": {"index": k, "t_s": float(times[k]), "x_m": x, "y_m": y, "z_m": z},
            }
        )
    return {"type": "FeatureCollection", "features": features}


def _dumps(document: dict[str, Any]) -> str:
    return json.dumps(document, indent=4, allow_nan=False) + "\n"
