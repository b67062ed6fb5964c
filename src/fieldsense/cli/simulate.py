"""``fieldsense simulate``: the paper's simulation study (Fig. 8) from one command."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from fieldsense.cli.common import EPILOG, add_config_argument
from fieldsense.errors import InputError

HELP = "run a Monte-Carlo study: static counts x planners x runs, RMSE over time (Fig. 8)"


def add_parser(sub: Any) -> None:
    """Register the subcommand."""
    c = sub.add_parser(
        "simulate",
        help=HELP,
        description=HELP + ". Results, summary, claims "
        "and figures go to --out; an interrupted study resumes where it stopped.",
        epilog=EPILOG,
    )
    add_config_argument(c)
    c.add_argument("--out", type=Path, required=True, help="output folder")
    c.add_argument("--runs", type=int, help="runs per cell (default: [study].runs)")
    where = c.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, help="local worker processes (default: all cores)")
    where.add_argument(
        "--scheduler", metavar="ADDRESS", help="Dask distributed scheduler, e.g. tcp://host:8786"
    )
    c.add_argument(
        "--sweep",
        action="append",
        metavar="KEY=V1,V2,...",
        default=[],
        help="run the study at each value of a configuration key (e.g. "
        "platform.budget_s=60,120,240); repeat for a grid of points. results.nc gets one "
        "dimension per swept key, every point uses the same seeds, and best_planner.png "
        "shows which planner ends best over the (first two) swept keys",
    )
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    c.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run (or resume) the study and write its outputs."""
    from fieldsense import config
    from fieldsense.study.report import (
        claims,
        collect,
        summary_rows,
        write_csv,
        write_figures,
        write_results,
    )
    from fieldsense.study.runner import StudyInterruptedError, print_progress, run_tasks

    cfg = config.load(args.config)
    if args.runs is not None:
        if args.runs < 1:
            raise InputError(f"--runs: must be an integer >= 1, got {args.runs}")
        cfg = cfg.with_values(study={"runs": args.runs})
    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers: must be an integer >= 1, got {args.workers}")
    runs = cfg.study.runs
    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a folder")
    if args.sweep:
        return _sweep(args, cfg, out)
    tic = time.perf_counter()
    try:
        store = run_tasks(
            cfg,
            out,
            runs,
            workers=args.workers,
            scheduler=args.scheduler,
            progress=None if args.quiet else print_progress(),
        )
    except StudyInterruptedError as exc:
        print(f"fieldsense simulate: {exc}", file=sys.stderr)
        return 130 if str(exc).startswith("interrupted") else 1
    res = collect(cfg, store, runs)
    write_results(out / "results.nc", cfg, res)
    write_csv(out / "summary.csv", summary_rows(res))
    verdicts = claims(res)
    if verdicts:
        write_csv(out / "claims.csv", verdicts)
    figures = write_figures(out, cfg, res)
    n = res.rmse.shape[0] * res.rmse.shape[1] * res.rmse.shape[2]
    print(
        f"{n} runs in {time.perf_counter() - tic:.0f} s; wrote {out / 'results.nc'}, "
        f"summary.csv, claims.csv and {len(figures)} figures"
    )
    for v in verdicts:
        where = f" ({v['static']} static)" if v["static"] != "" else ""
        print(f"claim {v['claim']}{where}: {v['statement']}: {v['confirmed']} — {v['numbers']}")
    return 0


def _sweep(args: argparse.Namespace, cfg: Any, out: Path) -> int:
    """``--sweep``: every point's study, then the stacked results, claims and figure."""
    from fieldsense.study.report import summary_rows, write_csv
    from fieldsense.study.runner import StudyInterruptedError, print_progress
    from fieldsense.study.sweep import (
        parse_sweep,
        run_sweep,
        sweep_claims,
        sweep_dataset,
        write_sweep_results,
    )
    from fieldsense.study.sweep_plots import best_planner_figure

    axes = parse_sweep(args.sweep, cfg)
    tic = time.perf_counter()
    try:
        results = run_sweep(
            cfg,
            axes,
            out,
            cfg.study.runs,
            workers=args.workers,
            scheduler=args.scheduler,
            progress=None if args.quiet else print_progress,
            announce=None if args.quiet else lambda text: print(text, file=sys.stderr),
        )
    except StudyInterruptedError as exc:
        print(f"fieldsense simulate: {exc}", file=sys.stderr)
        return 130 if str(exc).startswith("interrupted") else 1
    write_sweep_results(out / "results.nc", sweep_dataset(axes, results))
    rows = []
    for combo, _, res in results:
        where = {a.name: v for a, v in zip(axes, combo, strict=True)}
        rows += [where | row for row in summary_rows(res)]
    write_csv(out / "summary.csv", rows)
    verdicts = sweep_claims(axes, results)
    if verdicts:
        write_csv(out / "claims.csv", verdicts)
    wrote = "results.nc, summary.csv, claims.csv"
    if len(axes) <= 2:
        best_planner_figure(out / "best_planner.png", axes, results)
        wrote += " and best_planner.png"
    else:
        print("fieldsense simulate: no best_planner.png: it shows at most two swept keys")
    n = sum(r.rmse.shape[0] * r.rmse.shape[1] * r.rmse.shape[2] for _, _, r in results)
    print(f"{n} runs at {len(results)} points in {time.perf_counter() - tic:.0f} s; wrote {wrote}")
    tally: dict[tuple[int, str], list[int]] = {}
    for verdict in verdicts:
        key = (verdict["claim"], str(verdict["static"]))
        tally.setdefault(key, [0, 0])
        tally[key][0] += verdict["confirmed"] == "yes"
        tally[key][1] += 1
    for (claim, static), (yes, total) in sorted(tally.items()):
        count = f" ({static} static)" if static else ""
        print(f"claim {claim}{count}: confirmed at {yes} of {total} points")
    return 0
