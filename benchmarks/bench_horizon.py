"""Planning time of the horizon planner against the planners it plans itself.

Run: ``.venv/bin/python benchmarks/bench_horizon.py [--repeats N] [--threads N]
[--static C] [--horizon H] [--planner-threads T[,T...]] [--relays R[,R...]]
[--refine K[,K...]]``. Plans the default 120 s flight
(31 Hz, 16 candidates, the default arena and MI lattice) after ``C`` static nodes placed by
greedy MI, and prints the median wall time (and CPU time) of ``N`` plans per planner (after
one warm-up plan of the grid): the grid, greedy entropy, greedy MI, receding-horizon MI with
``H`` (when ``H > 1``) and the horizon planner, which plans all of these, its splices and
its relays and refines the best, with each of the thread counts ``T`` (default: 1 and its
default, one per core up to four), and in its default threads with each relay count ``R``
other than the configured one (default 0: what the relays cost) and each count ``K`` of
refinement rounds other than the configured one (default 0: what the refinement costs).
BLAS threads are pinned and printed, and the machine's load average before and after. The
issue asks for a 120 s flight planned "in seconds"; the figure says whether it is.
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


def median_time(fn: Callable[[], object], repeats: int) -> tuple[float, list[float], float]:
    """Median wall time (s) of ``repeats`` calls, every call's time, and the median CPU time
    (s) of the process, all its threads."""
    times, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        fn()
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return statistics.median(times), times, statistics.median(cpu)


def _problem(cfg: Config, static: int) -> Problem:
    prior = prior_from_config(cfg)
    if static:
        prior = prior.condition(static_readings(cfg, place_static(cfg, static).poses))
    return problem(cfg, prior)


def _ints(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v.strip()]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1, help="BLAS threads (default 1)")
    parser.add_argument("--static", type=int, default=0, help="static nodes (default 0)")
    parser.add_argument("--horizon", type=int, default=None, help="default: [planner] horizon")
    parser.add_argument(
        "--planner-threads",
        default=None,
        help="the horizon planner's thread counts, comma-separated (default: 1 and its own)",
    )
    parser.add_argument(
        "--relays",
        default=None,
        help="the horizon planner's relay counts, comma-separated (default: 0 and [planner] "
        "relays, in its own threads)",
    )
    parser.add_argument(
        "--refine",
        default=None,
        help="the horizon planner's refinement rounds, comma-separated (default: 0 and "
        "[planner] refine, in its own threads)",
    )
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
        own = HedgePlanner(depth).thread_count(prob)
        counts = [1, own] if args.planner_threads is None else _ints(args.planner_threads)
        for n in dict.fromkeys(counts):
            planners.append((f"horizon (H = {depth}, {n} threads)", HedgePlanner(depth, n)))
        relays = [0] if args.relays is None else _ints(args.relays)
        for r in dict.fromkeys(relays):
            if r != prob.planner.relays:
                label = f"horizon (H = {depth}, {own} threads, {r} relays)"
                planners.append((label, HedgePlanner(depth, own, relays=r)))
        rounds = [0] if args.refine is None else _ints(args.refine)
        for k in dict.fromkeys(rounds):
            if k != prob.planner.refine:
                label = f"horizon (H = {depth}, {own} threads, {k} refinement rounds)"
                planners.append((label, HedgePlanner(depth, own, refine=k)))
        make_planner("grid").plan(prob)  # warm-up
        for name, planner in planners:
            med, times, cpu = median_time(partial(planner.plan, prob), args.repeats)
            print(
                f"{name}: 120 s flight with {args.static} static nodes planned in median "
                f"{med:.2f} s ({cpu:.2f} s CPU) over {len(times)} runs "
                f"({', '.join(f'{t:.2f}' for t in times)})"
            )
        print(f"load average after: {os.getloadavg()[0]:.1f} (1 min)")


if __name__ == "__main__":
    main()
