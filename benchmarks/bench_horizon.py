"""Planning time of the horizon planner against the planners it plans itself.

Run: ``.venv/bin/python benchmarks/bench_horizon.py [--repeats N] [--threads N]
[--static C] [--horizon H]``. Plans the default 120 s flight (31 Hz, 16 candidates, the
default arena and MI lattice) after ``C`` static nodes placed by greedy MI, and prints the
median wall time of ``N`` plans per planner (after one warm-up plan of the grid): the grid,
greedy entropy, greedy MI, receding-horizon MI with ``H`` (when ``H > 1``) and the horizon
planner, which plans all of these and its splices. BLAS threads are pinned and printed, and
the machine's load average before and after. The issue asks for a 120 s flight planned "in
seconds"; the figure says whether it is.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable
from functools import partial

from fieldsense.config import Config
from fieldsense.gp.prior import prior_from_config
from fieldsense.planning.mission import make_planner, place_static, problem, static_readings
from fieldsense.planning.planners.base import Planner, Problem
from fieldsense.planning.planners.hedge import HedgePlanner
from fieldsense.planning.planners.horizon import HorizonPlanner


def median_time(fn: Callable[[], object], repeats: int) -> tuple[float, list[float]]:
    """Median wall time (s) of ``repeats`` calls, and every call's time."""
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), times


def _problem(cfg: Config, static: int) -> Problem:
    prior = prior_from_config(cfg)
    if static:
        prior = prior.condition(static_readings(cfg, place_static(cfg, static).poses))
    return problem(cfg, prior)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1, help="BLAS threads (default 1)")
    parser.add_argument("--static", type=int, default=0, help="static nodes (default 0)")
    parser.add_argument("--horizon", type=int, default=None, help="default: [planner] horizon")
    args = parser.parse_args()
    from threadpoolctl import threadpool_info, threadpool_limits

    cfg = Config()
    with threadpool_limits(limits=args.threads):
        libs = ", ".join(f"{i['internal_api']} {i['num_threads']}" for i in threadpool_info())
        print(f"BLAS threads: {libs}; load average {os.getloadavg()[0]:.1f} (1 min)")
        prob = _problem(cfg, args.static)
        depth = prob.planner.horizon if args.horizon is None else args.horizon
        planners: list[tuple[str, Planner]] = [
            ("grid", make_planner("grid")),
            ("entropy", make_planner("entropy")),
            ("mi", make_planner("mi")),
        ]
        if depth > 1:
            planners.append((f"receding-horizon MI (H = {depth})", HorizonPlanner(depth)))
        planners.append((f"horizon (H = {depth})", HedgePlanner(depth)))
        make_planner("grid").plan(prob)  # warm-up
        for name, planner in planners:
            med, times = median_time(partial(planner.plan, prob), args.repeats)
            print(
                f"{name}: 120 s flight with {args.static} static nodes planned in median "
                f"{med:.2f} s over {len(times)} runs ({', '.join(f'{t:.2f}' for t in times)})"
            )
        print(f"load average after: {os.getloadavg()[0]:.1f} (1 min)")


if __name__ == "__main__":
    main()
