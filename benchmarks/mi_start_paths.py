"""MI plans from jittered starts: how much one greedy path's end result depends on it.

Run: ``.venv/bin/python benchmarks/mi_start_paths.py 0.1,0.15 6 0.1`` (spacings, starts,
jitter in m). Start ``j = 0`` is the default (2, 2); start ``j >= 1`` adds a uniform
offset within +-jitter drawn from ``default_rng([7, j])``. For each plan it prints the
expected RMSE at 30, 60 and 120 s as the root of the posterior variance averaged over the
area (the Bayes estimator's mean squared error, no fields drawn), one JSON line each.
"""

from __future__ import annotations

import json
import sys

import numpy as np
from threadpoolctl import threadpool_limits

from fieldsense.config import Config
from fieldsense.gp.prior import area_from_config, prior_from_config
from fieldsense.planning.mission import problem
from fieldsense.planning.planners.greedy import GreedyPlanner


def one(spacing: float, j: int, jitter: float) -> dict[str, object]:
    """The expected RMSE (degC) along the MI plan from start ``j`` at ``spacing`` (m)."""
    rng = np.random.default_rng([7, j])
    start = [2.0, 2.0] if j == 0 else [float(v) for v in 2.0 + rng.uniform(-jitter, jitter, 2)]
    cfg = Config().with_values(static={"candidate_spacing": spacing}, platform={"start": start})
    prior = prior_from_config(cfg)
    prob = problem(cfg, prior)
    _, readings = GreedyPlanner("mi").plan(prob).readings(prob.sensor, prob.rate)
    area = area_from_config(cfg)
    post, k0 = prior, 0
    out: dict[str, float] = {}
    for t in (30, 60, 120):
        k = round(t * prob.rate)
        post, k0 = post.condition(readings[k0:k]), k
        out[str(t)] = float(np.sqrt(post.mean_variance(area)))
    return {"spacing": spacing, "start": start, "rmse": out}


def main() -> None:
    spacings = [float(v) for v in sys.argv[1].split(",")]
    with threadpool_limits(1):
        for j in range(int(sys.argv[2])):
            for s in spacings:
                print(json.dumps({"j": j, **one(s, j, float(sys.argv[3]))}), flush=True)


if __name__ == "__main__":
    main()
