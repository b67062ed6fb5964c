"""Mission files read back by their own tools: pymavlink for ``QGC WPL 110``, JSON for the
QGroundControl plan and GeoJSON; positions converted back to the local frame.

The round trip must reach 1 mm (the issue's figure); the conversions are exact, so the tests
hold them to 1e-6 m, a thousand times tighter, and a wrong axis, sign or datum would miss
by metres. Expected commands and frames are MAVLink's ``MAV_CMD`` / ``MAV_FRAME`` numbers
(https://mavlink.io/en/messages/common.html) and the plan layout is QGroundControl's
(https://docs.qgroundcontrol.com/master/en/qgc-dev-guide/file_formats/plan.html).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import ArrayLike
from pymavlink import mavwp

from fieldsense.config import Config
from fieldsense.errors import InputError
from fieldsense.geometry.geodesy import GeodeticOrigin, geodetic_to_enu
from fieldsense.geometry.poses import Poses
from fieldsense.io.missions import (
    MissionOptions,
    check_target,
    mission_format,
    mission_items,
    parse_origin,
    write_mission,
)
from fieldsense.io.tables import read_waypoints
from fieldsense.planning.mission import plan_mission

# EPFL, Lausanne (where the paper's testbed is), ground at 372 m: an arbitrary real place
ORIGIN = GeodeticOrigin(46.5191, 6.5668, 372.0)
TAKEOFF, WAYPOINT, LAND, SPEED = 22, 16, 21, 178
EXACT = 1e-6  # m; see the module docstring

# a small setting (2 x 2 m) with the default physics, as in tests/test_planners.py
SMALL = Config().with_values(
    area={"size": (2.0, 2.0), "resolution": 0.1, "flight_region": ((0.3, 0.3), (1.7, 1.7))},
    platform={"start": (1.0, 1.0), "budget_s": 20.0},
    sensor={"rate_hz": 5.0},
)


@pytest.fixture(scope="module")
def planned() -> tuple[np.ndarray, np.ndarray]:
    """A fixed-grid plan: waypoints (t, xyz) flown at the platform speed."""
    plan = plan_mission(SMALL, "grid", nodes=Poses.nadir(np.zeros((0, 2)), 1.8)).plan
    return plan.t, plan.path


def _local(lat: ArrayLike, lon: ArrayLike, alt_rel: ArrayLike) -> np.ndarray:
    """Local positions of relative-altitude items (heights above the origin's altitude)."""
    return geodetic_to_enu(lat, lon, np.asarray(alt_rel) + ORIGIN.alt_m, ORIGIN)


def test_waypoint_file_loads_with_pymavlink_and_converts_back(
    tmp_path: Path, planned: tuple[np.ndarray, np.ndarray]
) -> None:
    t, xyz = planned
    path = tmp_path / "plan.waypoints"
    assert write_mission(path, t, xyz, ORIGIN) == "waypoints"
    assert path.read_text().splitlines()[0] == "QGC WPL 110"
    loader = mavwp.MAVWPLoader()
    n = loader.load(str(path))
    items = [loader.wp(i) for i in range(n)]
    home = items[0]
    assert (home.seq, home.current, home.frame, home.command) == (0, 1, 0, WAYPOINT)
    assert (home.x, home.y, home.z) == (ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m)
    commands = [w.command for w in items[1:]]
    assert commands[0] == TAKEOFF
    assert commands[-1] == LAND
    nav = [w for w in items if w.command == WAYPOINT and w.seq > 0]
    assert len(nav) == len(t)  # the grid plan has no repeated position
    assert all(w.frame == 3 and w.autocontinue == 1 for w in nav)  # GLOBAL_RELATIVE_ALT
    back = _local(*(np.array([getattr(w, k) for w in nav]) for k in "xyz"))
    np.testing.assert_allclose(back, xyz, rtol=0, atol=EXACT)
    takeoff = items[1]
    np.testing.assert_allclose(_local([takeoff.x], [takeoff.y], [takeoff.z])[0], xyz[0], atol=EXACT)
    assert [w.seq for w in items] == list(range(n))


def test_speed_changes_fly_the_planned_speed(
    tmp_path: Path, planned: tuple[np.ndarray, np.ndarray]
) -> None:
    t, xyz = planned
    path = tmp_path / "plan.txt"  # .txt is also a waypoint file
    write_mission(path, t, xyz, ORIGIN)
    loader = mavwp.MAVWPLoader()
    items = [loader.wp(i) for i in range(loader.load(str(path)))]
    speeds = [w for w in items if w.command == SPEED]
    # the fixed grid flies every leg at the platform speed: one speed command, 0.3 m/s
    assert len(speeds) == 1
    s = speeds[0]
    assert (s.frame, s.param1, s.param3) == (2, 1.0, -1.0)  # MISSION frame, ground speed
    assert s.param2 == pytest.approx(SMALL.platform.speed, abs=1e-6)
    # it follows the first waypoint, so it governs every leg
    assert items[s.seq - 1].command == WAYPOINT
    assert items[s.seq - 2].command == TAKEOFF


def test_holds_and_speed_changes_of_a_hand_made_path() -> None:
    t = [0.0, 2.0, 5.0, 6.0, 8.0]
    # 1 m in 2 s (0.5 m/s), held from t = 2 to 6 s (4 s), then 0.5 m in 2 s (0.25 m/s)
    xyz: list[list[float]] = [[0, 0, 1], [1, 0, 1], [1, 0, 1], [1, 0, 1], [1, 0.5, 1]]
    items = mission_items(t, xyz, ORIGIN, MissionOptions(acceptance_radius_m=0.05))
    kinds = [i.command for i in items]
    assert kinds == [TAKEOFF, WAYPOINT, SPEED, WAYPOINT, SPEED, WAYPOINT, LAND]
    assert [i.params[1] for i in items if i.command == SPEED] == [0.5, 0.25]
    nav = [i for i in items if i.command == WAYPOINT]
    assert [i.params[0] for i in nav] == [0.0, 4.0, 0.0]  # hold (s) at the repeated point
    assert all(i.params[1] == 0.05 and math.isnan(i.params[3]) for i in nav)
    hover = mission_items(t, xyz, ORIGIN, MissionOptions(takeoff=False, finish="hover"))
    assert [i.command for i in hover] == [WAYPOINT, SPEED, WAYPOINT, SPEED, WAYPOINT]


def test_plan_file_has_the_qgroundcontrol_schema(
    tmp_path: Path, planned: tuple[np.ndarray, np.ndarray]
) -> None:
    t, xyz = planned
    path = tmp_path / "flight.plan"
    write_mission(path, t, xyz, ORIGIN, options=MissionOptions(speed_m_s=0.3, firmware="px4"))
    doc = json.loads(path.read_text())
    assert (doc["fileType"], doc["version"], doc["groundStation"]) == ("Plan", 1, "QGroundControl")
    assert doc["geoFence"] == {"version": 2, "circles": [], "polygons": []}
    assert doc["rallyPoints"] == {"version": 2, "points": []}
    mission = doc["mission"]
    assert mission["version"] == 2
    assert (mission["firmwareType"], mission["vehicleType"]) == (12, 2)  # PX4, quadrotor
    assert mission["cruiseSpeed"] == mission["hoverSpeed"] == 0.3
    assert mission["plannedHomePosition"] == [ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m]
    items = mission["items"]
    assert all(i["type"] == "SimpleItem" and i["autoContinue"] is True for i in items)
    assert [i["doJumpId"] for i in items] == list(range(1, len(items) + 1))
    assert all(len(i["params"]) == 7 for i in items)
    nav = [i for i in items if i["command"] == WAYPOINT]
    assert all(i["frame"] == 3 and i["AltitudeMode"] == 1 for i in nav)
    assert all(i["params"][3] is None for i in nav)  # yaw NaN is written as null
    assert all(i["Altitude"] == i["params"][6] for i in nav)
    lat, lon, alt = (np.array([i["params"][k] for i in nav]) for k in (4, 5, 6))
    np.testing.assert_allclose(_local(lat, lon, alt), xyz, rtol=0, atol=EXACT)
    # the same items as the waypoint file
    same = mission_items(t, xyz, ORIGIN, MissionOptions(speed_m_s=0.3))
    assert [(i["command"], i["frame"]) for i in items] == [(m.command, m.frame) for m in same]


def test_geojson_is_a_feature_collection_in_lon_lat_order(
    tmp_path: Path, planned: tuple[np.ndarray, np.ndarray]
) -> None:
    t, xyz = planned
    path = tmp_path / "path.geojson"
    write_mission(path, t, xyz, ORIGIN)
    doc = json.loads(path.read_text())
    assert doc["type"] == "FeatureCollection"
    kinds = [f["geometry"]["type"] for f in doc["features"]]
    assert kinds == ["LineString"] + ["Point"] * len(t)
    assert all(
        f["type"] == "Feature" and isinstance(f["properties"], dict) for f in doc["features"]
    )
    line = np.array(doc["features"][0]["geometry"]["coordinates"])
    assert line.shape == (len(t), 3)
    # RFC 7946: [longitude, latitude, altitude]; the area is a few metres from the origin
    assert np.all(np.abs(line[:, 0] - ORIGIN.lon_deg) < 1e-3)
    assert np.all(np.abs(line[:, 1] - ORIGIN.lat_deg) < 1e-3)
    np.testing.assert_allclose(
        geodetic_to_enu(line[:, 1], line[:, 0], line[:, 2], ORIGIN), xyz, atol=EXACT
    )
    points = doc["features"][1:]
    assert [p["properties"]["t_s"] for p in points] == [float(v) for v in t]
    assert [p["properties"]["index"] for p in points] == list(range(len(t)))
    np.testing.assert_allclose([p["properties"]["z_m"] for p in points], xyz[:, 2])
    single = tmp_path / "one.geojson"
    write_mission(single, [0.0], [[1.0, 1.0, 1.8]], ORIGIN)  # one position: no LineString
    assert [f["geometry"]["type"] for f in json.loads(single.read_text())["features"]] == ["Point"]


def test_csv_stays_the_local_waypoints_table(
    tmp_path: Path, planned: tuple[np.ndarray, np.ndarray]
) -> None:
    t, xyz = planned
    path = tmp_path / "plan.csv"
    assert write_mission(path, t, xyz, None) == "csv"  # no origin needed
    got_t, got_xyz = read_waypoints(path)
    np.testing.assert_array_equal(got_t, t)
    np.testing.assert_array_equal(got_xyz, xyz)


@pytest.mark.parametrize("name", ["a.plan", "a.waypoints", "a.geojson"])
def test_geodetic_formats_without_origin_are_refused_and_nothing_is_written(
    tmp_path: Path, name: str
) -> None:
    path = tmp_path / name
    path.write_text("old", encoding="utf-8")
    with pytest.raises(InputError, match=r"--origin LAT,LON,ALT") as err:
        write_mission(path, [0.0, 1.0], [[0.0, 0.0, 1.0], [0.3, 0.0, 1.0]], None)
    assert "\n" not in str(err.value)
    assert name in str(err.value)
    assert path.read_text(encoding="utf-8") == "old"


def test_bad_paths_and_formats_are_refused(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"\.kml.*\.plan"):
        mission_format(tmp_path / "a.kml")
    with pytest.raises(InputError, match="unknown mission format 'kml'"):
        mission_format(tmp_path / "a.plan", "kml")
    assert mission_format(tmp_path / "A.PLAN") == "plan"
    assert mission_format(tmp_path / "x.out", "geojson") == "geojson"
    # the check the command line runs before planning
    assert check_target(tmp_path / "a.csv", None, None) == "csv"
    assert check_target(tmp_path / "a.txt", None, ORIGIN) == "waypoints"
    with pytest.raises(InputError, match="--origin"):
        check_target(tmp_path / "a.csv", "geojson", None)
    cases: list[tuple[list[float], list[list[float]], str]] = [
        ([0.0, 1.0], [[0, 0, 1]], "xyz \\(n, 3\\)"),
        ([1.0, 0.0], [[0, 0, 1], [1, 0, 1]], "earlier"),
        ([0.0, 1.0], [[0, 0, 1], [1, 0, -0.5]], "below ground"),
        ([0.0, 0.0], [[0, 0, 1], [1, 0, 1]], "same time"),
        ([0.0, math.nan], [[0, 0, 1], [1, 0, 1]], "finite"),
    ]
    for t, xyz, message in cases:
        with pytest.raises(InputError, match=message):
            write_mission(tmp_path / "bad.waypoints", t, xyz, ORIGIN)
    assert not (tmp_path / "bad.waypoints").exists()
    with pytest.raises(InputError, match="acceptance radius"):
        MissionOptions(acceptance_radius_m=0.0)
    with pytest.raises(InputError, match="finish"):
        MissionOptions(finish="rtl")


def test_parse_origin() -> None:
    assert parse_origin("46.5191, 6.5668, 372") == ORIGIN
    assert parse_origin("-33.9,151.2") == GeodeticOrigin(-33.9, 151.2, 0.0)
    for text in ("46.5", "a,b,c", "95,0,0", "0,200,0", "1,2,3,4"):
        with pytest.raises(InputError, match=r"^--origin: expected LAT,LON,ALT") as err:
            parse_origin(text)
        assert "\n" not in str(err.value)
