"""Properties of the mobile planners (DESIGN section 7), pyroboplan-style."""

from __future__ import annotations

import numpy as np
import pytest

from fieldsense.config import Config
from fieldsense.geometry.poses import Poses
from fieldsense.gp.prior import area_from_config, prior_from_config
from fieldsense.planning.mission import plan_mission, problem
from fieldsense.planning.planners.greedy import GreedyPlanner
from fieldsense.planning.planners.grid import GridPlanner

# A small setting (2 x 2 m, 5 Hz) keeping the same physics as the defaults.
SMALL = Config().with_values(
    area={"size": (2.0, 2.0), "resolution": 0.1, "flight_region": ((0.3, 0.3), (1.7, 1.7))},
    platform={"start": (1.0, 1.0), "budget_s": 20.0},
    sensor={"rate_hz": 5.0},
    static={"candidate_spacing": 0.25},
)
PLANNERS = ["grid", "entropy", "mi"]


def _cfg(**platform: float) -> Config:
    return SMALL.with_values(platform=platform) if platform else SMALL


@pytest.mark.parametrize("name", PLANNERS)
def test_plan_respects_start_speed_region_and_budget(name: str) -> None:
    cfg = _cfg()
    m = plan_mission(cfg, name, nodes=Poses.nadir(np.zeros((0, 2)), 1.8))
    plan = m.plan
    p = cfg.platform
    np.testing.assert_allclose(plan.path[0, :2], p.start)
    assert plan.t[0] == 0.0
    assert np.all(np.diff(plan.t) > 0)
    assert plan.t[-1] <= p.budget_s + 1e-9
    speed = np.linalg.norm(np.diff(plan.path, axis=0), axis=1) / np.diff(plan.t)
    assert np.all(speed <= p.speed * (1 + 1e-9))
    area = area_from_config(cfg)
    assert np.all(area.contains(plan.path[:, :2], region=True))
    np.testing.assert_allclose(plan.path[:, 2], p.height)
    # readings along the path at the sensor rate: t = k / rate, k >= 1
    times = plan.sample_times(cfg.sensor.rate_hz)
    np.testing.assert_allclose(np.diff(times), 1 / cfg.sensor.rate_hz)
    assert len(m.mobile) == len(times) == int(np.floor(plan.t[-1] * cfg.sensor.rate_hz + 1e-9))
    assert np.all(area.contains(m.mobile.footprint.centres(), region=True))


@pytest.mark.parametrize("name", PLANNERS)
def test_same_configuration_gives_the_same_plan(name: str) -> None:
    a = plan_mission(_cfg(), name).plan
    b = plan_mission(_cfg(), name).plan
    np.testing.assert_array_equal(a.path, b.path)
    np.testing.assert_array_equal(a.t, b.t)


@pytest.mark.parametrize("name", PLANNERS)
def test_more_budget_never_ends_with_a_larger_mean_variance(name: str) -> None:
    """Conditioning on more readings never increases a GP's variance; the planners must
    not waste a larger budget (DESIGN section 7 / issue 2 properties)."""
    area = area_from_config(SMALL)
    last = np.inf
    for budget in (5.0, 10.0, 20.0, 40.0):
        m = plan_mission(_cfg(budget_s=budget), name)
        post = prior_from_config(SMALL).condition(m.static).condition(m.mobile)
        var = float(np.mean(post.prior_std(area) ** 2))
        assert var <= last + 1e-9
        last = var


def test_mi_path_keeps_further_from_the_border_than_entropy() -> None:
    """MI is not drawn to the border the way entropy is (DESIGN section 6)."""
    cfg = _cfg(budget_s=15.0)
    ent = plan_mission(cfg, "entropy").plan.path[:, :2]
    mi = plan_mission(cfg, "mi").plan.path[:, :2]
    lo, hi = np.array([0.3, 0.3]), np.array([1.7, 1.7])

    def border(p: np.ndarray) -> float:
        return float(np.mean(np.minimum(p - lo, hi - p).min(axis=1)))

    assert border(mi) >= border(ent)


def test_static_nodes_condition_the_mobile_plan() -> None:
    """A static node just east of the start makes the entropy planner's first move go
    elsewhere (without nodes, the first decision is a tie broken to the east)."""
    cfg = _cfg(budget_s=3.0)
    free = plan_mission(cfg, "entropy", nodes=Poses.nadir(np.zeros((0, 2)), 1.8)).plan
    assert free.path[1, 0] > free.path[0, 0] + 0.29  # east, by the documented tie rule
    node = Poses.nadir([[1.3, 1.0]], 1.8)
    constrained = plan_mission(cfg, "entropy", nodes=node).plan
    assert constrained.path[1, 0] < free.path[1, 0] - 1e-6


def test_grid_is_a_boustrophedon_that_grows_with_the_budget() -> None:
    """After the transit from the start, sweeps along one axis alternate in direction and
    are joined by steps along the other (DESIGN section 7's lawnmower)."""
    cfg = _cfg(budget_s=40.0)
    prob = problem(cfg, prior_from_config(cfg))
    plan = GridPlanner().plan(prob)
    seg = np.diff(plan.path[1:, :2], axis=0)  # path[0] is the start, path[1] the first corner
    axis = int(np.argmax(np.abs(seg[0])))  # the sweep axis
    sweeps, steps = seg[0::2], seg[1::2]
    np.testing.assert_allclose(sweeps[:, 1 - axis], 0.0, atol=1e-12)
    np.testing.assert_allclose(steps[:, axis], 0.0, atol=1e-12)
    signs = np.sign(sweeps[:, axis])
    assert np.all(signs[1:] == -signs[:-1])
    assert plan.t[-1] <= 40.0 + 1e-9
    longer = GridPlanner().plan(problem(_cfg(budget_s=80.0), prob.prior))
    assert len(longer.path) > len(plan.path)
    assert longer.t[-1] <= 80.0 + 1e-9


def test_candidates_on_rings_stay_inside_the_region() -> None:
    cfg = SMALL.with_values(planner={"candidates": 8, "rings": 2})
    prob = problem(cfg, prior_from_config(cfg))
    here = np.array([0.35, 1.0])  # near the west border of the flight region
    cand = GreedyPlanner.candidates(prob, here, 0.3)
    radii = np.linalg.norm(cand - here, axis=1)
    np.testing.assert_allclose(np.sort(np.unique(radii.round(12))), [0.15, 0.3])
    assert np.all(area_from_config(cfg).contains(cand, region=True))
    assert len(cand) < 16  # the western candidates were dropped


@pytest.mark.parametrize(
    ("flight", "score"),
    [
        (((0.0, 0.0), (4.0, 4.0)), ()),  # the paper's arena: flight region = scored area
        (((0.5, 0.5), (3.5, 3.5)), ()),  # a narrower flight region: lines clamped onto it
        (((0.0, 0.0), (4.0, 4.0)), ((1.0, 0.5), (3.0, 3.5))),  # a scored sub-region
    ],
)
@pytest.mark.parametrize("budget_s", [60.0, 120.0, 480.0])
def test_grid_lattice_covers_the_scored_region_clamped_into_the_flight_region(
    flight: tuple[tuple[float, float], tuple[float, float]],
    score: tuple[tuple[float, float], ...],
    budget_s: float,
) -> None:
    """DESIGN section 7: the grid's outermost lines lie within half a line spacing of every
    edge of the scored region (exactly half a spacing: the lines are its cell centres),
    except where that edge lies outside the flight region: there they are on the flight
    region's edge. Every turning point lies inside the flight region."""
    cfg = Config().with_values(
        area={"flight_region": [list(c) for c in flight]},
        platform={"budget_s": budget_s, "start": [2.0, 2.0]},
        study={"score_region": [list(c) for c in score], "runs": 1},
    )
    prob = problem(cfg, prior_from_config(cfg))
    pts = GridPlanner().plan(prob).path[1:, :2]  # the start is not a lattice point
    slo, shi = prob.score_bounds()
    flo, fhi = (np.array(c) for c in flight)
    assert np.all(pts >= flo - 1e-12)
    assert np.all(pts <= fhi + 1e-12)
    for axis in (0, 1):
        lines = np.unique(pts[:, axis].round(9))
        assert len(lines) >= 2
        spacing = (shi[axis] - slo[axis]) / len(lines)  # the unclamped line spacing
        for edge, outer in ((slo[axis], lines[0]), (shi[axis], lines[-1])):
            clamped = float(np.clip(edge, flo[axis], fhi[axis]))
            if abs(clamped - edge) > 1e-12 and abs(outer - edge) > spacing / 2 + 1e-9:
                assert outer == pytest.approx(clamped, abs=1e-9)  # on the flight edge
            else:
                assert abs(outer - edge) <= spacing / 2 + 1e-9
