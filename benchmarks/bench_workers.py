"""How the default study scales with local workers (issue 11, item 4): wall and CPU time of
``fieldsense simulate`` from scratch with ``--workers 1`` and ``--workers 2``, interleaved.

Run: ``.venv/bin/python benchmarks/bench_workers.py [--repeats N] [--workers 1,2]
[--runs N] [--wait-idle S] [CONFIG]``. Each study runs in a fresh process (one BLAS thread
per process, pinned through the environment and printed), in a new folder; the rounds
alternate the worker counts so that a change of the machine's load hits both. Prints each
run's wall time, CPU time (the study's process and its workers), the load average and the
cores the machine's other processes used meanwhile (``/proc/stat``: a run they disturbed
shows it), then the medians and the speed-up ``median wall(1 worker) / median wall(N
workers)``. ``--wait-idle S``: before each run, wait (up to S seconds) for 5 s in which
the other processes use under 0.05 core. Target: with 2 workers at most 0.6 of the
1-worker wall time. The CPU time shows whether work is duplicated: with each cell
prepared once it stays about the same whatever the workers.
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

import numpy as np
import scipy.linalg
from threadpoolctl import threadpool_info, threadpool_limits

BLAS_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def busy_seconds() -> float:
    """CPU seconds every process of the machine has used since boot (``/proc/stat``; 0
    where there is none)."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    except OSError:
        return 0.0
    user, nice, system, _idle, _iowait, irq, softirq, steal = (int(v) for v in fields[:8])
    return (user + nice + system + irq + softirq + steal) / os.sysconf("SC_CLK_TCK")


def wait_idle(limit: float) -> None:
    """Wait (up to ``limit`` s) for 5 s in which the other processes use < 0.05 core."""
    start = time.perf_counter()
    while time.perf_counter() - start < limit:
        before = busy_seconds()
        time.sleep(5.0)
        if busy_seconds() - before < 0.25:
            return


def study(
    config: str | None, workers: int, runs: int | None, out: Path
) -> tuple[float, float, float]:
    """Wall and CPU time (s) of one study in a fresh process, and the cores the machine's
    other processes used meanwhile (all processes' CPU time but the study's, over the
    wall time)."""
    argv = [sys.executable, "-m", "fieldsense", "simulate", "--out", str(out), "--quiet"]
    argv += ["--workers", str(workers)] + ([config] if config else [])
    argv += ["--runs", str(runs)] if runs else []
    env = os.environ | dict.fromkeys(BLAS_ENV, "1")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    busy = busy_seconds()
    tic = time.perf_counter()
    subprocess.run(argv, env=env, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - tic
    busy = busy_seconds() - busy
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, max(0.0, busy - cpu) / wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config", nargs="?", help="study configuration (default: the defaults)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--workers", default="1,2", help="worker counts, comma-separated")
    parser.add_argument("--runs", type=int, help="runs per cell (default: [study].runs)")
    parser.add_argument(
        "--wait-idle",
        type=float,
        default=0.0,
        metavar="S",
        help="before each run, wait up to S s for the other processes to be idle",
    )
    args = parser.parse_args()
    counts = [int(w) for w in args.workers.split(",")]
    np.linalg.cholesky(np.eye(2))  # numpy's and scipy's BLAS pools loaded, listed below
    scipy.linalg.cho_factor(np.eye(2))
    with threadpool_limits(1):
        pools = ", ".join(
            f"{p['internal_api']} {p['num_threads']} thread(s)" for p in threadpool_info()
        )
    print(f"BLAS: {', '.join(f'{k}=1' for k in BLAS_ENV)} in every study process ({pools})")
    print(f"machine: {os.cpu_count()} cores; load average at start {os.getloadavg()}")
    times: dict[int, list[tuple[float, float]]] = {w: [] for w in counts}
    for r in range(args.repeats):
        for w in counts if r % 2 == 0 else counts[::-1]:
            if args.wait_idle:
                wait_idle(args.wait_idle)
            with tempfile.TemporaryDirectory() as tmp:
                wall, cpu, others = study(args.config, w, args.runs, Path(tmp) / "study")
            times[w].append((wall, cpu))
            load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
            print(
                f"round {r + 1}, {w} worker(s): wall {wall:.1f} s, CPU {cpu:.1f} s, load "
                f"{load}; other processes used {others:.2f} cores meanwhile"
            )
    med = {w: statistics.median(t for t, _ in times[w]) for w in counts}
    cpus = {w: statistics.median(c for _, c in times[w]) for w in counts}
    for w in counts:
        print(f"{w} worker(s): median wall {med[w]:.1f} s, median CPU {cpus[w]:.1f} s")
    base = counts[0]
    for w in counts[1:]:
        ratio = med[w] / med[base]
        verdict = ("PASS" if ratio <= 0.6 else "FAIL") if (base, w) == (1, 2) else "-"
        print(
            f"{w} workers: {ratio:.2f} of the {base}-worker wall time (speed-up "
            f"{med[base] / med[w]:.2f}), CPU {cpus[w] / cpus[base]:.2f} of it; target <= 0.60 "
            f"for 2 workers: {verdict}"
        )


if __name__ == "__main__":
    main()
