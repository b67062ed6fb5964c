"""The long fuzzing campaign of every file reader (issue 8, item 4); results in docs/fuzzing.md.

The same mutations and property as the tests (``tests/fuzzing.py``): case ``i`` of a reader
is its valid seed mutated 1-4 times by the generator :func:`fuzzing.case_rng` ``(seed, reader,
i)``, read by the reader, which must return or raise one line of ``InputError`` within
``fuzzing.SLOW_S`` s. Anything else is a finding, kept with its case number and mutations.

Cases run in long-lived worker processes (``--workers``), each reading its cases from a file
in ``/dev/shm``. The parent hands out ranges of case numbers and is the watchdog: a worker
whose case runs past ``HANG_S`` s (or that dies) is killed and restarted, the case recorded as a
finding (``hang`` or ``died``), and the rest of its range run again by another worker.

The ``--json`` file accumulates: each run adds the ranges of case numbers it completed (per
reader, with the run's commit, machine load and seeds recorded) and the next run goes on with
the numbers not yet covered, so an interrupted run keeps every range it finished and several
runs add up to one replayable whole. A run refuses a file made with another campaign seed or
other seed files. ::

    nice -n 10 env PYTHONPATH=src python benchmarks/fuzz/campaign.py --cases 100000 \\
        --seconds 3600 --workers 2 --json benchmarks/fuzz/results.json
    PYTHONPATH=src python benchmarks/fuzz/campaign.py --table benchmarks/fuzz/results.json
    PYTHONPATH=src python benchmarks/fuzz/campaign.py --replay rosbag1:1234
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import multiprocessing as mp
import os
import platform
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import warnings
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))
import fuzzing  # noqa: E402

HANG_S = 3 * fuzzing.SLOW_S
"""A case still running after this many seconds is a hang: its worker is killed."""
CHUNK_S = 15.0
"""A range handed to a worker is sized to take about this long at the reader's measured rate."""
FAIR_EVERY = 4
"""Every this many ranges, one goes to the reader with the fewest cases (the slow ones)."""
MEMORY_HEADROOM = 2 << 30
"""Bytes of address space a worker may add to what it holds at start (a runaway allocation
becomes a ``MemoryError`` rather than swapping the shared machine)."""


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", type=int, default=100_000, help="case numbers 0..N-1 per reader")
    p.add_argument("--seconds", type=float, default=3600.0, help="wall seconds of this run")
    p.add_argument("--workers", type=int, default=2, help="worker processes")
    p.add_argument("--seed", type=int, default=2026, help="campaign seed of the mutations")
    p.add_argument("--targets", nargs="*", default=list(fuzzing.TARGETS), help="readers")
    p.add_argument("--json", type=Path, help="the accumulating results file")
    p.add_argument("--table", type=Path, help="only print the markdown table of a --json file")
    p.add_argument("--replay", metavar="READER:CASE", help="run one case and print it")
    p.add_argument(
        "--check-memo",
        type=int,
        metavar="N",
        help="only compare cases 0..N-1 of the bag readers without and with the memo",
    )
    p.add_argument(
        "--no-memo", action="store_true", help="do not memoise rosbags' generated code (slower)"
    )
    args = p.parse_args()
    if args.table:
        print(table(json.loads(args.table.read_text())))
        return
    if not (args.no_memo or args.check_memo):
        memoise_rosbags_codegen()
    scratch = Path(tempfile.mkdtemp(prefix="fieldsense-fuzz-", dir=_tmpfs()))
    try:
        seeds = fuzzing.seeds(str(scratch / "seeds"))
        if args.check_memo:
            check_memo(args.check_memo, args.seed, seeds, scratch)
            return
        if args.replay:
            replay(args.replay, args.seed, seeds, scratch)
            return
        if args.json is None:
            p.error("--json is required for a campaign run")
        Campaign(args, seeds, scratch).run()
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _tmpfs() -> str | None:
    shm = Path("/dev/shm")
    return str(shm) if shm.is_dir() and os.access(shm, os.W_OK) else None


def memoise_rosbags_codegen() -> None:
    """Make ``rosbags``' compilation of its generated (de)serialiser source a cache on the
    exact source text.

    ``rosbags.serde.utils.compile_lines`` executes generated Python source into a fresh
    module; the result depends on that text only. Every bag opened builds a new typestore and
    recompiles the same source, which is most of a bag reader's time per case. A mutated
    message definition gives other source text, compiled afresh; errors are not cached.
    """
    try:
        from rosbags.serde import cdr, ros1, utils
    except ImportError:
        return
    original = utils.compile_lines

    @functools.lru_cache(maxsize=4096)
    def compiled(source: str) -> Any:
        return original(source.split("\n"))

    def compile_lines(lines: list[str]) -> Any:
        return compiled("\n".join(lines))

    for module in (utils, cdr, ros1):
        setattr(module, "compile_lines", compile_lines)  # noqa: B010


BAG_READERS = ("rosbag1", "rosbag2-sqlite", "rosbag2-mcap")


def check_memo(n: int, seed: int, seeds: dict[str, bytes], scratch: Path) -> None:
    """Cases ``0 .. n - 1`` of the bag readers, run without and then with
    :func:`memoise_rosbags_codegen`: the same outcome and message for every case, or exit 1."""
    warnings.simplefilter("ignore")
    donors = list(seeds.values())

    def outcomes(name: str) -> list[tuple[str, str]]:
        target = fuzzing.TARGETS[name]
        path = scratch / f"case{target.suffix}"
        return [
            fuzzing.check(
                target,
                fuzzing.mutate(seeds[name], fuzzing.case_rng(seed, name, i), donors)[0],
                path,
            )
            for i in range(n)
        ]

    before = {name: outcomes(name) for name in BAG_READERS}
    memoise_rosbags_codegen()
    differ = 0
    for name in BAG_READERS:
        after = outcomes(name)
        diff = [i for i in range(n) if before[name][i] != after[i]]
        differ += len(diff)
        kinds = {k: sum(o == k for o, _ in after) for k in ("accepted", "refused", "finding")}
        print(f"{name}: {n} cases {kinds}, {len(diff)} differ with the memo {diff[:10]}")
    if differ:
        sys.exit(1)


def replay(spec: str, seed: int, seeds: dict[str, bytes], scratch: Path) -> None:
    """Run case ``READER:CASE`` in this process and print its mutations and outcome."""
    name, _, number = spec.partition(":")
    target, case = fuzzing.TARGETS[name], int(number)
    data, how = fuzzing.mutate(
        seeds[name], fuzzing.case_rng(seed, name, case), list(seeds.values())
    )
    tic = time.perf_counter()
    outcome, detail = fuzzing.check(target, data, scratch / f"case{target.suffix}")
    print(f"{name} case {case} ({how}): {outcome} in {time.perf_counter() - tic:.2f} s {detail}")


def _worker(conn: Connection, progress: Any, seeds: dict[str, bytes], seed: int, dirn: str) -> None:
    """A worker process: run each range ``(reader, start, stop)`` received, report findings
    as they happen and the range's tallies at its end. ``progress`` (shared) holds the case
    running, its start (monotonic s, 0 between cases) and the range's counts so far."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent stops the workers
    warnings.simplefilter("ignore")  # readers' numeric warnings: not the property
    tempfile.tempdir = dirn  # readers' own scratch files (a repaired log, captured output)
    log = os.open(os.path.join(dirn, "worker.log"), os.O_WRONLY | os.O_CREAT | os.O_APPEND)
    os.dup2(log, 1)
    os.dup2(log, 2)
    held = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    with open("/proc/self/statm") as fh:
        held = max(held, int(fh.read().split()[0]) * os.sysconf("SC_PAGE_SIZE"))
    resource.setrlimit(resource.RLIMIT_AS, (held + MEMORY_HEADROOM, resource.RLIM_INFINITY))
    donors = list(seeds.values())
    while True:
        task = conn.recv()
        if task is None:
            return
        name, start, stop = task
        target = fuzzing.TARGETS[name]
        path = Path(dirn) / f"case{target.suffix}"
        counts = {"accepted": 0, "refused": 0, "finding": 0}
        slowest, cpu0, wall0 = (0.0, start), time.process_time(), time.perf_counter()
        for i in range(start, stop):
            data, how = fuzzing.mutate(seeds[name], fuzzing.case_rng(seed, name, i), donors)
            progress[0], progress[1] = i, time.monotonic()
            tic = time.perf_counter()
            outcome, detail = fuzzing.check(target, data, path)
            spent = time.perf_counter() - tic
            progress[1] = 0.0
            counts[outcome] += 1
            slowest = max(slowest, (spent, i))
            progress[2:6] = [counts["accepted"], counts["refused"], counts["finding"], slowest[0]]
            if outcome == "finding":
                conn.send(("finding", name, i, how, detail))
        conn.send(
            ("done", name, start, stop, counts, slowest,
             time.process_time() - cpu0, time.perf_counter() - wall0)
        )  # fmt: skip


class Campaign:
    """One run: workers, the ranges they are given, and the accumulating results file."""

    def __init__(self, args: argparse.Namespace, seeds: dict[str, bytes], scratch: Path) -> None:
        self.args, self.seeds, self.scratch = args, seeds, scratch
        self.results = self._load()
        self.run_no = len(self.results["runs"])
        self.results["runs"].append(self._run_record())
        self.busy: dict[str, list[tuple[int, int]]] = {n: [] for n in args.targets}
        self.ctx = mp.get_context("fork")
        self.workers: list[dict[str, Any]] = []
        self.deadline = time.monotonic() + args.seconds
        self.given = 0

    # -- the results file --------------------------------------------------------------------
    def _load(self) -> dict[str, Any]:
        path: Path = self.args.json
        fresh = {"format": 2, "seed": self.args.seed, "property": _PROPERTY, "runs": []}
        results: dict[str, Any] = (
            json.loads(path.read_text()) if path.exists() else {**fresh, "targets": {}}
        )
        if results.get("format") != 2 or results["seed"] != self.args.seed:
            sys.exit(
                f"{path}: made with another format or campaign seed than --seed {self.args.seed}"
            )
        for name in self.args.targets:
            digest = hashlib.sha256(self.seeds[name]).hexdigest()
            t = results["targets"].setdefault(
                name, _new_target(name, digest, len(self.seeds[name]))
            )
            if t["seed_sha256"] != digest:
                sys.exit(f"{path}: reader {name}'s seed file differs from the one its cases used")
        return results

    def _run_record(self) -> dict[str, Any]:
        def git(*a: str) -> str:
            out = subprocess.run(["git", "-C", str(ROOT), *a], capture_output=True, text=True)
            return out.stdout.strip()

        return {
            "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "commit": git("rev-parse", "--short", "HEAD"),
            "readers_modified": bool(git("status", "--porcelain", "src", "tests")),
            "python": sys.version.split()[0],
            "machine": platform.platform(),
            "cpus": os.cpu_count(),
            "nice": os.nice(0),
            "workers": self.args.workers,
            "memo_rosbags_codegen": not self.args.no_memo,
            "load_start": [round(x, 2) for x in os.getloadavg()],
            "cases": 0,
        }

    def save(self) -> None:
        run = self.results["runs"][self.run_no]
        run["ended"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        run["load_end"] = [round(x, 2) for x in os.getloadavg()]
        path: Path = self.args.json
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(self.results, indent=1) + "\n")
        os.replace(tmp, path)

    # -- scheduling --------------------------------------------------------------------------
    def _next_range(self) -> tuple[str, int, int] | None:
        """The next range: of the reader with the least time left to reach ``--cases`` at its
        measured rate (so as many readers as possible reach it), except every
        :data:`FAIR_EVERY` th range, given to the reader with the fewest cases."""
        self.given += 1
        fair = self.given % FAIR_EVERY == 0
        best: tuple[float, str, int, int] | None = None
        for name in self.args.targets:
            t = self.results["targets"][name]
            taken = [(a, b) for a, b, _ in t["ranges"]] + self.busy[name]
            gap = _first_gap(taken, self.args.cases)
            if gap is None:
                continue
            done = sum(b - a for a, b in taken)
            rate = t["cases"] / t["wall_s"] if t["wall_s"] > 0 else 10.0  # cases/s, one worker
            key = float(done) if fair else (self.args.cases - done) / rate
            if best is None or key < best[0]:
                size = max(20, min(20_000, int(rate * CHUNK_S)))
                best = (key, name, gap[0], min(gap[1], gap[0] + size))
        return None if best is None else best[1:]

    def _start_worker(self) -> dict[str, Any]:
        dirn = tempfile.mkdtemp(prefix="w", dir=self.scratch)
        progress = self.ctx.Array("d", 6, lock=False)
        parent, child = self.ctx.Pipe()
        proc = self.ctx.Process(
            target=_worker, args=(child, progress, self.seeds, self.args.seed, dirn), daemon=True
        )
        proc.start()
        child.close()
        return {"proc": proc, "conn": parent, "progress": progress, "task": None}

    def _give(self, w: dict[str, Any]) -> bool:
        task = None if time.monotonic() > self.deadline else self._next_range()
        w["task"] = task
        if task is None:
            return False
        self.busy[task[0]].append(task[1:])
        w["conn"].send(task)
        return True

    # -- the run -----------------------------------------------------------------------------
    def run(self) -> None:
        signal.signal(signal.SIGTERM, _interrupt)
        print(f"run {self.run_no}: {self.args.workers} workers, load {os.getloadavg()[0]:.1f}")
        self.workers = [self._start_worker() for _ in range(self.args.workers)]
        last_print = time.monotonic()
        try:
            for w in self.workers:
                self._give(w)
            while any(w["task"] for w in self.workers):
                ready = wait([w["conn"] for w in self.workers if w["task"]], timeout=1.0)
                for w in self.workers:
                    if w["task"] and w["conn"] in ready:
                        self._receive(w)
                    if w["task"]:
                        self._watch(w)
                if time.monotonic() - last_print > 60:
                    last_print = time.monotonic()
                    self._status()
        except KeyboardInterrupt:
            print("interrupted: the ranges finished so far are kept", flush=True)
        finally:
            for w in self.workers:
                if w["proc"].is_alive():
                    w["proc"].kill()
                w["proc"].join()
            self.save()
            self._status()

    def _receive(self, w: dict[str, Any]) -> None:
        try:
            message = w["conn"].recv()
        except (EOFError, OSError):
            return  # the worker died: _watch records it
        if message[0] == "finding":
            _, name, case, how, detail = message
            self._finding(name, case, how, detail)
        else:
            _, name, start, stop, counts, slowest, cpu, wall = message
            self._record(name, start, stop, counts, tuple(slowest), cpu, wall)
            self.busy[name].remove((start, stop))
            self.save()
            self._give(w)

    def _watch(self, w: dict[str, Any]) -> None:
        """Kill a worker whose case has run past :data:`HANG_S` s; restart one that died."""
        pr = w["progress"]
        hung = pr[1] > 0 and time.monotonic() - pr[1] > HANG_S
        if not hung and w["proc"].is_alive():
            return
        name, start, stop = w["task"]
        case = int(pr[0]) if pr[1] > 0 else None
        code = w["proc"].exitcode
        w["proc"].kill()
        w["proc"].join()
        while w["conn"].poll():  # findings sent before it stopped
            try:
                self._receive_finding_only(w)
            except (EOFError, OSError):
                break
        counts = {"accepted": int(pr[2]), "refused": int(pr[3]), "finding": int(pr[4])}
        end = start + sum(counts.values())
        if case is not None:
            what = f"hang: still running after {HANG_S:.0f} s" if hung else f"died: exit {code}"
            self._finding(name, case, "see --replay", what)
            counts["finding"] += 1
            end = case + 1
        self._record(name, start, end, counts, (float(pr[5]), start), 0.0, 0.0)
        self.busy[name].remove((start, stop))
        self.workers[self.workers.index(w)] = fresh = self._start_worker()
        self._give(fresh)

    def _receive_finding_only(self, w: dict[str, Any]) -> None:
        message = w["conn"].recv()
        if message[0] == "finding":
            self._finding(*message[1:])

    def _finding(self, name: str, case: int, how: str, detail: str) -> None:
        t = self.results["targets"][name]
        key = " ".join(detail.split()[:3])
        t["kinds"][key] = t["kinds"].get(key, 0) + 1
        t["finding_cases"].append([case, how, detail])
        print(f"FINDING {name} case {case} ({how}): {detail}", flush=True)

    def _record(
        self, name: str, start: int, stop: int, counts: dict[str, int],
        slowest: tuple[float, int], cpu: float, wall: float,
    ) -> None:  # fmt: skip
        if stop <= start:
            return
        t = self.results["targets"][name]
        last = t["ranges"][-1] if t["ranges"] else None
        if last and last[1] == start and last[2] == self.run_no:
            last[1] = stop
        else:
            t["ranges"].append([start, stop, self.run_no])
        t["ranges"] = _merged(t["ranges"])
        t["cases"] += stop - start
        t["accepted"] += counts["accepted"]
        t["refused"] += counts["refused"]
        t["findings"] += counts["finding"]
        t["cpu_s"] = round(t["cpu_s"] + cpu, 2)
        t["wall_s"] = round(t["wall_s"] + wall, 2)
        if slowest[0] > t["slowest_case_s"]:
            t["slowest_case_s"], t["slowest_case"] = round(slowest[0], 3), int(slowest[1])
        self.results["runs"][self.run_no]["cases"] += stop - start

    def _status(self) -> None:
        parts = [f"{n} {self.results['targets'][n]['cases']}" for n in self.args.targets]
        print(
            f"{time.strftime('%H:%M:%S')} load {os.getloadavg()[0]:.1f}: " + ", ".join(parts),
            flush=True,
        )


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


_PROPERTY = (
    "any bytes: the reader returns, or raises InputError of one line, within fuzzing.SLOW_S s; "
    "case i of a reader is fuzzing.mutate(seed file, fuzzing.case_rng(seed, reader, i))"
)


def _new_target(name: str, digest: str, size: int) -> dict[str, Any]:
    return {
        "index": list(fuzzing.TARGETS).index(name),
        "suffix": fuzzing.TARGETS[name].suffix,
        "seed_sha256": digest,
        "seed_bytes": size,
        "ranges": [],
        "cases": 0,
        "accepted": 0,
        "refused": 0,
        "findings": 0,
        "kinds": {},
        "finding_cases": [],
        "slowest_case_s": 0.0,
        "slowest_case": None,
        "cpu_s": 0.0,
        "wall_s": 0.0,
    }


def _merged(ranges: list[list[int]]) -> list[list[int]]:
    """``[start, stop, run]`` ranges sorted, those of one run that touch made one."""
    out: list[list[int]] = []
    for a, b, run in sorted(ranges):
        if out and out[-1][1] == a and out[-1][2] == run:
            out[-1][1] = b
        else:
            out.append([a, b, run])
    return out


def _first_gap(taken: list[tuple[int, int]], goal: int) -> tuple[int, int] | None:
    """The first interval of ``[0, goal)`` not covered by the ``taken`` intervals."""
    at = 0
    for a, b in sorted(taken):
        if a > at:
            return at, min(a, goal)
        at = max(at, b)
        if at >= goal:
            return None
    return (at, goal) if at < goal else None


def table(results: dict[str, Any]) -> str:
    """The markdown table of a campaign's results file."""
    rows = [
        "| reader | cases | read | refused | findings | kinds of finding | slowest case (s) "
        "| CPU ms per case |",
        "|---|---:|---:|---:|---:|---|---:|---:|",
    ]
    for name, t in results["targets"].items():
        kinds = "; ".join(f"{k} x{n}" for k, n in t["kinds"].items()) or "none"
        per = 1e3 * t["cpu_s"] / t["cases"] if t["cases"] else float("nan")
        rows.append(
            f"| {name} | {t['cases']:,} | {t['accepted']:,} | {t['refused']:,} | "
            f"{t['findings']:,} | {kinds} | {t['slowest_case_s']:.2f} | {per:.2f} |"
        )
    return "\n".join(rows)


if __name__ == "__main__":
    main()
