"""Scoring a simulated flight against independent recomputations.

The flight: a field drawn with GridSampler from the configured model, static nodes placed and
a fixed-grid path planned by :func:`fieldsense.workflow.plan_mission` on a small setting,
readings simulated with :func:`fieldsense.sensing.readings.simulate`. Oracles:

- the RMSE and grid-RMS std at a time equal those of ONE posterior conditioned in a single
  batch on every reading taken by then (no incremental updates, no fast evaluation path:
  ``Posterior.predict`` and ``workflow.rmse``), to 1e-9 degC: the chunked updates and the
  O(M^2) evaluation are exact rearrangements, so only rounding may differ;
- the dense (exact) solver's score equals the spectral one's up to the spectral solver's
  kernel error (``solver.tolerance`` = 1e-6 of the sill): measured 2e-7 degC, 1e-4 asserted;
- files are read back with xarray, csv and matplotlib.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from fieldsense.config import Config
from fieldsense.errors import InputError
from fieldsense.evaluation.flight import FlightScore
from fieldsense.evaluation.metrics import rmse
from fieldsense.evaluation.scoring import (
    FILES,
    evaluate_flight,
    evaluation_times,
    score_flight,
    with_node_poses,
)
from fieldsense.geometry.poses import Poses
from fieldsense.gp.fields import GridSampler
from fieldsense.gp.posterior import Posterior
from fieldsense.gp.prior import area_from_config, model_from_config, prior_from_config
from fieldsense.io.readings import ReadingsTable
from fieldsense.planning.mission import plan_mission, static_readings
from fieldsense.sensing.readings import Readings, simulate

# 2 x 2 m at 0.1 m, 5 Hz for 20 s, 3 static nodes: the default physics, a small problem
SMALL = Config().with_values(
    area={"size": (2.0, 2.0), "resolution": 0.1, "flight_region": ((0.3, 0.3), (1.7, 1.7))},
    platform={"start": (1.0, 1.0), "budget_s": 20.0},
    sensor={"rate_hz": 5.0},
    static={"candidate_spacing": 0.25, "count": 3},
)
EXACT = 1e-9  # degC: rounding only


class Flight:
    """The simulated flight: truth, readings table and the pieces the oracle needs."""

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        area = area_from_config(cfg)
        rng = np.random.default_rng(7)
        self.truth = GridSampler.build(model_from_config(cfg), area).sample(rng, 1, 30.0)[0]
        mission = plan_mission(cfg, "grid")
        assert mission.placement is not None
        self.nodes = mission.placement.poses
        static = simulate(self.truth, area, mission.static, rng)
        mobile = simulate(self.truth, area, mission.mobile, rng)
        assert static.values is not None
        assert mobile.values is not None
        k = len(self.nodes)
        self.times = mission.times  # k / 5 s, k >= 1
        self.table = ReadingsTable.from_arrays(
            np.concatenate([np.zeros(k), self.times]),
            np.concatenate([self.nodes.position, mission.plan.positions(self.times)]),
            np.concatenate([static.values, mobile.values]),
            node=[f"s{i + 1}" for i in range(k)] + [""] * len(self.times),
        )
        self.static, self.mobile = static, mobile
        self.extents: list[tuple[np.ndarray, np.ndarray]] = []

    def prior(self, lower: np.ndarray, upper: np.ndarray) -> Posterior:
        """The default prior, remembering the extent so the oracle can use the same one."""
        self.extents.append((lower.copy(), upper.copy()))
        return prior_from_config(self.cfg, lower, upper)

    def oracle(self, tau: float) -> tuple[float, float]:
        """RMSE and grid-RMS std of one batch posterior on every reading up to ``tau``."""
        lower, upper = self.extents[-1]
        upto = self.mobile[np.flatnonzero(self.times <= tau + 1e-9)]
        post = prior_from_config(self.cfg, lower, upper).condition(
            Readings.concat([self.static, upto])
        )
        est = post.predict(area_from_config(self.cfg))
        return rmse(est.mean, self.truth), float(np.sqrt(np.mean(est.std**2)))


@pytest.fixture(scope="module")
def flight() -> Flight:
    return Flight(SMALL)


@pytest.fixture(scope="module")
def score(flight: Flight) -> FlightScore:
    return evaluate_flight(SMALL, flight.table, flight.truth, prior=flight.prior, start=0.0)


def test_evaluation_times_are_regular_plus_the_end(flight: Flight, score: FlightScore) -> None:
    # a decision period of 1 s; the grid plan ends before the 20 s budget, off the grid
    end = float(flight.times[-1])
    expected = np.append(np.arange(0.0, np.floor(end) + 1), end)
    np.testing.assert_allclose(score.t, expected, rtol=0, atol=1e-12)
    assert score.mobile_readings[0] == 0  # start = 0: the first reading is at 1/5 s
    assert score.mobile_readings[-1] == len(flight.times)
    np.testing.assert_array_equal(evaluation_times(0.0, 3.0, 1.0), [0.0, 1.0, 2.0, 3.0])
    np.testing.assert_array_equal(evaluation_times(5.0, 5.0, 1.0), [5.0])
    np.testing.assert_array_equal(evaluation_times(0.0, 1.5, 1.0), [0.0, 1.0, 1.5])


def test_final_rmse_equals_one_posterior_on_all_readings(
    flight: Flight, score: FlightScore
) -> None:
    want_rmse, want_std = flight.oracle(np.inf)
    assert abs(score.rmse[-1] - want_rmse) <= EXACT
    assert abs(score.mean_std[-1] - want_std) <= EXACT
    assert abs(rmse(score.estimate.mean, flight.truth) - want_rmse) <= EXACT
    np.testing.assert_allclose(score.error, score.estimate.mean - flight.truth, rtol=0, atol=0)


@pytest.mark.parametrize("tau", [0.0, 7.0, 12.0])  # within the grid flight (ends at 12.3 s)
def test_rmse_over_time_equals_independent_recomputations(
    flight: Flight, score: FlightScore, tau: float
) -> None:
    k = int(np.flatnonzero(np.isclose(score.t, tau))[0])
    want_rmse, want_std = flight.oracle(tau)
    assert abs(score.rmse[k] - want_rmse) <= EXACT
    assert abs(score.mean_std[k] - want_std) <= EXACT


def test_static_std_is_the_static_network_alone(flight: Flight, score: FlightScore) -> None:
    lower, upper = flight.extents[-1]
    post = prior_from_config(SMALL, lower, upper).condition(static_readings(SMALL, flight.nodes))
    np.testing.assert_allclose(
        score.static_std, post.prior_std(area_from_config(SMALL)), atol=EXACT
    )
    np.testing.assert_allclose(score.nodes, flight.nodes.position)
    assert score.node_ids == ("s1", "s2", "s3")
    assert score.static_readings == 3


def test_rmse_decreases_overall(score: FlightScore) -> None:
    half = len(score.t) // 2
    assert score.rmse[-1] < 0.7 * score.rmse[0]
    assert np.mean(score.rmse[half:]) < np.mean(score.rmse[:half])
    assert score.mean_std[-1] < score.mean_std[0]  # information never hurts


def test_dense_solver_agrees_with_the_spectral_one(flight: Flight, score: FlightScore) -> None:
    dense_cfg = SMALL.with_values(solver={"method": "dense"})
    dense = evaluate_flight(dense_cfg, flight.table, flight.truth, start=0.0)
    assert dense.solver == "DensePosterior"
    assert score.solver == "SpectralPosterior"
    np.testing.assert_allclose(dense.rmse, score.rmse, rtol=0, atol=1e-4)
    np.testing.assert_allclose(dense.mean_std, score.mean_std, rtol=0, atol=1e-4)


def test_files_have_the_right_dims_units_and_values(
    tmp_path: Path, flight: Flight, score: FlightScore
) -> None:
    out = tmp_path / "run"  # created
    got = score_flight(SMALL, flight.table, flight.truth, out, start=0.0, attrs={"readings": "x"})
    assert sorted(p.name for p in out.iterdir()) == sorted(FILES)
    np.testing.assert_allclose(got.rmse, score.rmse, rtol=0, atol=EXACT)
    with xr.open_dataset(out / "estimate.nc") as ds:
        for name in ("mean", "std", "truth", "error", "static_std"):
            assert ds[name].dims == ("y", "x")
            assert ds[name].attrs["units"] == "degC"
        for name in ("rmse", "mean_std"):
            assert ds[name].dims == ("time",)
            assert ds[name].attrs["units"] == "degC"
        assert ds["time"].attrs["units"] == "s"
        assert ds["x"].attrs["units"] == "m"
        np.testing.assert_array_equal(ds["rmse"].values, got.rmse)
        np.testing.assert_array_equal(ds["time"].values, got.t)
        np.testing.assert_array_equal(ds["truth"].values, flight.truth)
        assert ds.attrs["readings"] == "x"
        assert "[field]" in ds.attrs["config"]
    with (out / "rmse.csv").open(newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["t_s", "rmse_degC", "mean_std_degC", "mobile_readings"]
    np.testing.assert_array_equal(np.array(rows[1:], dtype=float)[:, 1], got.rmse)
    import matplotlib.image

    for name in ("rmse.png", "trajectory.png", "maps.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert matplotlib.image.imread(out / name).ndim == 3


def test_cells_without_truth_are_left_out(flight: Flight, score: FlightScore) -> None:
    # a mosaic that missed the left quarter of the area (NaN where no pixel landed)
    truth = flight.truth.copy()
    truth[:, :5] = np.nan
    got = evaluate_flight(SMALL, flight.table, truth, start=0.0)
    cells = np.isfinite(truth)
    est = score.estimate  # the same readings: the same final posterior
    want = np.sqrt(np.mean((est.mean[cells] - truth[cells]) ** 2))
    assert abs(got.rmse[-1] - want) <= EXACT
    assert abs(got.mean_std[-1] - np.sqrt(np.mean(est.std[cells] ** 2))) <= EXACT
    assert np.all(np.isnan(got.error[:, :5]))
    assert np.all(np.isfinite(got.error[:, 5:]))
    with pytest.raises(InputError, match="no finite cell"):
        evaluate_flight(SMALL, flight.table, np.full_like(truth, np.nan))


def test_mobile_only_flight_and_default_start(flight: Flight) -> None:
    mobile = flight.table.mobile()
    got = evaluate_flight(SMALL, mobile, flight.truth)
    assert got.start == pytest.approx(flight.times[0])  # default: the first mobile reading
    assert got.mobile_readings[0] == 1
    assert got.nodes.shape == (0, 3)
    assert got.node_ids == ()
    assert got.t[-1] == pytest.approx(flight.times[-1] - flight.times[0])


def test_node_poses_come_from_the_nodes_file(flight: Flight) -> None:
    moved = Poses(flight.nodes.position + np.array([0.1, 0.0, 0.0]), flight.nodes.facing)
    table = with_node_poses(flight.table, ["s1", "s2", "s3"], moved, "nodes.csv")
    static = table.static()
    np.testing.assert_allclose(static.position, moved.position)
    np.testing.assert_array_equal(table.mobile().position, flight.table.mobile().position)
    with pytest.raises(InputError, match=r"^nodes.csv: no static node 's3'"):
        with_node_poses(flight.table, ["s1", "s2"], moved[:2], "nodes.csv")


def test_bad_input_is_refused(tmp_path: Path, flight: Flight) -> None:
    with pytest.raises(InputError, match=r"truth has shape \(3, 3\)"):
        evaluate_flight(SMALL, flight.table, np.zeros((3, 3)))
    empty = flight.table.take(np.zeros(0, dtype=int))
    with pytest.raises(InputError, match=r"log\.csv: no readings"):
        evaluate_flight(SMALL, empty, flight.truth, where="log.csv")
    blocker = tmp_path / "file"
    blocker.write_text("x", encoding="utf-8")
    with pytest.raises(InputError, match="not a directory"):
        score_flight(SMALL, flight.table, flight.truth, blocker)
