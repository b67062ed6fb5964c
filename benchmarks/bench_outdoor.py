"""The outdoor case for every kernel: mean and std maps of 640,000 cells from 55,800 readings.

Run: ``.venv/bin/python benchmarks/bench_outdoor.py [--kernels exponential,...] [--repeats N]
[--check]``.

200 x 200 m at 0.25 m; a 30-minute lawnmower flight at 31 Hz (55,800 infrared readings,
nadir from 30 m, lines 10 m apart, 2.2 m/s); 50 static nodes at random places, 2 m high;
range 20 m (assumed, as in ``bench_core.py``), sill 36 degC^2, noise 0.5 degC, the mean
estimated. The readings are of a field drawn from the same model. Each kernel runs in a
fresh process; its solver line (printed before the work, as the commands do), wall time,
CPU time (the figure to read on a shared machine) and peak resident memory are printed,
against the targets <= 60 s and <= 4 GB. BLAS threads are pinned to one with threadpoolctl.

``--check`` also compares the chosen solver with the exact dense one on a 20 x 20 m
sub-square (its own readings only; small enough to compute exactly), printing the largest
differences of the mean and std maps there.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import statistics
import subprocess
import sys
import time

import numpy as np

from fieldsense._typing import Array
from fieldsense.gp.covariance import CovarianceModel
from fieldsense.sensing.readings import Readings

KERNELS = ("exponential", "matern32", "matern52", "spherical", "gaussian")
SIZE, RES, RANGE, SILL, NOISE = 200.0, 0.25, 20.0, 36.0, 0.5


def flight(rng: np.random.Generator) -> tuple[Array, Array]:
    """Lawnmower positions (55,800 at 31 Hz) and 50 static node positions (m)."""
    n, lines = 55_800, 20
    ys = np.linspace(5.0, 195.0, lines)
    pts = []
    for k, y in enumerate(ys):
        x = np.array([5.0, 195.0]) if k % 2 == 0 else np.array([195.0, 5.0])
        pts.append(np.column_stack([x, [y, y]]))
    vertices = np.concatenate(pts)
    seg = np.linalg.norm(np.diff(vertices, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.linspace(0.0, s[-1], n)
    xy = np.column_stack([np.interp(t, s, vertices[:, 0]), np.interp(t, s, vertices[:, 1])])
    return xy, rng.uniform(5.0, 195.0, (50, 2))


def run_one(kernel: str, check: bool) -> dict[str, object]:
    """Simulate, fuse and predict for one kernel (in this process)."""
    from threadpoolctl import threadpool_limits

    from fieldsense.geometry.area import Area
    from fieldsense.geometry.poses import Poses
    from fieldsense.gp.covariance import make_model
    from fieldsense.gp.fields import GridSampler
    from fieldsense.gp.fusion import condition_in_chunks, extent
    from fieldsense.gp.prior import describe, make_prior
    from fieldsense.sensing.readings import observe, simulate
    from fieldsense.sensing.sensors import InfraredSensor

    threadpool_limits(1)
    rng = np.random.default_rng(11)
    area = Area((SIZE, SIZE), RES, ((5.0, 5.0), (195.0, 195.0)))
    model = make_model(kernel, SILL, RANGE)
    truth = 30.0 + GridSampler.build(model, area).sample(rng)[0]
    sensor = InfraredSensor(noise_std=NOISE)
    xy, nodes = flight(rng)
    static = simulate(truth, area, observe(sensor, Poses.nadir(nodes, 2.0)), rng)
    mobile = simulate(truth, area, observe(sensor, Poses.nadir(xy, 30.0)), rng)
    obs = Readings.concat([static, mobile])
    t0, c0 = time.perf_counter(), time.process_time()
    lower, upper = extent([obs.footprint], area)
    prior = make_prior(model, lower, upper, mean=30.0, mean_std=math.inf, tolerance=1e-6)
    line = describe(prior)
    print(f"  {kernel}: {line}", flush=True)
    post = condition_in_chunks(prior, obs)
    t1 = time.perf_counter()
    est = post.predict(area)
    t2 = time.perf_counter()
    out: dict[str, object] = {
        "cpu_s": time.process_time() - c0,
        "kernel": kernel,
        "solver": type(post).__name__,
        "fuse_s": t1 - t0,
        "maps_s": t2 - t1,
        "rmse": float(np.sqrt(np.mean((est.mean - truth) ** 2))),
        "mean_std": float(np.mean(est.std)),
        "rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6,
    }
    if check:
        out |= _check(model, obs)
    return out


def _check(model: CovarianceModel, obs: Readings) -> dict[str, object]:
    """Largest |mean| and |std| differences against dense on a 20 x 20 m sub-square."""
    from fieldsense.geometry.area import Area
    from fieldsense.gp.dense import DensePosterior
    from fieldsense.gp.prior import make_prior
    from fieldsense.sensing.readings import Readings
    from fieldsense.sensing.sensors import Footprint

    lo, hi = np.array([90.0, 90.0]), np.array([110.0, 110.0])
    c = obs.footprint.centres()
    sub = obs[np.flatnonzero(np.all((c >= lo) & (c <= hi), axis=1))]
    small = Area((20.0, 20.0), 0.5, ((0.0, 0.0), (20.0, 20.0)))
    shifted = Readings(
        Footprint(sub.footprint.points - lo, sub.footprint.weights), sub.noise_var, sub.values
    )
    exact = DensePosterior(model, 30.0, math.inf).condition(shifted).predict(small)
    pts = shifted.footprint.points
    prior = make_prior(
        model,
        pts.min(axis=(0, 1)) - 1e-6,
        pts.max(axis=(0, 1)) + 1e-6,
        mean=30.0,
        mean_std=math.inf,
    )
    fast = prior.condition(shifted).predict(small)
    return {
        "check_n": len(sub),
        "check_mean": float(np.max(np.abs(fast.mean - exact.mean))),
        "check_std": float(np.max(np.abs(fast.std - exact.std))),
        "check_std_max": float(np.max(exact.std)),
    }


def _fresh(kernel: str, check: bool) -> dict[str, float] | None:
    """One run of ``kernel`` in a fresh process; its result, or None (the reason printed)."""
    cmd = [sys.executable, __file__, "--one", kernel] + (["--check"] if check else [])
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    lines = proc.stdout.splitlines()
    res = [json.loads(x[7:]) for x in lines if x.startswith("RESULT ")]
    if proc.returncode or not res:
        print(f"  {kernel}: failed: {proc.stderr.strip().splitlines()[-1:]}", flush=True)
        return None
    for line in lines:
        if not line.startswith("RESULT "):
            print(line, flush=True)
    out: dict[str, float] = res[0]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kernels", default=",".join(KERNELS))
    parser.add_argument("--repeats", type=int, default=3, help="fresh runs per kernel")
    parser.add_argument("--check", action="store_true", help="compare with dense on 20 x 20 m")
    parser.add_argument("--one", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print("RESULT " + json.dumps(run_one(args.one, args.check)), flush=True)
        return
    from threadpoolctl import threadpool_info

    blas = {i["internal_api"]: i["num_threads"] for i in threadpool_info()}
    print(
        f"outdoor: 200 x 200 m at 0.25 m (640,000 cells), 55,800 + 50 readings; BLAS {blas} "
        f"pinned to 1 thread per process; {args.repeats} fresh runs per kernel, interleaved, "
        f"medians; load average {os.getloadavg()[0]:.1f} (machine shared with other jobs)",
        flush=True,
    )
    kernels = args.kernels.split(",")
    runs: dict[str, list[dict[str, float]]] = {k: [] for k in kernels}
    for rep in range(args.repeats):
        for kernel in kernels:
            r = _fresh(kernel, args.check and rep == 0)
            if r is not None:
                runs[kernel].append(r)
    for kernel in kernels:
        if not runs[kernel]:
            continue
        rs = runs[kernel]
        med = {
            k: statistics.median(float(r[k]) for r in rs)
            for k in ("fuse_s", "maps_s", "cpu_s", "rss_gb")
        }
        total = statistics.median(float(r["fuse_s"]) + float(r["maps_s"]) for r in rs)
        verdict = "ok" if total <= 60 and med["rss_gb"] <= 4 else "MISSES the target"
        print(
            f"  {kernel:12s} {rs[0]['solver']:18s} fuse {med['fuse_s']:6.1f} s + maps "
            f"{med['maps_s']:6.1f} s = {total:6.1f} s (median of {len(rs)}; "
            f"{min(float(r['fuse_s']) + float(r['maps_s']) for r in rs):.1f}-"
            f"{max(float(r['fuse_s']) + float(r['maps_s']) for r in rs):.1f}), peak "
            f"{med['rss_gb']:.2f} GB (<= 60 s, <= 4 GB: {verdict}); RMSE {rs[0]['rmse']:.3f} "
            f"degC, mean std {rs[0]['mean_std']:.3f} degC; CPU {med['cpu_s']:.1f} s"
        )
        r = next((x for x in rs if "check_n" in x), None)
        if r is not None:
            print(
                f"  {'':12s} vs dense on 20 x 20 m ({r['check_n']:.0f} readings): "
                f"max |mean diff| {r['check_mean']:.2e} degC, max |std diff| "
                f"{r['check_std']:.2e} degC (std up to {r['check_std_max']:.2f})"
            )


if __name__ == "__main__":
    main()
