"""The learned-statistics study (issue 13): what not knowing the field's statistics costs.

Each run draws a field from the configured ``[field]`` model (the truth) and flies each
greedy planner of ``[study] planners`` five times over it, with the same noise:

* ``known``: the paper's case, planning and fusing with the true statistics;
* ``fixed x f``: a wrong range ``f`` times the true one (``f`` in :data:`FACTORS`), kept;
* ``learned from x f``: starting from that wrong range and refitting every
  ``[planner] learn_period_s`` (:func:`fieldsense.calibration.online.learning_flight`).

The RMSE of the posterior mean against the truth after every decision, and the final mean
and std maps (scored for calibration by the command line), are kept per run;
the figure is Fig. 8's layout (mean +- one standard deviation over runs against time).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from matplotlib.figure import Figure

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from fieldsense._typing import Array
from fieldsense.calibration import online
from fieldsense.calibration.fit import FitOptions, default_bounds
from fieldsense.config import Config
from fieldsense.geometry.poses import Poses
from fieldsense.gp.covariance import CovarianceModel
from fieldsense.gp.fields import GridSampler
from fieldsense.gp.posterior import Posterior
from fieldsense.gp.prior import (
    area_from_config,
    make_prior,
    model_from_config,
    planning_extent,
)
from fieldsense.planning.information import best, entropy_gain, mi_gain
from fieldsense.planning.mission import problem
from fieldsense.planning.planners.base import Problem as PlanProblem
from fieldsense.planning.planners.greedy import GreedyPlanner, _segment_readings
from fieldsense.sensing.readings import Readings, observe, simulate

FACTORS = (0.5, 2.0)
"""Wrong prior ranges, as multiples of the true range."""


@dataclass(frozen=True)
class LearningResults:
    """RMSE ``(runs, T)`` per (planner, case), the decision times, final ranges and maps.

    ``ranges[key]`` is the range (m) in use at the end of each run; ``finals[key]`` the
    final ``(mean, std, nugget)`` of each run, to score against ``truths[run]`` (the
    calibration scores live in :mod:`fieldsense.evaluation`, a sibling layer).
    """

    times: Array
    rmse: dict[tuple[str, str], Array]
    ranges: dict[tuple[str, str], Array]
    finals: dict[tuple[str, str], list[tuple[Array, Array, float]]]
    truths: list[Array]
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
    finals: dict[tuple[str, str], list[tuple[Array, Array, float]]] = {}
    truths: list[Array] = []
    times = np.zeros(0)
    total, done = runs * len(planners) * len(cases()), 0

    def prior_of(model: CovarianceModel, mean: float) -> Posterior:
        s = cfg.solver
        return make_prior(
            model,
            lower,
            upper,
            mean=mean,
            mean_std=cfg.field.mean_std,
            method=s.method,
            tolerance=s.tolerance,
            max_modes=s.max_modes,
        )

    for r in range(runs):
        field = sampler.sample(np.random.default_rng([cfg.study.seed, 0, r]), 1, cfg.field.mean)[0]
        truths.append(field)
        for planner in planners:
            for label, factor, learn in cases():
                rng = np.random.default_rng([cfg.study.seed, 7, r])  # same noise for each case
                model = replace(truth_model, range=truth_model.range * factor)
                errors, trace = _flight(cfg, field, planner, model, learn, rng, prior_of)
                key = (planner, label)
                rmse.setdefault(key, []).append(np.array(errors))
                ranges.setdefault(key, []).append(float(trace.ranges[-1]))
                est = trace.posterior.predict(area)
                finals.setdefault(key, []).append((est.mean, est.std, trace.posterior.model.nugget))
                times = trace.times
                done += 1
                if progress is not None:
                    progress(done, total)
    return LearningResults(
        times,
        {k: np.array(v) for k, v in rmse.items()},
        {k: np.array(v) for k, v in ranges.items()},
        finals,
        truths,
        truth_model.range,
    )


@dataclass(frozen=True)
class LearningTrace:
    """A flight with online learning.

    Attributes
    ----------
    times
        ``(T,)`` decision times (s), the first 0.
    path
        ``(T, 2)`` positions (m).
    ranges
        ``(T,)`` range (m) in use after each decision.
    readings
        Every reading taken, with values.
    posterior
        The final posterior (of the last model, given every reading).
    """

    times: Array
    path: Array
    ranges: Array
    readings: Readings
    posterior: Posterior


def learning_flight(
    problem: PlanProblem,
    planner: GreedyPlanner,
    read: Callable[[Readings], Readings],
    make_prior: Callable[[CovarianceModel, float], Posterior],
    learner: online.LearnerState | None,
    period_s: float,
    noise_var: float,
    on_decision: Callable[[float, Posterior], None] | None = None,
) -> LearningTrace:
    """Fly the greedy planner, reading values with ``read``, refitting every ``period_s``.

    ``make_prior(model, mean)`` builds the prior of a model (the static nodes' readings are
    passed to ``read`` first when the problem's prior has them: here the prior is built
    from scratch, so static readings belong in the first batch the caller reads). Without
    ``learner`` the statistics stay those of ``problem.prior`` (the known- or fixed-model
    flights the study compares with). ``on_decision(t, posterior)`` sees each posterior.
    """
    p = problem.platform
    post = problem.prior
    mi = planner.criterion == "mi" and problem.lattice is not None
    post_all = post.condition(problem.lattice.readings) if mi and problem.lattice else post
    here = np.array(p.start, dtype=float)
    times, points, ranges = [0.0], [here], [post.model.range]
    taken: list[Readings] = []
    t, next_fit, learned = 0.0, period_s, 0
    if on_decision is not None:
        on_decision(0.0, post)
    while t < p.budget_s - 1e-9:
        step = min(p.decision_period_s, p.budget_s - t)
        cand = planner.candidates(problem, here, p.speed * step)
        probe = _probe(problem, cand)
        if mi and problem.lattice is not None:
            gain = mi_gain(post, post_all, probe, problem.lattice)
        else:
            gain = entropy_gain(post, probe)
        nxt = cand[best(gain)]
        flown = read(_segment_readings(problem, here, nxt, t, step))
        taken.append(flown)
        t += step
        if learner is not None and t >= next_fit - 1e-9:
            learner = online.learn(learner, Readings.concat(taken[learned:]))
            learned = len(taken)
            post = make_prior(online.fitted_model(learner, noise_var), learner.fit.mean)
            post = post.condition(Readings.concat(taken))
            post_all = post.condition(problem.lattice.readings) if mi and problem.lattice else post
            next_fit += period_s
        else:
            post = post.condition(flown)
            if mi:
                post_all = post_all.condition(flown)
        here = nxt
        times.append(t)
        points.append(nxt)
        ranges.append(post.model.range)
        if on_decision is not None:
            on_decision(t, post)
    return LearningTrace(
        np.array(times), np.array(points), np.array(ranges), Readings.concat(taken), post
    )


def _probe(problem: PlanProblem, cand: Array) -> Readings:
    return observe(problem.sensor, Poses.nadir(cand, problem.platform.height))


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
        mean = np.full(area.shape, post.mean) if len(post) == 0 else post.predict_mean(area)
        errors.append(float(np.sqrt(np.mean((mean - field) ** 2))))

    learner = None
    if learn:
        bounds = default_bounds(np.zeros(2), side, noise_var)
        bounds = replace(bounds, sill=(model.sill / 100, model.sill * 100))
        known = None if cfg.field.estimate_mean else cfg.field.mean
        opts = FitOptions(restarts=1, errors=False, mean=known)
        learner = online.start(model, noise_var, cfg.field.mean, lower, upper, bounds, side, opts)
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


def summary_lines(
    res: LearningResults,
    coverage95: dict[tuple[str, str], Array],
    crps: dict[tuple[str, str], Array],
) -> list[str]:
    """Final RMSE (mean +- standard error over runs), its cost against the known case, the
        final range and the final map's calibration (``coverage95``, ``crps``: ``(runs,)`` per
    key, from :func:`fieldsense.evaluation.metrics.calibration`), per planner and case."""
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
            f"95 % interval holds {100 * coverage95[(planner, label)].mean():5.1f} %, "
            f"CRPS {crps[(planner, label)].mean():.3f} degC"
        )
    return out


def learning_figure(res: LearningResults) -> Figure:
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
