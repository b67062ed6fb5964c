"""Scoring a 15-minute 31 Hz flight under a rough kernel (the nearest-neighbour solver).

Run: ``.venv/bin/python benchmarks/bench_scoring_rough.py [--kernels exponential,matern32]
[--repeats N] [--duration S]``.

The paper's scale (4 x 4 m, 80 x 80 cells, range 0.646 m), the flight of
``bench_scoring.py`` (a lawnmower at 0.3 m/s, 1.8 m high, 27,900 infrared readings in 900
s), the truth a field drawn from the same rough kernel. Timed: :func:`evaluate_flight`,
which conditions on the readings over time and evaluates the mean map and the mean
posterior variance every ``platform.decision_period_s`` = 1 s (901 evaluations) plus the
final maps; the local solver keeps every grid block's factor and grows it by the readings
that enter the block's nearest since the previous evaluation (``gp/blocks.py``). Target
(issue 11): <= 10 s. Each kernel
runs in a fresh process with BLAS pinned to one thread; wall and CPU time (and the system
part of it: first touches of fresh memory), peak memory and the load average are printed,
per run and as medians (the machine may be shared).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time

import numpy as np

TARGET_S = 10.0


def run_one(kernel: str, duration: float) -> dict[str, float | str]:
    """Simulate the flight and time its scoring (in this process)."""
    from threadpoolctl import threadpool_limits

    from fieldsense.config import Config
    from fieldsense.evaluation.scoring import evaluate_flight
    from fieldsense.geometry.poses import Poses
    from fieldsense.gp.fields import GridSampler
    from fieldsense.gp.prior import area_from_config, model_from_config, sensor_from_config
    from fieldsense.io.readings import ReadingsTable
    from fieldsense.sensing.readings import observe, simulate

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from bench_scoring import lawnmower

    threadpool_limits(1)
    cfg = Config().with_values(field={"model": kernel})
    area = area_from_config(cfg)
    rng = np.random.default_rng(2024)
    truth = GridSampler.build(model_from_config(cfg), area).sample(rng, 1, cfg.field.mean)[0]
    n = round(duration * cfg.sensor.rate_hz)
    t = np.arange(1, n + 1) / cfg.sensor.rate_hz
    poses = Poses.nadir(lawnmower(area, cfg.platform.speed, t), cfg.platform.height)
    values = simulate(truth, area, observe(sensor_from_config(cfg), poses), rng).values
    assert values is not None
    table = ReadingsTable.from_arrays(t, poses.position, values)
    lines: list[str] = []
    r0 = resource.getrusage(resource.RUSAGE_SELF)
    t0, c0 = time.perf_counter(), time.process_time()
    score = evaluate_flight(cfg, table, truth, announce=lines.append)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    return {
        "sys_s": r1.ru_stime - r0.ru_stime,
        "load": os.getloadavg()[0],
        "kernel": kernel,
        "solver": score.solver,
        "line": lines[-1] if lines else "",
        "wall_s": wall,
        "cpu_s": cpu,
        "readings": int(score.mobile_readings[-1]),
        "evaluations": len(score.rmse),
        "rmse": float(score.rmse[-1]),
        "rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kernels", default="exponential,matern32")
    parser.add_argument("--repeats", type=int, default=3, help="fresh runs per kernel")
    parser.add_argument("--duration", type=float, default=900.0, help="flight length (s)")
    parser.add_argument("--one", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print("RESULT " + json.dumps(run_one(args.one, args.duration)), flush=True)
        return
    print(
        f"scoring a {args.duration:g} s 31 Hz flight, 4 x 4 m, 80 x 80 cells, range 0.646 m; "
        f"BLAS pinned to 1 thread; {args.repeats} fresh runs per kernel, interleaved; load "
        f"average {os.getloadavg()[0]:.1f} (machine shared with other jobs)",
        flush=True,
    )
    kernels = args.kernels.split(",")
    runs: dict[str, list[dict[str, float | str]]] = {k: [] for k in kernels}
    for _ in range(args.repeats):
        for kernel in kernels:
            cmd = [sys.executable, __file__, "--one", kernel, "--duration", str(args.duration)]
            proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
            res = [json.loads(x[7:]) for x in proc.stdout.splitlines() if x.startswith("RESULT ")]
            if proc.returncode or not res:
                print(f"  {kernel}: failed: {proc.stderr.strip().splitlines()[-1:]}", flush=True)
                continue
            runs[kernel].append(res[0])
    for kernel, rs in runs.items():
        if not rs:
            continue
        wall = statistics.median(float(r["wall_s"]) for r in rs)
        cpu = statistics.median(float(r["cpu_s"]) for r in rs)
        verdict = "PASS" if wall <= TARGET_S else "FAIL"
        print(f"  {kernel}: {rs[0]['line']}")
        print(
            f"  {kernel:12s} {rs[0]['solver']}: {rs[0]['readings']} readings, "
            f"{rs[0]['evaluations']} evaluations: wall {wall:.1f} s (median of {len(rs)}), "
            f"CPU {cpu:.1f} s, peak {max(float(r['rss_gb']) for r in rs):.2f} GB; final RMSE "
            f"{float(rs[0]['rmse']):.3f} degC (target <= {TARGET_S:g} s: {verdict})"
        )
        each = ", ".join(
            f"{float(r['wall_s']):.1f}/{float(r['cpu_s']):.1f}/{float(r['sys_s']):.1f}"
            f" (load {float(r['load']):.1f})"
            for r in rs
        )
        print(f"  {kernel:12s} runs, wall/CPU/of which system s: {each}")


if __name__ == "__main__":
    main()
