"""Monte-Carlo studies (DESIGN section 8; paper Fig. 8): static counts x planners x runs.

For each static-node count and planner (a *cell*) everything that depends on statistics
only is computed once (per study, shared by its workers: :mod:`fieldsense.study.prepared`):
the static placement (greedy MI), the plan, the readings' poses, the sparse map from a
gridded field to readings, and (spectral solver) the batches' Kalman gains. Each run then
draws its own field and noise, and the posterior mean at every decision step follows from
the gains in ``O(M n)`` per run, batched over runs; the RMSE of the mean against the field
is recorded at every step (``t = 0`` is after the static readings, before the flight).

Seeds. Run ``r`` draws its field from ``default_rng([seed, 0, r])``: the same field for every
cell, so that planners and static counts are compared on common fields. Its constant mean
is drawn from the prior the estimator uses (``N(mean, mean_std^2)``, DESIGN section 3), with
the standard normal deviate from ``default_rng([seed, 3, r])``; for ``mean_std = 0`` it is
``mean``, and for ``inf`` (GLS, whose estimate moves with the mean and leaves the RMSE
unchanged) it is ``mean`` as well. The static readings' noise of run ``r`` with ``c`` nodes
comes from ``default_rng([seed, 1, c, r])`` (common to the planners, whose static readings
are the same), the mobile readings' from ``default_rng([seed, 2, c, i_p, r])`` with ``i_p``
the planner's index in ``("grid", "entropy", "mi", "horizon")``. A run's numbers therefore do not
depend on how runs are grouped or on how many workers compute them.

Layouts. With ``[study] layouts = L`` the runs are split into ``L`` consecutive blocks
(run ``r`` in block ``r L // runs``), and block ``b >= 1`` re-draws the study's two
arbitrary lattices by one offset ``u`` uniform in ``[-1/2, 1/2]^2`` cells, from
``default_rng([seed, 4, b])``: the static nodes are placed over the candidate lattice
shifted by ``u`` of its cell, and MI's quadrature lattice (MI and any planner that reads
it: all but the grid and entropy) is shifted by ``u`` of its own cell. A greedy path is a
discontinuous function of its criterion, so a shift that leaves the criterion unchanged
within its quadrature error can send the drone elsewhere; over blocks, the standard errors
cover that. Block 0 keeps the unshifted lattices (``L = 1``: the paper's single layout and
path). RMSE is scored over ``[study] score_region`` (default: the whole area).
"""

from __future__ import annotations

import itertools
import math
import threading
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray
from scipy import sparse

from fieldsense._typing import Array
from fieldsense.config import Config, from_mapping, render
from fieldsense.geometry.area import Area
from fieldsense.gp.dense import DensePosterior
from fieldsense.gp.fields import GridSampler
from fieldsense.gp.posterior import Posterior, mean_shift
from fieldsense.gp.prior import area_from_config, model_from_config
from fieldsense.gp.spectral import Gain, SpectralPosterior
from fieldsense.planning.mission import (
    fleet_readings,
    place_static,
    plan_fleet,
    problem,
    static_readings,
)
from fieldsense.planning.placement import Placement
from fieldsense.planning.planners.base import Plan
from fieldsense.sensing.readings import Readings, sampling_matrix
from fieldsense.study.solver import dense_means, dense_terms, study_prior

PLANNER_INDEX = {"grid": 0, "entropy": 1, "mi": 2, "horizon": 3}
LATTICE_FREE = ("grid", "entropy")  # planners that never read MI's quadrature lattice
STUDY_SEEDS = (
    "field of run r: numpy default_rng([seed, 0, r]); its mean: mean + mean_std * z, z the "
    "standard normal of default_rng([seed, 3, r]) (mean itself for mean_std = 0 or inf); "
    "static readings' noise of run r with c "
    "static nodes: default_rng([seed, 1, c, r]); mobile readings' noise of run r in cell "
    "(c, planner p): default_rng([seed, 2, c, i_p, r]), i_p = 0, 1, 2, 3 for grid, entropy, "
    "mi, horizon; "
    "layout b >= 1: static candidate lattice offset default_rng([seed, 4, b]).uniform(-s/2, "
    "s/2, 2), s = static.candidate_spacing, and MI's quadrature lattice shifted by the same "
    "uniform deviates in units of its own cell; run r uses layout r * layouts // runs"
)


@dataclass(frozen=True)
class Cell:
    """What a cell shares across its runs (statistics only, no field values)."""

    static: int
    planner: str
    layout: int
    placement: Placement
    plan: Plan
    steps: Array  # (T,) evaluation times (s)
    readings: Readings  # static first, then mobile in time order
    bounds: NDArray[np.intp]  # (T,) readings used up to each step
    sampling: sparse.csr_matrix  # (n, cells) field -> noise-free readings
    prior: Posterior
    gains: tuple[Gain, ...] | None  # one per step (spectral solver), else None
    m1: Array | None  # (T, M) Sigma b_1 after each step
    oo: Array | None  # (T,) 1' C^-1 1 after each step
    plans: tuple[Plan, ...] = ()  # every drone's plan ([platform] count); plan is the first
    dense: DensePosterior | None = None  # given every reading (dense solver), else None
    whitened: Array | None = None  # (n, cells) L^-1 K_X* (dense solver), else None


def steps_of(cfg: Config) -> Array:
    """Decision times (s): 0, dt, 2 dt, ... and the end of the budget."""
    p = cfg.platform
    t = np.arange(0.0, p.budget_s + 1e-9, p.decision_period_s, dtype=np.float64)
    return t if abs(t[-1] - p.budget_s) < 1e-9 else np.append(t, p.budget_s).astype(np.float64)


def layout_blocks(layouts: int, runs: int) -> list[tuple[int, int]]:
    """``[start, stop)`` of each static layout's block of runs: run ``r`` is in block
    ``r * layouts // runs``."""
    starts = [-(-b * runs // layouts) for b in range(layouts + 1)]  # ceil(b runs / L)
    return list(itertools.pairwise(starts))


def layout_offset(cfg: Config, layout: int) -> tuple[float, float]:
    """Candidate-lattice offset (m) of static layout ``layout`` (0: none)."""
    if layout == 0:
        return (0.0, 0.0)
    s = cfg.static.candidate_spacing
    dx, dy = np.random.default_rng([cfg.study.seed, 4, layout]).uniform(-s / 2, s / 2, 2)
    return (float(dx), float(dy))


def lattice_shift(cfg: Config, layout: int) -> tuple[float, float]:
    """MI's quadrature-lattice offset of layout ``layout``, as a fraction of its cell (0:
    none): the deviates of :func:`layout_offset` in units of the cell."""
    if layout == 0:
        return (0.0, 0.0)
    du, dv = np.random.default_rng([cfg.study.seed, 4, layout]).uniform(-0.5, 0.5, 2)
    return (float(du), float(dv))


def cell_layout(static: int, planner: str, layout: int) -> int:
    """The layout a cell depends on: 0 (the only one) when it has no static nodes and its
    planner does not read MI's lattice."""
    return layout if static > 0 or planner not in LATTICE_FREE else 0


def score_mask(cfg: Config, area: Area) -> NDArray[np.bool_]:
    """``(ny, nx)`` cells RMSE is scored on: centres inside ``[study] score_region``."""
    box = cfg.study.score_region
    if not box:
        return np.ones(area.shape, dtype=bool)
    inside = area.contains(area.cells, tol=0.0)
    (x0, y0), (x1, y1) = box
    p = area.cells
    inside &= (p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 1] >= y0) & (p[:, 1] <= y1)
    return np.asarray(inside.reshape(area.shape), dtype=bool)


@lru_cache(maxsize=4)
def _placement(text: str, count: int, layout: int = 0) -> Placement:
    cfg = _config(text)
    return place_static(cfg, count, offset=layout_offset(cfg, layout))


def placement_of(text: str, count: int, layout: int = 0) -> Placement:
    """The greedy-MI placement of ``count`` static nodes of static layout ``layout`` (cached;
    shared by the cells of that count)."""
    return _placement(text, count, layout if count > 0 else 0)


@lru_cache(maxsize=2)
def _sampler(text: str) -> GridSampler:
    cfg = _config(text)
    return GridSampler.build(model_from_config(cfg), area_from_config(cfg))


@lru_cache(maxsize=8)
def cell_config(text: str) -> Config:
    """The configuration a study's canonical text stands for."""
    import tomllib

    return from_mapping(tomllib.loads(text))


_config = cell_config


def prepare(text: str, static: int, planner: str, layout: int = 0) -> Cell:
    """The shared part of cell ``(static, planner)`` of the study configured by ``text``,
    with layout ``layout`` (see :func:`cell_layout`)."""
    return _prepare(text, static, planner, cell_layout(static, planner, layout))


@lru_cache(maxsize=2)
def _prepare(text: str, static: int, planner: str, layout: int) -> Cell:
    return build(text, static, planner, layout, placement_of(text, static, layout))


_BUILT = threading.local()


def built() -> int:
    """How many cells :func:`build` has prepared in this thread (a study prepares each of
    its cells once, whatever the number of workers: tests/test_study.py counts them)."""
    return int(getattr(_BUILT, "cells", 0))


def build(text: str, static: int, planner: str, layout: int, placement: Placement) -> Cell:
    """Prepare cell ``(static, planner)`` of static layout ``layout`` (0 without static
    nodes) from its static ``placement`` (:func:`placement_of`); not cached, see
    :func:`prepare`. The plan and gains are computed with whatever BLAS threads the caller
    allows; a study's workers allow one, so the cells do not depend on the machine."""
    _BUILT.cells = built() + 1
    cfg = _config(text)
    area = area_from_config(cfg)
    prior = study_prior(cfg)
    s_read = static_readings(cfg, placement.poses)
    prob = problem(cfg, prior.condition(s_read), lattice_shift(cfg, layout))
    fleet = plan_fleet(cfg, prob, planner)
    times, _, mobile = fleet_readings(fleet, prob)
    steps = steps_of(cfg)
    readings = Readings.concat([s_read, mobile])
    bounds = len(s_read) + np.searchsorted(times, steps + 1e-9, side="right")
    gains, m1, oo = _gains(prior, readings, bounds)
    dense, whitened = None, None
    if _batched_dense(prior):
        assert isinstance(prior, DensePosterior)
        dense, whitened, oo = dense_terms(prior, readings, bounds, area)
    return Cell(
        static,
        planner,
        layout,
        placement,
        fleet.plans[0],
        steps,
        readings,
        bounds,
        sampling_matrix(area, readings.footprint),
        prior,
        gains,
        m1,
        oo,
        fleet.plans,
        dense,
        whitened,
    )


def _batched_dense(prior: Posterior) -> bool:
    """Whether the runs of a cell with ``prior`` take the batched dense path."""
    return isinstance(prior, DensePosterior)


def _gains(
    prior: Posterior, readings: Readings, bounds: NDArray[np.intp]
) -> tuple[tuple[Gain, ...] | None, Array | None, Array | None]:
    if not isinstance(prior, SpectralPosterior):
        return None, None, None
    post = prior
    gains, m1, oo = [], [], []
    done = 0
    for upto in bounds:
        post, gain = post.condition_with_gain(readings[done:upto])
        gains.append(gain)
        m1.append(post.m1)
        oo.append(post.summary.oo)
        done = int(upto)
    return tuple(gains), np.array(m1), np.array(oo)


def static_std_at_readings(
    text: str, static: int, planner: str, layout: int = 0, cell: Cell | None = None
) -> Array:
    """``[at readings, over the region]`` (degC): the static network's posterior std alone
    (known mean, Eq. 5) averaged over the mobile readings' centres (nearest grid cell) and
    over the scored cells; the paper's remark that the greedy planners measure where the
    static-only variance is high compares the two. ``cell``: the cell already prepared
    (default: :func:`prepare` it)."""
    cfg = _config(text)
    cell = prepare(text, static, planner, layout) if cell is None else cell
    area = area_from_config(cfg)
    n_static = int(cell.bounds[0])
    std = cell.prior.condition(cell.readings[:n_static]).prior_std(area)
    xy = cell.readings[n_static:].footprint.centres()
    if len(xy) == 0:
        return np.array([np.nan, float(np.mean(std[score_mask(cfg, area)]))])
    ix = np.clip(np.floor(xy[:, 0] / area.resolution).astype(int), 0, area.shape[1] - 1)
    iy = np.clip(np.floor(xy[:, 1] / area.resolution).astype(int), 0, area.shape[0] - 1)
    return np.array([float(np.mean(std[iy, ix])), float(np.mean(std[score_mask(cfg, area)]))])


def run_means(cfg: Config, runs: NDArray[np.intp]) -> Array:
    """The constant means ``(len(runs),)`` (degC) of the given runs' fields, drawn from the
    estimator's prior ``N(mean, mean_std^2)`` (see the module docstring)."""
    tau = cfg.field.mean_std
    if tau == 0 or math.isinf(tau):
        return np.full(len(runs), cfg.field.mean)
    z = [np.random.default_rng([cfg.study.seed, 3, int(r)]).standard_normal() for r in runs]
    return cfg.field.mean + tau * np.array(z)


def run_fields(text: str, runs: NDArray[np.intp]) -> Array:
    """The truth fields ``(len(runs), ny, nx)`` of the given runs (degC)."""
    cfg = _config(text)
    sampler = _sampler(text)
    means = run_means(cfg, runs)
    return np.stack(
        [
            sampler.sample(np.random.default_rng([cfg.study.seed, 0, int(r)]), 1, float(mu))[0]
            for r, mu in zip(runs, means, strict=True)
        ]
    )


def run_noise(cfg: Config, cell: Cell, runs: NDArray[np.intp]) -> Array:
    """Reading noise ``(n, len(runs))`` (degC) of the given runs in ``cell``: the static
    readings' noise is common to every planner of a static count, the mobile readings' is
    the cell's own (see the module docstring)."""
    sd = np.sqrt(cell.readings.noise_var)
    n_static = int(cell.bounds[0])
    seed, c, p = cfg.study.seed, cell.static, PLANNER_INDEX[cell.planner]
    out = np.empty((len(sd), len(runs)))
    for k, r in enumerate(runs):
        out[:n_static, k] = np.random.default_rng([seed, 1, c, int(r)]).standard_normal(n_static)
        out[n_static:, k] = np.random.default_rng([seed, 2, c, p, int(r)]).standard_normal(
            len(sd) - n_static
        )
    return np.asarray(out * sd[:, None], dtype=np.float64)


def simulate_chunk(
    text: str,
    static: int,
    planner: str,
    runs: NDArray[np.intp],
    layout: int = 0,
    cell: Cell | None = None,
) -> tuple[Array, Array]:
    """RMSE ``(len(runs), T)`` (degC) over the scored cells of the runs (all of static
    layout ``layout``) and their final mean maps ``(len(runs), ny, nx)``; computed with one
    BLAS thread (parallelism is across runs, and the numbers then do not depend on the
    machine's thread count). ``cell``: the cell already prepared (default: :func:`prepare`
    it, with one BLAS thread)."""
    with _single_thread_blas():
        cell = prepare(text, static, planner, layout) if cell is None else cell
        return _simulate_chunk(text, cell, runs)


def _simulate_chunk(text: str, cell: Cell, runs: NDArray[np.intp]) -> tuple[Array, Array]:
    cfg = _config(text)
    area = area_from_config(cfg)
    fields = run_fields(text, runs)
    values = cell.sampling @ fields.reshape(len(runs), -1).T + run_noise(cfg, cell, runs)
    if cell.gains is not None:
        return _filtered(cfg, cell, area, fields, values)
    if cell.dense is not None and cell.whitened is not None and cell.oo is not None:
        mask = score_mask(cfg, area)
        return dense_means(
            cfg, cell.dense, cell.whitened, cell.oo, cell.bounds, fields, values, mask
        )
    return _generic(cfg, cell, area, fields, values)


def _filtered(
    cfg: Config, cell: Cell, area: Area, fields: Array, values: Array
) -> tuple[Array, Array]:
    """Posterior means at every step from the cell's Kalman gains (spectral solver)."""
    assert cell.gains is not None
    assert cell.m1 is not None
    assert cell.oo is not None
    prior = cell.prior
    assert isinstance(prior, SpectralPosterior)
    mask = score_mask(cfg, area)
    u = values - cfg.field.mean
    m = np.zeros((prior.basis.size, u.shape[1]))
    u1 = np.zeros(u.shape[1])
    rmse, final = [], fields[:, :, :0]
    done = 0
    for t, (gain, upto) in enumerate(zip(cell.gains, cell.bounds, strict=True)):
        if upto > done:
            e = u[done:upto] - gain.H @ m
            m = m + gain.K @ e
            u1 = u1 + gain.z1 @ e
            done = int(upto)
        shift = mean_shift(u1, float(cell.oo[t]), cfg.field.mean_std)
        coefs = m - np.outer(cell.m1[t], shift)
        maps = (
            prior.basis.grid_means(coefs, area.x, area.y) + (cfg.field.mean + shift)[:, None, None]
        )
        rmse.append(np.sqrt(np.mean(((maps - fields) ** 2)[:, mask], axis=1)))
        final = maps
    return np.array(rmse).T, final


def _generic(
    cfg: Config, cell: Cell, area: Area, fields: Array, values: Array
) -> tuple[Array, Array]:
    """Any solver: condition each run's posterior step by step (slower, same numbers)."""
    rmse = np.zeros((fields.shape[0], len(cell.steps)))
    finals = np.zeros_like(fields)
    mask = score_mask(cfg, area)
    for k in range(fields.shape[0]):
        readings = cell.readings.with_values(values[:, k])
        post, done = cell.prior, 0
        for t, upto in enumerate(cell.bounds):
            post = post.condition(readings[done:upto])
            done = int(upto)
            mean = post.predict(area).mean
            rmse[k, t] = np.sqrt(np.mean((mean - fields[k])[mask] ** 2))
        finals[k] = mean
    return rmse, finals


def _single_thread_blas() -> AbstractContextManager[object]:
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - the pool's environment variables apply instead
        return nullcontext()
    limits: AbstractContextManager[object] = threadpool_limits(1)
    return limits


def config_text(cfg: Config) -> str:
    """The canonical text a study's runs are keyed by: the configuration with
    ``study.runs = 1``, since no run depends on how many others there are (unless the
    study has several static layouts, whose blocks of runs depend on it)."""
    if cfg.study.layouts > 1:
        return render(cfg)
    return render(cfg.with_values(study={"runs": 1}))
