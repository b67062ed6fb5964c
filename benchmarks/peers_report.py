"""The report of ``benchmarks/peers.py``: the markdown tables and the log-log plot of time and
peak memory against the number of readings."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from fieldsense.io.tables import atomic_write_text

Result = dict[str, Any]
_TIME_CAP = re.compile(r"over the ([\d.]+) s time cap")
GOAL = 10.0  # the speed-up over the fastest peer at equal accuracy aimed at (issue 11)


def write_json(path: Path, results: Result) -> None:
    """``results`` as JSON, atomically."""
    atomic_write_text(path, json.dumps(results, indent=1) + "\n")


def write_text(path: Path, text: str) -> None:
    """``text`` at ``path``, atomically."""
    atomic_write_text(path, text)


def _is_peer(tool: str) -> bool:
    return not tool.startswith("fieldsense")


def _accurate(row: Result, tol: float) -> bool:
    return "dmean" in row and row["dmean"] <= tol and row["dstd"] <= tol


def _load(row: Result) -> str:
    lo = row.get("load")
    if lo is None:
        return "—"
    if isinstance(lo, list):
        return f"{lo[0]:.1f}" if abs(lo[1] - lo[0]) < 0.05 else f"{lo[0]:.1f}–{lo[1]:.1f}"
    return f"{lo:.1f}"


def _e(x: float | None) -> str:
    return "—" if x is None else f"{x:.1e}"


def estimation_tables(rows: list[Result], tol: float) -> list[str]:
    """The per-tool table and the summary against the fastest peer, as markdown lines."""
    ours = {(r["kernel"], r["n"]): r for r in rows if r["tool"] == "fieldsense:auto"}
    out = [
        "| kernel | N | tool | solver / note | runs | median time (s) | peak memory (GB) | "
        "max abs mean diff (degC) | max abs std diff (degC) | load | time / fieldsense auto |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        head = f"| {r['kernel']} | {r['n']:,} | {r['tool']} |"
        if "error" in r:
            out.append(f"{head} {r['error']} | — | — | — | — | — | {_load(r)} | — |")
            continue
        base = ours.get((r["kernel"], r["n"]), {})
        ratio = f"{r['time'] / base['time']:.2f}" if "time" in base else "—"
        out.append(
            f"{head} {r['note']} | {r['runs']} | {r['time']:.3f} | {r['rss_gb']:.2f} | "
            f"{_e(r.get('dmean'))} | {_e(r.get('dstd'))} | {_load(r)} | {ratio} |"
        )
    out += [
        "",
        f"Summary: fieldsense (`auto`) against the fastest peer at equal accuracy (both maps "
        f"within {tol:g} degC of the exact ones); goal: at least {GOAL:g}x.",
        "",
        "| kernel | N | fieldsense auto: solver, time (s) | fastest peer at equal accuracy "
        "(time, s) | speed-up | goal met | fastest peer of any accuracy (time, s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for (kernel, n), me in ours.items():
        peers = [r for r in rows if r["kernel"] == kernel and r["n"] == n and _is_peer(r["tool"])]
        timed = [r for r in peers if "time" in r]
        fair = [r for r in timed if _accurate(r, tol)]
        if "time" not in me:
            out.append(f"| {kernel} | {n:,} | {me['error']} | — | — | — | — |")
            continue
        mine = f"{me['note']}, {me['time']:.3f}"
        if not _accurate(me, tol) and "dmean" in me:
            mine += " (not within the tolerance)"
        anyp = min(timed, key=lambda r: r["time"], default=None)
        any_text = f"{anyp['tool']} ({anyp['time']:.3f})" if anyp else "none ran"
        if fair:
            best = min(fair, key=lambda r: r["time"])
            speed = best["time"] / me["time"]
            met = "yes" if speed >= GOAL and _accurate(me, tol) else "**no**"
            out.append(
                f"| {kernel} | {n:,} | {mine} | {best['tool']} ({best['time']:.3f}) | "
                f"{speed:.1f}x | {met} | {any_text} |"
            )
        else:
            why = "no exact reference" if "dmean" not in me else "no peer ran within it"
            speed_any = f"{anyp['time'] / me['time']:.1f}x (any)" if anyp else "—"
            caps = [float(m.group(1)) for r in peers if (m := _TIME_CAP.search(r.get("error", "")))]
            if not timed and caps:
                why = f"every peer that ran was over the {min(caps):g} s time cap"
                speed_any = f">= {min(caps) / me['time']:.1f}x"
            out.append(f"| {kernel} | {n:,} | {mine} | {why} | {speed_any} | — | {any_text} |")
    return out


def placement_table(rows: list[Result]) -> list[str]:
    """The placement and path rows, as markdown lines."""
    out = [
        "| task | tool | method | runs | median time (s) | peak memory (GB) | budget | "
        "I(y; f) (nats) | mean variance reduction (degC^2) | I(A; V \\ A) (nats) | load |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        task, tool = r["tool"].split(":")
        if "error" in r:
            out.append(f"| {task} | {tool} | {r['error']} | — | — | — | — | — | — | — | "
                       f"{_load(r)} |")  # fmt: skip
            continue
        krause = f"{r['mi_candidates']:.3f}" if r.get("mi_candidates") is not None else "—"
        out.append(
            f"| {task} | {tool} | {r['note']} | {r['runs']} | {r['time']:.2f} | "
            f"{r['rss_gb']:.2f} | {r['budget']} | {r['mi_field']:.3f} | "
            f"{r['var_reduction']:.4f} | {krause} | {_load(r)} |"
        )
    return out


def markdown(results: Result) -> str:
    """The whole report."""
    tol = float(results.get("tolerance", 1e-3))
    lines = [
        "# Peers side by side (`benchmarks/peers.py`)",
        "",
        f"Machine: {results['machine']}. Caps per run: {results['caps']}. BLAS pinned to one "
        "thread per process; `load` is the 1-minute load average before the runs of a row.",
        "",
    ]
    if results.get("estimation"):
        lines += ["## 80 x 80 mean + std maps from N point readings", ""]
        lines += estimation_tables(results["estimation"], tol)
        lines.append("")
    if results.get("placement"):
        lines += ["## 20 sensors over 41 x 41 candidates; a 20 m informative path", ""]
        lines += placement_table(results["placement"])
        lines.append("")
    return "\n".join(lines)


def plot(rows: list[Result], path: Path) -> None:
    """Log-log time and peak memory against N, one column per kernel, one line per tool."""
    from fieldsense import viz

    kernels = list(dict.fromkeys(r["kernel"] for r in rows))
    tools = list(dict.fromkeys(r["tool"] for r in rows))
    fig, axes = viz.figure(2, len(kernels), figsize=(4.2 * len(kernels), 6.4), squeeze=False)
    for j, kernel in enumerate(kernels):
        for tool in tools:
            pts = [r for r in rows if r["kernel"] == kernel and r["tool"] == tool and "time" in r]
            if not pts:
                continue
            n = [r["n"] for r in pts]
            style = "-o" if tool.startswith("fieldsense") else "--s"
            how = {"ms": 3, "label": tool, "color": f"C{tools.index(tool) % 10}"}
            axes[0][j].loglog(n, [r["time"] for r in pts], style, **how)
            axes[1][j].loglog(n, [r["rss_gb"] for r in pts], style, **how)
        axes[0][j].set_title(kernel)
        axes[1][j].set_xlabel("readings N (80 x 80 = 6,400 cells)")
    axes[0][0].set_ylabel("median wall time (s)")
    axes[1][0].set_ylabel("peak resident memory (GB)")
    seen: dict[str, Any] = {}  # one legend entry per tool, whichever panel has it
    for ax in axes.ravel():
        for h, label in zip(*ax.get_legend_handles_labels(), strict=True):
            seen.setdefault(label, h)
    labels, handles = list(seen), list(seen.values())
    for ax in axes.ravel():
        ax.grid(True, which="both", alpha=0.3)
    fig.legend(handles, labels, loc="outside right upper", fontsize=7)
    viz.save(fig, path, dpi=80)
