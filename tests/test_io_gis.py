"""GIS-ready outputs (issue 9, item 8): CF-1.8 attributes, and a CRS with ``--origin``.

Oracles: the CF-1.8 conventions document (attribute names and the standard names of the CF
standard name table) read back with xarray; GDAL (through rasterio, which bundles it) for
what GIS software sees: the georeferencing of ``NETCDF:file:mean`` and the CRS of a
GeoTIFF; pyproj's inverse projection against this package's own ENU geodesy
(:mod:`fieldsense.geometry.geodesy`, tested against closed forms in ``test_geodesy``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from fieldsense.geometry.area import Area
from fieldsense.geometry.geodesy import GeodeticOrigin, geodetic_to_enu
from fieldsense.io.crs import local_crs
from fieldsense.io.geotiff import write_geotiff
from fieldsense.io.rasters import write_fields

rasterio = pytest.importorskip("rasterio")
ORIGIN = GeodeticOrigin(46.5191, 6.5668, 372.0)
AREA = Area((3.0, 2.0), 0.5)  # 6 x 4 cells


def fields() -> dict[str, np.ndarray]:
    y, x = np.meshgrid(AREA.y, AREA.x, indexing="ij")
    return {"mean": 20.0 + x + 10 * y, "std": np.full(AREA.shape, 0.5)}


def test_netcdf_carries_cf_attributes(tmp_path: Path) -> None:
    path = tmp_path / "f.nc"
    write_fields(path, AREA, fields(), attrs={"title": "t"})
    with xr.open_dataset(path) as ds:
        assert ds.attrs["Conventions"] == "CF-1.8"
        assert "written by fieldsense" in ds.attrs["history"]
        for axis in ("x", "y"):
            a = ds[axis].attrs
            assert (a["axis"], a["units"]) == (axis.upper(), "m")
            assert a["standard_name"] == f"projection_{axis}_coordinate"
        assert ds["mean"].attrs == {
            "units": "degC",
            "long_name": "posterior mean of the field",
            "standard_name": "surface_temperature",
        }
        assert ds["std"].attrs["standard_name"] == "surface_temperature standard_error"
        assert "grid_mapping" not in ds["mean"].attrs  # no origin, no CRS
    write_fields(path, AREA, {"count": np.ones(AREA.shape)}, units={"count": "1"})
    with xr.open_dataset(path) as ds:
        assert "standard_name" not in ds["count"].attrs  # not a temperature: no CF name
        assert ds["count"].attrs["long_name"] == "number of image pixels averaged in the cell"


def test_gdal_georeferences_the_netcdf(tmp_path: Path) -> None:
    """GDAL's netCDF driver places the grid from x and y, and with an origin reads the CRS."""
    path = tmp_path / "f.nc"
    write_fields(path, AREA, fields(), origin=ORIGIN)
    with rasterio.open(f"NETCDF:{path}:mean") as src:
        assert tuple(src.bounds) == pytest.approx((0.0, 0.0, 3.0, 2.0), abs=1e-9)
        assert src.crs is not None
        from pyproj import CRS

        assert CRS.from_wkt(src.crs.to_wkt()).equals(local_crs(ORIGIN))
        top_left = src.read(1)[0, 0]  # GDAL rows run from the north
    assert top_left == pytest.approx(fields()["mean"][-1, 0])
    with xr.open_dataset(path) as ds:
        assert ds["mean"].attrs["grid_mapping"] == "crs"
        assert ds["crs"].attrs["grid_mapping_name"] == "transverse_mercator"
        assert ds["crs"].attrs["latitude_of_projection_origin"] == ORIGIN.lat_deg
        assert ds["crs"].attrs["origin_altitude_m"] == ORIGIN.alt_m


def test_geotiff_crs_is_seen_by_rasterio(tmp_path: Path) -> None:
    path = tmp_path / "f.tif"
    write_geotiff(path, AREA, fields(), origin=ORIGIN)
    with rasterio.open(path) as src:
        from pyproj import CRS

        assert CRS.from_wkt(src.crs.to_wkt()).equals(local_crs(ORIGIN))
        assert tuple(src.bounds) == pytest.approx((0.0, 0.0, 3.0, 2.0), abs=1e-9)
    write_geotiff(path, AREA, fields())
    with rasterio.open(path) as src:
        assert src.crs is None  # no origin: the local frame, no CRS claimed


@pytest.mark.parametrize("lat", [0.0, 46.5, 70.0])
@pytest.mark.parametrize("alt", [0.0, 500.0])
def test_the_map_lands_where_the_logs_put_it(lat: float, alt: float) -> None:
    """Grid points within 1 km of the origin, through the CRS to WGS 84 and into the ENU frame
    of the logs at the origin's altitude: within the 0.5 mm that io.crs documents."""
    from pyproj import Transformer

    origin = GeodeticOrigin(lat, 6.5, alt)
    g = np.linspace(-1000.0, 1000.0, 21)
    x, y = (c.ravel() for c in np.meshgrid(g, g))
    keep = np.hypot(x, y) <= 1000.0
    lon, la = Transformer.from_crs(local_crs(origin), "EPSG:4326", always_xy=True).transform(
        x[keep], y[keep]
    )
    enu = geodetic_to_enu(la, lon, np.full(la.size, alt), origin)
    assert np.max(np.hypot(enu[:, 0] - x[keep], enu[:, 1] - y[keep])) < 5e-4  # m


def test_score_netcdf_gets_cf_attributes(tmp_path: Path) -> None:
    """Files written outside write_fields (the score's estimate.nc) get them through apply_cf."""
    from fieldsense.io.rasters import apply_cf

    ds = xr.Dataset(
        {"mean": (("y", "x"), fields()["mean"], {"units": "degC"})},
        coords={"x": ("x", AREA.x, {"units": "m"}), "y": ("y", AREA.y, {"units": "m"})},
    )
    apply_cf(ds).to_netcdf(tmp_path / "s.nc")
    with xr.open_dataset(tmp_path / "s.nc") as back:
        assert back.attrs["Conventions"] == "CF-1.8"
        assert (back["x"].attrs["axis"], back["y"].attrs["axis"]) == ("X", "Y")
        assert back["mean"].attrs["standard_name"] == "surface_temperature"
        assert back["mean"].attrs["long_name"] == "posterior mean of the field"
