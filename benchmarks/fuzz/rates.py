"""Cases per CPU second of every fuzzed reader, one process, for a harness before/after.

CPU time (``time.process_time``) rather than wall time, so that a shared, loaded machine
still gives comparable figures; the load average is printed beside them. ``--tests`` names
the folder whose ``fuzzing.py`` (seeds and mutations) is measured, so an older harness can be
measured from its commit::

    git archive bdcda4a tests | tar -x -C /tmp/before
    PYTHONPATH=src python benchmarks/fuzz/rates.py --tests /tmp/before/tests --tmp /tmp \\
        --no-memo                                  # the harness as it was
    PYTHONPATH=src python benchmarks/fuzz/rates.py  # as the campaign runs now
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tests", type=Path, default=ROOT / "tests", help="folder of fuzzing.py")
    p.add_argument("--tmp", default="/dev/shm", help="folder of the case files")
    p.add_argument("--cpu-seconds", type=float, default=2.0, help="CPU seconds per reader")
    p.add_argument("--no-memo", action="store_true", help="rosbags' codegen not memoised")
    p.add_argument("--targets", nargs="*", help="readers (default: all)")
    args = p.parse_args()
    sys.path.insert(0, str(args.tests))
    import fuzzing

    if not args.no_memo:
        sys.path.insert(0, str(ROOT / "benchmarks" / "fuzz"))
        import campaign

        campaign.memoise_rosbags_codegen()
    warnings.simplefilter("ignore")
    scratch = Path(tempfile.mkdtemp(prefix="fieldsense-rates-", dir=args.tmp))
    tempfile.tempdir = str(scratch)  # the readers' own scratch files, as the campaign does
    seeds = fuzzing.seeds(str(scratch / "seeds"))
    donors = list(seeds.values())
    print(f"load {os.getloadavg()}; tests {args.tests}; case files in {args.tmp}; "
          f"memo {not args.no_memo}")  # fmt: skip
    print("| reader | seed bytes | cases | cases per CPU s |")
    print("|---|---:|---:|---:|")
    for name in args.targets or list(fuzzing.TARGETS):
        target = fuzzing.TARGETS[name]
        rng = np.random.default_rng([1, list(fuzzing.TARGETS).index(name)])
        path = scratch / f"case{target.suffix}"
        fuzzing.check(target, seeds[name], path)  # imports and first-use costs left out
        n, cpu0 = 0, time.process_time()
        while time.process_time() - cpu0 < args.cpu_seconds:
            data, _ = fuzzing.mutate(seeds[name], rng, donors)
            fuzzing.check(target, data, path)
            n += 1
        rate = n / (time.process_time() - cpu0)
        print(f"| {name} | {len(seeds[name]):,} | {n:,} | {rate:,.0f} |", flush=True)


if __name__ == "__main__":
    main()
