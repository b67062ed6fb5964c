"""``fieldsense simulate``: the paper's simulation study (Fig. 8) from one command."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from concurrent.futures import wait
from contextlib import nullcontext
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fieldsense.cli.common import EPILOG, add_config_argument, load_config
from fieldsense.errors import InputError

if TYPE_CHECKING:
    from fieldsense.config import Config
    from fieldsense.study.pool import Workers
    from fieldsense.study.report import Results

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
    c.add_argument(
        "--world",
        choices=["gaussian", "testbed"],
        default="gaussian",
        help="gaussian: random fields of [field] (Fig. 8); testbed: the real-robot study in "
        "software on heater floors with realistic flights (Figs. 7, 9-12; [testbed], "
        "docs/testbed.md; local workers only, not resumable)",
    )
    c.add_argument(
        "--runs",
        type=int,
        help="runs per cell (default: [study].runs, or [testbed].runs with --world testbed)",
    )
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
    c.add_argument(
        "--drones",
        metavar="K1,K2,...",
        help="compare fleets of K drones at equal total flight time: [platform] count = K "
        "and budget_s / K each (docs/fleet.md); writes fleet.csv and fleet.png",
    )
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    c.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run (or resume) the study and write its outputs."""
    cfg = load_config(args)
    if args.runs is not None and args.runs < 1:
        raise InputError(f"--runs: must be an integer >= 1, got {args.runs}")
    single = "the testbed study" if args.world == "testbed" else "the learning study"
    if (args.world == "testbed" or cfg.planner.learn) and (
        args.drones is not None or cfg.platform.count > 1
    ):
        raise InputError(
            f"--drones / [platform] count: {single} flies one drone; "
            f"use the Gaussian-field study without [planner] learn"
        )
    if args.world == "testbed":
        return _testbed(args, cfg)
    if cfg.field.amplitude:
        raise InputError(
            "config [field].amplitude: the simulated study draws stationary fields of "
            "[field] sill; use it with estimate, plan or `simulate --world testbed`"
        )
    if args.runs is not None:
        cfg = cfg.with_values(study={"runs": args.runs})
    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers: must be an integer >= 1, got {args.workers}")
    runs = cfg.study.runs
    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a folder")
    if cfg.planner.learn:
        return _learning(cfg, out, runs, args.quiet)
    if args.drones is not None:
        if args.sweep:
            raise InputError("--drones: give --drones or --sweep, not both")
        return _fleet(args, cfg, out)
    if args.sweep:
        return _sweep(args, cfg, out)
    return _study(args, cfg, out, runs)


_STUDY_MODULES = ("fieldsense.study.runner", "fieldsense.study.plots")
"""What a study's local workers import as they start (the jobs' code and the figures')."""


def _study(args: argparse.Namespace, cfg: Config, out: Path, runs: int) -> int:
    """The study of Gaussian fields (Fig. 8): its runs, then its results and figures."""
    from fieldsense.study.pool import local_pool

    tic = time.perf_counter()
    # one pool of local workers for the study and then its figures (none with --scheduler),
    # started first: the workers import while this process does
    with nullcontext(None) if args.scheduler else local_pool(args.workers, _STUDY_MODULES) as pool:
        from fieldsense.study.report import (
            claims,
            collect,
            summary_rows,
            write_csv,
            write_results,
        )
        from fieldsense.study.runner import StudyInterruptedError, print_progress, run_tasks

        _check_memory(args, [cfg])  # here: the workers import meanwhile
        try:
            store = run_tasks(
                cfg,
                out,
                runs,
                workers=args.workers,
                scheduler=args.scheduler,
                progress=None if args.quiet else print_progress(),
                announce=_announcer(args),
                pool=pool,
            )
        except StudyInterruptedError as exc:
            return _stopped(exc)
        res = collect(cfg, store, runs)
        drawing = _draw_figures(out, cfg, res, pool)
        write_results(out / "results.nc", cfg, res)
        write_csv(out / "summary.csv", summary_rows(res))
        verdicts = claims(res)
        if verdicts:
            write_csv(out / "claims.csv", verdicts)
        figures = drawing()
    from fieldsense.study.dominance import summary_lines, write_dominance

    dominance = write_dominance(out, res)
    n = res.rmse.shape[0] * res.rmse.shape[1] * res.rmse.shape[2]
    print(
        f"{n} runs in {time.perf_counter() - tic:.0f} s; wrote {out / 'results.nc'}, "
        f"summary.csv, claims.csv and {len(figures)} figures"
    )
    for v in verdicts:
        where = f" ({v['static']} static)" if v["static"] != "" else ""
        print(f"claim {v['claim']}{where}: {v['statement']}: {v['confirmed']} — {v['numbers']}")
    if dominance:
        print("wrote dominance.csv and dominance.png (horizon − best other planner)")
        for line in summary_lines(dominance):
            print(line)
    return 0


def _draw_figures(
    out: Path, cfg: Config, res: Results, pool: Workers | None
) -> Callable[[], list[Path]]:
    """Start drawing the study's figures, each in a worker of ``pool`` (side by side, while
    this process writes the results), or here without one; a function that waits for them
    all and returns their paths, raising the first failure (in the figures' order) once
    every figure has ended, so that none is left half-written."""
    from fieldsense.study.report import figure_jobs

    jobs = figure_jobs(out, cfg, res)
    paths = [args[0] for _, args in jobs]
    if pool is None:

        def here() -> list[Path]:
            for draw, args in jobs:
                draw(*args)
            return paths

        return here
    futures = [pool.submit(draw, *args) for draw, args in jobs]

    def done() -> list[Path]:
        wait(futures)
        for fut in futures:
            fut.result()
        return paths

    return done


def _testbed(args: argparse.Namespace, cfg: Config) -> int:
    """``--world testbed``: calibrate, plan, fly and report (fieldsense.study.testbed)."""
    from fieldsense.study.runner import print_progress
    from fieldsense.study.testbed import run_study, variants_of
    from fieldsense.study.testbed_report import lines, write_outputs

    if args.scheduler is not None:
        raise InputError("--scheduler: the testbed study runs on local processes (--workers)")
    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a folder")
    runs = args.runs if args.runs is not None else cfg.testbed.runs
    cells = len(cfg.study.static_counts) * len(cfg.study.planners)
    variants = variants_of(cfg)
    print(
        f"testbed study: variogram of {cfg.testbed.calibration_fields} heater floors, then "
        f"{cells} cells x {runs} runs x {len(variants)} flights ({', '.join(variants)}) and "
        f"the Gaussian-field study of the fitted model",
        file=sys.stderr,
    )
    tic = time.perf_counter()
    res = run_study(
        cfg, runs, progress=None if args.quiet else print_progress(), workers=args.workers
    )
    figures = write_outputs(out, cfg, res)
    print(
        f"{cells * runs * len(variants)} flights in {time.perf_counter() - tic:.0f} s; wrote "
        f"{out / 'summary.csv'}, gaps.csv, results.nc, logs/ and {len(figures)} figures"
    )
    for line in lines(res):
        print(line)
    return 0


def _learning(cfg: Any, out: Path, runs: int, quiet: bool) -> int:
    """``[planner] learn = true``: the learned-statistics study (fieldsense.study.learning)."""
    import numpy as np

    from fieldsense.evaluation.metrics import calibration
    from fieldsense.io.tables import atomic_path
    from fieldsense.study.learning import cases, learning_figure, learning_study, summary_lines
    from fieldsense.study.runner import print_progress
    from fieldsense.viz import save

    print(
        f"learning study: {runs} runs x {len(cases())} flights per greedy planner (known "
        f"statistics, fixed wrong ranges, learned every {cfg.planner.learn_period_s:g} s); "
        "one process"
    )
    tic = time.perf_counter()
    res = learning_study(cfg, runs, None if quiet else print_progress())
    out.mkdir(parents=True, exist_ok=True)
    cov95, crps = {}, {}
    for key, maps in res.finals.items():
        scores = [calibration(m, s, t, n) for (m, s, n), t in zip(maps, res.truths, strict=True)]
        cov95[key] = np.array([c.coverage[0.95] for c in scores])
        crps[key] = np.array([c.crps for c in scores])
    lines = summary_lines(res, cov95, crps)
    with atomic_path(out / "learning.txt") as tmp:
        tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")
    with atomic_path(out / "learning.npz") as tmp, tmp.open("wb") as fh:
        arrays: dict[str, Any] = {f"rmse {p} {c}": v for (p, c), v in res.rmse.items()}
        np.savez(fh, **{"times": res.times, **arrays})
    save(learning_figure(res), out / "learning.png", dpi=110)
    print(
        f"{runs} runs in {time.perf_counter() - tic:.0f} s; wrote {out / 'learning.txt'}, "
        "learning.npz and learning.png"
    )
    for line in lines:
        print(line)
    return 0


def _sweep(args: argparse.Namespace, cfg: Any, out: Path) -> int:
    """``--sweep``: every point's study, then the stacked results, claims and figure."""
    from fieldsense.study.report import summary_rows, write_csv
    from fieldsense.study.runner import StudyInterruptedError, print_progress
    from fieldsense.study.sweep import (
        parse_sweep,
        points,
        run_sweep,
        sweep_claims,
        sweep_dataset,
        write_sweep_results,
    )
    from fieldsense.study.sweep_plots import best_planner_figure

    axes = parse_sweep(args.sweep, cfg)
    _check_memory(args, [point for _, point in points(cfg, axes)])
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
            announce=_announcer(args),
        )
    except StudyInterruptedError as exc:
        return _stopped(exc)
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


def _fleet(args: argparse.Namespace, cfg: Any, out: Path) -> int:
    """``--drones``: every fleet's study, then the table and figure (fieldsense.study.fleet)."""
    from fieldsense.study.fleet import (
        fleet_figure,
        fleet_lines,
        fleet_points,
        fleet_rows,
        parse_drones,
        run_fleet,
    )
    from fieldsense.study.report import write_csv
    from fieldsense.study.runner import StudyInterruptedError, print_progress

    drones = parse_drones(args.drones)
    _check_memory(args, [point for _, point in fleet_points(cfg, drones)])
    tic = time.perf_counter()
    try:
        results = run_fleet(
            cfg,
            drones,
            out,
            cfg.study.runs,
            workers=args.workers,
            scheduler=args.scheduler,
            progress=None if args.quiet else print_progress,
            announce=_announcer(args),
        )
    except StudyInterruptedError as exc:
        return _stopped(exc)
    rows = fleet_rows(cfg, results)
    write_csv(out / "fleet.csv", rows)
    fleet_figure(out / "fleet.png", results)
    n = sum(r.rmse.shape[0] * r.rmse.shape[1] * r.rmse.shape[2] for _, _, r in results)
    print(
        f"{n} runs of {len(results)} fleets in {time.perf_counter() - tic:.0f} s; wrote "
        f"{out / 'fleet.csv'} and fleet.png"
    )
    for line in fleet_lines(rows):
        print(line)
    return 0


def _stopped(exc: Exception) -> int:
    """Say why a study stopped (what it kept is on disk): status 130 when interrupted (the
    shell's for Ctrl-C), 1 when a worker failed."""
    print(f"fieldsense simulate: {exc}", file=sys.stderr)
    return 130 if str(exc).startswith("interrupted") else 1


def _announcer(args: argparse.Namespace) -> Callable[[str], None] | None:
    """Where a study's announcements go: standard error, or nowhere with ``--quiet``."""
    return None if args.quiet else lambda text: print(text, file=sys.stderr)


def _check_memory(args: argparse.Namespace, cfgs: list[Config]) -> None:
    """Refuse, before any work, a study whose dense cells exceed ``--max-memory`` (each
    point's configuration, as it will run; :func:`fieldsense.study.solver.check_memory`):
    with ``--scheduler`` one cell at a time is counted, the workers being elsewhere."""
    import os

    from fieldsense.budgets import physical_memory
    from fieldsense.cli.common import max_memory
    from fieldsense.study.solver import check_memory

    limit = float(max_memory(args) or physical_memory())
    workers = 1 if args.scheduler else (args.workers or os.cpu_count() or 1)
    for cfg in cfgs:
        check_memory(cfg, limit, workers)
