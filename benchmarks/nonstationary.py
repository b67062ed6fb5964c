"""The nonstationary amplitude model against the stationary one, on heater fields (issue 13).

Run: ``.venv/bin/python benchmarks/nonstationary.py [--fields 20] [--readings 300]
[--grid 3] [--model matern52]``.

For each of ``--fields`` floors of the software testbed (``[testbed]`` defaults: 4 heaters,
25-65 degC, :mod:`fieldsense.testbed.heaters`) and as many stationary GP draws of the
default ``[field]`` model (the control: no amplitude to find), ``--readings`` point readings
at uniformly random places (noise ``[sensor] noise_std``) are fitted by type-II maximum
likelihood twice, by the same code: the stationary model and the ``grid x grid``
amplitude-modulated model (:mod:`fieldsense.calibration.nonstationary`; the mean by GLS).
Both posteriors then map the whole area and are scored against the truth: RMSE, the
coverage of the 68 % / 95 % intervals, the CRPS and the mean negative log predictive
density (NLPD) per cell. Printed: per kind of field, how often BIC chooses the amplitude
model, and the paired differences (nonstationary - stationary) +- their standard errors
over the fields. Fits are exact (dense) and pinned to one BLAS thread.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

from fieldsense._typing import Array
from fieldsense.calibration.likelihood import group_repeats
from fieldsense.calibration.nonstationary import AmplitudeFit, compare
from fieldsense.config import Config
from fieldsense.evaluation.metrics import calibration
from fieldsense.geometry.area import Area
from fieldsense.geometry.poses import Poses
from fieldsense.gp.fields import GridSampler
from fieldsense.gp.modulated import ModulatedPosterior
from fieldsense.gp.prior import area_from_config, model_from_config
from fieldsense.sensing.readings import Readings, observe, simulate
from fieldsense.sensing.sensors import PointSensor
from fieldsense.testbed.heaters import HeaterModel, draw_field

METRICS = ("rmse", "cover68", "cover95", "crps", "nlpd")


@dataclass(frozen=True)
class Score:
    """One fit's map scored against the truth."""

    rmse: float
    cover68: float
    cover95: float
    crps: float
    nlpd: float


def score(fit: AmplitudeFit, r: Readings, area: Area, truth: Array) -> Score:
    """Map the area with ``fit``'s posterior given ``r`` and score it against ``truth``."""
    post = ModulatedPosterior.prior(fit.name, fit.range, fit.amplitude, 0.0, fit.mean, math.inf)
    est = post.condition(r).predict(area)
    var = est.std**2 + 1e-12
    cal = calibration(est.mean, est.std, truth)
    err = truth - est.mean
    nlpd = float(np.mean(0.5 * (np.log(2 * math.pi * var) + err**2 / var)))
    return Score(
        float(np.sqrt(np.mean(err**2))), cal.coverage[0.68], cal.coverage[0.95], cal.crps, nlpd
    )


def run(kind: str, k: int, args: argparse.Namespace, cfg: Config) -> tuple[bool, Score, Score]:
    """Field ``k`` of ``kind`` ('heaters' or 'stationary'): chosen?, stationary, modulated."""
    area = area_from_config(cfg)
    rng = np.random.default_rng([7, 0 if kind == "heaters" else 1, k])
    if kind == "heaters":
        truth, _ = draw_field(HeaterModel.from_config(cfg), cfg.testbed.heaters, area, rng)
    else:
        truth = GridSampler.build(model_from_config(cfg), area).sample(rng, 1, cfg.field.mean)[0]
    xy = rng.uniform(0.0, 1.0, (args.readings, 2)) * np.asarray(area.size, dtype=float)
    sensor = PointSensor(noise_std=cfg.sensor.noise_std)
    r = simulate(truth, area, observe(sensor, Poses.nadir(xy, cfg.static.height)), rng)
    lower, upper = (0.0, 0.0), (float(area.size[0]), float(area.size[1]))
    cmp = compare(
        args.model,
        group_repeats(r),
        lower,
        upper,
        (args.grid, args.grid),
        None,
        cfg.sensor.noise_std**2,
    )
    return (
        cmp.delta_bic < 0,
        score(cmp.stationary, r, area, truth),
        score(cmp.nonstationary, r, area, truth),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fields", type=int, default=20)
    parser.add_argument("--readings", type=int, default=300)
    parser.add_argument("--grid", type=int, default=3)
    parser.add_argument("--model", default="matern52")
    args = parser.parse_args()
    cfg = Config()
    with threadpool_limits(1):
        print("BLAS threads:", [p["num_threads"] for p in threadpool_info()])
        for kind in ("heaters", "stationary"):
            t0 = time.perf_counter()
            rows = [run(kind, k, args, cfg) for k in range(args.fields)]
            chosen = sum(c for c, _, _ in rows)
            print(
                f"\n{kind} fields ({args.fields}, {args.readings} point readings each, "
                f"{args.grid}x{args.grid} amplitude, {args.model}; "
                f"{time.perf_counter() - t0:.0f} s): BIC chose the amplitude model "
                f"for {chosen} of {args.fields}"
            )
            print(f"{'metric':8} {'stationary':>11} {'amplitude':>11} {'difference +- SE':>20}")
            for m in METRICS:
                a = np.array([getattr(s, m) for _, s, _ in rows])
                b = np.array([getattr(s, m) for _, _, s in rows])
                d = b - a
                se = float(np.std(d, ddof=1) / math.sqrt(len(d))) if len(d) > 1 else math.nan
                print(f"{m:8} {a.mean():11.3f} {b.mean():11.3f} {d.mean():+11.3f} +- {se:.3f}")


if __name__ == "__main__":
    main()
