"""How MI's quadrature lattice decides the greedy-MI path (docs/design.md, "MI's quadrature").

Run: ``.venv/bin/python benchmarks/mi_quadrature_paths.py [--spacings 0.157,0.0785,0.05]
[--shifts 3]``. On the defaults with no static nodes, for each quadrature spacing (m; the
footprint radius is 0.157 m) and each lattice shift ``j`` (``j = 0`` unshifted, ``j >= 1``
the shift a study's layout ``j`` draws, :func:`fieldsense.study.cells.lattice_shift`), plan
greedy MI and print its expected RMSE at 30, 60 and 120 s, the root of the posterior variance
averaged over the area (the Bayes estimator's mean squared error for the known mean, no
fields drawn), one line each; then the median time of one MI decision after 3,600 readings
at each spacing. BLAS pinned to one thread; the load average is printed (a shared machine).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import time

import numpy as np
from threadpoolctl import threadpool_limits

from fieldsense.config import Config
from fieldsense.geometry.poses import Poses
from fieldsense.gp.prior import area_from_config, prior_from_config, sensor_from_config
from fieldsense.planning.information import Lattice, best, mi_gain
from fieldsense.planning.lattice import make_lattice
from fieldsense.planning.mission import problem
from fieldsense.planning.planners.base import Problem
from fieldsense.planning.planners.greedy import GreedyPlanner
from fieldsense.sensing.readings import observe
from fieldsense.study.cells import lattice_shift

CFG = Config()


def lattice(spacing: float, j: int) -> Lattice:
    """MI's lattice at quadrature ``spacing`` (m) with layout ``j``'s shift."""
    return make_lattice(
        area_from_config(CFG),
        sensor_from_config(CFG),
        CFG.platform.height,
        CFG.static.candidate_spacing,
        CFG.field.nugget,
        shift=lattice_shift(CFG, j),
        quadrature=spacing,
    )


def expected_rmse(prob: Problem) -> dict[int, float]:
    """Expected RMSE (degC) at 30, 60 and 120 s along the greedy-MI plan of ``prob``."""
    _, readings = GreedyPlanner("mi").plan(prob).readings(prob.sensor, prob.rate)
    area = area_from_config(CFG)
    post, k0, out = prob.prior, 0, {}
    for t in (30, 60, 120):
        k = round(t * prob.rate)
        post, k0 = post.condition(readings[k0:k]), k
        out[t] = float(np.sqrt(post.mean_variance(area)))
    return out


def decision_time(prob: Problem, repeats: int = 5) -> float:
    """Median time (s) of one MI decision after 3,600 readings along a random walk."""
    rng = np.random.default_rng(0)
    steps = rng.normal(0.0, 0.3 / 31, (3600, 2))
    xy = np.clip(np.array(CFG.platform.start) + np.cumsum(steps, axis=0), 0.5, 3.5)
    post = prob.prior.condition(observe(prob.sensor, Poses.nadir(xy, CFG.platform.height)))
    assert prob.lattice is not None
    post_all = post.condition(prob.lattice.readings)
    radius = CFG.platform.speed * CFG.platform.decision_period_s
    cand = observe(prob.sensor, Poses.nadir(GreedyPlanner.candidates(prob, xy[-1], radius), 1.8))
    times = []
    for _ in range(repeats):
        tic = time.perf_counter()
        best(mi_gain(post, post_all, cand, prob.lattice))
        times.append(time.perf_counter() - tic)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spacings", default="0.157,0.0785,0.05", help="quadrature (m)")
    parser.add_argument("--shifts", type=int, default=3, help="lattice shifts per spacing")
    args = parser.parse_args()
    spacings = [float(s) for s in args.spacings.split(",")]
    base = problem(CFG, prior_from_config(CFG))
    print(f"BLAS 1 thread; load average {os.getloadavg()[0]:.1f}", flush=True)
    with threadpool_limits(1):
        for s in spacings:
            for j in range(args.shifts):
                prob = dataclasses.replace(base, lattice=lattice(s, j))
                rmse = expected_rmse(prob)
                text = ", ".join(f"{v:.3f} at {t} s" for t, v in rmse.items())
                print(f"quadrature {s:g} m, shift {j}: expected RMSE {text} (degC)", flush=True)
        for s in spacings:
            prob = dataclasses.replace(base, lattice=lattice(s, 0))
            assert prob.lattice is not None
            n = len(prob.lattice.readings)
            ms = 1e3 * decision_time(prob)
            print(f"quadrature {s:g} m ({n} readings): one MI decision {ms:.1f} ms", flush=True)


if __name__ == "__main__":
    main()
