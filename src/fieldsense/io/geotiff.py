"""Fields on the grid as GeoTIFF, for GIS users (DESIGN section 9), through rasterio.

One band per variable, named by its band description, with a ``units`` tag per band; global
tags carry ``fieldsense_version`` and what the caller passes. Pixels are the area's grid
cells, float32, NaN for no data (also the declared nodata value). The frame is the local
metric one of fieldsense: x east and y north in metres from the area's corner. Without a
geodetic origin no CRS is written; with one (``--origin``), the CRS is the local transverse
Mercator of :mod:`fieldsense.io.crs`, whose easting and northing are x and y. GeoTIFF rows
run from the north, so row 0 of the file is the largest y; :func:`read_geotiff` flips back
to fieldsense's order (row 0 at the smallest y). Files are written into a temporary file
renamed over the target.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from fieldsense._typing import Array
from fieldsense._version import __version__
from fieldsense.errors import InputError
from fieldsense.geometry.area import Area
from fieldsense.geometry.geodesy import GeodeticOrigin
from fieldsense.io.guard import guarded
from fieldsense.io.tables import PathLike, atomic_path


def write_geotiff(
    path: PathLike,
    area: Area,
    variables: Mapping[str, ArrayLike],
    *,
    units: Mapping[str, str] | None = None,
    tags: Mapping[str, str] | None = None,
    origin: GeodeticOrigin | None = None,
) -> None:
    """Write fields ``(ny, nx)`` on ``area``'s grid as bands of a GeoTIFF, atomically.

    Parameters
    ----------
    path
        The ``.tif`` file to write (replaced if it exists).
    area
        The area whose grid the fields are on.
    variables
        Band name to array ``(ny, nx)``, row 0 at the smallest y; bands in this order.
    units
        Band name to units for bands not in degC.
    tags
        Extra global tags (strings).
    origin
        WGS 84 position of the area's corner ``(0, 0)``: the file then carries the CRS of
        :func:`fieldsense.io.crs.local_crs`.

    Raises
    ------
    InputError
        No variables, a variable of the wrong shape, units for an unknown band, or a file that
        cannot be written; ``path`` is then left as it was.
    """
    import rasterio
    from rasterio.transform import Affine

    name, units = str(path), dict(units or {})
    if not variables:
        raise InputError(f"{name}: no variables to write")
    bands = []
    for var, values in variables.items():
        a = np.asarray(values, dtype=float)
        if a.shape != area.shape:
            raise InputError(
                f"{name}: variable {var!r} has shape {a.shape}; the grid needs {area.shape}"
            )
        bands.append((var, a[::-1].astype(np.float32)))
    unknown = sorted(set(units) - set(variables))
    if unknown:
        raise InputError(f"{name}: units given for unknown variables {', '.join(unknown)}")
    ny, nx = area.shape
    res = area.resolution
    profile = {
        "driver": "GTiff", "height": ny, "width": nx, "count": len(bands), "dtype": "float32",
        "nodata": np.nan, "transform": Affine(res, 0.0, 0.0, 0.0, -res, ny * res),
    }  # fmt: skip
    if origin is not None:
        from rasterio.crs import CRS

        from fieldsense.io.crs import local_crs

        profile["crs"] = CRS.from_wkt(local_crs(origin).to_wkt())
    with atomic_path(path) as tmp, rasterio.open(tmp, "w", **profile) as dst:
        for i, (var, a) in enumerate(bands, start=1):
            dst.write(a, i)
            dst.set_band_description(i, var)
            dst.update_tags(i, units=units.get(var, "degC"))
        dst.update_tags(fieldsense_version=__version__, **dict(tags or {}))


def read_geotiff(path: PathLike) -> tuple[dict[str, Array], Array, Array]:
    """Read a GeoTIFF written by :func:`write_geotiff`: ``(bands, x, y)``.

    ``bands`` maps each band's description (``band<i>`` when it has none) to ``(ny, nx)``
    values with row 0 at the smallest y; ``x`` and ``y`` are the increasing cell-centre
    coordinates (m) from the file's transform, which must be north-up without rotation.
    """
    import rasterio
    from rasterio.errors import RasterioError

    where = str(path)
    if not Path(path).is_file():
        raise InputError(f"{where}: no such file")
    try:
        with guarded(where, "GeoTIFF"), rasterio.open(path) as src:
            t = src.transform
            if t.b != 0 or t.d != 0 or t.a <= 0 or t.e >= 0:
                raise InputError(f"{where}: the raster is rotated or not north-up ({tuple(t)[:6]})")
            names = [d or f"band{i}" for i, d in enumerate(src.descriptions, start=1)]
            bands = {n: np.asarray(src.read(i), dtype=float)[::-1] for i, n in enumerate(names, 1)}
            x = t.c + t.a * (np.arange(src.width) + 0.5)
            y = (t.f + t.e * (np.arange(src.height) + 0.5))[::-1]
    except RasterioError as exc:
        raise InputError(f"{where}: not a readable GeoTIFF ({exc})") from None
    return {k: np.ascontiguousarray(v) for k, v in bands.items()}, x, y
