"""How far the horizon planner's criterion is from the study's metric, plan by plan.

Run: ``.venv/bin/python benchmarks/hedge_jensen.py [--static 0,10,20] [--at T[,T...]]
[--draws N]``.

The horizon planner scores a plan by its expected RMSE ``sqrt(E[MSE])`` at each time (the
root of the posterior variance averaged over the scored cells); the study averages each
field's RMSE, ``E[RMSE] = E[sqrt(MSE)]``, which is smaller by Jensen's gap, and by how much
depends on the plan: a posterior whose variance is left in a few large patterns has a more
skewed MSE and a larger gap. For the default study with ``--static`` nodes this plans the
horizon planner's candidates and, for the flown plan and each rival, prints both at the
times ``--at`` (default: where the study in the README is behind at 2 SE, and the end) and
the worst ratio to the rivals' best under each, over every decision time.

Both are computed in the refinement's scored directions (``refine._Directions``: the
solver's mean variance to 4e-5) from every reading. The squared error over the scored cells
of a field drawn from the posterior is ``z' diag(lam) z``, ``z ~ N(0, S)``: a sum of
chi-squares weighted by the eigenvalues of ``diag(lam)^1/2 S diag(lam)^1/2``, so ``E[RMSE]``
is a Monte Carlo mean over ``--draws`` (default 20,000) draws of those chi-squares, the
same draws for every plan and time (common random numbers: the ratios' noise is far below
each mean's, whose largest relative standard error is printed). BLAS on one thread; about a
minute a static count. It also prints how many directions there are and how far their
``sqrt(E[MSE])`` is from the plans' exact curves (the solver's own posteriors).
"""

from __future__ import annotations

import argparse
import math

import numpy as np


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--static", default="0,10,20", help="static counts (default 0,10,20)")
    parser.add_argument("--at", default=None, help="times (s), comma-separated")
    parser.add_argument("--draws", type=int, default=20000, help="Monte Carlo draws")
    args = parser.parse_args(argv)
    from threadpoolctl import threadpool_limits

    from fieldsense.config import Config
    from fieldsense.gp.prior import prior_from_config
    from fieldsense.planning.mission import place_static, problem, static_readings
    from fieldsense.planning.planners.hedge import (
        RIVALS,
        Expected,
        HedgePlanner,
        decision_times,
        spoken,
    )
    from fieldsense.planning.planners.refine import _Centres, _Search, _Weights

    threadpool_limits(1)
    cfg = Config()
    times = decision_times(cfg.platform.budget_s, cfg.platform.decision_period_s)
    default_at = {0: [120], 10: [105, 106, 120], 20: [22, 120]}
    for static in (int(v) for v in args.static.split(",")):
        prior = prior_from_config(cfg)
        if static:
            prior = prior.condition(static_readings(cfg, place_static(cfg, static).poses))
        prob = problem(cfg, prior)
        cands = HedgePlanner().candidates(prob)
        search = _Search(prob, Expected(prob), times, np.ones(len(times)))
        root, template = search.root, search.template
        assert isinstance(root, _Weights)
        assert template is not None
        chi2 = np.random.default_rng(0).standard_normal((args.draws, len(root.sigma))) ** 2
        plans = [("horizon", cands[0])] + [(c.label, c) for c in cands if c.label in RIVALS]
        mean_sq: dict[str, np.ndarray] = {}
        mean: dict[str, np.ndarray] = {}
        worst_se, worst_dev = 0.0, 0.0
        for name, c in plans:
            t = c.plan.sample_times(prob.rate)
            r = _Centres(c.plan.positions(t)[:, :2], np.full(len(t), template.noise_var), template)
            ends = np.searchsorted(t, times[1:] + 1e-9)
            a, b = [], []
            for post in [root, *root.walk(r, ends)]:
                lam, s = np.sqrt(post.d.lam), post.sigma
                ev = np.clip(np.linalg.eigvalsh(lam[:, None] * s * lam[None, :]), 0.0, None)
                rmse = np.sqrt(chi2 @ ev + post.d.tail)
                a.append(math.sqrt(float(ev.sum()) + post.d.tail))
                b.append(float(rmse.mean()))
                worst_se = max(worst_se, float(rmse.std()) / math.sqrt(args.draws) / b[-1])
            mean_sq[name], mean[name] = np.array(a), np.array(b)
            # against the plan's exact curve (the solver's own posterior, every reading)
            worst_dev = max(worst_dev, float(np.max(np.abs(mean_sq[name] / c.curve - 1.0))))
        at = (
            default_at.get(static, [120])
            if args.at is None
            else [int(v) for v in args.at.split(",")]
        )
        print(f"{static} static nodes: flies {spoken(cands[0].label)}")
        print(
            f"  scored directions: {len(root.sigma)} of {root.d.basis.size}; their sqrt(E[MSE]) "
            f"within {worst_dev:.1e} (relative) of the solver's over these plans"
        )
        for k in at:
            cells = ", ".join(f"{n} {mean_sq[n][k]:.4f} / {mean[n][k]:.4f}" for n, _ in plans)
            print(f"  at {k} s, sqrt(E[MSE]) / E[RMSE] (degC): {cells}")
        print(f"  E[RMSE]: {args.draws} draws, largest relative standard error {worst_se:.1e}")
        for label, curves in (("sqrt(E[MSE])", mean_sq), ("E[RMSE]", mean)):
            best = np.min([curves[n] for n, _ in plans if n != "horizon"], axis=0)
            ratio = curves["horizon"][1:] / best[1:]
            behind = [int(times[1 + i]) for i in np.flatnonzero(ratio > 1.0)]
            print(
                f"  under {label}: worst ratio {ratio.max():.4f} at "
                f"{times[1 + int(ratio.argmax())]:g} s; behind at {behind or 'no time'}"
            )


if __name__ == "__main__":
    main()
