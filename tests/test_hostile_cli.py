"""Issue 8, item 6: the command-line cases a hostile but realistic user tried.

Each case must end with exit status 2, one line on standard error naming the key or
option, no traceback and nothing written — or with a correct result. (Full disks, device
targets, damaged study parts, SIGINT and the readers belong to the fault tests.) The cases
run in-process through ``fieldsense.cli.main.main``: any exception other than the mapped
ones escapes and fails the test, as a traceback would.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fieldsense.cli.main import main
from fieldsense.geometry.area import Area
from fieldsense.io.rasters import write_fields

# 2 x 2 m at 0.2 m, a 4 s flight: every accepted case stays fast.
BASE = {
    "area": "size = [2.0, 2.0]\nresolution = 0.2\nflight_region = [[0.4, 0.4], [1.6, 1.6]]",
    "sensor": "rate_hz = 2.0\nquadrature = [3, 6]",
    "platform": "start = [1.0, 1.0]\nbudget_s = 4.0",
    "static": "candidate_spacing = 0.4",
    "study": "runs = 1\nstatic_counts = [0]\nplanners = ['grid']",
}


def _config(tmp_path: Path, **tables: str) -> Path:
    """A TOML file: BASE with the given tables' keys appended (later keys win in the table)."""
    text = ""
    for name in sorted(set(BASE) | set(tables)):
        body = "\n".join(x for x in (BASE.get(name, ""), tables.get(name, "")) if x)
        # a key given twice is a TOML error: keep the override only
        lines: dict[str, str] = {}
        for line in body.splitlines():
            lines[line.split("=")[0].strip()] = line
        text += f"[{name}]\n" + "\n".join(lines.values()) + "\n\n"
    path = tmp_path / "hostile.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _readings(tmp_path: Path) -> Path:
    """Twelve nadir readings at 1.8 m (DESIGN section 9's readings CSV) of a smooth field."""
    rng = np.random.default_rng(3)
    xy = rng.uniform(0.4, 1.6, (12, 2))
    value = 25.0 + 4.0 * np.sin(2.0 * xy[:, 0]) * np.cos(1.5 * xy[:, 1])
    rows = [
        f"{k:.1f},{x:.17g},{y:.17g},1.8,{v:.17g}"
        for k, ((x, y), v) in enumerate(zip(xy, value, strict=True))
    ]
    path = tmp_path / "readings.csv"
    path.write_text("t,x,y,z,value\n" + "\n".join(rows) + "\n", encoding="utf-8")
    return path


def _truth(tmp_path: Path, values: float) -> Path:
    area = Area((2.0, 2.0), 0.2, ((0.4, 0.4), (1.6, 1.6)))
    path = tmp_path / "truth.nc"
    write_fields(path, area, {"truth": np.full(area.shape, values)})
    return path


def _refused(capsys: pytest.CaptureFixture[str], argv: list[str], *needles: str) -> str:
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


# (table overrides, command, the key the refusal must name); budgets refuse before work
CONFIG_CASES = [
    ({"area": "resolution = 1e-6"}, "plan", "[area] resolution"),
    ({"area": "resolution = 1e-6"}, "place", "[area] resolution"),
    ({"area": "resolution = 1e-6"}, "simulate", "[area] resolution"),
    ({"area": "resolution = 1e-6"}, "estimate", "[area] resolution"),
    ({"static": "candidate_spacing = 1e-6"}, "place", "[static] candidate_spacing"),
    ({"static": "candidate_spacing = 1e-6"}, "plan", "[static] candidate_spacing"),
    ({"sensor": "quadrature = [3000, 3000]"}, "plan", "[sensor] quadrature"),
    ({"sensor": "quadrature = [3000, 3000]"}, "estimate", "[sensor] quadrature"),
    ({"sensor": "rate_hz = 1e9"}, "plan", "[sensor] rate_hz"),
    ({"sensor": "rate_hz = 1e9"}, "simulate", "[sensor] rate_hz"),
    ({"planner": "candidates = 1000000000"}, "plan", "[planner] candidates"),
    ({"platform": "decision_period_s = 1e-9"}, "plan", "[platform] decision_period_s"),
    ({"platform": "decision_period_s = 1e-9"}, "simulate", "[platform] decision_period_s"),
    ({"field": "sill = 1e308"}, "plan", "[field].sill"),
    ({"field": "sill = 1e308"}, "estimate", "[field].sill"),
    ({"platform": "height = 1e308"}, "plan", "[platform].height"),
    ({"static": "height = 1e308"}, "place", "[static].height"),
    ({"field": "range = 1e300"}, "plan", "[field].range"),
    ({"sensor": "noise_std = 1e300"}, "plan", "[sensor].noise_std"),
    ({"study": "static_counts = [0, 1000]"}, "simulate", "[study].static_counts"),
    ({"static": "count = 26"}, "place", "[static].count"),
]


def _argv(command: str, cfg: Path, tmp_path: Path) -> list[str]:
    if command == "estimate":
        out = ["--readings", str(_readings(tmp_path)), "--out", str(tmp_path / "e.nc")]
    else:
        out = {
            "plan": ["--out", str(tmp_path / "plan.csv")],
            "place": ["--out", str(tmp_path / "nodes.csv")],
            "simulate": ["--out", str(tmp_path / "study"), "--quiet", "--workers", "1"],
        }[command]
    return [command, str(cfg), *out]


@pytest.mark.parametrize(("tables", "command", "key"), CONFIG_CASES)
def test_configuration_is_refused_before_work(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    tables: dict[str, str],
    command: str,
    key: str,
) -> None:
    cfg = _config(tmp_path, **tables)
    _refused(capsys, _argv(command, cfg, tmp_path), key)
    assert not any(p.name in ("plan.csv", "nodes.csv", "study", "e.nc") for p in tmp_path.iterdir())


def test_budget_refusal_prints_the_estimate(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The line says how much and what for (the issue: "would need 233 TiB for ...")."""
    line = _refused(capsys, _argv("plan", _config(tmp_path, area="resolution = 1e-6"), tmp_path))
    assert "would need" in line
    assert "PiB" in line or "TiB" in line
    assert "--max-memory" in line


def test_max_memory_limits_and_is_validated(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = _config(tmp_path)
    _refused(
        capsys,
        ["place", str(cfg), "--max-memory", "1K", "--out", str(tmp_path / "n.csv")],
        "would need",
        "limit 1 KiB",
    )
    _refused(
        capsys,
        ["place", str(cfg), "--max-memory", "lots", "--out", str(tmp_path / "n.csv")],
        "--max-memory",
    )
    assert not (tmp_path / "n.csv").exists()


def test_variogram_bins_beyond_memory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    truth = _truth(tmp_path, 1.0)
    _refused(
        capsys,
        ["variogram", str(truth), "--bins", "1000000000000", "--out", str(tmp_path / "f.toml")],
        "--bins",
        "would need",
    )


def test_config_out_empty(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _refused(capsys, ["config", "--out", ""], "--out")


def test_plan_nodes_on_the_ground(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """z = -1 was refused cleanly, z = 0 gave a ValueError traceback."""
    nodes = tmp_path / "nodes.csv"
    for z in ("0", "-1"):
        nodes.write_text(f"node,x,y,z\ns1,1.0,1.0,{z}\n", encoding="utf-8")
        _refused(
            capsys,
            [
                "plan",
                str(_config(tmp_path)),
                "--nodes",
                str(nodes),
                "--out",
                str(tmp_path / "p.csv"),
            ],
            str(nodes),
        )
    assert not (tmp_path / "p.csv").exists()


@pytest.mark.parametrize("start", ["nan", "inf"])
def test_estimate_start_not_finite(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], start: str
) -> None:
    argv = [
        "estimate",
        str(_config(tmp_path)),
        "--readings",
        str(_readings(tmp_path)),
        "--truth",
        str(_truth(tmp_path, 25.0)),
        "--out",
        str(tmp_path / "score") + "/",
        f"--start={start}",
    ]
    _refused(capsys, argv, "--start")
    assert not (tmp_path / "score").exists()


def test_estimate_all_nan_truth(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """An all-NaN truth printed "RMSE against truth: nan degC" and exited 0."""
    truth = _truth(tmp_path, math.nan)
    argv = [
        "estimate",
        str(_config(tmp_path)),
        "--readings",
        str(_readings(tmp_path)),
        "--truth",
        str(truth),
        "--out",
        str(tmp_path / "e.nc"),
    ]
    _refused(capsys, argv, str(truth), "no finite values")
    assert not (tmp_path / "e.nc").exists()


def test_small_noise_is_fused_at_a_stated_floor(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """noise_std = 1e-6 gave maps of -9,555 ... 6,608 degC with exit 0 and no word. Now the
    command states the noise it fuses with, in its output and in the file, and the map lies
    within the readings' range widened by 3 prior std (sqrt(36) degC each)."""
    import xarray as xr

    readings = _readings(tmp_path)
    out = tmp_path / "e.nc"
    cfg = _config(tmp_path, sensor="noise_std = 1e-6")
    code = main(["estimate", str(cfg), "--readings", str(readings), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 0, err
    assert "noise floor" in err
    assert "[sensor] noise_std" in err
    with xr.open_dataset(out) as ds:
        mean = ds["mean"].values
        assert "noise floor" in ds.attrs["noise_floor"]
    values = np.loadtxt(readings, delimiter=",", skiprows=1, usecols=4)
    assert values.min() - 18 <= mean.min()
    assert mean.max() <= values.max() + 18
