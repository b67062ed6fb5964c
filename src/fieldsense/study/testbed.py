"""The real-robot study in software (paper Figs. 7, 9-12): ``fieldsense simulate --world testbed``.

1. **Calibration** (Fig. 7): ``testbed.calibration_fields`` heater floors are drawn, their
   pooled empirical variogram is fitted with ``[field].model``
   (:mod:`fieldsense.calibration.variogram`), and the fit (sill, range, nugget, pooled mean)
   replaces the ``[field]`` table: the planners and the estimator use the fitted model.
2. **Planning**: every (static count, planner) cell places its static nodes and plans its
   path on the fitted model, exactly as the Gaussian-field study does
   (:func:`fieldsense.study.cells.prepare`).
3. **The Gaussian-field study**: the same cells on fields drawn from the fitted model, with
   ideal readings (:func:`fieldsense.study.cells.simulate_chunk`): what simulation promises.
4. **Flights**: run ``r`` draws its own heater floor; the static nodes read it (noise only),
   and the quadrotor flies the plan over it (:func:`fieldsense.testbed.fly_and_read`) once per
   *variant*: ``real`` (the non-idealities of ``[testbed]``), ``ideal`` (none) and, with
   ``testbed.ablation``, ``only_<name>`` for each non-ideality alone. The estimate conditions
   on the static readings, then on the logged mobile readings up to each decision step, as
   ``fieldsense estimate`` would from the log; the RMSE against the floor is recorded at
   every step (Fig. 9).

Seeds (``s = study.seed``): calibration floor ``k`` from ``default_rng([s, 10, k])``; the
floor of run ``r`` from ``default_rng([s, 11, r])``; the flight of run ``r`` in cell
``(c, planner p)`` from ``default_rng([s, 12, c, i_p, r])`` (the same for every variant, so
variants differ only by what is switched: common random numbers); the static readings'
noise of run ``r`` with ``c`` nodes from ``default_rng([s, 13, c, r])``. The Gaussian-field
runs use :data:`fieldsense.study.cells.STUDY_SEEDS` on the fitted configuration.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from functools import lru_cache
from multiprocessing import get_context
from typing import Any

import numpy as np

from fieldsense._typing import Array
from fieldsense.calibration.variogram import Fit, Variogram, empirical_variogram, fit_model
from fieldsense.config import Config
from fieldsense.geometry.poses import NADIR, Poses
from fieldsense.gp.fusion import condition_in_chunks, extent, observations
from fieldsense.gp.posterior import Posterior
from fieldsense.gp.prior import area_from_config, prior_from_config, sensor_from_config
from fieldsense.sensing.readings import Readings, field_values
from fieldsense.study.cells import (
    PLANNER_INDEX,
    Cell,
    cell_config,
    config_text,
    prepare,
    simulate_chunk,
    steps_of,
)
from fieldsense.testbed import NAMES, FlightLog, Nonidealities, Vehicle, draw_fields, fly_and_read

CALIBRATION_STREAM, FIELD_STREAM, FLIGHT_STREAM, STATIC_STREAM = 10, 11, 12, 13
TESTBED_SEEDS = (
    "calibration floor k: default_rng([seed, 10, k]); floor of run r: default_rng([seed, 11, r]);"
    " flight of run r in cell (c, planner p): default_rng([seed, 12, c, i_p, r]) for every "
    "variant; static readings' noise: default_rng([seed, 13, c, r]); Gaussian-field runs: "
    "those of `fieldsense simulate` on the fitted configuration"
)
_BLAS_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
EXTENT_STEP = 0.05
"""m: the prior's extent is rounded outwards to this step, so that runs share priors."""


@dataclass(frozen=True)
class Calibration:
    """The variogram of the calibration floors, its fit, and the configuration using it."""

    fields: Array  # (k, ny, nx) degC
    variogram: Variogram
    fit: Fit
    config: Config


@dataclass(frozen=True)
class TestbedResults:
    """RMSE ``(variant, static, planner, run, time)`` (degC) and what the figures show."""

    __test__ = False  # not a test class, whatever its name

    calibration: Calibration
    variants: tuple[str, ...]  # "gaussian" first, then "real", "ideal", "only_<name>", ...
    statics: tuple[int, ...]
    planners: tuple[str, ...]
    steps: Array
    rmse: Array
    truth0: Array  # run 0's floor
    logs: dict[tuple[int, str], FlightLog]  # run 0's real flight per cell
    static_values: dict[int, Array]  # run 0's static readings per count
    finals: dict[tuple[int, str], Array]  # run 0's final estimate of the real flight
    cells: dict[tuple[int, str], Cell]


def calibrate(cfg: Config) -> Calibration:
    """Fit ``[field].model`` to the pooled variogram of the calibration floors (Fig. 7)."""
    area = area_from_config(cfg)
    fields, _ = draw_fields(cfg, np.arange(cfg.testbed.calibration_fields), CALIBRATION_STREAM)
    vario = empirical_variogram(fields, area)
    fit = fit_model(vario, cfg.field.model)
    table = {"sill": fit.sill, "range": fit.range, "nugget": fit.nugget, "mean": vario.mean}
    return Calibration(fields, vario, fit, cfg.with_values(field=table))


def variants_of(cfg: Config) -> tuple[str, ...]:
    """The flight variants: ``real``, ``ideal`` and, with ablation, ``only_<name>``."""
    extra = tuple(f"only_{n}" for n in NAMES) if cfg.testbed.ablation else ()
    return ("real", "ideal", *extra)


def effects_of(cfg: Config, variant: str) -> Nonidealities:
    """The non-idealities a variant switches on."""
    full = Nonidealities.from_config(cfg)
    if variant == "real":
        return full
    if variant == "ideal":
        return full.only()
    return full.only(variant.removeprefix("only_"))


def run_study(
    cfg: Config,
    runs: int,
    progress: Callable[[int, int], None] | None = None,
    workers: int | None = 1,
) -> TestbedResults:
    """Calibrate, plan, and fly every variant of every cell ``runs`` times (module docstring).

    Each (cell, run) is one task, computed in ``workers`` spawned processes (``None``: one
    per core; 1: in this process) with one BLAS thread each, as in the Gaussian-field study;
    the numbers do not depend on the number of workers (every task seeds itself).
    """
    cal = calibrate(cfg)
    fitted = cal.config
    text = config_text(fitted)
    statics, planners = tuple(cfg.study.static_counts), tuple(cfg.study.planners)
    variants = variants_of(cfg)
    steps = steps_of(fitted)
    rmse = np.full((1 + len(variants), len(statics), len(planners), runs, len(steps)), np.nan)
    logs: dict[tuple[int, str], FlightLog] = {}
    finals: dict[tuple[int, str], Array] = {}
    static_values: dict[int, Array] = {}
    tasks = [(c, p, r) for c in statics for p in planners for r in range(-1, runs)]
    total = len(tasks)
    if progress:
        progress(0, total)
    for done, ((c, p, r), out) in enumerate(_results(text, tasks, runs, workers), start=1):
        i, j = statics.index(c), planners.index(p)
        if r < 0:
            rmse[0, i, j] = out["gaussian"]
        else:
            rmse[1:, i, j, r] = out["rmse"]
        if r == 0:
            logs[(c, p)], finals[(c, p)] = out["log"], out["final"]
            static_values[c] = out["static"]
        if progress:
            progress(done, total)
    with _single_thread_blas():
        cells = {(c, p): prepare(text, c, p) for c in statics for p in planners}
    floor0 = draw_fields(fitted, np.arange(1), FIELD_STREAM)[0][0]
    return TestbedResults(
        cal,
        ("gaussian", *variants),
        statics,
        planners,
        steps,
        rmse,
        floor0,
        logs,
        static_values,
        finals,
        cells,
    )


Task = tuple[int, str, int]


def _results(
    text: str, tasks: list[Task], runs: int, workers: int | None
) -> Iterator[tuple[Task, dict[str, Any]]]:
    """The tasks' results as they finish (in this process when ``workers == 1``)."""
    if workers == 1:
        for task in tasks:
            yield task, run_task(text, task, runs)
        return
    n = max(1, workers or os.cpu_count() or 1)
    saved = {k: os.environ.get(k) for k in _BLAS_ENV}
    os.environ.update(dict.fromkeys(_BLAS_ENV, "1"))
    try:
        with ProcessPoolExecutor(max_workers=n, mp_context=get_context("spawn")) as pool:
            futures = {pool.submit(run_task, text, t, runs): t for t in tasks}
            for fut in as_completed(futures):
                yield futures[fut], fut.result()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def run_task(text: str, task: Task, runs: int) -> dict[str, Any]:
    """One task: run ``r`` of cell ``(c, p)`` over every variant (``r = -1``: the cell's
    ``runs`` Gaussian-field runs); run 0 also returns its real flight's log and final map."""
    c, p, r = task
    with _single_thread_blas():
        if r < 0:
            return {"gaussian": simulate_chunk(text, c, p, np.arange(runs))[0]}
        fitted = cell_config(text)
        cell = prepare(text, c, p)
        floor = draw_fields(fitted, np.array([r]), FIELD_STREAM)[0][0]
        steps = steps_of(fitted)
        static = static_readings(fitted, cell, floor, r)
        out: dict[str, Any] = {"rmse": np.empty((len(variants_of(fitted)), len(steps)))}
        for v, variant in enumerate(variants_of(fitted)):
            rng = np.random.default_rng([fitted.study.seed, FLIGHT_STREAM, c, PLANNER_INDEX[p], r])
            log = fly(fitted, cell, floor, effects_of(fitted, variant), rng)
            if _on_plan(cell, log):
                out["rmse"][v], final = score_on_plan(fitted, cell, static, log, floor)
            else:
                out["rmse"][v], final = score(fitted, static, log, floor, steps)
            if r == 0 and variant == "real":
                out |= {"log": log, "final": final, "static": static.values}
        return out


def static_readings(cfg: Config, cell: Cell, floor: Array, run: int) -> Readings:
    """The static nodes' readings of ``floor`` in run ``run`` (reading noise only)."""
    n = int(cell.bounds[0])
    part = cell.readings[:n]
    rng = np.random.default_rng([cfg.study.seed, STATIC_STREAM, cell.static, run])
    noise = rng.standard_normal(n) * np.sqrt(part.noise_var)
    return part.with_values(field_values(floor, area_from_config(cfg), part.footprint) + noise)


def fly(
    cfg: Config, cell: Cell, floor: Array, effects: Nonidealities, rng: np.random.Generator
) -> FlightLog:
    """The quadrotor flying ``cell``'s plan over ``floor`` with ``effects``."""
    return fly_and_read(
        cell.plan,
        floor,
        area_from_config(cfg),
        sensor_from_config(cfg),
        cfg.sensor.rate_hz,
        Vehicle.from_config(cfg),
        effects,
        cfg.testbed.ambient_c,
        rng,
    )


def score(
    cfg: Config, static: Readings, log: FlightLog, floor: Array, steps: Array
) -> tuple[Array, Array]:
    """RMSE ``(T,)`` (degC) at each step of the estimate from the static readings and the
    logged readings so far, and the final mean map (degC), as ``fieldsense estimate`` would
    compute them from the log: readings logged outside the area are dropped, and the prior
    covers the area grown to every footprint (rounded out to :data:`EXTENT_STEP`)."""
    area = area_from_config(cfg)
    inside = area.contains(log.position[:, :2])  # the readings reader's rule (docs/data.md)
    t = log.t[inside]
    mobile = observations(
        Poses(log.position[inside], log.facing[inside]), log.value[inside], cfg, "flight log"
    )
    lower, upper = extent([static.footprint, mobile.footprint], area)
    lower = np.floor(lower / EXTENT_STEP) * EXTENT_STEP
    upper = np.ceil(upper / EXTENT_STEP) * EXTENT_STEP
    post = condition_in_chunks(_prior(cfg, *lower, *upper), static)
    bounds = np.searchsorted(t, steps + 1e-9, side="right")
    curve, done = np.empty(len(steps)), 0
    for k, upto in enumerate(bounds):
        post, done = condition_in_chunks(post, mobile[done:upto]), int(upto)
        mean = post.predict_mean(area)
        curve[k] = np.sqrt(np.mean((mean - floor) ** 2))
    return curve, mean


def _on_plan(cell: Cell, log: FlightLog) -> bool:
    """Whether the logged poses are the plan's own (no dynamics, no pose noise)."""
    return bool(
        np.array_equal(log.position, cell.plan.positions(log.t))
        and np.all(log.facing == NADIR)
        and len(log.t) == len(cell.readings) - int(cell.bounds[0])
    )


def score_on_plan(
    cfg: Config, cell: Cell, static: Readings, log: FlightLog, floor: Array
) -> tuple[Array, Array]:
    """:func:`score` for a flight logged exactly on the plan, by the Gaussian-field study's
    own computation from the cell's Kalman gains (:mod:`fieldsense.study.cells`): the same
    readings' functionals, so the same estimate up to the prior's extent (the planning
    extent here), far faster."""
    from fieldsense.study import cells

    assert static.values is not None
    values = np.concatenate([static.values, log.value])[:, None]
    area = area_from_config(cfg)
    run = cells._filtered if cell.gains is not None else cells._generic
    rmse, finals = run(cfg, cell, area, floor[None], values)
    return rmse[0], finals[0]


@lru_cache(maxsize=8)
def _prior(cfg: Config, x0: float, y0: float, x1: float, y1: float) -> Posterior:
    """The fitted prior over ``[x0, x1] x [y0, y1]`` (m); cached, priors being values."""
    return prior_from_config(cfg, np.array([x0, y0]), np.array([x1, y1]))


def _single_thread_blas() -> AbstractContextManager[object]:
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - BLAS keeps its own thread count
        return nullcontext()
    limits: AbstractContextManager[object] = threadpool_limits(1)
    return limits
