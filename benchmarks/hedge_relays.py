"""What the horizon planner's relays and refinement buy away from the default study.

Run: ``.venv/bin/python benchmarks/hedge_relays.py``.

The relays (``hedge.RELAYS``: greedy MI to a switch, a short entropy leg, then receding MI)
were chosen on the default study with 10 and 20 static nodes (``hedge_switches.py
--relays``). This plans the horizon planner's candidates (``HedgePlanner.candidates``) for
other static counts, budgets and speeds, with static nodes placed by greedy MI as the study
places them, and prints the flown plan's score under the planner's metric (``max_t
E[RMSE](t) / best_rival(t)``, the mean RMSE over fields; ``hedge.Candidate.rank``) and under
the expected RMSE (``max_t e(t) / best_rival(t)``, exact), its planning time, and the best
candidate before the refinement (as ``[planner] refine = 0`` would fly: the relays' effect)
and the best that is neither refined nor a relay (as ``relays = 0, refine = 0`` would fly),
these two under the expected RMSE (the refinement then starts from another candidate, so
this is a bound on what the relays buy, not the planner with
``relays = 0``). A relay or a refined plan can only lower the best score: each is one more
candidate (the flown plan's is within ``hedge.TIE`` of it). BLAS on one thread, the
planner's default threads; about fifteen minutes.

With ``--seeds S[,S...]`` it plans only the defaults with the static counts ``--static``
(default 20), once with each refinement seed (``HedgePlanner(seed=S)``), and prints the
flown score and its worst time: how much the search's outcome depends on its draws (about
half a minute a plan).
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any


def _ratio(cands: list[Any]) -> Any:
    """The flown candidate's ratio to the rivals' best at each time t > 0, under the
    planner's metric (the mean RMSE over fields where there is one)."""
    from fieldsense.planning.planners.hedge import means_best, rivals_best

    c = cands[0]
    if c.mean is not None:
        return c.mean[1:] / means_best(cands)[1:]
    return c.curve[1:] / rivals_best(cands)[1:]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--seeds", default=None, help="refinement seeds, comma-separated")
    parser.add_argument("--static", default="20", help="with --seeds: static counts (default 20)")
    args = parser.parse_args(argv)
    from threadpoolctl import threadpool_limits

    from fieldsense.config import Config
    from fieldsense.gp.prior import prior_from_config
    from fieldsense.planning.mission import place_static, problem, static_readings
    from fieldsense.planning.planners.hedge import (
        HedgePlanner,
        decision_times,
        spoken,
    )

    threadpool_limits(1)
    if args.seeds is not None:
        cfg = Config()
        times = decision_times(cfg.platform.budget_s, cfg.platform.decision_period_s)
        for static in (int(v) for v in args.static.split(",")):
            prior = prior_from_config(cfg)
            if static:
                prior = prior.condition(static_readings(cfg, place_static(cfg, static).poses))
            prob = problem(cfg, prior)
            for seed in (int(v) for v in args.seeds.split(",")):
                cands = HedgePlanner(seed=seed).candidates(prob)
                ratio = _ratio(cands)
                print(
                    f"defaults, {static} static nodes, seed {seed}: flies "
                    f"{spoken(cands[0].label)}, score {cands[0].rank:.4f} (mean RMSE over "
                    f"fields; {cands[0].score:.4f} expected RMSE), worst at "
                    f"{times[1 + int(ratio.argmax())]:g} s"
                )
        return
    cases: list[tuple[str, dict[str, Any], int]] = [
        ("defaults, no static nodes", {}, 0),
        ("defaults, 10 static nodes", {}, 10),
        ("defaults, 20 static nodes", {}, 20),
        ("5 static nodes", {}, 5),
        ("15 static nodes", {}, 15),
        ("10 static nodes, 180 s budget", {"platform": {"budget_s": 180.0}}, 10),
        ("10 static nodes, 0.5 m/s", {"platform": {"speed": 0.5}}, 10),
        ("20 static nodes, 90 s budget", {"platform": {"budget_s": 90.0}}, 20),
    ]
    print(f"BLAS threads 1; load average {os.getloadavg()[0]:.1f} (1 min)")
    for name, values, static in cases:
        cfg = Config().with_values(**values) if values else Config()
        prior = prior_from_config(cfg)
        if static:
            prior = prior.condition(static_readings(cfg, place_static(cfg, static).poses))
        prob = problem(cfg, prior)
        tic = time.perf_counter()
        cands = HedgePlanner().candidates(prob)
        took = time.perf_counter() - tic
        unrefined = min((c for c in cands if not c.refined), key=lambda c: c.score)
        neither = min(
            (c for c in cands if c.relay is None and not c.refined), key=lambda c: c.score
        )
        times = decision_times(cfg.platform.budget_s, cfg.platform.decision_period_s)
        ratio = _ratio(cands)
        print(
            f"{name}: flies {spoken(cands[0].label)}, score {cands[0].rank:.4f} under the "
            f"mean RMSE over fields, {cands[0].score:.4f} under the expected RMSE "
            f"(worst at {times[1 + int(ratio.argmax())]:g} s; planned in {took:.1f} s); "
            f"before refinement {spoken(unrefined.label)}, "
            f"score {unrefined.score:.3f}; neither refined nor a relay "
            f"{spoken(neither.label)}, score {neither.score:.3f}"
        )
    print(f"load average after: {os.getloadavg()[0]:.1f} (1 min)")


if __name__ == "__main__":
    main()
