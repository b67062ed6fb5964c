"""The learned-statistics study (issue 13): what not knowing the field's statistics costs.

Each run draws a field from the configured ``[field]`` model (the truth) and flies each
greedy planner of ``[study] planners`` five times over it, with the same noise:

* ``known``: the paper's case, planning and fusing with the true statistics;
* ``fixed x f``: a wrong range ``f`` times the true one (``f`` in :data:`FACTORS`), kept;
* ``learned from x f``: starting from that wrong range and refitting every
  ``[planner] learn_period_s`` (:func:`fieldsense.calibration.online.learning_flight`).

The RMSE of the posterior mean against the truth after every decision, and the calibration
of the final std map (:func:`fieldsense.evaluation.metrics.calibration`), are kept per run;
the figure is Fig. 8's layout (mean +- one standard deviation over runs against time).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from fieldsense._typing import Array
from fieldsense.calibration.fit import FitOptions, default_bounds
from fieldsense.calibration.online import LearningTrace, learning_flight, start
from fieldsense.config import Config
from fieldsense.evaluation.metrics import calibration
from fieldsense.gp.covariance import CovarianceModel
from fieldsense.gp.fields import GridSampler
from fieldsense.gp.posterior import Posterior
from fieldsense.gp.prior import (
    area_from_config,
    make_prior,
    model_from_config,
    planning_extent,
)
from fieldsense.planning.mission import problem
from fieldsense.planning.planners.greedy import GreedyPlanner
from fieldsense.sensing.readings import Readings, simulate

FACTORS = (0.5, 2.0)
"""Wrong prior ranges, as multiples of the true range."""


@dataclass(frozen=True)
class LearningResults:
    """RMSE ``(runs, T)`` per (planner, case), the decision times, final ranges, calibration.

    ``coverage95[key]`` and ``crps[key]`` are ``(runs,)`` for the final maps; ``ranges[key]``
    the range (m) in use at the end of each run.
    """

    times: Array
    rmse: dict[tuple[str, str], Array]
    ranges: dict[tuple[str, str], Array]
    coverage95: dict[tuple[str, str], Array]
    crps: dict[tuple[str, str], Array]
    true_range: float


def cases() -> list[tuple[str, float, bool]]:
    """``(label, range factor, learn)`` of the flights of each run."""
    out = [("known", 1.0, False)]
    out += [(f"fixed x{f:g}", f, False) for f in FACTORS]
    out += [(f"learned from x{f:g}", f, True) for f in FACTORS]
    return out


def learning_study(
    cfg: Config, runs: int, progress: Callable[[int, int], None] | None = None
) -> LearningResults:
    """Run the study of the module docstring (``runs`` fields, seeded by ``[study] seed``)."""
    truth_model = model_from_config(cfg)
    area = area_from_config(cfg)
    lower, upper = planning_extent(cfg)
    sampler = GridSampler.build(truth_model, area)
    planners = [p for p in cfg.study.planners if p in ("entropy", "mi")]
    rmse: dict[tuple[str, str], list[Array]] = {}
    ranges: dict[tuple[str, str], list[float]] = {}
    cov95: dict[tuple[str, str], list[float]] = {}
    crps: dict[tuple[str, str], list[float]] = {}
    times = np.zeros(0)
    total, done = runs * len(planners) * len(cases()), 0

    def prior_of(model: CovarianceModel, mean: float) -> Posterior:
        s = cfg.solver
        return make_prior(
            model,
            lower,
            upper,
            mean=mean,
            estimate_mean=cfg.field.estimate_mean,
            method=s.method,
            tolerance=s.tolerance,
            max_modes=s.max_modes,
        )

    for r in range(runs):
        field = sampler.sample(np.random.default_rng([cfg.study.seed, 0, r]), 1, cfg.field.mean)[0]
        for planner in planners:
            for label, factor, learn in cases():
                rng = np.random.default_rng([cfg.study.seed, 7, r])  # same noise for each case
                model = replace(truth_model, range=truth_model.range * factor)
                errors, trace = _flight(cfg, field, planner, model, learn, rng, prior_of)
                key = (planner, label)
                rmse.setdefault(key, []).append(np.array(errors))
                ranges.setdefault(key, []).append(float(trace.ranges[-1]))
                est = trace.posterior.predict(area)
                cal = calibration(est.mean, est.std, field, trace.posterior.model.nugget)
                cov95.setdefault(key, []).append(cal.coverage[0.95])
                crps.setdefault(key, []).append(cal.crps)
                times = trace.times
                done += 1
                if progress is not None:
                    progress(done, total)
    return LearningResults(
        times,
        {k: np.array(v) for k, v in rmse.items()},
        {k: np.array(v) for k, v in ranges.items()},
        {k: np.array(v) for k, v in cov95.items()},
        {k: np.array(v) for k, v in crps.items()},
        truth_model.range,
    )


def _flight(
    cfg: Config,
    field: Array,
    planner: str,
    model: CovarianceModel,
    learn: bool,
    rng: np.random.Generator,
    prior_of: Callable[[CovarianceModel, float], Posterior],
) -> tuple[list[float], LearningTrace]:
    """One flight over ``field`` starting from ``model``; the RMSE after each decision."""
    area = area_from_config(cfg)
    lower, upper = planning_extent(cfg)
    noise_var = cfg.sensor.noise_std**2
    side = float(max(cfg.area.size))
    errors: list[float] = []

    def read(readings: Readings) -> Readings:
        return simulate(field, area, readings, rng)

    def score(t: float, post: Posterior) -> None:
        mean = np.full(area.shape, post.mean) if post.summary.n == 0 else post.predict_mean(area)
        errors.append(float(np.sqrt(np.mean((mean - field) ** 2))))

    learner = None
    if learn:
        bounds = default_bounds(np.zeros(2), side, noise_var)
        bounds = replace(bounds, sill=(model.sill / 100, model.sill * 100))
        known = None if cfg.field.estimate_mean else cfg.field.mean
        opts = FitOptions(restarts=1, errors=False, mean=known)
        learner = start(model, noise_var, cfg.field.mean, lower, upper, bounds, side, opts)
    prob = problem(cfg, prior_of(model, cfg.field.mean))
    trace = learning_flight(
        prob,
        GreedyPlanner("mi" if planner == "mi" else "entropy"),
        read,
        prior_of,
        learner,
        cfg.planner.learn_period_s,
        noise_var,
        score,
    )
    return errors, trace


def summary_lines(res: LearningResults) -> list[str]:
    """Final RMSE (mean +- standard error over runs), its cost against the known case, the
    final range and the final map's calibration, per planner and case."""
    out = []
    for (planner, label), rm in res.rmse.items():
        known = res.rmse[(planner, "known")][:, -1]
        final = rm[:, -1]
        diff = final - known
        n = len(final)
        se = float(np.std(diff, ddof=1) / np.sqrt(n)) if n > 1 else float("nan")
        out.append(
            f"{planner:<8} {label:<18} final RMSE {final.mean():6.3f} degC "
            f"(cost vs known {diff.mean():+6.3f} +- {se:.3f}); range at the end "
            f"{np.median(res.ranges[(planner, label)]):.3g} m (true {res.true_range:g}); "
            f"95 % interval holds {100 * res.coverage95[(planner, label)].mean():5.1f} %, "
            f"CRPS {res.crps[(planner, label)].mean():.3f} degC"
        )
    return out


def learning_figure(res: LearningResults) -> object:
    """Fig. 8 style: RMSE against time, mean +- one std over runs, one panel per planner."""
    from matplotlib.figure import Figure

    planners = sorted({p for p, _ in res.rmse})
    fig = Figure(figsize=(5.2 * len(planners), 4.0), constrained_layout=True)
    axes = fig.subplots(1, len(planners), squeeze=False)[0]
    for ax, planner in zip(axes, planners, strict=True):
        for label, _, learn in cases():
            rm = res.rmse[(planner, label)]
            m, s = rm.mean(axis=0), rm.std(axis=0)
            style = "-" if learn or label == "known" else ":"
            (line,) = ax.plot(res.times, m, style, lw=2.0 if label == "known" else 1.3, label=label)
            ax.fill_between(res.times, m - s, m + s, color=line.get_color(), alpha=0.12)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("RMSE (°C)")
        ax.set_title(f"{planner}: {rm.shape[0]} runs, true range {res.true_range:g} m")
        ax.legend(fontsize=8)
    return fig
