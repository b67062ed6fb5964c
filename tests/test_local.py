"""The nearest-neighbour solver against the exact dense posterior (the oracle: Eqs. 4-7 from
the kernel at every pair of quadrature nodes, itself checked against scikit-learn in
test_posterior.py), on sub-problems small enough to compute exactly."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from fieldsense._typing import Array
from fieldsense.config import Config, SolverConfig
from fieldsense.geometry.area import Area
from fieldsense.geometry.poses import Poses
from fieldsense.gp.blocks import Block, entries, keys, nearest
from fieldsense.gp.covariance import CovarianceModel, make_model
from fieldsense.gp.dense import DensePosterior, footprint_covariance
from fieldsense.gp.fusion import within
from fieldsense.gp.local import LocalPosterior
from fieldsense.gp.prior import describe, make_prior
from fieldsense.gp.spectral import SpectralPosterior
from fieldsense.gp.tables import Lookup, Tables
from fieldsense.sensing.readings import Readings, observe
from fieldsense.sensing.sensors import InfraredSensor, PointSensor

AREA = Area((4.0, 4.0), 0.25)
LOWER, UPPER = np.array([-0.5, -0.5]), np.array([4.5, 4.5])
SENSOR = InfraredSensor(n_theta=3, n_phi=6)


def _readings(model_name: str, n: int, seed: int) -> tuple[CovarianceModel, Readings]:
    """``n`` nadir readings at random places with values drawn from the model itself
    (exact covariance of Eq. 7 plus noise), mean 0.3 degC."""
    rng = np.random.default_rng(seed)
    model = make_model(model_name, 1.0, 0.646, 0.0)
    obs = observe(SENSOR, Poses.nadir(rng.uniform(0.0, 4.0, (n, 2)), 1.8))
    c = footprint_covariance(model, obs.footprint, obs.footprint) + np.diag(obs.noise_var)
    return model, obs.with_values(np.linalg.cholesky(c) @ rng.standard_normal(n) + 0.3)


def _points(model_name: str, n: int, seed: int) -> tuple[CovarianceModel, Readings]:
    """``n`` point readings (noise 0.5) at random places, values drawn from the model;
    point-to-point covariances are the kernel itself, so the tables add no error."""
    rng = np.random.default_rng(seed)
    model = make_model(model_name, 1.0, 0.646, 0.0)
    obs = observe(PointSensor(0.5), Poses.nadir(rng.uniform(0.0, 4.0, (n, 2)), 1.0))
    c = model.matrix(obs.footprint.centres(), nugget=False) + np.diag(obs.noise_var)
    return model, obs.with_values(np.linalg.cholesky(c) @ rng.standard_normal(n) + 0.3)


@pytest.mark.parametrize(
    ("name", "mean_std"), [("exponential", 0.0), ("matern32", 1.0), ("spherical", math.inf)]
)
def test_exact_when_every_reading_is_a_neighbour(name: str, mean_std: float) -> None:
    """n <= neighbours with exact covariances: every block sees every reading and the
    summary is the exact one, so maps, level and likelihood equal the dense oracle's under
    each mean prior (known, N(0.3, 1), GLS) to rounding."""
    model, obs = _points(name, 120, 1)
    exact = DensePosterior(model, 0.3, mean_std).condition(obs)
    local = LocalPosterior.prior(model, LOWER, UPPER, mean=0.3, mean_std=mean_std)
    local = local.condition(obs[:70]).condition(obs[70:])  # incremental, as fusion does
    want, got = exact.predict(AREA), local.predict(AREA)
    assert np.max(np.abs(got.mean - want.mean)) < 1e-9
    assert np.max(np.abs(got.std - want.std)) < 1e-9
    assert got.level == pytest.approx(want.level, abs=1e-9)
    assert got.level_std == pytest.approx(want.level_std, abs=1e-9)
    assert local.log_marginal_likelihood() == pytest.approx(
        exact.log_marginal_likelihood(), abs=1e-8
    )


@pytest.mark.parametrize("mean_std", [0.0, math.inf])
def test_exact_up_to_twice_the_neighbours(mean_std: float) -> None:
    """Between ``neighbours`` and ``2 x neighbours`` readings every cell is still conditioned
    on every reading (one factor for all), in one batch or along a stream of them: maps and
    level equal the dense oracle's to 1e-9; one reading more and the blocks take over, their
    std above the exact one somewhere (a subset of the readings: the theorem below)."""
    model, obs = _points("exponential", 97, 3)
    local = LocalPosterior.prior(model, LOWER, UPPER, neighbours=48, mean=0.3, mean_std=mean_std)
    assert local.exact_up_to == 96
    for post in (local.condition(obs[:96]), local.condition(obs[:50]).condition(obs[50:96])):
        want = DensePosterior(model, 0.3, mean_std).condition(obs[:96]).predict(AREA)
        got = post.predict(AREA)
        assert np.max(np.abs(got.mean - want.mean)) < 1e-9
        assert np.max(np.abs(got.std - want.std)) < 1e-9
        assert got.level == pytest.approx(want.level, abs=1e-9)
    over = local.condition(obs).predict(AREA)
    exact = DensePosterior(model, 0.3, mean_std).condition(obs).predict(AREA)
    assert np.max(over.std - exact.std) > 1e-6
    if mean_std == 0.0:  # the theorem is for the known mean
        assert np.min(over.std - exact.std) > -1e-9


def test_exact_footprints_when_tables_are_off() -> None:
    """Infrared readings, tables' tolerance below any table's error: every footprint pair
    is summed node by node (gp.tables) and the solver equals the dense oracle."""
    model, obs = _readings("exponential", 40, 3)
    exact = DensePosterior(model, 0.0, math.inf).condition(obs).predict(AREA)
    local = LocalPosterior.prior(model, LOWER, UPPER, tol=1e-12, mean_std=math.inf)
    est = local.condition(obs).predict(AREA)
    assert local.tables.tables == {}
    assert np.max(np.abs(est.mean - exact.mean)) < 1e-9
    assert np.max(np.abs(est.std - exact.std)) < 1e-9


@pytest.mark.parametrize("name", ["exponential", "matern52"])
def test_std_never_below_exact_and_mean_within_its_variance(name: str) -> None:
    """n = 400 point readings, 48 neighbours, known mean, exact covariances. Theorem:
    conditioning on a subset cannot lower a Gaussian variance, so std >= exact (to
    rounding). Law of total variance: over fields drawn from the model, the mean's
    difference at a cell is N(0, var_local - var_exact), so it stays within 5 of those std
    (the bound of docs/solver.md; P(|Z| > 5) = 5.7e-7 per cell)."""
    model, obs = _points(name, 400, 2)
    exact = DensePosterior(model, 0.3).condition(obs).predict(AREA)
    local = LocalPosterior.prior(model, LOWER, UPPER, neighbours=48, mean=0.3).condition(obs)
    est = local.predict(AREA)
    assert np.min(est.std - exact.std) > -1e-9
    gap = np.sqrt(np.maximum(est.std**2 - exact.std**2, 0.0))
    assert np.all(np.abs(est.mean - exact.mean) <= 5.0 * gap + 1e-9)
    assert np.max(gap) > 1e-4  # the subsets do differ from all readings: not the exact case


@pytest.mark.parametrize("mean_std", [1.0, math.inf])
def test_unknown_mean_with_fewer_neighbours(mean_std: float) -> None:
    """Prior or GLS mean, 600 point readings, 64 neighbours: the level (Vecchia summary)
    within the bound of docs/solver.md, half the exact level's standard error, and its
    standard error within 10 %; the std within 0.01 sqrt(sill) of the exact one."""
    model, obs = _points("matern32", 600, 4)
    exact = DensePosterior(model, 0.3, mean_std).condition(obs).predict(AREA)
    local = LocalPosterior.prior(model, LOWER, UPPER, neighbours=64, mean=0.3, mean_std=mean_std)
    est = local.condition(obs).predict(AREA)
    assert abs(est.level - exact.level) <= 0.5 * exact.level_std
    assert est.level_std == pytest.approx(exact.level_std, rel=0.1)
    assert np.max(np.abs(est.std - exact.std)) < 0.01


@pytest.mark.parametrize("name", ["exponential", "matern52"])
def test_tables_error_bound(name: str) -> None:
    """Infrared readings with the default tables (tolerance 3e-3 of the sill), every reading
    a neighbour: maps within the bound of docs/solver.md, 20 x the tables' measured error
    times sqrt(sill) on the mean and 2 x times the sill on the variance (sill 1 here)."""
    model, obs = _readings(name, 120, 1)
    exact = DensePosterior(model, 0.0, math.inf).condition(obs).predict(AREA)
    local = LocalPosterior.prior(model, LOWER, UPPER, mean_std=math.inf).condition(obs)
    est = local.predict(AREA)
    err = local.tables.error
    assert 0 < err <= 3e-3
    assert np.max(np.abs(est.mean - exact.mean)) <= 20 * err
    assert np.max(np.abs(est.std**2 - exact.std**2)) <= 2 * err


def test_tables_match_exact_footprint_covariance() -> None:
    """Tabulated Eq. 7 against the node-by-node sum at random pairs (not the check pairs)."""
    model = make_model("matern32", 2.0, 0.646, 0.0)
    rng = np.random.default_rng(5)
    fp = SENSOR.footprint(Poses.nadir(rng.uniform(0.0, 4.0, (64, 2)), 1.8))
    tables = Tables(model, 6.0, 3e-3)
    ids = tables.classify(fp)
    assert np.all(ids == ids[0])
    assert ids[0] > 0
    got, todo = tables.matrix(ids, fp.centres(), ids, fp.centres())
    want = footprint_covariance(model, fp, fp)
    assert todo is None
    assert np.max(np.abs(got - want)) <= 3e-3 * model.sill


def test_tilted_readings_are_summed_exactly() -> None:
    """Readings of rare shapes (tilted) are irregular: their covariances are the exact sums."""
    model = make_model("exponential", 1.0, 0.646, 0.0)
    rng = np.random.default_rng(6)
    facing = np.column_stack([rng.normal(0, 0.2, 10), rng.normal(0, 0.2, 10), -np.ones(10)])
    poses = Poses(np.column_stack([rng.uniform(1, 3, (10, 2)), np.full(10, 1.8)]), facing)
    obs = observe(SENSOR, poses, rng.normal(size=10))
    local = LocalPosterior.prior(model, LOWER, UPPER).condition(obs)
    want = DensePosterior(model).condition(obs).covariance(obs.footprint)
    assert np.max(np.abs(local.covariance(obs.footprint) - want)) < 1e-10


def test_auto_takes_local_for_rough_kernels_and_says_so() -> None:
    for name in ("exponential", "matern32", "spherical"):
        prior = make_prior(make_model(name, 1.0, 0.646), LOWER, UPPER)
        assert isinstance(prior, LocalPosterior)
        assert describe(prior).startswith("solver: nearest-neighbour")
    smooth = make_prior(make_model("gaussian", 1.0, 0.646), LOWER, UPPER)
    assert isinstance(smooth, SpectralPosterior)
    assert "modes" in describe(smooth)
    assert SolverConfig().neighbours == 256


def test_the_neighbours_reach_is_stated_where_it_leaves_correlation_out() -> None:
    """The reach of each block's m nearest readings among n uniform readings on an area A
    is, away from the edges, the radius holding m of them: sqrt(m A / (pi n)) (0.255 m for
    256 of 20,000 on 16 m^2); the note states it, and is left out when every reading is a
    neighbour or the correlation there is below 5 %."""
    prior = make_prior(make_model("exponential", 1.0, 0.646), LOWER, UPPER)
    assert isinstance(prior, LocalPosterior)
    rng = np.random.default_rng(20)
    assert prior.exact_up_to == 512
    assert prior.reach_note(rng.uniform(0.0, 4.0, (512, 2))) is None  # all conditioned: exact
    assert prior.reach_note(rng.uniform(0.0, 4.0, (600, 2))) is not None  # reach 1.5 m: rho 0.1
    short = make_prior(make_model("exponential", 1.0, 0.3), LOWER, UPPER)
    assert isinstance(short, LocalPosterior)
    assert short.reach_note(rng.uniform(0.0, 4.0, (600, 2))) is None  # rho exp(-5): below 5 %
    note = prior.reach_note(rng.uniform(0.0, 4.0, (20_000, 2)))
    assert note is not None
    reach = float(note.split("reach about ")[1].split(" m")[0])
    assert reach == pytest.approx(math.sqrt(256 * 16.0 / (math.pi * 20_000)), rel=0.1)
    rho = float(note.split("correlation is still ")[1].split(":")[0])
    assert rho == pytest.approx(math.exp(-reach / 0.646), abs=0.01)
    assert "[solver] method = 'dense'" in note


def test_within_drops_a_reading_that_looks_far_outside() -> None:
    """One reading at 80 degrees of roll lands far away: dropped and counted."""
    cfg = Config()
    roll = np.radians(80.0)
    facing = np.array([[0.0, 0.0, -1.0], [0.0, np.sin(roll), -np.cos(roll)]])
    poses = Poses(np.array([[2.0, 2.0, 1.8], [2.0, 2.0, 1.8]]), facing)
    obs = observe(SENSOR, poses, np.zeros(2))
    kept, keep = within(obs, AREA, cfg.area.margin)
    assert keep.tolist() == [True, False]
    assert len(kept) == 1


def test_incremental_map_between_exact_and_fresh() -> None:
    """Maps along a stream of readings (the scoring path): kept blocks grow by the readings
    that enter their nearest ones (gp.blocks), so each block is conditioned on a superset of
    the readings a fresh posterior (the readings in one batch) gives it. Theorem (as above):
    more readings cannot raise a Gaussian variance, so each map's std lies between the exact
    std (dense oracle) and the fresh map's, and its mean within 5 sqrt(var - var_exact) of
    the exact mean (known mean); the first map, with nothing kept yet, is the fresh one."""
    model, obs = _points("exponential", 360, 7)
    post = LocalPosterior.prior(model, LOWER, UPPER, neighbours=32, mean=0.3)
    grown = 0
    for k in range(200, 361, 40):
        post = post.condition(obs[max(0, k - 40) : k] if k > 200 else obs[:k])
        got = post.predict(AREA)
        grown += sum(1 for b in post.cache.blocks.values() if isinstance(b, Block) and b.size > 32)
        fresh = LocalPosterior.prior(model, LOWER, UPPER, neighbours=32, mean=0.3)
        want = fresh.condition(obs[:k]).predict(AREA)
        exact = DensePosterior(model, 0.3).condition(obs[:k]).predict(AREA)
        if k == 200:
            assert np.max(np.abs(got.mean - want.mean)) < 1e-12
            assert np.max(np.abs(got.std - want.std)) < 1e-12
        assert np.max(got.std - want.std) < 1e-12
        assert np.min(got.std - exact.std) > -1e-9
        gap = np.sqrt(np.maximum(got.std**2 - exact.std**2, 0.0))
        assert np.all(np.abs(got.mean - exact.mean) <= 5.0 * gap + 1e-9)
    assert grown > 0  # some blocks were grown rather than computed afresh


def test_blocks_rank_and_entries_against_a_sort() -> None:
    """gp.blocks from the definition: ``nearest`` equals a full sort of every reading's key
    (ties by index), and a reading enters when fewer than m earlier readings rank at or
    before it; the running top m equal a full sort of the readings so far."""
    rng = np.random.default_rng(8)
    xy = np.round(rng.uniform(0.0, 4.0, (500, 2)), 1)  # rounded: ties in the keys
    lo, hi = np.array([1.0, 1.5]), np.array([1.4, 1.9])
    k = keys(lo, hi, xy)
    want = np.lexsort((np.arange(500), k))[:40]
    got, gk = nearest(cKDTree(xy), xy, lo, hi, 40)
    assert np.array_equal(got, want)
    assert np.array_equal(gk, k[want])
    top = (
        k[np.lexsort((np.arange(100), k[:100]))[:40]],
        np.lexsort((np.arange(100), k[:100]))[:40],
    )
    for s in range(100, 500, 37):
        new = np.arange(s, min(500, s + 37))
        enter, top = entries(top, k[new], new, 40)
        for j, i in enumerate(new):
            assert enter[j] == (np.sum(k[:i] <= k[i]) < 40)
        upto = np.lexsort((np.arange(new[-1] + 1), k[: new[-1] + 1]))[:40]
        assert np.array_equal(top[1], upto)


def test_a_shape_seen_in_small_batches_gets_its_table() -> None:
    """A 31 Hz flight conditioned every second brings 31 readings a batch, fewer than
    tables.MIN_COUNT = 32: the shape is counted over batches, gets its table at the second,
    and the first batch's readings take its id too (none left to the exact sums)."""
    model = make_model("exponential", 1.0, 0.646, 0.0)
    rng = np.random.default_rng(9)
    obs = observe(SENSOR, Poses.nadir(rng.uniform(0.0, 4.0, (62, 2)), 1.8), np.zeros(62))
    post = LocalPosterior.prior(model, LOWER, UPPER).condition(obs[:31])
    assert np.all(post._all[0].shapes == -1)  # 31 < MIN_COUNT: not yet a shape
    post = post.condition(obs[31:])
    shapes = post._all[0].shapes
    assert np.all(shapes == shapes[0])
    assert shapes[0] > 0


def _dense_terms(c: Array, k: Array, u: Array, prior_var: Array) -> Array:
    """The three rows of Eqs. 4-5 from their definition, by numpy.linalg.solve on ``c``."""
    sol = np.linalg.solve(c, k)
    return np.array([u @ sol, np.ones(len(c)) @ sol, prior_var - np.sum(k * sol, axis=0)])


def test_block_grown_and_refreshed_equals_its_definition() -> None:
    """gp.blocks.Block against numpy.linalg.solve on the covariance of the block's readings:
    built on 40 readings, grown by batches of 7 (rows appended to the factor), refreshed to
    a subset that keeps a prefix (the factor's first rows kept, the rest refactored), grown
    again; its terms equal Eqs. 4-5 given exactly its readings after every step."""
    rng = np.random.default_rng(11)
    model = make_model("exponential", 1.0, 0.646, 0.0)
    xy, cells = rng.uniform(0.0, 2.0, (90, 2)), rng.uniform(0.5, 1.5, (16, 2))
    c_all = model.matrix(xy, nugget=False) + 0.25 * np.eye(90)
    k_all = model.smooth_covariance(np.linalg.norm(xy[:, None] - cells[None], axis=2))
    u_all, r_all, pv = rng.normal(size=90), np.full(90, 0.25), np.full(16, model.sill)
    what, none = ("local solver", "fix"), (np.zeros(0), np.zeros(0, dtype=np.int64))

    def check(blk: Block) -> None:
        i = blk.idx
        want = _dense_terms(c_all[np.ix_(i, i)], k_all[i], u_all[i], pv)
        assert np.max(np.abs(blk.terms - want)) < 1e-10

    idx = np.arange(40)
    blk = Block.build(idx, c_all[:40, :40], k_all[:40], r_all[:40], u_all[:40], pv, none, what)
    check(blk)
    for s in range(40, 75, 7):
        new = np.arange(s, s + 7)
        b, d = c_all[np.ix_(blk.idx, new)], c_all[np.ix_(new, new)]
        blk.grow(new, b, d, k_all[new], r_all[new], u_all[new], what)
        check(blk)
    assert blk.size == 75
    keep = np.concatenate([np.arange(12), rng.permutation(np.arange(13, 75))[:30]])
    ids = blk.idx[keep]
    blk.refresh(keep, r_all[ids], u_all[ids], pv, what)
    assert np.array_equal(blk.idx, ids)
    check(blk)
    new = np.arange(75, 90)
    blk.grow(
        new,
        c_all[np.ix_(blk.idx, new)],
        c_all[np.ix_(new, new)],
        k_all[new],
        r_all[new],
        u_all[new],
        what,
    )
    check(blk)


def test_lookup_equals_numpy_interp() -> None:
    """gp.tables.Lookup against numpy.interp (the oracle) on uneven nodes, at the nodes,
    next to them and beyond both ends."""
    rng = np.random.default_rng(12)
    grid = np.concatenate([[0.0], np.cumsum(rng.uniform(0.01, 0.2, 300))])
    values = np.cos(grid) + rng.normal(0, 0.01, grid.size)
    d = np.concatenate(
        [
            rng.uniform(-1.0, grid[-1] + 1.0, 20000),
            grid,
            np.nextafter(grid, -1.0),
            np.nextafter(grid, 99.0),
        ]
    )
    got = Lookup.build(grid, values)(d)
    assert np.max(np.abs(got - np.interp(d, grid, values))) < 1e-12


def test_maps_up_to_neighbours_readings_along_a_flight_are_exact() -> None:
    """Up to ``neighbours`` readings every reading conditions every cell; along a stream of
    batches the lineage keeps one factor and grows it. Point readings (exact covariances):
    each map equals the dense oracle's to 1e-9; infrared readings whose shape gets its table
    only at the second batch: each map equals a fresh posterior's to 1e-10."""
    model, obs = _points("matern32", 120, 13)
    post = LocalPosterior.prior(model, LOWER, UPPER, mean=0.3)
    for k in range(30, 121, 30):
        post = post.condition(obs[k - 30 : k])
        got = post.predict(AREA)
        want = DensePosterior(model, 0.3).condition(obs[:k]).predict(AREA)
        assert np.max(np.abs(got.mean - want.mean)) < 1e-9
        assert np.max(np.abs(got.std - want.std)) < 1e-9
    assert isinstance(post.cache.blocks.get(b""), Block)
    model, ir = _readings("exponential", 93, 14)
    post = LocalPosterior.prior(model, LOWER, UPPER, mean=0.3)
    for k in (31, 62, 93):
        post = post.condition(ir[k - 31 : k])
        got = post.predict(AREA)
        fresh = LocalPosterior.prior(model, LOWER, UPPER, mean=0.3).condition(ir[:k])
        want = fresh.predict(AREA)
        assert np.max(np.abs(got.mean - want.mean)) < 1e-10
        assert np.max(np.abs(got.std - want.std)) < 1e-10


def test_known_mean_maps_do_not_compute_the_vecchia_summary() -> None:
    """The summary is computed when first asked for: a known-mean map along a flight does
    not need it; asked for later, it equals the summary computed batch by batch (the same
    Vecchia increments, summed in another grouping: 1e-9 relative)."""
    model, obs = _points("exponential", 400, 15)
    post = LocalPosterior.prior(model, LOWER, UPPER, neighbours=48, mean=0.3)
    eager = LocalPosterior.prior(model, LOWER, UPPER, neighbours=48, mean=0.3)
    for k in range(100, 401, 100):
        post = post.condition(obs[k - 100 : k])
        post.predict(AREA)
        assert "summary" not in post.__dict__
        eager = eager.condition(obs[k - 100 : k])
        _ = eager.summary
    lazy, want = post.summary, eager.summary
    assert lazy.n == want.n == 400
    for name in ("logdet", "uu", "u1", "oo"):
        assert getattr(lazy, name) == pytest.approx(getattr(want, name), rel=1e-9)
