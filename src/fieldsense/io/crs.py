"""The coordinate reference system of the area's grid, given its geodetic origin (via pyproj).

fieldsense works in a local metric frame: x east and y north in metres from the area's
corner. With the WGS 84 position of that corner (``--origin LAT,LON,ALT``), the frame is
written to GIS files as a **local transverse Mercator** projection: WGS 84, natural origin
at the corner (``lat_0``, ``lon_0``), no false easting or northing, and scale factor
``k0 = 1 + alt / R`` (``R = sqrt(M N)``, the Gaussian radius of curvature at ``lat_0``), so
that distances are true at the origin's altitude rather than on the ellipsoid (without it,
they would be short by ``alt / R``: 6.3e-5, 9 cm over 1.4 km at 400 m). Its easting and
northing are then the area's ``x`` and ``y`` directly, so the grid needs no resampling.

Accuracy (decision and measurement): a grid point ``(x, y)`` mapped through this CRS to
latitude and longitude lands within 0.5 mm of where the local east-north-up frame at the
origin's altitude (in which logs are read, :mod:`fieldsense.geometry.geodesy`) puts it, for
points within 1 km of the origin and altitudes up to 500 m (measured: 0.29 mm at the
equator, 0.14 mm at 46.5 degrees, 0.03 mm at 70 degrees for 400 m; 2.2 mm at 3000 m, where
the two radii of curvature differ; ``tests/test_io_gis.py``).

A UTM zone was not chosen: its grid is rotated against true north by the meridian
convergence (up to about 2 degrees inside a zone), so the area's rows would have to be
resampled onto it. The altitude of the origin is kept as an attribute (the CRS is 2-D).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from fieldsense.errors import InputError
from fieldsense.geometry.geodesy import GeodeticOrigin, meridian_radius, prime_vertical_radius

if TYPE_CHECKING:
    from pyproj import CRS

NAME = "fieldsense local transverse Mercator"


def local_crs(origin: GeodeticOrigin) -> CRS:
    """The local transverse Mercator CRS whose origin is ``origin`` (module docstring)."""
    try:
        from pyproj import CRS
        from pyproj.crs import ProjectedCRS
        from pyproj.crs.coordinate_operation import TransverseMercatorConversion
    except ImportError:
        raise InputError(
            "--origin: writing a CRS needs pyproj (pip install 'fieldsense[geo]')"
        ) from None
    radius = math.sqrt(
        float(meridian_radius(origin.lat_deg)[()])
        * float(prime_vertical_radius(origin.lat_deg)[()])
    )
    conversion = TransverseMercatorConversion(
        latitude_natural_origin=origin.lat_deg,
        longitude_natural_origin=origin.lon_deg,
        false_easting=0.0,
        false_northing=0.0,
        scale_factor_natural_origin=1.0 + origin.alt_m / radius,
    )
    return ProjectedCRS(conversion=conversion, geodetic_crs=CRS("EPSG:4326"), name=NAME)


def grid_mapping(origin: GeodeticOrigin) -> dict[str, Any]:
    """CF-1.8 grid-mapping attributes of :func:`local_crs` (with ``crs_wkt`` for GDAL)."""
    attrs: dict[str, Any] = dict(local_crs(origin).to_cf())
    attrs["origin_altitude_m"] = float(origin.alt_m)
    return attrs
