"""The ``fieldsense`` command line (DESIGN section 10) on a tiny configuration.

Outputs are checked against DESIGN section 9's formats and against oracles computed here:
RMSE recomputed from the written NetCDF, the MI reported equal to the sum of the per-node
gains written (Krause et al.'s chain rule, see ``fieldsense.planning.placement``), plan properties
(start, speed, region, budget). Bad input must give exit status 2, one line on standard error
naming the file or key, and no output file.
"""

from __future__ import annotations

import contextlib
import csv
import io
import re
import subprocess
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from fieldsense.cli.main import main
from fieldsense.config import Config, from_mapping, load
from fieldsense.geometry.area import Area
from fieldsense.geometry.poses import Poses
from fieldsense.gp.fields import GridSampler
from fieldsense.gp.prior import area_from_config, model_from_config, sensor_from_config
from fieldsense.io.rasters import write_fields
from fieldsense.io.readings import ReadingsTable, write_readings
from fieldsense.io.tables import read_nodes, read_waypoints, write_nodes
from fieldsense.planning.mission import static_candidates
from fieldsense.sensing.readings import field_values

# The tiny configuration of the brief: 2 x 2 m at 0.1 m (20 x 20 cells), a 10 s flight.
TINY_TOML = """\
[area]
size = [2.0, 2.0]
resolution = 0.1
flight_region = [[0.4, 0.4], [1.6, 1.6]]

[sensor]
rate_hz = 5.0

[platform]
start = [1.0, 1.0]
budget_s = 10.0

[static]
count = 2
candidate_spacing = 0.4

[study]
runs = 2
static_counts = [0, 2]
"""
TINY = from_mapping(tomllib.loads(TINY_TOML))
AREA = area_from_config(TINY)
PLANNERS = ("grid", "entropy", "mi")  # DESIGN section 10: --planner grid|entropy|mi
SEED = 20240611  # arbitrary fixed seed for the simulated field and noise
SPEED_TOL = 1e-9  # m/s: rounding in distances over times, far below any real excess
FIELDSENSE = Path(sys.executable).with_name("fieldsense")  # the venv's console script


def run(capsys: pytest.CaptureFixture[str], *argv: object) -> tuple[int, str, str]:
    """``main(argv)`` with its exit status, standard output and standard error."""
    status = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return status, out, err


def read_csv_rows(path: Path) -> tuple[list[str], list[list[str]]]:
    with path.open(newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


# --- simulated data ------------------------------------------------------------------------


def lawnmower() -> np.ndarray:
    """``(390, 2)`` nadir points (m) sweeping the whole 2 x 2 m area.

    Rows every 0.2 m at y = 0.1 ... 1.9 (closer than the footprint's diameter,
    2 x 1.8 m x tan(5 deg) = 0.31 m, so the footprints cover the area), 39 points every 0.05 m
    at x = 0.05 ... 1.95 along each row, alternating direction.
    """
    xs = 0.05 + 0.05 * np.arange(39)
    ys = 0.1 + 0.2 * np.arange(10)
    return np.array([(x, y) for k, y in enumerate(ys) for x in (xs if k % 2 == 0 else xs[::-1])])


def simulate(cfg: Config, rng: np.random.Generator) -> tuple[np.ndarray, ReadingsTable]:
    """A truth field drawn from the configured model and noisy readings of it along
    :func:`lawnmower` at ``platform.height``, one every ``1 / sensor.rate_hz`` s (Eq. 3)."""
    area = area_from_config(cfg)
    truth = GridSampler.build(model_from_config(cfg), area).sample(rng, 1, cfg.field.mean)[0]
    xy = lawnmower()
    poses = Poses.nadir(xy, cfg.platform.height)
    clean = field_values(truth, area, sensor_from_config(cfg).footprint(poses))
    values = clean + cfg.sensor.noise_std * rng.standard_normal(len(xy))
    t = np.arange(len(xy)) / cfg.sensor.rate_hz
    return truth, ReadingsTable.from_arrays(t, poses.position, values)


@dataclass(frozen=True)
class Files:
    config: Path
    truth: Path
    truth_values: np.ndarray
    readings: Path
    table: ReadingsTable
    nodes: Path


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> Files:
    root = tmp_path_factory.mktemp("inputs")
    config = root / "tiny.toml"
    config.write_text(TINY_TOML, encoding="utf-8")
    truth, table = simulate(TINY, np.random.default_rng(SEED))
    write_fields(root / "truth.nc", AREA, {"truth": truth})
    write_readings(root / "readings.csv", table)
    nodes = root / "nodes.csv"
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["place", str(config), "--count", "2", "--out", str(nodes)]) == 0
    return Files(config, root / "truth.nc", truth, root / "readings.csv", table, nodes)


# --- config and help -----------------------------------------------------------------------


def test_config_prints_toml_of_the_defaults(capsys: pytest.CaptureFixture[str]) -> None:
    status, out, err = run(capsys, "config")
    assert (status, err) == (0, "")
    assert from_mapping(tomllib.loads(out)) == Config()


def test_config_out_writes_the_same_text(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    _, printed, _ = run(capsys, "config")
    status, out, _ = run(capsys, "config", "--out", tmp_path / "default.toml")
    assert (status, out) == (0, "")
    assert (tmp_path / "default.toml").read_text(encoding="utf-8") == printed
    assert load(tmp_path / "default.toml") == Config()


# Units each help must state: the epilog's (all commands) and those of the files it names.
HELP_UNITS = {
    None: [],
    "config": [],
    "place": [],
    "plan": ["t (s), x, y, z (m)"],  # waypoints CSV (DESIGN section 9 / io.tables)
    "estimate": ["t (s), x, y, z (m), value (degC)"],  # readings CSV (DESIGN section 9)
    "simulate": [],
}


@pytest.mark.parametrize("command", list(HELP_UNITS), ids=lambda c: c or "top")
def test_help_exits_0_and_states_units(capsys: pytest.CaptureFixture[str], command: str) -> None:
    argv = [command, "--help"] if command else ["--help"]
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 0
    text = " ".join(capsys.readouterr().out.split())  # undo argparse's line wrapping
    assert "Units: metres, seconds, degC" in text
    for units in HELP_UNITS[command]:
        assert units in text


def test_console_script_exit_status(tmp_path: Path) -> None:
    assert FIELDSENSE.is_file(), f"console script not installed at {FIELDSENSE}"
    done = subprocess.run([FIELDSENSE, "config"], capture_output=True, text=True, check=False)
    assert (done.returncode, done.stderr) == (0, "")
    assert from_mapping(tomllib.loads(done.stdout)) == Config()

    bad = tmp_path / "bad.toml"
    bad.write_text("[field]\nsill = -1.0\n", encoding="utf-8")  # sill must be > 0
    out = tmp_path / "nodes.csv"
    done = subprocess.run(
        [FIELDSENSE, "place", bad, "--count", "2", "--out", out],
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 2
    assert done.stdout == ""
    lines = done.stderr.splitlines()
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith("fieldsense place: ")
    assert "[field].sill" in lines[0]
    assert not out.exists()


# --- place -----------------------------------------------------------------------------------


def test_place_writes_nodes_and_reports_the_mi(
    capsys: pytest.CaptureFixture[str], files: Files, tmp_path: Path
) -> None:
    out = tmp_path / "nodes.csv"
    status, stdout, err = run(capsys, "place", files.config, "--count", 2, "--out", out)
    assert (status, err) == (0, "")
    header, rows = read_csv_rows(out)
    assert header[:4] == ["node", "x", "y", "z"]  # DESIGN / io.tables: node,x,y,z[,mi_gain]
    assert "mi_gain" in header
    assert len(rows) == 2
    ids, poses = read_nodes(out, AREA)  # refuses nodes outside the area
    assert len(set(ids)) == 2
    xy = poses.position[:, :2]
    assert np.all((xy >= 0) & (xy <= np.array(TINY.area.size)))
    np.testing.assert_array_equal(poses.position[:, 2], TINY.static.height)
    # Each node is one of the candidate poses on the [static].candidate_spacing lattice.
    candidates = static_candidates(TINY).position[:, :2]
    for p in xy:
        assert np.min(np.linalg.norm(candidates - p, axis=1)) < 1e-12
    # The MI reached telescopes to the sum of the per-node gains (fieldsense.planning.placement);
    # it is printed with 3 decimals.
    gains = np.array([float(r[header.index("mi_gain")]) for r in rows])
    assert np.all(gains > 0)
    match = re.search(r"I\(A; V\\A\) = ([0-9.]+) nats", stdout)
    assert match, stdout
    assert abs(float(match.group(1)) - gains.sum()) <= 5e-4
    assert str(out) in stdout
    # What the placement computed is said before the work: the candidates, the covariance.
    first = stdout.splitlines()[0]
    n = len(static_candidates(TINY))
    assert first.startswith(f"fieldsense place: placement over {n} candidates: "), first
    assert "kernel's covariance, exact" in first  # config candidates form a lattice


def test_place_count_defaults_to_the_config(
    capsys: pytest.CaptureFixture[str], files: Files, tmp_path: Path
) -> None:
    out = tmp_path / "nodes.csv"
    assert run(capsys, "place", files.config, "--out", out)[0] == 0
    assert len(read_csv_rows(out)[1]) == TINY.static.count
    assert out.read_text() == files.nodes.read_text()  # same count, same config: same nodes


# --- plan ------------------------------------------------------------------------------------


def check_plan(path: Path, cfg: Config) -> tuple[np.ndarray, np.ndarray]:
    """Properties of every plan (STYLE, 'Properties of plans'); returns ``(t, xyz)``."""
    header, _ = read_csv_rows(path)
    assert header == ["t", "x", "y", "z"]
    t, xyz = read_waypoints(path)
    assert len(t) >= 2
    np.testing.assert_array_equal(xyz[0, :2], cfg.platform.start)
    assert t[0] == 0.0
    assert np.all(np.diff(t) > 0)
    assert t[-1] <= cfg.platform.budget_s + 1e-9
    np.testing.assert_allclose(xyz[:, 2], cfg.platform.height, rtol=0, atol=1e-12)
    lo, hi = np.array(cfg.area.flight_region)
    assert np.all((xyz[:, :2] >= lo - 1e-9) & (xyz[:, :2] <= hi + 1e-9))
    speeds = np.linalg.norm(np.diff(xyz, axis=0), axis=1) / np.diff(t)
    assert np.all(speeds <= cfg.platform.speed + SPEED_TOL), speeds.max()
    return t, xyz


@pytest.mark.parametrize("planner", PLANNERS)
def test_plan_waypoints_respect_start_speed_region_and_budget(
    capsys: pytest.CaptureFixture[str], files: Files, tmp_path: Path, planner: str
) -> None:
    out = tmp_path / f"wp_{planner}.csv"
    status, stdout, err = run(capsys, "plan", files.config, "--planner", planner, "--out", out)
    assert (status, err) == (0, "")
    t, _ = check_plan(out, TINY)
    assert stdout.startswith(f"{planner}: {len(t)} waypoints")
    assert f"{TINY.static.count} static nodes" in stdout


def test_plan_horizon_says_what_it_flies_and_how_near_the_best(
    capsys: pytest.CaptureFixture[str], files: Files, tmp_path: Path
) -> None:
    out = tmp_path / "wp_horizon.csv"
    status, stdout, err = run(capsys, "plan", files.config, "--planner", "horizon", "--out", out)
    assert (status, err) == (0, "")
    check_plan(out, TINY)
    lines = stdout.splitlines()
    assert lines[0].startswith("horizon: ")
    # the second line names the flown candidate and its score, as the planner computed them
    from fieldsense.gp.prior import prior_from_config
    from fieldsense.planning.mission import place_static, problem, static_readings
    from fieldsense.planning.planners.hedge import HedgePlanner, spoken

    prior = prior_from_config(TINY)
    if TINY.static.count:
        prior = prior.condition(static_readings(TINY, place_static(TINY).poses))
    chosen = HedgePlanner().candidates(problem(TINY, prior))[0]
    # ranked by the mean RMSE over fields where the prior has scored directions
    what = "expected RMSE" if chosen.mean is None else "mean RMSE over fields"
    assert lines[1].startswith(
        f"horizon: flies {spoken(chosen.label)}: {what} at most {chosen.rank:.3f} x"
    )


@pytest.mark.parametrize("planner", PLANNERS)
def test_plan_with_nodes_from_place(
    capsys: pytest.CaptureFixture[str], files: Files, tmp_path: Path, planner: str
) -> None:
    with_nodes = tmp_path / "with_nodes.csv"
    status, stdout, err = run(
        capsys, "plan", files.config, "--planner", planner, "--nodes", files.nodes,
        "--out", with_nodes,
    )  # fmt: skip
    assert (status, err) == (0, "")
    assert "2 static nodes" in stdout  # the two rows of nodes.csv
    t, xyz = check_plan(with_nodes, TINY)
    # Without --nodes, plan places [static].count = 2 nodes by greedy MI: the very nodes that
    # `place --count 2` wrote, so the plan must be the same.
    placed_here = tmp_path / "placed_here.csv"
    assert run(capsys, "plan", files.config, "--planner", planner, "--out", placed_here)[0] == 0
    t2, xyz2 = read_waypoints(placed_here)
    np.testing.assert_allclose(t, t2, rtol=0, atol=1e-9)
    np.testing.assert_allclose(xyz, xyz2, rtol=0, atol=1e-9)


# --- estimate --------------------------------------------------------------------------------


def test_estimate_writes_mean_and_std_and_scores_against_truth(
    capsys: pytest.CaptureFixture[str], files: Files, tmp_path: Path
) -> None:
    out = tmp_path / "est.nc"
    status, stdout, err = run(
        capsys, "estimate", files.config, "--readings", files.readings, "--truth", files.truth,
        "--out", out,
    )  # fmt: skip
    assert (status, err) == (0, "")
    n = len(files.table)  # 390 readings of lawnmower()
    assert f"{files.readings} (csv): {n} readings read, {n} kept" in stdout
    with xr.open_dataset(out) as ds:
        assert ds["mean"].dims == ("y", "x")
        assert ds["std"].dims == ("y", "x")
        centres = (np.arange(20) + 0.5) * 0.1  # 2 m / 0.1 m = 20 cells, centres at 0.05 ...
        np.testing.assert_allclose(ds["x"].values, centres, rtol=0, atol=1e-12)
        np.testing.assert_allclose(ds["y"].values, centres, rtol=0, atol=1e-12)
        assert (ds["x"].attrs["units"], ds["y"].attrs["units"]) == ("m", "m")
        mean = ds["mean"].values
        std = ds["std"].values
        np.testing.assert_array_equal(ds["truth"].values, files.truth_values)
        assert int(ds.attrs["readings_used"]) == n
        attr_rmse = float(ds.attrs["rmse_degC"])
    assert np.all(np.isfinite(mean))
    assert np.all(std > 0)  # noise sigma_n > 0: no cell is known exactly
    truth = files.truth_values
    rmse = float(np.sqrt(np.mean((mean - truth) ** 2)))
    match = re.search(r"RMSE against truth: ([0-9.]+) degC", stdout)
    assert match, stdout
    assert abs(float(match.group(1)) - rmse) <= 5e-4  # printed with 3 decimals
    assert attr_rmse == pytest.approx(rmse, rel=1e-12)
    # Informative: better than the best constant guess (the truth's own mean).
    assert rmse < float(np.std(truth))
    # Calibrated, loosely: mean squared error against the mean posterior variance. For a
    # calibrated posterior their ratio is about 1; a factor 3 leaves room for the 400
    # correlated cells of one field.
    ratio = rmse / float(np.sqrt(np.mean(std**2)))
    assert 1 / 3 < ratio < 3, ratio


def test_estimate_counts_dropped_rows(
    capsys: pytest.CaptureFixture[str], files: Files, tmp_path: Path
) -> None:
    t = files.table
    value = t.value.copy()
    position = t.position.copy()
    value[[5, 6, 7]] = np.nan  # 3 NaN values inside the area: missing
    position[[20, 21, 22, 23], 0] = -0.5  # 4 complete rows left of x = 0: outside
    value[30], position[30, 0] = np.nan, 2.5  # NaN and outside: counted as missing (docstring)
    path = tmp_path / "readings.csv"
    write_readings(path, ReadingsTable.from_arrays(t.t, position, value))
    lines = path.read_text(encoding="utf-8").splitlines()
    cells = lines[41].split(",")  # data row 40 (line 0 is the header)
    cells[4] = ""  # an empty `value` cell: missing too
    lines[41] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    out = tmp_path / "est.nc"
    status, stdout, err = run(capsys, "estimate", files.config, "--readings", path, "--out", out)
    assert (status, err) == (0, "")
    missing, outside = 3 + 1 + 1, 4
    kept = len(t) - missing - outside
    report = stdout.splitlines()
    assert report[0].startswith("solver: ")  # announced before the work
    assert report[1] == f"{path} (csv): {len(t)} readings read, {kept} kept"
    assert f"  dropped, missing value (empty or NaN cell): {missing}" in report
    assert f"  dropped, position outside the area: {outside}" in report
    assert "RMSE" not in stdout  # no --truth, no score
    with xr.open_dataset(out) as ds:
        assert int(ds.attrs["readings_used"]) == kept
        assert "truth" not in ds.data_vars


def test_estimate_takes_static_poses_from_the_nodes_file(
    capsys: pytest.CaptureFixture[str], files: Files, tmp_path: Path
) -> None:
    """Readings naming a node are placed at the node's pose from --nodes, not at their x, y, z:
    the estimate equals the one from the same readings written at the nodes' poses."""
    ids, node_poses = read_nodes(files.nodes, AREA)
    mobile = files.table
    k = len(ids)
    t_static = np.zeros(k)  # one reading per node at t = 0 s
    values = np.array([31.0, 29.0])[:k]  # degC, arbitrary readings of the two nodes
    node = np.array([*ids, *[""] * len(mobile)])
    t = np.concatenate([t_static, mobile.t])
    value = np.concatenate([values, mobile.value])
    right = np.concatenate([node_poses.position, mobile.position])
    wrong = right.copy()
    wrong[:k] = [0.05, 0.05, 0.5]  # a pose inside the area, but not the nodes'
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    write_readings(a, ReadingsTable.from_arrays(t, wrong, value, node=node))
    write_readings(b, ReadingsTable.from_arrays(t, right, value, node=node))
    est_a, est_b = tmp_path / "a.nc", tmp_path / "b.nc"
    cfg = files.config
    assert (
        run(capsys, "estimate", cfg, "--readings", a, "--nodes", files.nodes, "--out", est_a)[0]
        == 0
    )
    assert run(capsys, "estimate", cfg, "--readings", b, "--out", est_b)[0] == 0
    est_c = tmp_path / "c.nc"  # file a without --nodes: its wrong poses are used
    assert run(capsys, "estimate", cfg, "--readings", a, "--out", est_c)[0] == 0
    with xr.open_dataset(est_a) as da, xr.open_dataset(est_b) as db:
        np.testing.assert_allclose(da["mean"].values, db["mean"].values, rtol=0, atol=1e-9)
        np.testing.assert_allclose(da["std"].values, db["std"].values, rtol=0, atol=1e-9)
        with xr.open_dataset(est_c) as dc:  # the check above can tell the poses apart
            assert np.max(np.abs(dc["std"].values - db["std"].values)) > 1e-3


# --- bad input: exit 2, one line naming the culprit, no output -------------------------------


def bad_config(files: Files, root: Path) -> tuple[list[object], list[str]]:
    cfg = root / "bad.toml"
    cfg.write_text(TINY_TOML.replace("rate_hz = 5.0", "rate_hz = -5.0"), encoding="utf-8")
    out = root / "out" / "est.nc"
    return ["estimate", cfg, "--readings", files.readings, "--out", out], ["[sensor].rate_hz"]


def readings_without_value(files: Files, root: Path) -> tuple[list[object], list[str]]:
    path = root / "no_value.csv"
    lines = files.readings.read_text(encoding="utf-8").splitlines()
    assert lines[0] == "t,x,y,z,value"  # write_readings' header for nadir mobile readings
    path.write_text("\n".join(line.rsplit(",", 1)[0] for line in lines) + "\n", encoding="utf-8")
    args = ["estimate", files.config, "--readings", path, "--out", root / "out" / "est.nc"]
    return args, [str(path), "'value'"]


def time_goes_back(files: Files, root: Path) -> tuple[list[object], list[str]]:
    t = files.table.t.copy()
    t[4] = t[3] - 0.1  # data row 4, file line 6 (header on line 1), earlier than line 5
    path = root / "back.csv"
    write_readings(path, ReadingsTable.from_arrays(t, files.table.position, files.table.value))
    args = ["estimate", files.config, "--readings", path, "--out", root / "out" / "est.nc"]
    return args, [str(path), "line 6"]


def all_outside(files: Files, root: Path) -> tuple[list[object], list[str]]:
    position = files.table.position + np.array([10.0, 0.0, 0.0])  # x in [10.05, 11.95]: beyond 2 m
    path = root / "outside.csv"
    write_readings(path, ReadingsTable.from_arrays(files.table.t, position, files.table.value))
    args = ["estimate", files.config, "--readings", path, "--out", root / "out" / "est.nc"]
    return args, [str(path), "outside"]


def truth_on_another_grid(files: Files, root: Path) -> tuple[list[object], list[str]]:
    other = Area((2.0, 2.0), 0.2, ((0.4, 0.4), (1.6, 1.6)))  # 10 x 10 cells, not 20 x 20
    truth = root / "coarse.nc"
    write_fields(truth, other, {"truth": np.zeros(other.shape)})
    args = [
        "estimate", files.config, "--readings", files.readings, "--truth", truth,
        "--out", root / "out" / "est.nc",
    ]  # fmt: skip
    return args, [str(truth), "'x'"]


def unknown_node(files: Files, root: Path) -> tuple[list[object], list[str]]:
    n = len(files.table)
    node = np.array(["s9"] * 3 + [""] * (n - 3))  # nodes.csv from place has s1 and s2 only
    path = root / "node_s9.csv"
    table = files.table
    write_readings(path, ReadingsTable.from_arrays(table.t, table.position, table.value, node=node))
    args = [
        "estimate", files.config, "--readings", path, "--nodes", files.nodes,
        "--out", root / "out" / "est.nc",
    ]  # fmt: skip
    return args, [str(files.nodes), "'s9'"]


def node_outside_area(files: Files, root: Path) -> tuple[list[object], list[str]]:
    nodes = root / "far_nodes.csv"
    write_nodes(nodes, ["s1"], Poses.nadir([[2.5, 1.0]], 1.8))  # x = 2.5 m > size_x = 2 m
    args = ["plan", files.config, "--nodes", nodes, "--out", root / "out" / "wp.csv"]
    return args, [str(nodes), "'s1'"]


def too_many_nodes(files: Files, root: Path) -> tuple[list[object], list[str]]:
    count = len(static_candidates(TINY)) + 1  # one more than the candidate lattice holds
    args = ["place", files.config, "--count", count, "--out", root / "out" / "nodes.csv"]
    return args, ["--count", str(count)]


BAD_INPUTS = [
    bad_config,
    readings_without_value,
    time_goes_back,
    all_outside,
    truth_on_another_grid,
    unknown_node,
    node_outside_area,
    too_many_nodes,
]


@pytest.mark.parametrize("case", BAD_INPUTS, ids=lambda f: f.__name__)
def test_bad_input_exits_2_with_one_line_and_no_output(
    capsys: pytest.CaptureFixture[str], files: Files, tmp_path: Path, case: object
) -> None:
    (tmp_path / "out").mkdir()
    argv, names = case(files, tmp_path)  # type: ignore[operator]
    status, stdout, err = run(capsys, *argv)
    assert status == 2
    assert err.endswith("\n")
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"fieldsense {argv[0]}: ")
    for name in names:
        assert name in lines[0]
    assert list((tmp_path / "out").iterdir()) == []  # no output, no temporary file left
    assert stdout == ""


def test_unknown_node_message_quotes_the_plain_id(
    capsys: pytest.CaptureFixture[str], files: Files, tmp_path: Path
) -> None:
    (tmp_path / "out").mkdir()
    argv, _ = unknown_node(files, tmp_path)
    status, _, err = run(capsys, *argv)
    assert status == 2
    assert "no static node 's9'" in err


def test_estimate_reads_a_ros_bag(
    capsys: pytest.CaptureFixture[str], files: Files, tmp_path: Path
) -> None:
    """`--readings` takes a flight log: a ROS 1 bag written by rosbags' own writer
    (tests/logbuilders.py), 62 readings at 31 Hz over 2 s, poses at 64 Hz inside the area."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import logbuilders as lb

    store = lb.typestore(1)
    pose_ns = np.arange(129) * 15_625_000  # 64 Hz for 2 s
    read_ns = np.round((np.arange(62) + 0.5) * 1e9 / 31).astype(np.int64)
    xy = 0.5 + 0.4 * pose_ns[:, None] / 1e9 * np.array([1.0, 0.5])  # inside the 2 x 2 m area
    level = [1.0, 0.0, 0.0, 0.0]  # qw, qx, qy, qz: the sensor looks straight down
    poses = [
        (int(t), lb.ros_pose(store, "geometry_msgs/msg/PoseStamped", int(t), [*p, 1.8], level))
        for t, p in zip(pose_ns, xy, strict=True)
    ]
    temps = [
        (int(t), lb.ros_temperature(store, "sensor_msgs/msg/Temperature", int(t), 30.0 + k / 10))
        for k, t in enumerate(read_ns)
    ]
    bag = lb.write_bag(
        tmp_path / "flight.bag",
        1,
        {
            "/mocap": ("geometry_msgs/msg/PoseStamped", poses),
            "/ir": ("sensor_msgs/msg/Temperature", temps),
        },
    )
    out = tmp_path / "est.nc"
    status, stdout, err = run(capsys, "estimate", files.config, "--readings", bag, "--out", out)
    assert (status, err) == (0, "")
    assert f"{bag} (rosbag1): 62 readings read, 62 kept" in stdout
    with xr.open_dataset(out) as ds:
        assert int(ds.attrs["readings_used"]) == 62
        assert ds["mean"].dims == ("y", "x")


def test_plan_writes_a_qgroundcontrol_mission(
    capsys: pytest.CaptureFixture[str], files: Files, tmp_path: Path
) -> None:
    """`--out x.plan --origin` writes QGroundControl's plan JSON (fileType "Plan"); without
    an origin the geodetic formats are refused before planning, nothing written."""
    import json

    out = tmp_path / "mi.plan"
    status, _, err = run(
        capsys,
        "plan",
        files.config,
        "--planner",
        "grid",
        "--out",
        out,
        "--origin",
        "46.52,6.56,380",
    )
    assert (status, err) == (0, "")
    doc = json.loads(out.read_text(encoding="utf-8"))
    assert doc["fileType"] == "Plan"
    assert doc["mission"]["plannedHomePosition"] == [46.52, 6.56, 380.0]
    bad = tmp_path / "no_origin.waypoints"
    status, _, err = run(capsys, "plan", files.config, "--out", bad)
    assert status == 2
    assert "--origin" in err
    assert not bad.exists()


def test_estimate_into_a_folder_scores_the_flight(
    capsys: pytest.CaptureFixture[str], files: Files, tmp_path: Path
) -> None:
    def estimate(out: object, *truth: object) -> tuple[int, str, str]:
        return run(
            capsys, "estimate", files.config, "--readings", files.readings, *truth, "--out", out
        )

    out = tmp_path / "score"
    status, _, err = estimate(f"{out}/", "--truth", files.truth)
    assert (status, err) == (0, "")
    for name in ("estimate.nc", "rmse.csv", "rmse.png", "trajectory.png", "maps.png"):
        assert (out / name).exists()
    with xr.open_dataset(out / "estimate.nc") as ds:
        assert ds["rmse"].dims == ("time",)
        final = float(ds["rmse"].values[-1])
    # the single-file estimate of the same readings scores the same final RMSE
    single = tmp_path / "est.nc"
    assert estimate(single, "--truth", files.truth)[0] == 0
    with xr.open_dataset(single) as ds:
        assert float(ds.attrs["rmse_degC"]) == pytest.approx(final, rel=1e-9)
    status, _, err = estimate(f"{tmp_path / 'other'}/")
    assert status == 2
    assert "--truth" in err
