"""WGS 84 geodesy: our local east-north-up frame <-> latitude, longitude and height.

fieldsense works in a local Cartesian frame in metres, x east, y north, z up (DESIGN
section 2). To fly a plan with an autopilot that navigates in latitude and longitude, that
frame is tied to the Earth by a :class:`GeodeticOrigin`: the latitude, longitude and
altitude of the point ``(0, 0, 0)``. The local frame is then the **topocentric** (ENU) frame
of that origin: x along the local east, y along the local north, both tangent to the
ellipsoid at the origin, z along the ellipsoid normal (EPSG method 9837, "Geographic /
topocentric conversions", IOGP Guidance Note 7-2). The conversions are exact, through
Earth-centred Earth-fixed (ECEF) Cartesian coordinates; nothing is approximated as a flat
Earth or a sphere:

    geodetic (lat, lon, h) -> ECEF       closed form (EPSG method 9602)
    ECEF -> ENU                          a rotation about the origin (EPSG method 9836)
    ENU -> ECEF                          its transpose
    ECEF -> geodetic                     Heikkinen's closed form (below)

ECEF to geodetic uses the exact closed-form solution of M. Heikkinen (1982),
"Geschlossene Formeln zur Berechnung räumlicher geodätischer Koordinaten aus
rechtwinkligen Koordinaten", Zeitschrift für Vermessungswesen 107, 207-211, in the
presentation of J. Zhu (1994), "Conversion of Earth-centered Earth-fixed coordinates to
geodetic coordinates", IEEE Trans. Aerospace and Electronic Systems 30(3), 957-961. It
solves the quartic of the foot point exactly; on and near the Earth's surface its round
trip is exact to rounding (tests/test_geodesy.py measures below 1e-8 m).

Heights ``h`` are heights along the ellipsoid normal. Only height *differences* matter for
the local frame: an origin altitude given above mean sea level instead of above the
ellipsoid (a geoid undulation of up to ~100 m) changes horizontal positions by at most
``100 m / 6.4e6 m`` of their distance from the origin, 0.06 mm over 4 m.

The WGS 84 constants are those of NIMA TR8350.2 (3rd ed., 2000), Table 3.1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from fieldsense._typing import Array

WGS84_A = 6378137.0
"""Semi-major axis a (m), NIMA TR8350.2 Table 3.1."""
WGS84_F = 1.0 / 298.257223563
"""Flattening f, NIMA TR8350.2 Table 3.1."""
WGS84_B = WGS84_A * (1.0 - WGS84_F)
"""Semi-minor axis b = a (1 - f) (m), 6356752.3142 m."""
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
"""First eccentricity squared e^2 = 2 f - f^2 = (a^2 - b^2) / a^2."""
WGS84_EP2 = (WGS84_A**2 - WGS84_B**2) / WGS84_B**2
"""Second eccentricity squared e'^2 = (a^2 - b^2) / b^2."""


@dataclass(frozen=True)
class GeodeticOrigin:
    """The WGS 84 position of the local frame's origin ``(0, 0, 0)``.

    Parameters
    ----------
    lat_deg
        Geodetic latitude in degrees, in ``[-90, 90]``.
    lon_deg
        Longitude in degrees east of Greenwich, in ``[-180, 180]``.
    alt_m
        Altitude of the origin (the ground of the area) in metres. Heights in the local frame
        are measured from it; see the module docstring on its datum.

    Raises
    ------
    ValueError
        A value that is not finite or out of range.
    """

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0

    def __post_init__(self) -> None:
        values = (self.lat_deg, self.lon_deg, self.alt_m)
        if not all(math.isfinite(float(v)) for v in values):
            raise ValueError(f"geodetic origin must be finite, got {values}")
        if not -90.0 <= self.lat_deg <= 90.0:
            raise ValueError(f"latitude must be in [-90, 90] degrees, got {self.lat_deg!r}")
        if not -180.0 <= self.lon_deg <= 180.0:
            raise ValueError(f"longitude must be in [-180, 180] degrees, got {self.lon_deg!r}")

    def ecef(self) -> Array:
        """ECEF position ``(3,)`` of the origin (m)."""
        return np.asarray(
            geodetic_to_ecef(self.lat_deg, self.lon_deg, self.alt_m)[0], dtype=np.float64
        )

    def rotation(self) -> Array:
        """``(3, 3)`` matrix whose rows are the east, north and up unit vectors in ECEF."""
        lat, lon = math.radians(self.lat_deg), math.radians(self.lon_deg)
        sl, cl = math.sin(lat), math.cos(lat)
        so, co = math.sin(lon), math.cos(lon)
        return np.array(
            [
                [-so, co, 0.0],  # east
                [-sl * co, -sl * so, cl],  # north
                [cl * co, cl * so, sl],  # up
            ]
        )


def prime_vertical_radius(lat_deg: ArrayLike) -> Array:
    """Radius of curvature in the prime vertical ``N = a / sqrt(1 - e^2 sin^2 lat)`` (m)."""
    s = np.sin(np.radians(np.asarray(lat_deg, dtype=float)))
    return np.asarray(WGS84_A / np.sqrt(1.0 - WGS84_E2 * s * s), dtype=float)


def meridian_radius(lat_deg: ArrayLike) -> Array:
    """Radius of curvature in the meridian ``M = a (1 - e^2) / (1 - e^2 sin^2 lat)^1.5`` (m)."""
    s = np.sin(np.radians(np.asarray(lat_deg, dtype=float)))
    return np.asarray(WGS84_A * (1.0 - WGS84_E2) / (1.0 - WGS84_E2 * s * s) ** 1.5, dtype=float)


def geodetic_to_ecef(lat_deg: ArrayLike, lon_deg: ArrayLike, h_m: ArrayLike) -> Array:
    """ECEF positions ``(n, 3)`` (m) of geodetic coordinates (EPSG method 9602).

    ``X = (N + h) cos lat cos lon``, ``Y = (N + h) cos lat sin lon``,
    ``Z = (N (1 - e^2) + h) sin lat``; inputs broadcast to ``(n,)`` (degrees, degrees, m).
    """
    lat, lon, h = np.broadcast_arrays(
        *(np.atleast_1d(np.asarray(v, dtype=float)) for v in (lat_deg, lon_deg, h_m))
    )
    phi, lam = np.radians(lat), np.radians(lon)
    n = prime_vertical_radius(lat)
    return np.column_stack(
        [
            (n + h) * np.cos(phi) * np.cos(lam),
            (n + h) * np.cos(phi) * np.sin(lam),
            (n * (1.0 - WGS84_E2) + h) * np.sin(phi),
        ]
    )


def ecef_to_geodetic(xyz: ArrayLike) -> tuple[Array, Array, Array]:
    """Geodetic ``(lat_deg, lon_deg, h_m)``, each ``(n,)``, of ECEF positions ``(n, 3)`` (m).

    Heikkinen's exact closed form (Zhu 1994, Table 1 of the module docstring's reference),
    valid everywhere except within ~43 km of the Earth's centre.
    """
    p3 = np.atleast_2d(np.asarray(xyz, dtype=float))
    x, y, z = p3[:, 0], p3[:, 1], p3[:, 2]
    a, b, e2, ep2 = WGS84_A, WGS84_B, WGS84_E2, WGS84_EP2
    p = np.hypot(x, y)
    F = 54.0 * b * b * z * z
    G = p * p + (1.0 - e2) * z * z - e2 * (a * a - b * b)
    c = e2 * e2 * F * p * p / G**3
    s = np.cbrt(1.0 + c + np.sqrt(c * c + 2.0 * c))
    k = s + 1.0 + 1.0 / s
    P = F / (3.0 * k * k * G * G)
    Q = np.sqrt(1.0 + 2.0 * e2 * e2 * P)
    r0 = -(P * e2 * p) / (1.0 + Q) + np.sqrt(
        0.5 * a * a * (1.0 + 1.0 / Q) - P * (1.0 - e2) * z * z / (Q * (1.0 + Q)) - 0.5 * P * p * p
    )
    U = np.hypot(p - e2 * r0, z)
    V = np.sqrt((p - e2 * r0) ** 2 + (1.0 - e2) * z * z)
    z0 = b * b * z / (a * V)
    h = U * (1.0 - b * b / (a * V))
    lat = np.degrees(np.arctan2(z + ep2 * z0, p))
    lon = np.degrees(np.arctan2(y, x))
    return lat, lon, h


def ecef_to_enu(xyz: ArrayLike, origin: GeodeticOrigin) -> Array:
    """Local ENU positions ``(n, 3)`` (m) of ECEF positions ``(n, 3)`` (EPSG method 9836)."""
    d = np.atleast_2d(np.asarray(xyz, dtype=float)) - origin.ecef()
    return np.asarray(d @ origin.rotation().T, dtype=float)


def enu_to_ecef(enu: ArrayLike, origin: GeodeticOrigin) -> Array:
    """ECEF positions ``(n, 3)`` (m) of local ENU positions ``(n, 3)`` (m)."""
    local = np.atleast_2d(np.asarray(enu, dtype=float))
    return np.asarray(origin.ecef() + local @ origin.rotation(), dtype=float)


def geodetic_to_enu(
    lat_deg: ArrayLike, lon_deg: ArrayLike, h_m: ArrayLike, origin: GeodeticOrigin
) -> Array:
    """Local ENU positions ``(n, 3)`` (m) of geodetic coordinates; ``h_m`` in the origin's
    datum (heights of the origin's ``alt_m``)."""
    return ecef_to_enu(geodetic_to_ecef(lat_deg, lon_deg, h_m), origin)


def enu_to_geodetic(enu: ArrayLike, origin: GeodeticOrigin) -> tuple[Array, Array, Array]:
    """Geodetic ``(lat_deg, lon_deg, h_m)``, each ``(n,)``, of local ENU positions ``(n, 3)``.

    Examples
    --------
    A point 1 m above the origin is at the origin's latitude and longitude:

    >>> o = GeodeticOrigin(46.5, 6.5, 400.0)
    >>> lat, lon, h = enu_to_geodetic([[0.0, 0.0, 1.0]], o)
    >>> round(float(lat[0]), 9), round(float(lon[0]), 9), round(float(h[0]), 6)
    (46.5, 6.5, 401.0)
    """
    return ecef_to_geodetic(enu_to_ecef(enu, origin))
