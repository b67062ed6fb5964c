"""The coordinate reference system of the area's grid, given its geodetic origin (via pyproj).

fieldsense works in a local metric frame: x east and y north in metres from the area's
corner. With the WGS 84 position of that corner (``--origin LAT,LON,ALT``), the frame is
written to GIS files as a **local transverse Mercator** projection: WGS 84, natural origin
at the corner (``lat_0``, ``lon_0``), scale factor 1, no false easting or northing. Its
easting and northing are then the area's ``x`` and ``y`` directly, so the grid needs no
resampling, and they differ from the local east-north-up tangent plane (in which logs are
read, :mod:`fieldsense.geometry.geodesy`) by a few parts in 10^9 of the distance at field
scale (``tests/test_io_gis.py`` measures the difference over a 2 km square).

A UTM zone was not chosen: its grid is rotated against true north by the meridian
convergence (up to about 2 degrees inside a zone), so the area's rows would have to be
resampled onto it. The altitude of the origin is kept as an attribute (the CRS is 2-D).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from fieldsense.errors import InputError
from fieldsense.geometry.geodesy import GeodeticOrigin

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
    conversion = TransverseMercatorConversion(
        latitude_natural_origin=origin.lat_deg,
        longitude_natural_origin=origin.lon_deg,
        false_easting=0.0,
        false_northing=0.0,
        scale_factor_natural_origin=1.0,
    )
    return ProjectedCRS(conversion=conversion, geodetic_crs=CRS("EPSG:4326"), name=NAME)


def grid_mapping(origin: GeodeticOrigin) -> dict[str, Any]:
    """CF-1.8 grid-mapping attributes of :func:`local_crs` (with ``crs_wkt`` for GDAL)."""
    attrs: dict[str, Any] = dict(local_crs(origin).to_cf())
    attrs["origin_altitude_m"] = float(origin.alt_m)
    return attrs
