"""`fieldsense simulate --sweep` (issue 10): one dimension per swept key, same seeds."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fieldsense.cli.main import main
from studies import small_study

# The small study of tests/test_study.py, fewer runs and one static count.
SMALL = small_study(runs=3, static_counts="[2]")


def _write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_sweep_equals_separate_studies_of_each_point(tmp_path: Path) -> None:
    """A point of the (budget x speed) sweep equals a separate study of that point's
    configuration, bitwise (same seeds), including the points' own decision times (two
    points that differ in both keys are checked, to keep the test short); the sweep
    resumes from its parts and writes the best-planner figure."""
    cfg = _write(tmp_path, "small.toml", SMALL)
    out = tmp_path / "sweep"
    args = ["simulate", str(cfg), "--out", str(out), "--workers", "1", "--quiet"]
    sweep = ["--sweep", "platform.budget_s=4,6", "--sweep", "platform.speed=0.3,0.6"]
    assert main(args + sweep) == 0
    with xr.open_dataset(out / "results.nc") as ds:
        assert ds["rmse"].dims == (
            "platform.budget_s",
            "platform.speed",
            "static",
            "planner",
            "run",
            "time",
        )
        swept = ds.load()
    for budget, speed in ((4.0, 0.3), (6.0, 0.6)):  # two points differing in both keys
        one = _write(
            tmp_path,
            "p.toml",
            SMALL.replace("budget_s = 10.0", f"budget_s = {budget}").replace(
                "start = [1.0, 1.0]", f"start = [1.0, 1.0]\nspeed = {speed}"
            ),
        )
        alone = tmp_path / f"alone_{budget}_{speed}"
        assert main(["simulate", str(one), "--out", str(alone), "--workers", "1", "--quiet"]) == 0
        with xr.open_dataset(alone / "results.nc") as ds:
            want = ds["rmse"]
            got = swept["rmse"].sel(
                {"platform.budget_s": budget, "platform.speed": speed, "time": want["time"]}
            )
            np.testing.assert_array_equal(got.values, want.values)
            later = swept["time"].values > budget + 1e-9
            point = swept["rmse"].sel({"platform.budget_s": budget, "platform.speed": speed})
            assert np.isnan(point.values[..., later]).all()
    mtimes = {p: p.stat().st_mtime_ns for p in (out / "points").rglob("*.npz")}
    assert main(args + sweep) == 0  # resumed: nothing recomputed
    assert {p: p.stat().st_mtime_ns for p in (out / "points").rglob("*.npz")} == mtimes
    assert (out / "best_planner.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    header = (out / "claims.csv").read_text().splitlines()[0]
    assert header.startswith("platform.budget_s,platform.speed,claim,")


@pytest.mark.parametrize(
    ("sweep", "names"),
    [
        ("platform.budget_s", "--sweep"),
        ("budget_s=60,120", "TABLE.KEY"),
        ("platform.budget_s=60,-1", "[platform].budget_s"),
        ("platform.nonsense=1,2", "nonsense"),
        ("study.runs=1,2", "[study]"),
        ("platform.budget_s=60,60", "repeated"),
    ],
)
def test_bad_sweeps_fail_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], sweep: str, names: str
) -> None:
    out = tmp_path / "out"
    code = main(["simulate", "--out", str(out), "--sweep", sweep, "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1, err
    assert names in err, err
    assert not (out / "results.nc").exists()


def test_one_swept_key_keeps_its_values_as_the_coordinate(tmp_path: Path) -> None:
    cfg = _write(
        tmp_path, "small.toml", SMALL.replace("static_counts = [2]", "static_counts = [0]")
    )
    out = tmp_path / "one"
    args = ["simulate", str(cfg), "--out", str(out), "--workers", "1", "--quiet"]
    assert main([*args, "--sweep", "platform.budget_s=4,5"]) == 0
    with xr.open_dataset(out / "results.nc") as ds:
        assert ds["rmse"].dims[0] == "platform.budget_s"
        np.testing.assert_array_equal(ds["platform.budget_s"].values, [4.0, 5.0])
