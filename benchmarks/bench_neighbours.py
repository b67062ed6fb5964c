"""What more neighbours buy the nearest-neighbour solver: error against the exact maps, time.

Run: ``.venv/bin/python benchmarks/bench_neighbours.py [--kernels exponential,matern32]
[--sizes 5000] [--neighbours 256,512,1024]``.

The peers' problem (``benchmarks/peers_estimate.py``: the 80 x 80 mean and std maps of the
paper's area from N point readings, noise 0.5 degC, sill 1, range 0.646 m, known mean), for
``[solver] neighbours`` = each value given: the largest differences of the mean and std maps
to plain Cholesky (the definition), and the time of conditioning and mapping, in this
process with BLAS pinned to one thread (the Cholesky once per kernel and N, not repeated).
docs/solver.md quotes its figures.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--kernels", default="exponential,matern32")
    p.add_argument("--sizes", default="5000", help="readings N, comma-separated")
    p.add_argument("--neighbours", default="256,512,1024")
    args = p.parse_args(argv)

    from threadpoolctl import threadpool_info, threadpool_limits

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import peers_estimate as pe
    from fieldsense.geometry.area import Area
    from fieldsense.gp.local import LocalPosterior
    from fieldsense.sensing.readings import Readings
    from fieldsense.sensing.sensors import Footprint

    threadpool_limits(1)
    blas = ", ".join(f"{i['internal_api']} {i['num_threads']}" for i in threadpool_info())
    print(f"BLAS: {blas}; load average {os.getloadavg()[0]:.1f}")
    lo, hi = np.zeros(2), np.full(2, 4.0)
    for kernel in args.kernels.split(","):
        for n in (int(v) for v in args.sizes.split(",")):
            t = time.perf_counter()
            exact_mean, exact_std, _ = pe.cholesky(kernel, n)
            print(f"{kernel}, N = {n}: plain Cholesky {time.perf_counter() - t:.2f} s")
            xy, values, _ = pe.problem(n)
            noise = np.full(n, pe.NOISE**2)
            obs = Readings(Footprint(xy[:, None, :], np.ones((n, 1))), noise, values)
            for m in (int(v) for v in args.neighbours.split(",")):
                t = time.perf_counter()
                prior = LocalPosterior.prior(pe.model(kernel), lo, hi, neighbours=m)
                est = prior.condition(obs).predict(Area())
                wall = time.perf_counter() - t
                dmean = float(np.max(np.abs(est.mean.ravel() - exact_mean)))
                dstd = float(np.max(np.abs(est.std.ravel() - exact_std)))
                print(f"  {m:5d} neighbours: {wall:6.2f} s, mean {dmean:.1e} degC, std {dstd:.1e}")


if __name__ == "__main__":
    main()
