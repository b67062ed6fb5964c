"""The default study (DESIGN section 8: 200 runs x 3 planners x 0/10/20 static nodes =
1,800 runs, readings at 31 Hz) from scratch, timed end to end through the command line.

Run: ``.venv/bin/python benchmarks/bench_study.py [--repeats N] [--workers N]``. Target
(issue 3): at most 5 minutes on 2 cores. Prints the median of the repeats.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from fieldsense.cli.main import main as cli


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--workers", type=int, default=None, help="default: all cores")
    args = parser.parse_args()
    times = []
    for _ in range(args.repeats):
        with tempfile.TemporaryDirectory() as tmp:
            argv = ["simulate", "--out", str(Path(tmp) / "study"), "--quiet"]
            if args.workers:
                argv += ["--workers", str(args.workers)]
            t = time.perf_counter()
            assert cli(argv) == 0
            times.append(time.perf_counter() - t)
    med = statistics.median(times)
    print(
        f"default study, 1,800 runs at 31 Hz: median {med:.1f} s over {len(times)} runs "
        f"({', '.join(f'{t:.1f}' for t in times)}); target <= 300 s: "
        f"{'PASS' if med <= 300 else 'FAIL'}"
    )


if __name__ == "__main__":
    main()
