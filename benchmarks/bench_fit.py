"""Speed of the maximum-likelihood fit (issue 13): one refit after 3,600 infrared readings.

Run: ``.venv/bin/python benchmarks/bench_fit.py [--repeats N]``. A field is drawn from the
default configuration's model (Gaussian, sill 36 degC^2, range 0.646 m), read by the
default infrared sensor at 1.8 m along a lawnmower path of 3,600 readings (two minutes at
31 Hz in time, though spread over the area), with noise 0.5 degC. The refit is the online
learner's step (:func:`fieldsense.calibration.online.learn`): the learner holds the first
3,000 readings' sums in its spectral basis and is warm-started at their fit; the step adds
the last 600 readings (their features only) and re-optimises. Beside it: the same refit
from scratch (every reading's features, :func:`fieldsense.calibration.fit.refit`) and the
full fit (4 restarts, standard errors). Target: the refit <= 1 s. Medians of several runs, BLAS
threads pinned to one and printed.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

from fieldsense.calibration.fit import (
    FitOptions,
    ModelFit,
    Problem,
    default_bounds,
    fit_model,
    refit,
)
from fieldsense.calibration.likelihood import group_repeats
from fieldsense.calibration.online import learn, start
from fieldsense.config import Config
from fieldsense.geometry.poses import Poses
from fieldsense.gp.fields import GridSampler
from fieldsense.gp.fusion import extent
from fieldsense.gp.prior import area_from_config, model_from_config, sensor_from_config
from fieldsense.sensing.readings import Readings, observe, simulate


def readings(n: int, seed: int) -> tuple[Readings, Config]:
    """``n`` simulated readings of one field along a 12-row lawnmower over the area."""
    cfg = Config()
    area = area_from_config(cfg)
    rng = np.random.default_rng(seed)
    field = GridSampler.build(model_from_config(cfg), area).sample(rng, 1, cfg.field.mean)[0]
    rows, per = 12, n // 12
    xs, ys = np.linspace(0.1, 3.9, per), np.linspace(0.15, 3.85, rows)
    xy = np.array([(x, y) for k, y in enumerate(ys) for x in (xs if k % 2 == 0 else xs[::-1])])
    r = observe(sensor_from_config(cfg), Poses.nadir(xy, cfg.platform.height))
    return simulate(field, area, r, rng), cfg


def problem_of(r: Readings, cfg: Config) -> Problem:
    """The fit's problem for readings ``r``."""
    data = group_repeats(r)
    lower, upper = extent([r.footprint], area_from_config(cfg))
    bounds = default_bounds(data.values, 4.0, cfg.sensor.noise_std**2)
    return Problem(data, lower, upper, bounds, 4.0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=5)
    args = p.parse_args()
    with threadpool_limits(1):
        print("BLAS:", [(i["internal_api"], i["num_threads"]) for i in threadpool_info()])
        r, cfg = readings(3600, 0)
        opts = FitOptions(solver="spectral")
        prob = problem_of(r, cfg)
        model = model_from_config(cfg)
        state = start(model, 0.25, cfg.field.mean, prob.lower, prob.upper, prob.bounds, 4.0, opts)
        state = learn(state, r[:3000])  # the learner after 3,000 readings
        times, cpu, steps = [], [], []
        for _ in range(args.repeats):
            t, c = time.perf_counter(), time.process_time()
            steps.append(learn(state, r[3000:]))
            times.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
        last = steps[-1].fit
        print(
            f"online refit at 3600 infrared readings (+600 new, warm-started): median "
            f"{statistics.median(times):.3f} s over {args.repeats} runs (min {min(times):.3f}, "
            f"max {max(times):.3f}), CPU time median {statistics.median(cpu):.3f} s (one "
            f"thread: what a quiet machine's wall time would be); {last.evaluations} "
            "likelihood evaluations; "
            f"{last.solver}; sill {last.sill:.3g} degC^2, range {last.range:.4g} m, white "
            f"{last.white:.3g} degC^2 (truth 36, 0.646, 0.25)"
        )
        first = fit_model("gaussian", problem_of(r[:3000], cfg), opts)
        times, fits = [], []
        for _ in range(args.repeats):
            t = time.perf_counter()
            fits.append(refit(problem_of(r, cfg), first, opts))
            times.append(time.perf_counter() - t)
        again: ModelFit = fits[-1]
        print(
            f"refit from scratch (all 3600 readings' features): median "
            f"{statistics.median(times):.3f} s; {again.evaluations} likelihood evaluations"
        )
        t = time.perf_counter()
        full = fit_model("gaussian", problem_of(r, cfg), opts)
        print(
            f"full fit (4 restarts, standard errors): {time.perf_counter() - t:.3f} s, "
            f"{full.evaluations} evaluations; range {full.range:.4g} m, 95 % "
            f"[{full.range_interval[0]:.4g}, {full.range_interval[1]:.4g}] ({full.interval_kind})"
        )
        print("the machine is shared with other work: times are upper bounds of a quiet run")


if __name__ == "__main__":
    main()
