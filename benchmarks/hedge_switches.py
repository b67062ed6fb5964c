"""How close a planner that switches rivals mid-flight comes to the rivals' best at every time.

Run: ``.venv/bin/python benchmarks/hedge_switches.py [--static 10,20] [--every 5]
[--relays [--step 5] [--map FIGURE.png]]``.

On the defaults with ``--static`` nodes placed by MI (as the study places them), the horizon
planner's candidates are planned (``HedgePlanner.candidates``): their expected RMSE curves are
printed every 5 s, with the score of the flown one (``max_t e(t) / best_rival(t)``, where
the rivals are greedy MI, entropy and the grid). Then every switch of one of greedy MI,
entropy and receding-horizon MI (H = 4) to another of them, every ``--every`` s from 20 to
100 s (``hedge.continuation``: the second planned from the first's posterior and position
at the switch, with the budget left), is scored on every 8th reading (noise divided by 8,
as the planner screens its splices), and the 8 best exactly. README's horizon section
quotes the figures. Expected curves, no Monte Carlo; BLAS on one thread; minutes a count.

With ``--relays``, the relays of the horizon planner (greedy MI to a switch, entropy for a
leg, then receding MI; ``hedge.RELAYS``) are swept instead: every switch from 25 to 60 s
and every leg of 0 to 20 s, both every ``--step`` s (5: 40 relays a count; 2: 198, about
7 minutes a count on 2 cores), each planned whole (never abandoned) and scored exactly, two
at a time; the 8 best are printed, and where ``hedge.RELAYS``' own relays rank. How
smooth the score is in the switch times is printed too: the median and largest change of
score between relays one step apart (in switch or in leg). ``--map`` draws the scores of
every count's relays over (switch, leg), one panel a count.
"""

from __future__ import annotations

import argparse
import math
import time
from concurrent.futures import ThreadPoolExecutor
from functools import partial

import numpy as np


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--static", default="10,20", help="static node counts, comma-separated")
    p.add_argument("--every", type=float, default=5.0, help="switch spacing (s)")
    p.add_argument("--relays", action="store_true", help="sweep the relays instead")
    p.add_argument("--step", type=float, default=5.0, help="relay switch and leg spacing (s)")
    p.add_argument("--map", default=None, help="with --relays: draw the scores to this PNG")
    args = p.parse_args(argv)
    maps: list[tuple[int, list[float], list[float], np.ndarray, tuple[float, float]]] = []

    from threadpoolctl import threadpool_limits

    from fieldsense.config import Config
    from fieldsense.gp.prior import prior_from_config
    from fieldsense.planning.mission import place_static, problem, static_readings
    from fieldsense.planning.planners.greedy import GreedyPlanner
    from fieldsense.planning.planners.hedge import (
        RELAYS,
        RIVALS,
        Expected,
        HedgePlanner,
        _Recorder,
        _relay,
        _relay_times,
        continuation,
        decision_times,
        drop_still_legs,
        rivals_best,
        worst_ratio,
    )
    from fieldsense.planning.planners.horizon import HorizonPlanner

    threadpool_limits(1)
    planners: dict[str, GreedyPlanner | HorizonPlanner] = {
        "greedy MI": GreedyPlanner("mi"),
        "entropy": GreedyPlanner("entropy"),
        "receding MI": HorizonPlanner(4),
    }
    cfg = Config()
    for static in (int(v) for v in args.static.split(",")):
        tic = time.perf_counter()
        prior = prior_from_config(cfg)
        if static:
            prior = prior.condition(static_readings(cfg, place_static(cfg, static).poses))
        pr = problem(cfg, prior)
        expected = Expected(pr)
        times = decision_times(pr.platform.budget_s, pr.platform.decision_period_s)
        candidates = HedgePlanner(threads=1).candidates(pr)
        rivals = [c for c in candidates if c.label in RIVALS]
        best = rivals_best(candidates)
        print(
            f"{static} static nodes: flown {candidates[0].label!r}, score {candidates[0].score:.3f}"
        )
        for c in rivals:
            ratio = c.curve[1:] / best[1:]
            worst_at = times[1 + int(np.argmax(ratio))]
            print(f"  rival {c.label}: score {c.score:.3f}, worst at {worst_at:g} s")
        shown = [*rivals, candidates[0]]
        print("  t (s) " + "".join(f"{c.label[:22]:>24}" for c in shown))
        for t in range(5, int(times[-1]) + 1, 5):
            k = int(np.searchsorted(times, t - 1e-9))
            print(f"  {t:5d} " + "".join(f"{c.curve[k]:24.3f}" for c in shown))
        if args.relays:
            mi = next(c for c in candidates if c.label == "mi")
            step = args.step
            starts = [float(t) for t in times if 25 <= t <= 60 and _on(float(t) - 25, step)]
            legs = [float(v) for v in np.arange(0.0, 20.0 + 1e-9, step)]
            rec = _Recorder(expected, tuple(starts), [expected.rmse(pr.prior)])
            mi_plan = drop_still_legs(planners["greedy MI"].plan(pr, visit=rec))
            assert np.array_equal(mi_plan.path, mi.plan.path)  # the rival's own path
            last = (HorizonPlanner(pr.planner.horizon), f"receding MI (H = {pr.planner.horizon})")
            own = _relay_times(times, RELAYS)

            pairs = [(t1, t1 + leg) for t1 in starts for leg in legs]
            # planned whole (no bound: never abandoned), two at a time
            run = partial(_relay, pr, expected, times, best, math.inf, (mi_plan, rec))
            with ThreadPoolExecutor(2) as pool:
                found_relays = pool.map(
                    run,
                    [t1 for t1, _ in pairs],
                    [t2 for _, t2 in pairs],
                    [last] * len(pairs),
                    [_silent] * len(pairs),
                )
                swept = [c for c in found_relays if c is not None]
            assert len(swept) == len(pairs)
            grid = np.array([c.score for c in swept]).reshape(len(starts), len(legs))
            steps = np.concatenate(
                [np.abs(np.diff(grid, axis=0)).ravel(), np.abs(np.diff(grid, axis=1)).ravel()]
            )
            print(
                f"  score between relays {step:g} s apart: median change {np.median(steps):.3f}, "
                f"largest {steps.max():.3f}; scores {grid.min():.3f} to {grid.max():.3f}"
            )
            top = min(swept, key=lambda c: c.score)
            assert top.relay is not None
            maps.append((static, starts, legs, grid, top.relay))
            swept.sort(key=lambda c: c.score)
            print(f"  {len(swept)} relays planned whole; the 8 best:")
            for c in swept[:8]:
                ratio = c.curve[1:] / best[1:]
                print(
                    f"    {c.label}: score {c.score:.3f}, worst at "
                    f"{times[1 + int(np.argmax(ratio))]:g} s, ends at {c.curve[-1]:.3f} degC"
                )
            for rank, c in enumerate(swept, 1):
                if c.relay in own:
                    print(f"    RELAYS' {c.relay}: rank {rank}, score {c.score:.3f}")
            print(f"  ({time.perf_counter() - tic:.0f} s)")
            continue
        switches = tuple(
            float(t)
            for t in times[1:-1]
            if 20 <= t <= 100 and abs(t / args.every - round(t / args.every)) < 1e-9
        )
        found = []
        for bname, first in planners.items():
            rec = _Recorder(expected, switches, [expected.rmse(pr.prior)])
            base = drop_still_legs(first.plan(pr, visit=rec))
            curve0 = np.array(rec.curve)
            for s, post in rec.states.items():
                k = int(np.searchsorted(times, s + 1e-9))
                for cname, other in planners.items():
                    if cname == bname:
                        continue
                    plan = continuation(pr, base, s, post, other)
                    if plan is None:
                        continue
                    curve = np.concatenate(
                        [curve0[:k], expected.curve(plan, times[k:], post, s, 8)]
                    )
                    found.append((worst_ratio(curve, best), bname, s, cname, plan, post, curve0, k))
        found.sort(key=lambda f: f[0])
        print(f"  {len(found)} switches; the 8 best, evaluated exactly:")
        for screened, bname, s, cname, plan, post, curve0, k in found[:8]:
            curve = np.concatenate([curve0[:k], expected.curve(plan, times[k:], post, s)])
            ratio = curve[1:] / best[1:]
            print(
                f"    {bname} to {s:g} s, then {cname}: score {worst_ratio(curve, best):.3f} "
                f"(screened {screened:.3f}), worst at {times[1 + int(np.argmax(ratio))]:g} s, "
                f"ends at {curve[-1]:.3f} degC (best rival {best[-1]:.3f})"
            )
        print(f"  ({time.perf_counter() - tic:.0f} s)")
    if args.map and maps:
        _draw(maps, args.map)
        print(f"wrote {args.map}")


def _silent(_done: int, _total: int) -> None:
    """No progress."""


def _on(t: float, step: float) -> bool:
    """Whether ``t`` (s) is a multiple of ``step`` (s)."""
    return abs(t / step - round(t / step)) < 1e-9


def _draw(
    maps: list[tuple[int, list[float], list[float], np.ndarray, tuple[float, float]]], path: str
) -> None:
    """One panel a static count: each relay's score over its switch and entropy leg."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    fig, axes = plt.subplots(1, len(maps), figsize=(5.2 * len(maps), 4.2), squeeze=False)
    top = max(float(m[3].max()) for m in maps)
    norm = LogNorm(vmin=1.0, vmax=max(top, 1.01))
    image = None
    for ax, (static, starts, legs, grid, (t1, t2)) in zip(axes[0], maps, strict=True):
        step = starts[1] - starts[0] if len(starts) > 1 else 1.0
        extent = (
            legs[0] - step / 2,
            legs[-1] + step / 2,
            starts[0] - step / 2,
            starts[-1] + step / 2,
        )
        image = ax.imshow(
            grid, origin="lower", extent=extent, aspect="auto", cmap="viridis_r", norm=norm
        )
        ax.plot([t2 - t1], [t1], "r*", ms=12, label=f"best: {float(grid.min()):.3f}")
        ax.set_xlabel("entropy leg (s)")
        ax.set_ylabel("greedy MI to (s)")
        ax.set_title(f"{static} static nodes")
        ax.legend(loc="upper right", fontsize=8)
    assert image is not None
    fig.colorbar(image, ax=list(axes[0]), label="score: worst expected RMSE / best rival's")
    fig.suptitle("Relays (greedy MI, entropy leg, then receding MI): score by switch and leg")
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


if __name__ == "__main__":
    main()
