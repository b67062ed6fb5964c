"""The default study under a rough kernel (issue 11: Matern 3/2 in at most 5 minutes).

The default study (200 runs x grid/entropy/MI x 0/10/20 static nodes, 120 s at 31 Hz, 4 x 4 m
at 0.05 m) with only ``[field] model`` changed, run from scratch through the command line
in a fresh process, ``fieldsense simulate c.toml --out DIR --workers 2``; the study's workers
pin BLAS to one thread each (the solver line they use is printed first). Prints the wall
time of each repeat and their median, the CPU time of the study's processes, the peak
memory of the largest, and the load average before and after (the machine may be shared).

Run: ``.venv/bin/python benchmarks/bench_study_rough.py [--kernels matern32,exponential]
[--repeats N] [--workers N]``.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TARGET_S = 300.0


def _run(kernel: str, workers: int) -> tuple[float, float, float, str]:
    """One study: wall time (s), CPU time of its processes (s), peak memory of the largest
    (GB) and its solver line."""
    with tempfile.TemporaryDirectory() as tmp:
        cfg = Path(tmp) / "c.toml"
        cfg.write_text(f'[field]\nmodel = "{kernel}"\n')
        argv = [sys.executable, "-m", "fieldsense", "simulate", str(cfg), "--out"]
        argv += [str(Path(tmp) / "out"), "--workers", str(workers)]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.perf_counter()
        done = subprocess.run(argv, capture_output=True, text=True, check=False)
        wall = time.perf_counter() - t
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(f"simulate failed ({done.returncode}): {done.stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    solver = next((s for s in done.stderr.splitlines() if s.startswith("solver:")), "?")
    return wall, cpu, after.ru_maxrss / 2**20, solver


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kernels", default="matern32", help="comma-separated [field] models")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print("BLAS: one thread per study worker (fieldsense.study.runner pins it)")
    for kernel in args.kernels.split(","):
        walls, cpus, peaks = [], [], []
        for _ in range(args.repeats):
            wall, cpu, peak, solver = _run(kernel, args.workers)
            walls.append(wall)
            cpus.append(cpu)
            peaks.append(peak)
        med = statistics.median(walls)
        print(solver)
        print(
            f"{kernel}: default study, 1,800 runs, --workers {args.workers}: median wall "
            f"{med:.1f} s over {len(walls)} ({', '.join(f'{w:.1f}' for w in walls)}); CPU "
            f"{statistics.median(cpus):.1f} s; peak {max(peaks):.2f} GB in one process; "
            f"target <= {TARGET_S:.0f} s: {'PASS' if med <= TARGET_S else 'FAIL'}"
        )
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
