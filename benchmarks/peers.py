"""Peers side by side: fieldsense and other tools on the same problems, each run in a fresh
process, contenders interleaved round by round (issue 11, item 6).

Run in its own environment (not part of ``make test``; ``make peers-env`` builds it)::

    make peers-env
    PYTHONPATH=src .venv-peers/bin/python benchmarks/peers.py [--sizes 500,5000,20000,55800]
        [--kernels gaussian,exponential,matern32] [--rounds 3] [--part estimation,placement]

Estimation rows (``benchmarks/peers_estimate.py``): the 80 x 80 mean and std maps from N
point readings. Per (kernel, N, tool): the median wall time over the rounds, the peak
resident memory of the process (interpreter and imports included), the largest difference
of the mean and std maps to the exact answer (``cholesky``, the definition), and the
speed-up of ``fieldsense:auto`` over the tool. The summary compares fieldsense with the
fastest peer *at equal accuracy*: maps within ``--tolerance`` (degC) of the exact ones.
Imports and one-off set-up are excluded by a warm-up call on 50 readings in the same
process before the timed call. A tool runs under an address-space cap (``--max-memory-gb``)
and a time cap (``--max-seconds``); one that exceeds either, fails or is not installed is
listed with the reason, never left out, and is not run again at larger N. A tool whose
first run takes over ``--repeat-below`` seconds is not repeated (the table gives the runs).

Placement and path rows (``benchmarks/peers_place.py``): 20 sensors over 41 x 41 candidates
and a 20 m informative path, every tool's choice scored by the same function.

BLAS threads are pinned to one per process (threadpoolctl, printed); the 1-minute load
average is recorded before every run and printed beside each row: the figures are from a
shared machine unless the load says otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import peers_estimate
import peers_report

ESTIMATORS = (
    "fieldsense:auto",
    "fieldsense:dense",
    "fieldsense:spectral",
    "cholesky",
    "sklearn",
    "gstools",
    "pykrige-vectorized",
    "pykrige-c50",
    "gpy",
)
PLACERS = (
    "place:fieldsense",
    "place:fieldsense-dense",
    "place:sgptools",
    "place:chama",
    "path:fieldsense",
    "path:sgptools",
)
Result = dict[str, Any]


def child(tool: str, kernel: str, n: int, out: Path) -> Result:
    """One timed run in this (fresh) process; the maps or the choice are saved to ``out``."""
    from threadpoolctl import threadpool_info, threadpool_limits

    threadpool_limits(1)
    blas = ", ".join(f"{i['internal_api']} {i['num_threads']}" for i in threadpool_info())
    if tool.startswith(("place:", "path:")):
        import peers_place

        return {**peers_place.run(tool, out), "blas": blas}
    peers_estimate.check_conventions(tool, kernel)
    peers_estimate.run(tool, kernel, 50)  # warm-up: imports and one-off set-up are not timed
    before = resource.getrusage(resource.RUSAGE_SELF)
    t = time.perf_counter()
    mean, std, note = peers_estimate.run(tool, kernel, n)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_SELF)
    np.save(out, np.stack([mean, std]))
    # the system part of the time (first touches of fresh memory) and its page faults
    sys_s, faults = after.ru_stime - before.ru_stime, after.ru_minflt - before.ru_minflt
    return {"time": wall, "sys_s": sys_s, "faults": faults, "note": note, "blas": blas}


def child_main(tool: str, kernel: str, n: int, out: Path) -> None:
    """Print the child's result (or why it could not run) as one JSON line."""
    try:
        res = child(tool, kernel, n, out)
    except ImportError as exc:
        res = {"error": f"not installed ({exc.name})"}
    except MemoryError:
        res = {"error": "out of memory (over the address-space cap)", "capped": True}
    except Exception as exc:  # a peer's failure is reported, not hidden
        res = {"error": f"{type(exc).__name__}: {(str(exc).splitlines() or [''])[0][:160]}"}
    res["rss_gb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    print("RESULT " + json.dumps(res), flush=True)


def spawn(tool: str, kernel: str, n: int, out: Path, args: argparse.Namespace) -> Result:
    """Run one child under the memory and time caps; the load average is recorded."""
    cap = int(args.max_memory_gb * 2**30)

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (cap, cap))

    cmd = [sys.executable, __file__, "--child", tool, kernel, str(n), str(out)]
    load = os.getloadavg()[0]
    try:
        done = subprocess.run(
            cmd, capture_output=True, text=True, check=False, preexec_fn=limit,
            timeout=args.max_seconds,
        )  # fmt: skip
    except subprocess.TimeoutExpired:
        return {
            "error": f"over the {args.max_seconds:.0f} s time cap",
            "capped": True,
            "load": load,
        }
    lines = [x[7:] for x in done.stdout.splitlines() if x.startswith("RESULT ")]
    if lines:
        res: Result = json.loads(lines[-1])
    elif done.returncode < 0 or "MemoryError" in done.stderr or "bad_alloc" in done.stderr:
        res = {"error": "out of memory (over the address-space cap)", "capped": True}
    else:
        tail = done.stderr.strip().splitlines()[-1:] or [""]
        res = {"error": f"exit {done.returncode}: {tail[0][:160]}"}
    res["load"] = load
    return res


def run_estimation(
    args: argparse.Namespace, work: Path, save: Callable[[list[Result]], None]
) -> list[Result]:
    """Every (kernel, N, tool) row; contenders interleaved within each round; ``save`` is
    called with the rows so far after each (kernel, N), so an interrupted run keeps them."""
    rows: list[Result] = []
    for kernel in args.kernels:
        capped_at: dict[str, int] = {}
        for n in args.sizes:
            runs: dict[str, list[Result]] = {t: [] for t in args.tools}
            for rnd in range(args.rounds):
                order = args.tools[rnd % len(args.tools) :] + args.tools[: rnd % len(args.tools)]
                for tool in order:
                    prev = runs[tool]
                    if tool in capped_at or (prev and ("error" in prev[0] or _slow(prev, args))):
                        continue
                    res = spawn(tool, kernel, n, work / f"{tool}-{kernel}-{n}.npy", args)
                    prev.append(res)
                    if res.get("capped"):
                        capped_at[tool] = n
                    print(f"  {kernel} N={n} {tool}: {_brief(res)}", flush=True)
            rows += _summarise(kernel, n, runs, capped_at, work, args)
            save(rows)
    return rows


def _slow(prev: list[Result], args: argparse.Namespace) -> bool:
    return float(prev[0].get("time", 0.0)) > float(args.repeat_below)


def _brief(res: Result) -> str:
    if "error" in res:
        return str(res["error"])
    line = f"{res['time']:.3f} s, {res['rss_gb']:.2f} GB, load {res['load']:.1f}"
    if "sys_s" in res:
        line += f" (system {res['sys_s']:.2f} s, {res['faults']} page faults)"
    return line


def _summarise(
    kernel: str,
    n: int,
    runs: dict[str, list[Result]],
    capped_at: dict[str, int],
    work: Path,
    args: argparse.Namespace,
) -> list[Result]:
    exact = _load(work / f"cholesky-{kernel}-{n}.npy")
    out = []
    for tool, got in runs.items():
        row: Result = {"kernel": kernel, "n": n, "tool": tool}
        ok = [r for r in got if "time" in r]
        if not got:
            row["error"] = f"not run: {_why_skipped(tool, capped_at, n)}"
        elif not ok:
            row["error"] = got[0]["error"]
            row["load"] = got[0]["load"]
        else:
            row.update(
                time=statistics.median(r["time"] for r in ok),
                runs=len(ok),
                rss_gb=max(r["rss_gb"] for r in ok),
                load=[min(r["load"] for r in ok), max(r["load"] for r in ok)],
                note=ok[0]["note"],
                blas=ok[0]["blas"],
            )
            if all("sys_s" in r for r in ok):
                row["sys_s"] = [min(r["sys_s"] for r in ok), max(r["sys_s"] for r in ok)]
            maps = _load(work / f"{tool}-{kernel}-{n}.npy")
            if exact is not None and maps is not None:
                row["dmean"] = float(np.max(np.abs(maps[0] - exact[0])))
                row["dstd"] = float(np.max(np.abs(maps[1] - exact[1])))
        out.append(row)
    return out


def _why_skipped(tool: str, capped_at: dict[str, int], n: int) -> str:
    if tool in capped_at and capped_at[tool] < n:
        return f"over a cap at N = {capped_at[tool]:,}"
    return "over a cap"


def _load(path: Path) -> np.ndarray | None:
    try:
        return np.asarray(np.load(path), dtype=np.float64)
    except OSError:
        return None


def run_placement(args: argparse.Namespace, work: Path) -> list[Result]:
    """Placement and path rows, each tool in a fresh process, interleaved over the rounds."""
    runs: dict[str, list[Result]] = {t: [] for t in args.placers}
    for rnd in range(args.rounds):
        order = args.placers[rnd % len(args.placers) :] + args.placers[: rnd % len(args.placers)]
        for tool in order:
            if runs[tool] and ("error" in runs[tool][0] or _slow(runs[tool], args)):
                continue
            res = spawn(tool, "gaussian", 0, work / f"{tool.replace(':', '-')}.npy", args)
            runs[tool].append(res)
            print(f"  {tool}: {_brief(res) if 'error' in res else res['time']:}", flush=True)
    rows = []
    for tool, got in runs.items():
        ok = [r for r in got if "time" in r]
        row: Result = {"tool": tool}
        if not ok:
            row.update(error=got[0]["error"], load=got[0]["load"])
        else:
            row.update(ok[-1])
            row.update(
                time=statistics.median(r["time"] for r in ok),
                runs=len(ok),
                rss_gb=max(r["rss_gb"] for r in ok),
                load=[min(r["load"] for r in ok), max(r["load"] for r in ok)],
            )
        rows.append(row)
    return rows


def _caps(args: argparse.Namespace) -> str:
    return f"{args.max_memory_gb:g} GB address space, {args.max_seconds:g} s"


def parse(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line."""
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--sizes", default="500,5000,20000,55800", help="readings N, comma-separated")
    p.add_argument("--kernels", default=",".join(peers_estimate.KERNELS))
    p.add_argument("--tools", default=",".join(ESTIMATORS), help="estimation contenders")
    p.add_argument("--placers", default=",".join(PLACERS), help="placement and path contenders")
    p.add_argument("--part", default="estimation,placement", help="estimation and/or placement")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--repeat-below", type=float, default=60.0, help="s; slower runs run once")
    p.add_argument("--max-memory-gb", type=float, default=10.0)
    p.add_argument("--max-seconds", type=float, default=300.0)
    p.add_argument("--tolerance", type=float, default=1e-3, help="degC, equal accuracy")
    p.add_argument("--out", default="benchmarks/peers-results", help="directory of the results")
    p.add_argument("--report-only", action="store_true", help="redo table and plot from JSON")
    p.add_argument("--tag", default="", help="suffix of the JSON file (runs side by side)")
    p.add_argument("--inputs", default="", help="with --report-only: JSON files to merge")
    p.add_argument(
        "--salvage", nargs=2, metavar=("LOG", "WORKDIR"), help="rebuild an interrupted run"
    )
    p.add_argument("--child", nargs=4, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    args.sizes = [int(s) for s in args.sizes.split(",") if s]
    args.kernels = [k for k in args.kernels.split(",") if k]
    args.tools = [t for t in args.tools.split(",") if t]
    args.placers = [t for t in args.placers.split(",") if t]
    args.part = set(args.part.split(","))
    return args


def salvage(log: Path, work: Path, args: argparse.Namespace) -> Result:
    """The estimation results of an interrupted run, rebuilt from its log (one line per run:
    time, memory and load, or the reason) and its work directory (the maps of each tool's
    last run). The note of ``fieldsense:METHOD`` is the solver that method picks for the
    kernel over the area (it does not depend on N); the other tools' notes are fixed."""
    text = log.read_text().splitlines()
    line = re.compile(r"^  (\w+) N=(\d+) (\S+): (.*)$")
    timed = re.compile(r"^([\d.]+) s, ([\d.]+) GB, load ([\d.]+)(?: \(system .*\))?$")
    runs: dict[tuple[str, int], dict[str, list[Result]]] = {}
    capped_at: dict[str, int] = {}
    for raw in text:
        m = line.match(raw)
        if not m:
            continue
        kernel, n, tool, rest = m.group(1), int(m.group(2)), m.group(3), m.group(4)
        t = timed.match(rest)
        res: Result = {"error": rest, "load": None}
        if t:
            note = _note(tool, kernel)
            res = {"time": float(t.group(1)), "rss_gb": float(t.group(2)), "note": note}
            res.update(load=float(t.group(3)), blas="1 thread per process (threadpoolctl)")
        elif "cap" in rest:
            capped_at.setdefault(tool, n)
        runs.setdefault((kernel, n), {}).setdefault(tool, []).append(res)
    rows: list[Result] = []
    stopped = {"error": "not run: the run was stopped before this tool", "load": None}
    for (kernel, n), by_tool in runs.items():
        for tool in args.tools:
            if tool not in by_tool and not (tool in capped_at and capped_at[tool] < n):
                by_tool[tool] = [stopped]
        ordered = {t: by_tool.get(t, []) for t in args.tools}
        rows += _summarise(kernel, n, ordered, capped_at, work, args)
    return {"machine": text[0].removeprefix("machine: "), "estimation": rows}


def _note(tool: str, kernel: str) -> str:
    if tool.startswith("fieldsense:"):
        from fieldsense.gp.prior import make_prior

        method = tool.split(":", 1)[1]
        prior = make_prior(peers_estimate.model(kernel), [0, 0], [4, 4], method=method)
        return peers_estimate.solver_name(prior)
    return {
        "cholesky": "exact",
        "sklearn": "fixed kernel",
        "gstools": "pseudo_inv=False",
        "pykrige-vectorized": "ordinary kriging",
        "pykrige-c50": "ordinary kriging, 50 nearest",
        "gpy": "fixed",
    }[tool]


def merge(parts: list[Result]) -> Result:
    """Several runs' results as one (e.g. small and large N run side by side)."""
    latest = {(r["kernel"], r["n"], r["tool"]): r for p in parts for r in p.get("estimation", [])}
    est = list(latest.values())  # a later file's row replaces an earlier one's
    kernels = list(peers_estimate.KERNELS)
    est.sort(key=lambda r: (kernels.index(r["kernel"]), r["n"]))
    return {
        "machine": " | ".join(dict.fromkeys(p["machine"] for p in parts)),
        "tolerance": parts[0]["tolerance"],
        "caps": " | ".join(dict.fromkeys(p["caps"] for p in parts)),
        "estimation": est,
        "placement": list({r["tool"]: r for p in parts for r in p.get("placement", [])}.values()),
    }


def main(argv: list[str] | None = None) -> None:
    args = parse(argv)
    if args.child:
        tool, kernel, n, out = args.child
        child_main(tool, kernel, int(n), Path(out))
        return
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results_path = out / f"peers{args.tag}.json"
    if args.salvage:
        log, work = args.salvage
        found = salvage(Path(log), Path(work), args)
        results = {"tolerance": args.tolerance, "caps": _caps(args), **found}
        results["machine"] += " (rebuilt from the log of an interrupted run)"
        peers_report.write_json(results_path, results)
        return
    if args.report_only:
        results = merge([json.loads(Path(f).read_text()) for f in args.inputs.split(",")])
    else:
        load = os.getloadavg()
        results = {
            "machine": f"{os.cpu_count()} cores, load average at start {load[0]:.2f}, "
            f"{load[1]:.2f}, {load[2]:.2f} (shared machine)",
            "tolerance": args.tolerance,
            "caps": _caps(args),
        }
        print(f"machine: {results['machine']}", flush=True)

        def save(rows: list[Result]) -> None:
            peers_report.write_json(results_path, {**results, "estimation": rows})

        with tempfile.TemporaryDirectory(prefix="peers-") as tmp:
            if "estimation" in args.part:
                results["estimation"] = run_estimation(args, Path(tmp), save)
            if "placement" in args.part:
                results["placement"] = run_placement(args, Path(tmp))
        load = os.getloadavg()
        results["machine"] += f"; at the end {load[0]:.2f}, {load[1]:.2f}, {load[2]:.2f}"
        peers_report.write_json(results_path, results)
    text = peers_report.markdown(results)
    print(text)
    peers_report.write_text(out / "peers.md", text)
    if results.get("estimation"):
        peers_report.plot(results["estimation"], out / "peers.png")
        print(f"wrote {out / 'peers.md'}, {out / 'peers.png'}, {results_path}")


if __name__ == "__main__":
    main()
