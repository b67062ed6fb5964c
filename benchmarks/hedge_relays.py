"""What the horizon planner's relays buy away from the default study they were picked on.

Run: ``.venv/bin/python benchmarks/hedge_relays.py``.

The relays (``hedge.RELAYS``: greedy MI to a switch, a short entropy leg, then receding MI)
were chosen on the default study with 10 and 20 static nodes (``hedge_switches.py
--relays``). This plans the horizon planner's candidates (``HedgePlanner.candidates``) for
other static counts, budgets and speeds, with static nodes placed by greedy MI as the study
places them, and prints the flown plan's score (``max_t e(t) / best_rival(t)``, expected
RMSE, exact) with the relays and without them (the best candidate that is not a relay, as
``[planner] relays = 0`` would fly), and the planning time with them. A relay can only
lower the score: it is one more candidate. BLAS on one thread, the planner's default
threads; about two minutes.
"""

from __future__ import annotations

import os
import time
from typing import Any


def main() -> None:
    from threadpoolctl import threadpool_limits

    from fieldsense.config import Config
    from fieldsense.gp.prior import prior_from_config
    from fieldsense.planning.mission import place_static, problem, static_readings
    from fieldsense.planning.planners.hedge import HedgePlanner, spoken

    threadpool_limits(1)
    cases: list[tuple[str, dict[str, Any], int]] = [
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
        prior = prior.condition(static_readings(cfg, place_static(cfg, static).poses))
        prob = problem(cfg, prior)
        tic = time.perf_counter()
        cands = HedgePlanner().candidates(prob)
        took = time.perf_counter() - tic
        without = next(c for c in cands if c.relay is None)
        print(
            f"{name}: flies {spoken(cands[0].label)}, score {cands[0].score:.3f} "
            f"(planned in {took:.1f} s); without relays {spoken(without.label)}, "
            f"score {without.score:.3f}"
        )
    print(f"load average after: {os.getloadavg()[0]:.1f} (1 min)")


if __name__ == "__main__":
    main()
