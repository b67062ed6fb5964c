"""The study's solver: which one a study's cells use, and the batched runs of a dense cell.

Choice. A cell conditions on at most ``max(static_counts) + count * budget_s * rate_hz``
readings (3,740 for the default study), plus the MI planner's lattice (676). Under
``[solver] method = "auto"`` the study keeps the spectral solver where a basis fits (smooth
kernels); where none fits (rough kernels, for which ``auto`` takes the nearest-neighbour
solver elsewhere) it takes the dense solver, conditioning exactly on every reading, when
its memory fits :data:`DENSE_BYTES` (see :func:`dense_bytes`), and the nearest-neighbour
solver otherwise. Its footprint covariances come from tables of measured error
(:meth:`fieldsense.gp.dense.DensePosterior.tabled`): summing Eq. 7 node by node would take
a quarter of an hour per cell. Any other ``method`` is used as given. The choice is printed
before the work (:func:`describe_study`) and written to ``results.nc``.

Batched dense runs. With the readings' Cholesky factor ``L`` (grown batch by batch, so that
the first ``n_t`` rows are the factor of the first ``n_t`` readings) and the whitened cross
covariance ``W = L^-1 K_X*`` (readings x cells), both independent of the values, every
run's terms after step ``t`` are sums over the readings so far,

    k' C_t^-1 u = W[:n_t]' z_u[:n_t],   k' C_t^-1 1 = W[:n_t]' z_1[:n_t],
    1' C_t^-1 u = z_1[:n_t]' z_u[:n_t],  with z_u = L^-1 u, z_1 = L^-1 1,

so one triangular solve whitens every run's readings and each step adds one matrix product
of its new rows; the mean level follows :func:`fieldsense.gp.posterior.mean_shift` (known,
``tau`` or GLS), and the map is Eq. 4. The numbers equal those of conditioning each run
step by step (:func:`fieldsense.study.cells._generic`) up to rounding
(tests/test_study_solver.py).
"""

from __future__ import annotations

import math
import tomllib
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from fieldsense._typing import Array
from fieldsense.budgets import BudgetError, format_size
from fieldsense.config import Config, from_mapping, render
from fieldsense.geometry.area import Area
from fieldsense.geometry.poses import Poses
from fieldsense.gp.dense import DensePosterior
from fieldsense.gp.local import LocalPosterior
from fieldsense.gp.numerics import check_level, check_terms
from fieldsense.gp.posterior import Posterior, mean_shift
from fieldsense.gp.prior import (
    area_from_config,
    describe,
    model_from_config,
    planning_extent,
    prior_from_config,
    sensor_from_config,
)
from fieldsense.gp.tables import MIN_COUNT, POINT
from fieldsense.planning.lattice import make_lattice
from fieldsense.sensing.readings import Readings, observe

DENSE_BYTES = 4 * 2**30
"""Most memory (bytes) one cell's dense preparation may take (:func:`dense_bytes`): 0.9 GB
for the default study, so two workers stay within 8 GB; beyond it the study keeps the
nearest-neighbour solver."""


def most_readings(cfg: Config) -> tuple[int, int]:
    """The most readings a cell of ``cfg`` conditions on: with the MI planner's lattice
    (when an MI or horizon planner is in the study) and without."""
    p = cfg.platform
    mobile = p.count * (math.floor(p.budget_s * cfg.sensor.rate_hz + 1e-9) + 1)
    n = mobile + max(cfg.study.static_counts)
    if not {"mi", "horizon"} & set(cfg.study.planners):
        return n, n
    lattice = make_lattice(
        area_from_config(cfg),
        sensor_from_config(cfg),
        p.height,
        cfg.static.candidate_spacing,
        cfg.field.nugget,
    )
    return n + len(lattice.readings), n


def dense_bytes(cfg: Config) -> float:
    """Bytes of a dense cell's largest allocations: the planner's two factors and the
    copy made when one grows (``3 n_S^2`` doubles, ``n_S`` with the lattice), the factor
    and the whitened cross covariance kept for the runs (``n^2 + n x cells``), and the
    latter's product with a batch of runs."""
    return _dense_sizes(cfg)[0]


def cell_bytes(cfg: Config) -> float:
    """Bytes a worker holds at most while it prepares one dense cell: :func:`dense_bytes`,
    plus the page-aligned buffer its file is written through and that the worker keeps for
    the next cell (``study.prepared``; the kept factor and cross covariance, ``n^2 + n x
    cells`` doubles)."""
    allocations, kept = _dense_sizes(cfg)
    return allocations + kept


def _dense_sizes(cfg: Config) -> tuple[float, float]:
    """:func:`dense_bytes`, and the bytes of what a dense cell keeps (its file's size)."""
    with_lattice, n = most_readings(cfg)
    cells = int(area_from_config(cfg).cells.shape[0])
    kept = 8.0 * (n * n + n * cells)
    return 8.0 * (3 * with_lattice**2 + n * cells) + kept, kept


def takes_dense(cfg: Config, prior: Posterior | None = None) -> bool:
    """Whether the study of ``cfg`` takes the tabulated dense solver (module docstring);
    ``prior``: ``cfg``'s own prior, if already built."""
    if cfg.solver.method != "auto" or dense_bytes(cfg) > DENSE_BYTES:
        return False
    return isinstance(prior_from_config(cfg) if prior is None else prior, LocalPosterior)


def check_memory(cfg: Config, limit: float, workers: int) -> None:
    """Refuse (:class:`~fieldsense.budgets.BudgetError`) a study whose dense cells, one
    prepared on each of ``workers`` processes at a time, would need more than ``limit``
    bytes (``--max-memory``): the dense choice of ``auto`` counted before any work, each
    cell with its write buffer (:func:`cell_bytes`)."""
    if not takes_dense(cfg):
        return
    cells = len(cfg.study.static_counts) * len(cfg.study.planners)
    at_once = max(1, min(workers, cells))
    each = cell_bytes(cfg)
    need = at_once * each
    if need > limit:
        raise BudgetError(
            f"would need {format_size(need)} for {at_once} dense study "
            f"{'cell' if at_once == 1 else 'cells'} prepared at once, "
            f"{format_size(each)} each (the study's solver for this kernel under "
            f"[solver] method = 'auto'; limit {format_size(limit)}, --max-memory); lower "
            f"--workers, or set [solver] method = 'local' (nearest-neighbour)"
        )


def study_prior(cfg: Config) -> Posterior:
    """The prior a study's cells plan and estimate with (see the module docstring)."""
    prior = prior_from_config(cfg)
    return _tabled(render(cfg)) if takes_dense(cfg, prior) else prior


@lru_cache(maxsize=2)
def _tabled(text: str) -> DensePosterior:
    """The tabulated dense prior of a configuration, built once per process (its tables
    take a second or two; the cells of a study share them, and only read them: every shape
    the study uses is registered and tabulated here, in a fixed order)."""
    cfg = from_mapping(tomllib.loads(text))
    lo, hi = planning_extent(cfg)
    dense = DensePosterior.tabled(
        model_from_config(cfg), lo, hi, mean=cfg.field.mean, mean_std=cfg.field.mean_std
    )
    _tabulate(dense, cfg)
    return dense


def _tabulate(prior: DensePosterior, cfg: Config) -> None:
    """Register the study's footprint shapes (nadir at the platform's and the static nodes'
    height) and build their tables now, in a fixed order: the same tables in every process,
    and their measured error known before the work."""
    assert prior.tables is not None
    sensor = sensor_from_config(cfg)
    xy = np.column_stack([np.linspace(0.0, 1.0, MIN_COUNT), np.zeros(MIN_COUNT)])
    ids: list[int] = []
    for height in dict.fromkeys((cfg.platform.height, cfg.static.height)):
        fp = observe(sensor, Poses.nadir(xy, height)).footprint
        ids += [int(s) for s in np.unique(prior.tables.classify(fp))]
    zero = np.zeros((1, 2))
    for s in [POINT, *ids]:
        for t in ids:
            prior.tables.pairs(np.array([s]), zero, np.array([t]), zero)


def describe_study(cfg: Config) -> str:
    """The solver line of a study, printed before the work and kept in ``results.nc``."""
    return _describe(render(cfg))


@lru_cache(maxsize=4)
def _describe(text: str) -> str:
    return describe(study_prior(from_mapping(tomllib.loads(text))))


def dense_terms(
    prior: DensePosterior, readings: Readings, bounds: NDArray[np.intp], area: Area
) -> tuple[DensePosterior, Array, Array]:
    """What the runs of a dense cell share: the posterior given every reading (conditioned
    in the steps' batches, as each run would be), ``W = L^-1 K_X*`` ``(n, cells)`` and
    ``1' C_t^-1 1`` after each step ``(T,)``."""
    post, done = prior, 0
    oo = []
    for upto in bounds:
        post = post.condition(readings[done:upto])
        oo.append(post.summary.oo)
        done = int(upto)
    if len(post) == 0:
        return post, np.zeros((0, area.cells.shape[0])), np.array(oo)
    return post, post._whiten(post._point_cov(area.cells)), np.array(oo)


def dense_means(
    cfg: Config,
    post: DensePosterior,
    whitened: Array,
    oo: Array,
    bounds: NDArray[np.intp],
    fields: Array,
    values: Array,
    mask: NDArray[np.bool_],
) -> tuple[Array, Array]:
    """RMSE ``(runs, T)`` over ``mask`` and the final mean maps ``(runs, ny, nx)`` of every
    run at once (module docstring); ``values (n, runs)`` are the runs' readings."""
    runs = fields.shape[0]
    u = values - cfg.field.mean
    zu = post._whiten(u) if len(u) else u
    z1 = post.z1
    ku = np.zeros((whitened.shape[1], runs))
    k1 = np.zeros(whitened.shape[1])
    u1, uu = np.zeros(runs), np.zeros(runs)
    rmse = np.zeros((runs, len(bounds)))
    maps = np.zeros_like(fields)
    done = 0
    for t, upto in enumerate(bounds):
        if upto > done:
            rows = slice(done, int(upto))
            ku += whitened[rows].T @ zu[rows]
            k1 += whitened[rows].T @ z1[rows]
            u1 += z1[rows] @ zu[rows]
            uu += np.einsum("ij,ij->j", zu[rows], zu[rows])
            done = int(upto)
        _check(post, ku, k1, uu, u1, float(oo[t]))
        shift = mean_shift(u1, float(oo[t]), cfg.field.mean_std)
        flat = ku - np.outer(k1, shift) + (cfg.field.mean + shift)
        maps = flat.T.reshape(fields.shape)
        rmse[:, t] = np.sqrt(np.mean(((maps - fields) ** 2)[:, mask], axis=1))
    return rmse, maps


def _check(post: Posterior, ku: Array, k1: Array, uu: Array, u1: Array, oo: float) -> None:
    """The checks a run conditioned on its own would pass (:meth:`Posterior.predict_mean`):
    the terms' Cauchy-Schwarz bounds and, for an estimated level, the GLS bound."""
    slack = max(post.tables.tol, 1e-6) if isinstance(post, DensePosterior) and post.tables else 1e-6
    for k in range(ku.shape[1]):
        check_terms(ku[:, k], k1, None, post.model.sill, float(uu[k]), oo, post._fix(), slack)
        if post.mean_std > 0 and oo > 0:
            check_level(float(uu[k]), float(u1[k]), oo, post._fix())
