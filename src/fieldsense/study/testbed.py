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

from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from fieldsense._typing import Array
from fieldsense.calibration.variogram import Fit, Variogram, empirical_variogram, fit_model
from fieldsense.config import Config
from fieldsense.geometry.poses import Poses
from fieldsense.gp.fusion import condition_in_chunks, extent, observations
from fieldsense.gp.posterior import Posterior
from fieldsense.gp.prior import area_from_config, prior_from_config, sensor_from_config
from fieldsense.sensing.readings import Readings, field_values
from fieldsense.study.cells import (
    PLANNER_INDEX,
    Cell,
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
    cfg: Config, runs: int, progress: Callable[[int, int], None] | None = None
) -> TestbedResults:
    """Calibrate, plan, and fly every variant of every cell ``runs`` times (module docstring).

    Computed with one BLAS thread, as the Gaussian-field study is: the sequential updates are
    small products that many threads only slow down on a shared machine.
    """
    with _single_thread_blas():
        return _run_study(cfg, runs, progress)


def _run_study(
    cfg: Config, runs: int, progress: Callable[[int, int], None] | None
) -> TestbedResults:
    cal = calibrate(cfg)
    fitted = cal.config
    text = config_text(fitted)
    statics, planners = tuple(cfg.study.static_counts), tuple(cfg.study.planners)
    variants = variants_of(cfg)
    steps = steps_of(fitted)
    floors, _ = draw_fields(fitted, np.arange(runs), FIELD_STREAM)
    rmse = np.full((1 + len(variants), len(statics), len(planners), runs, len(steps)), np.nan)
    logs: dict[tuple[int, str], FlightLog] = {}
    finals: dict[tuple[int, str], Array] = {}
    cells: dict[tuple[int, str], Cell] = {}
    static_values: dict[int, Array] = {}
    total, done = len(statics) * len(planners) * runs * len(variants), 0
    if progress:
        progress(0, total)
    for i, c in enumerate(statics):
        for j, p in enumerate(planners):
            cell = prepare(text, c, p)
            cells[(c, p)] = cell
            rmse[0, i, j] = simulate_chunk(text, c, p, np.arange(runs))[0]
            for r in range(runs):
                static = static_readings(fitted, cell, floors[r], r)
                if r == 0 and static.values is not None:
                    static_values[c] = static.values
                for v, variant in enumerate(variants):
                    rng = np.random.default_rng(
                        [fitted.study.seed, FLIGHT_STREAM, c, PLANNER_INDEX[p], r]
                    )
                    log = fly(fitted, cell, floors[r], effects_of(fitted, variant), rng)
                    rmse[1 + v, i, j, r], final = score(fitted, static, log, floors[r], steps)
                    if r == 0 and variant == "real":
                        logs[(c, p)], finals[(c, p)] = log, final
                    done += 1
                    if progress:
                        progress(done, total)
    return TestbedResults(
        cal,
        ("gaussian", *variants),
        statics,
        planners,
        steps,
        rmse,
        floors[0],
        logs,
        static_values,
        finals,
        cells,
    )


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
    compute them from the log (prior over the area grown to every footprint)."""
    area = area_from_config(cfg)
    mobile = observations(Poses(log.position, log.facing), log.value, cfg, "flight log")
    lower, upper = extent([static.footprint, mobile.footprint], area)
    lower = np.floor(lower / EXTENT_STEP) * EXTENT_STEP
    upper = np.ceil(upper / EXTENT_STEP) * EXTENT_STEP
    post = condition_in_chunks(_prior(cfg, *lower, *upper), static)
    bounds = np.searchsorted(log.t, steps + 1e-9, side="right")
    curve, done = np.empty(len(steps)), 0
    for k, upto in enumerate(bounds):
        post, done = condition_in_chunks(post, mobile[done:upto]), int(upto)
        mean = post.predict_mean(area)
        curve[k] = np.sqrt(np.mean((mean - floor) ** 2))
    return curve, mean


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
