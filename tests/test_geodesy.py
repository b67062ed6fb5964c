"""WGS 84 geodesy against published examples, the ellipsoid's definition and curvature radii.

Oracles:

- IOGP Guidance Note 7-2 (EPSG Geomatics Guidance, "Coordinate Conversions and
  Transformations including Formulas"), worked examples of methods 9602
  (geographic/geocentric) and 9836/9837 (geocentric-geographic/topocentric), also transcribed
  at https://epsg.io/9836-method: the North Sea point 53°48'33.820"N, 2°07'46.380"E,
  h = 73.000 m has WGS 84 geocentric X = 3771793.968 m, Y = 140253.342 m, Z = 5124304.349 m;
  the topocentric origin 55°N, 5°E, h = 200 m has X0 = 3652755.3058 m,
  Y0 = 319574.6799 m, Z0 = 5201547.3536 m; in that origin's east-north-up frame the point
  is U = -189013.869 m, V = -128642.040 m, W = -4220.171 m. Values are printed to 1 mm
  (0.1 mm for the origin), hence the tolerances.
- The ellipsoid's definition (NIMA TR8350.2, Tables 3.1 and 3.3): a = 6378137 m on the
  equator at the prime meridian, b = 6356752.3142 m at the poles.
- Differential geometry: near the origin, 1 m north is ``1 / (M + h)`` rad of latitude and
  1 m east ``1 / ((N + h) cos lat)`` rad of longitude, with M and N the meridian and prime
  vertical radii of curvature; the next-order term is about ``d / R = 1.6e-7`` relative for
  d = 1 m, hence 1e-6.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fieldsense.geometry.geodesy import (
    WGS84_A,
    GeodeticOrigin,
    ecef_to_enu,
    ecef_to_geodetic,
    enu_to_ecef,
    enu_to_geodetic,
    geodetic_to_ecef,
    geodetic_to_enu,
    meridian_radius,
    prime_vertical_radius,
)

NORTH_SEA = (53 + 48 / 60 + 33.820 / 3600, 2 + 7 / 60 + 46.380 / 3600, 73.0)  # deg, deg, m
NORTH_SEA_ECEF = (3771793.968, 140253.342, 5124304.349)  # m, IOGP GN 7-2
TOPO_ORIGIN = GeodeticOrigin(55.0, 5.0, 200.0)
TOPO_ORIGIN_ECEF = (3652755.3058, 319574.6799, 5201547.3536)  # m, IOGP GN 7-2
NORTH_SEA_ENU = (-189013.869, -128642.040, -4220.171)  # m, IOGP GN 7-2
MM = 1e-3  # examples printed to 1 mm


def test_geodetic_to_ecef_matches_the_iogp_example() -> None:
    got = geodetic_to_ecef(*NORTH_SEA)[0]
    np.testing.assert_allclose(got, NORTH_SEA_ECEF, rtol=0, atol=MM)
    np.testing.assert_allclose(TOPO_ORIGIN.ecef(), TOPO_ORIGIN_ECEF, rtol=0, atol=1e-4)


def test_ecef_to_geodetic_matches_the_iogp_example() -> None:
    lat, lon, h = ecef_to_geodetic(NORTH_SEA_ECEF)
    # 1 mm in the ECEF input is 1e-8 degree (1.1 mm / 111 km per degree) and 1 mm of height
    np.testing.assert_allclose([lat[0], lon[0]], NORTH_SEA[:2], rtol=0, atol=2e-8)
    np.testing.assert_allclose(h[0], NORTH_SEA[2], rtol=0, atol=MM)
    lat0, lon0, h0 = ecef_to_geodetic(TOPO_ORIGIN_ECEF)
    # printed to 0.1 mm: 1e-9 degree (0.11 mm) and 0.1 mm of height
    np.testing.assert_allclose([lat0[0], lon0[0]], [55.0, 5.0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(h0[0], 200.0, rtol=0, atol=1e-4)


def test_topocentric_coordinates_match_the_iogp_example() -> None:
    enu = geodetic_to_enu(*NORTH_SEA, TOPO_ORIGIN)[0]
    np.testing.assert_allclose(enu, NORTH_SEA_ENU, rtol=0, atol=MM)
    np.testing.assert_allclose(ecef_to_enu(NORTH_SEA_ECEF, TOPO_ORIGIN)[0], NORTH_SEA_ENU, atol=MM)
    np.testing.assert_allclose(enu_to_ecef(NORTH_SEA_ENU, TOPO_ORIGIN)[0], NORTH_SEA_ECEF, atol=MM)
    lat, lon, h = enu_to_geodetic([NORTH_SEA_ENU], TOPO_ORIGIN)
    np.testing.assert_allclose([lat[0], lon[0]], NORTH_SEA[:2], rtol=0, atol=2e-8)
    np.testing.assert_allclose(h[0], NORTH_SEA[2], rtol=0, atol=MM)


def test_ellipsoid_definition_points() -> None:
    b = 6356752.3142  # m, NIMA TR8350.2 Table 3.3 (to 0.1 mm)
    np.testing.assert_allclose(geodetic_to_ecef(0.0, 0.0, 0.0)[0], [WGS84_A, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(geodetic_to_ecef(90.0, 0.0, 0.0)[0], [0.0, 0.0, b], atol=1e-4)
    east = geodetic_to_ecef(0.0, 90.0, 10.0)[0]
    np.testing.assert_allclose(east, [0.0, WGS84_A + 10, 0.0], rtol=0, atol=1e-9)
    lat, lon, h = ecef_to_geodetic([[0.0, 0.0, -b - 5.0], [-WGS84_A - 3.0, 0.0, 0.0]])
    np.testing.assert_allclose(lat, [-90.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(np.abs(lon[1]), 180.0)
    np.testing.assert_allclose(h, [5.0, 3.0], atol=1e-4)


def test_round_trip_is_exact_to_rounding_on_and_near_the_earth() -> None:
    rng = np.random.default_rng(0)
    lat = rng.uniform(-89.99, 89.99, 2000)
    lon = rng.uniform(-180.0, 180.0, 2000)
    h = rng.uniform(-500.0, 20_000.0, 2000)  # m: the Dead Sea to well above any drone
    xyz = geodetic_to_ecef(lat, lon, h)
    lat2, lon2, h2 = ecef_to_geodetic(xyz)
    # 1e-8 m: far below the 1 mm the missions need; measured ~3e-9 m
    np.testing.assert_allclose(geodetic_to_ecef(lat2, lon2, h2), xyz, rtol=0, atol=1e-8)
    np.testing.assert_allclose(h2, h, rtol=0, atol=1e-8)


@pytest.mark.parametrize("lat0", [-62.5, 0.0, 46.5191, 78.2])
def test_small_displacements_follow_the_radii_of_curvature(lat0: float) -> None:
    origin = GeodeticOrigin(lat0, 6.5668, 400.0)
    lat, lon, h = enu_to_geodetic([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]], origin)
    m = float(meridian_radius(lat0)) + origin.alt_m
    n = float(prime_vertical_radius(lat0)) + origin.alt_m
    north_m = math.radians(lat[0] - lat0) * m
    east_m = math.radians(lon[1] - origin.lon_deg) * n * math.cos(math.radians(lat0))
    assert north_m == pytest.approx(1.0, rel=1e-6)
    assert east_m == pytest.approx(1.0, rel=1e-6)
    # the tangent plane rises above the ellipsoid by d^2 / 2R: 1 m away, ~7.8e-8 m
    assert np.all(np.abs(h - origin.alt_m) < 1e-6)
    assert np.all(h - origin.alt_m > 0)


def test_enu_axes_point_east_north_and_up() -> None:
    origin = GeodeticOrigin(0.0, 0.0, 0.0)  # at (a, 0, 0): east is +Y, north +Z, up +X
    np.testing.assert_allclose(origin.rotation(), [[0, 1, 0], [0, 0, 1], [1, 0, 0]], atol=1e-15)
    np.testing.assert_allclose(enu_to_ecef([[1.0, 2.0, 3.0]], origin)[0], [WGS84_A + 3, 1, 2])


@pytest.mark.parametrize(
    "values", [(91.0, 0.0, 0.0), (0.0, 181.0, 0.0), (math.nan, 0.0, 0.0), (0.0, 0.0, math.inf)]
)
def test_origin_refuses_out_of_range_values(values: tuple[float, float, float]) -> None:
    with pytest.raises(ValueError, match=r"latitude|longitude|finite"):
        GeodeticOrigin(*values)
