"""NetCDF fields (DESIGN section 9): layout read back by xarray itself, choices and refusals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from fieldsense.errors import InputError, OutputError
from fieldsense.geometry.area import Area
from fieldsense.io.rasters import read_field, write_fields

# A small grid: 1.0 m x 0.5 m at 0.25 m gives 2 rows (y) by 4 columns (x).
AREA = Area(size=(1.0, 0.5), resolution=0.25, flight_region=((0.0, 0.0), (1.0, 0.5)))


def field(offset: float = 0.0) -> np.ndarray:
    return np.arange(8.0).reshape(AREA.shape) + offset


def test_round_trip_layout_as_xarray_reads_it(tmp_path: Path) -> None:
    path = tmp_path / "estimate.nc"
    series = np.stack([field(10.0 * k) for k in range(3)])
    write_fields(
        path,
        AREA,
        {"truth": field(), "std": field(0.5), "mean": series},
        time=[0.0, 1.5, 3.0],
        attrs={"config": "[area]\nsize = [1.0, 0.5]\n", "runs": 200, "seed": np.int64(7)},
        units={"std": "degC"},
    )
    with xr.open_dataset(path) as ds:
        assert ds["truth"].dims == ("y", "x")
        assert ds["mean"].dims == ("time", "y", "x")
        np.testing.assert_array_equal(ds["x"].values, [0.125, 0.375, 0.625, 0.875])
        np.testing.assert_array_equal(ds["y"].values, [0.125, 0.375])
        np.testing.assert_array_equal(ds["time"].values, [0.0, 1.5, 3.0])
        assert (ds["x"].attrs["units"], ds["y"].attrs["units"], ds["time"].attrs["units"]) == (
            "m",
            "m",
            "s",
        )
        assert {v: ds[v].attrs["units"] for v in ds.data_vars} == {
            "truth": "degC",
            "std": "degC",
            "mean": "degC",
        }
        assert ds.attrs["config"] == "[area]\nsize = [1.0, 0.5]\n"
        assert (int(ds.attrs["runs"]), int(ds.attrs["seed"])) == (200, 7)
        assert "fieldsense_version" in ds.attrs
        np.testing.assert_array_equal(ds["mean"].values, series)
    values, x, y = read_field(path, area=AREA)  # 'truth' first
    np.testing.assert_array_equal(values, field())
    np.testing.assert_array_equal(x, AREA.x)
    np.testing.assert_array_equal(y, AREA.y)
    np.testing.assert_array_equal(read_field(path, "std")[0], field(0.5))


def test_custom_units(tmp_path: Path) -> None:
    path = tmp_path / "var.nc"
    write_fields(path, AREA, {"variance": field()}, units={"variance": "degC^2"})
    with xr.open_dataset(path) as ds:
        assert ds["variance"].attrs["units"] == "degC^2"
    np.testing.assert_array_equal(read_field(path)[0], field())  # the only variable


def test_default_variable_is_mean_without_truth(tmp_path: Path) -> None:
    path = tmp_path / "f.nc"
    write_fields(path, AREA, {"std": field(1.0), "mean": field(2.0)})
    np.testing.assert_array_equal(read_field(path)[0], field(2.0))


def test_descending_coordinates_are_flipped(tmp_path: Path) -> None:
    path = tmp_path / "gis.nc"
    values = field()
    xr.Dataset(
        {"truth": (("y", "x"), values[::-1])}, coords={"x": AREA.x, "y": AREA.y[::-1]}
    ).to_netcdf(path)
    got, _, y = read_field(path, area=AREA)
    np.testing.assert_array_equal(got, values)
    np.testing.assert_array_equal(y, AREA.y)


def test_coordinates_within_tolerance_are_accepted(tmp_path: Path) -> None:
    path = tmp_path / "f.nc"
    xr.Dataset(
        {"truth": (("y", "x"), field())}, coords={"x": AREA.x + 1e-8, "y": AREA.y}
    ).to_netcdf(path)  # 1e-8 m < 1e-6 m
    read_field(path, area=AREA)


def _refusal_files(tmp_path: Path) -> dict[str, tuple[Path, dict[str, object], str]]:
    ok = tmp_path / "ok.nc"
    write_fields(ok, AREA, {"truth": field(), "mean": np.stack([field()] * 2)}, time=[0, 1])
    two = tmp_path / "two.nc"
    write_fields(two, AREA, {"a": field(), "b": field()})
    transposed = tmp_path / "transposed.nc"
    xr.Dataset({"truth": (("x", "y"), field().T)}, coords={"x": AREA.x, "y": AREA.y}).to_netcdf(
        transposed
    )
    shifted = tmp_path / "shifted.nc"
    xr.Dataset(
        {"truth": (("y", "x"), field())}, coords={"x": AREA.x + 1e-5, "y": AREA.y}
    ).to_netcdf(shifted)
    corrupt = tmp_path / "corrupt.nc"
    corrupt.write_bytes(b"CDF\x01 this is not a NetCDF file")
    return {
        "missing": (tmp_path / "none.nc", {}, ": no such file"),
        "corrupt": (corrupt, {}, ": not a readable NetCDF file"),
        "absent": (ok, {"name": "std"}, ": no variable 'std'; variables present: truth, mean"),
        "ambiguous": (
            two,
            {},
            ": no variable 'truth' or 'mean', and not a single one to pick; name one of: a, b",
        ),
        "time": (ok, {"name": "mean"}, ": variable 'mean' has dims ('time', 'y', 'x')"),
        "transposed": (transposed, {}, ": variable 'truth' has dims ('x', 'y')"),
        "grid": (
            ok,
            {"area": Area()},
            ": coordinate 'x' has 4 cells from 0.125 to 0.875 m; "
            "the area's grid has 80 from 0.025 to 3.975 m",
        ),
        "shifted": (shifted, {"area": AREA}, ": coordinate 'x' has 4 cells"),  # 1e-5 m > 1e-6 m
    }


@pytest.mark.parametrize(
    "case", ["missing", "corrupt", "absent", "ambiguous", "time", "transposed", "grid", "shifted"]
)
def test_read_refusals(tmp_path: Path, case: str) -> None:
    path, kwargs, message = _refusal_files(tmp_path)[case]
    with pytest.raises(InputError) as info:
        read_field(path, **kwargs)  # type: ignore[arg-type]
    assert str(info.value).startswith(str(path) + message), str(info.value)


@pytest.mark.parametrize(
    ("variables", "kwargs", "message"),
    [
        (
            {"truth": np.zeros((4, 2))},
            {},
            "variable 'truth' has shape (4, 2); the area's grid needs (2, 4) (y, x)",
        ),
        (
            {"mean": np.zeros((3, 2, 4))},
            {"time": [0.0, 1.0]},
            "variable 'mean' has shape "
            "(3, 2, 4); the area's grid needs (2, 4) (y, x) or (2, 2, 4) (time, y, x)",
        ),
        ({"x": np.zeros((2, 4))}, {}, "variable name 'x' is reserved"),
        ({"truth": np.zeros((2, 4))}, {"attrs": {"flag": True}}, "attribute 'flag' must be"),
        ({"truth": np.zeros((2, 4))}, {"units": {"mean": "degC"}}, "units given for unknown"),
        ({}, {}, "no variables to write"),
    ],
)
def test_bad_writes_leave_no_file(
    tmp_path: Path, variables: dict[str, np.ndarray], kwargs: dict[str, object], message: str
) -> None:
    path = tmp_path / "out.nc"
    with pytest.raises(InputError) as info:
        write_fields(path, AREA, variables, **kwargs)  # type: ignore[arg-type]
    assert str(info.value) == f"{path}: {message}" or str(info.value).startswith(
        f"{path}: {message}"
    ), str(info.value)
    assert list(tmp_path.iterdir()) == []


def test_failure_while_writing_keeps_the_old_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "out.nc"
    write_fields(path, AREA, {"truth": field()})
    before = path.read_bytes()

    def half_write(self: xr.Dataset, target: Path, **_: object) -> None:
        Path(target).write_bytes(before[: len(before) // 2])
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(xr.Dataset, "to_netcdf", half_write)
    with pytest.raises(OutputError, match=r"out\.nc: cannot be written \(No space left on device"):
        write_fields(path, AREA, {"truth": field(1.0)})
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["out.nc"]
