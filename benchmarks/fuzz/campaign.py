"""The long fuzzing campaign of every file reader (issue 8, item 4); results in docs/fuzzing.md.

The same mutations and property as the tests (``tests/fuzzing.py``): each case is a valid
seed file mutated 1-4 times and read by its reader, which must return or raise one line of
``InputError`` within ``fuzzing.SLOW_S`` s. Each reader runs for ``--cases`` cases or
``--seconds`` seconds, whichever ends first; the exact counts are printed and, with
``--json``, written out. Findings are grouped by their first words and one replayable example
(case number and mutations) is kept for each.

    PYTHONPATH=src python benchmarks/fuzz/campaign.py --cases 100000 --seconds 180 \\
        --json campaign.json

The machine it ran on, and whether it was shared, belong in the results beside the counts.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests"))
import fuzzing


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", type=int, default=100_000, help="cases per reader at most")
    p.add_argument("--seconds", type=float, default=180.0, help="seconds per reader at most")
    p.add_argument("--seed", type=int, default=2026, help="seed of the mutations")
    p.add_argument("--targets", nargs="*", default=list(fuzzing.TARGETS), help="readers")
    p.add_argument("--json", type=Path, help="write the tallies here")
    p.add_argument("--table", type=Path, help="only print the markdown table of a --json file")
    args = p.parse_args()
    if args.table:
        print(table(json.loads(args.table.read_text())))
        return
    scratch = Path(tempfile.mkdtemp(prefix="fieldsense-fuzz-"))
    seeds = fuzzing.seeds(str(scratch / "seeds"))
    donors = list(seeds.values())
    results: dict[str, Any] = {
        "python": sys.version.split()[0],
        "machine": platform.platform(),
        "targets": {},
    }
    for name in args.targets:
        target = fuzzing.TARGETS[name]
        rng = np.random.default_rng([args.seed, list(fuzzing.TARGETS).index(name)])
        path = scratch / f"case{target.suffix}"
        counts: Counter[str] = Counter()
        kinds: Counter[str] = Counter()
        examples: dict[str, str] = {}
        tic = time.perf_counter()
        slowest = 0.0
        while counts.total() < args.cases and time.perf_counter() - tic < args.seconds:
            i = counts.total()
            data, how = fuzzing.mutate(seeds[name], rng, donors)
            t0 = time.perf_counter()
            outcome, detail = fuzzing.check(target, data, path)
            slowest = max(slowest, time.perf_counter() - t0)
            counts[outcome] += 1
            if outcome == "finding":
                key = " ".join(detail.split()[:3])
                kinds[key] += 1
                examples.setdefault(key, f"case {i} ({how}): {detail}")
        elapsed = time.perf_counter() - tic
        results["targets"][name] = {
            "cases": counts.total(),
            "accepted": counts["accepted"],
            "refused": counts["refused"],
            "findings": counts["finding"],
            "kinds": dict(kinds),
            "examples": examples,
            "seconds": round(elapsed, 1),
            "slowest_case_s": round(slowest, 3),
        }
        print(
            f"{name:16s} {counts.total():7d} cases in {elapsed:6.0f} s: "
            f"{counts['accepted']} read, {counts['refused']} refused, "
            f"{counts['finding']} findings {dict(kinds)}; slowest case {slowest:.2f} s",
            flush=True,
        )
        if args.json:
            args.json.write_text(json.dumps(results, indent=1))


def table(results: dict[str, Any]) -> str:
    """The markdown table of a campaign's tallies (``--json`` output)."""
    rows = [
        "| reader | cases | read | refused | findings | kinds of finding | slowest case (s) |",
        "|---|---:|---:|---:|---:|---|---:|",
    ]
    for name, t in results["targets"].items():
        kinds = "; ".join(f"{k} x{n}" for k, n in t["kinds"].items()) or "none"
        rows.append(
            f"| {name} | {t['cases']:,} | {t['accepted']:,} | {t['refused']:,} | "
            f"{t['findings']:,} | {kinds} | {t['slowest_case_s']:.2f} |"
        )
    return "\n".join(rows)


if __name__ == "__main__":
    main()
