"""Fields on the grid in NetCDF (DESIGN section 9), through xarray imported lazily.

A fields file holds coordinates ``x`` and ``y`` (m, cell centres of the area's grid, in
increasing order), optionally ``time`` (s), and variables such as ``truth``, ``mean`` and
``std`` on dims ``(y, x)`` or ``(time, y, x)``, each with a ``units`` attribute (``degC``
unless told otherwise). Global attributes carry what the caller passes (the configuration
text, say) and ``fieldsense_version``. Files are written with the ``netcdf4`` engine (NetCDF-4
format) into a temporary file renamed over the target when complete.

The attributes follow CF-1.8 (``Conventions``): a ``long_name`` on every variable, a
``standard_name`` where CF has one (``projection_x_coordinate`` and
``projection_y_coordinate`` with ``axis`` X and Y; ``surface_temperature`` for a field in
degC, the infrared sensor's quantity, and ``surface_temperature standard_error`` for its
posterior std), ``units``, and a ``history`` line. Times are seconds from the first reading,
with no calendar epoch, so they carry ``long_name`` and ``units`` only. With a geodetic
origin the variables name a grid mapping ``crs`` (:mod:`fieldsense.io.crs`, with
``crs_wkt``), which GDAL and QGIS read as the file's CRS.

Decisions: :func:`read_field` reads one 2-D variable. It accepts coordinates in decreasing
order (as some GIS tools write ``y``) and flips the array so that row 0 is at the smallest
``y``, as everywhere in fieldsense; any other order is refused.
"""

from __future__ import annotations

from collections.abc import Mapping
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from fieldsense._version import __version__
from fieldsense.errors import InputError
from fieldsense.geometry.area import Area
from fieldsense.geometry.geodesy import GeodeticOrigin
from fieldsense.io.guard import one_line
from fieldsense.io.tables import PathLike, atomic_path

if TYPE_CHECKING:
    import xarray as xr

from fieldsense._typing import Array

COORD_TOL = 1e-6
"""Largest difference (m) between a file's coordinates and the area's cell centres."""
DEFAULT_NAMES = ("truth", "mean")
CONVENTIONS = "CF-1.8"
LONG_NAMES = {
    "truth": "true field",
    "mean": "posterior mean of the field",
    "std": "posterior standard deviation of the field",
    "error": "posterior mean minus the true field",
    "count": "number of image pixels averaged in the cell",
}
"""``long_name`` of the variables fieldsense writes (others: their own name)."""
STANDARD_NAMES = {
    "truth": "surface_temperature",
    "mean": "surface_temperature",
    "std": "surface_temperature standard_error",
}
"""CF standard names, used when the variable is in degC (CF standard name table v84)."""


def write_fields(
    path: PathLike,
    area: Area,
    variables: Mapping[str, ArrayLike],
    *,
    time: ArrayLike | None = None,
    attrs: Mapping[str, str | float | np.number[Any]] | None = None,
    units: Mapping[str, str] | None = None,
    origin: GeodeticOrigin | None = None,
) -> None:
    """Write fields on ``area``'s grid to a NetCDF file, atomically.

    Parameters
    ----------
    path
        The ``.nc`` file to write (replaced if it exists).
    area
        The area whose grid the fields are on: coordinates ``x``, ``y`` in metres.
    variables
        Name to array ``(ny, nx)``, or ``(ntime, ny, nx)`` when ``time`` is given.
    time
        ``(ntime,)`` times in seconds for the variables that vary in time.
    attrs
        Global attributes, strings or numbers.
    units
        Name to units for variables not in degC (``std`` in degC, a variance in degC^2).
    origin
        WGS 84 position of the area's corner ``(0, 0)``: the file then carries the grid
        mapping of :func:`fieldsense.io.crs.local_crs`.

    Raises
    ------
    InputError
        A variable of the wrong shape, a reserved name, an attribute that is not a string or a
        number, or a file that cannot be written; ``path`` is then left as it was.
    """
    ds = _dataset(str(path), area, variables, time, attrs or {}, units or {})
    if origin is not None:
        from fieldsense.io.crs import grid_mapping

        ds["crs"] = ((), np.int32(0), grid_mapping(origin))
        for var in variables:
            ds[var].attrs["grid_mapping"] = "crs"
    with atomic_path(path) as tmp:
        ds.to_netcdf(tmp, engine="netcdf4", encoding=_encoding(ds))


def _dataset(
    name: str,
    area: Area,
    variables: Mapping[str, ArrayLike],
    time: ArrayLike | None,
    attrs: Mapping[str, Any],
    units: Mapping[str, str],
) -> xr.Dataset:
    import xarray as xr

    if not variables:
        raise InputError(f"{name}: no variables to write")
    grid = area.shape
    coords: dict[str, Any] = {
        "x": ("x", area.x, _axis("x (east) of the cell centre", "X")),
        "y": ("y", area.y, _axis("y (north) of the cell centre", "Y")),
    }
    times = None
    if time is not None:
        times = np.asarray(time, dtype=float)
        if times.ndim != 1 or not np.all(np.isfinite(times)):
            raise InputError(f"{name}: time must be a 1-D array of finite seconds")
        coords["time"] = (
            "time",
            times,
            {"units": "s", "long_name": "time since the first reading"},
        )
    data: dict[str, Any] = {}
    for var, values in variables.items():
        a = np.asarray(values, dtype=float)
        if var in coords:
            raise InputError(f"{name}: variable name {var!r} is reserved for a coordinate")
        if a.shape == grid:
            dims: tuple[str, ...] = ("y", "x")
        elif times is not None and a.shape == (times.size, *grid):
            dims = ("time", "y", "x")
        else:
            also = f" or {(times.size, *grid)} (time, y, x)" if times is not None else ""
            raise InputError(
                f"{name}: variable {var!r} has shape {a.shape}; the area's grid "
                f"needs {grid} (y, x){also}"
            )
        data[var] = (dims, a, _variable_attrs(var, str(units.get(var, "degC"))))
    unknown = sorted(set(units) - set(data))
    if unknown:
        raise InputError(f"{name}: units given for unknown variables {', '.join(unknown)}")
    return xr.Dataset(data, coords=coords, attrs=_attrs(name, attrs))


def apply_cf(ds: xr.Dataset) -> xr.Dataset:
    """``ds`` with the CF-1.8 attributes of the module docstring added where missing, for
    NetCDF files written elsewhere in fieldsense (scores, studies): ``Conventions``,
    ``history``, ``axis`` and ``standard_name`` on ``x`` and ``y``, ``long_name`` on every
    variable, and the CF standard names of fields in degC."""
    stamp = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    ds.attrs.setdefault("Conventions", CONVENTIONS)
    ds.attrs.setdefault("history", f"{stamp} written by fieldsense {__version__}")
    for axis in ("x", "y"):
        if axis in ds.coords and ds[axis].attrs.get("units") == "m":
            ds[axis].attrs.setdefault("standard_name", f"projection_{axis}_coordinate")
            ds[axis].attrs.setdefault("axis", axis.upper())
    for name in [*ds.data_vars, *ds.coords]:
        attrs = ds[name].attrs
        attrs.setdefault("long_name", LONG_NAMES.get(str(name), str(name)))
        if attrs.get("units") == "degC" and name in STANDARD_NAMES:
            attrs.setdefault("standard_name", STANDARD_NAMES[str(name)])
    return ds


def _axis(long_name: str, axis: str) -> dict[str, str]:
    standard = f"projection_{axis.lower()}_coordinate"
    return {"units": "m", "long_name": long_name, "standard_name": standard, "axis": axis}


def _variable_attrs(var: str, units: str) -> dict[str, str]:
    """``units``, ``long_name`` and, for a field in degC, the CF ``standard_name``."""
    out = {"units": units, "long_name": LONG_NAMES.get(var, var)}
    if units == "degC" and var in STANDARD_NAMES:
        out["standard_name"] = STANDARD_NAMES[var]
    return out


def _attrs(name: str, attrs: Mapping[str, Any]) -> dict[str, str | int | float]:
    stamp = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    out: dict[str, str | int | float] = {
        "Conventions": CONVENTIONS,
        "history": f"{stamp} written by fieldsense {__version__}",
        "fieldsense_version": __version__,
    }
    for key, value in attrs.items():
        if isinstance(value, bool | np.bool_) or not isinstance(
            value, str | int | float | np.integer | np.floating
        ):
            raise InputError(
                f"{name}: attribute {key!r} must be a string or a number, "
                f"got {type(value).__name__}"
            )
        out[str(key)] = value.item() if isinstance(value, np.generic) else value
    return out


def _encoding(ds: xr.Dataset) -> dict[str, dict[str, Any]]:
    """No fill value on coordinates (CF: coordinates have no missing values)."""
    return {str(c): {"_FillValue": None} for c in ds.coords}


def read_field(
    path: PathLike, name: str | None = None, area: Area | None = None
) -> tuple[Array, Array, Array]:
    """Read one field ``(values, x, y)`` from a NetCDF file.

    Parameters
    ----------
    path
        The NetCDF file.
    name
        The variable; by default ``truth``, else ``mean``, else the file's only variable.
    area
        When given, the coordinates must be the area's cell centres within
        :data:`COORD_TOL` metres.

    Returns
    -------
    values, x, y
        ``(ny, nx)`` values (in the variable's units), ``(nx,)`` and ``(ny,)`` increasing
        cell-centre coordinates in metres; row 0 is at the smallest ``y``.

    Raises
    ------
    InputError
        A missing or unreadable file, an absent variable (the message lists those present),
        dims other than ``(y, x)``, coordinates that are missing, not monotonic, or (with
        ``area``) not the area's grid.
    """
    import xarray as xr

    where = str(path)
    try:
        with xr.open_dataset(
            path, engine="netcdf4", decode_times=False, decode_timedelta=False
        ) as ds:
            var = _choose(where, ds, name)
            da = ds[var]
            if da.dims != ("y", "x"):
                raise InputError(
                    f"{where}: variable {var!r} has dims {da.dims}; expected ('y', 'x')"
                )
            values = np.asarray(da.values, dtype=float)
            x = _coordinate(where, ds, "x")
            y = _coordinate(where, ds, "y")
    except FileNotFoundError:
        raise InputError(f"{where}: no such file") from None
    except InputError:
        raise
    except Exception as exc:  # netCDF4 and HDF5 raise many kinds on a corrupt file
        raise InputError(f"{where}: not a readable NetCDF file ({one_line(exc)})") from None
    if x[0] > x[-1]:
        x, values = x[::-1], values[:, ::-1]
    if y[0] > y[-1]:
        y, values = y[::-1], values[::-1, :]
    if area is not None:
        _check_grid(where, "x", x, area.x)
        _check_grid(where, "y", y, area.y)
    return np.ascontiguousarray(values), np.ascontiguousarray(x), np.ascontiguousarray(y)


def _choose(where: str, ds: xr.Dataset, name: str | None) -> str:
    present = [str(v) for v in ds.data_vars]
    if name is not None:
        if name not in present:
            raise InputError(
                f"{where}: no variable {name!r}; variables present: {', '.join(present) or 'none'}"
            )
        return name
    for default in DEFAULT_NAMES:
        if default in present:
            return default
    if len(present) == 1:
        return present[0]
    raise InputError(
        f"{where}: no variable 'truth' or 'mean', and not a single one to pick; "
        f"name one of: {', '.join(present) or 'none'}"
    )


def _coordinate(where: str, ds: xr.Dataset, dim: str) -> Array:
    if dim not in ds.coords:
        raise InputError(f"{where}: no coordinate {dim!r} (cell centres in metres)")
    c = np.asarray(ds.coords[dim].values, dtype=float)
    step = np.diff(c)
    monotonic = bool(np.all(step > 0) or np.all(step < 0))
    if c.ndim != 1 or c.size == 0 or not np.all(np.isfinite(c)) or not monotonic:
        raise InputError(f"{where}: coordinate {dim!r} must be finite and strictly monotonic")
    return c


def _check_grid(where: str, dim: str, got: Array, want: Array) -> None:
    if got.shape == want.shape and np.all(np.abs(got - want) <= COORD_TOL):
        return
    raise InputError(
        f"{where}: coordinate {dim!r} has {got.size} cells from {got[0]:g} to {got[-1]:g} m; "
        f"the area's grid has {want.size} from {want[0]:g} to {want[-1]:g} m "
        f"(tolerance {COORD_TOL:g} m)"
    )
