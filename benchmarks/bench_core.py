"""Core speed figures, with scikit-learn measured in the same run as the peer.

Run: ``make bench`` (or ``.venv/bin/python benchmarks/bench_core.py [--repeats N]``).
Prints medians of several runs; every figure is measured here, none is assumed. Targets
(issue 2): one greedy-MI decision over 16 candidates after 3,600 readings <= 20 ms; fusing
5,000 point readings into the 80 x 80 mean and std maps <= 1/10 of scikit-learn's
GaussianProcessRegressor (fixed kernel, same data); 200 random fields on 80 x 80 well
under a second. The outdoor line is the scale later issues need (200 m x 200 m at 0.25 m,
a 30-minute flight at 31 Hz), with an assumed range of 20 m (the paper gives none for
outdoor fields).
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from collections.abc import Callable

import numpy as np

from fieldsense.config import Config
from fieldsense.geometry.area import Area
from fieldsense.geometry.poses import Poses
from fieldsense.gp.covariance import Gaussian
from fieldsense.gp.fields import GridSampler
from fieldsense.gp.prior import area_from_config, make_prior, model_from_config, prior_from_config
from fieldsense.planning.information import best, mi_gain
from fieldsense.planning.mission import problem
from fieldsense.planning.planners.greedy import GreedyPlanner
from fieldsense.sensing.readings import observe
from fieldsense.sensing.sensors import InfraredSensor, PointSensor


def median_time(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time (s) of ``repeats`` calls, after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def bench_mi_decision(repeats: int) -> None:
    cfg = Config()
    prior = prior_from_config(cfg)
    prob = problem(cfg, prior)
    sensor = prob.sensor
    rng = np.random.default_rng(0)
    # 3,600 readings (two minutes at 31 Hz) along a random walk inside the flight region
    steps = rng.normal(0.0, 0.3 / 31, (3600, 2))
    xy = np.clip(np.array(cfg.platform.start) + np.cumsum(steps, axis=0), 0.5, 3.5)
    flown = observe(sensor, Poses.nadir(xy, cfg.platform.height))
    post = prior.condition(flown)
    assert prob.lattice is not None
    post_all = post.condition(prob.lattice.readings)
    here = xy[-1]
    planner = GreedyPlanner("mi")

    def decision() -> int:
        cand = planner.candidates(prob, here, cfg.platform.speed * cfg.platform.decision_period_s)
        readings = observe(sensor, Poses.nadir(cand, cfg.platform.height))
        return best(mi_gain(post, post_all, readings, prob.lattice))  # type: ignore[arg-type]

    second = flown[:31]

    def one_second() -> None:
        post.condition(second)
        post_all.condition(second)

    t_dec = median_time(decision, repeats)
    t_upd = median_time(one_second, repeats)
    m = getattr(prior, "basis", None)
    modes = f"{m.size} modes" if m is not None else "dense"
    print(
        f"greedy-MI decision, 16 candidates after 3,600 readings ({modes}): "
        f"{1e3 * t_dec:.1f} ms (target <= 20 ms: {'PASS' if t_dec <= 0.020 else 'FAIL'})"
    )
    print(f"  conditioning both posteriors on one second of readings (31): {1e3 * t_upd:.1f} ms")


def bench_fusion(repeats: int) -> None:
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel

    cfg = Config()
    area = area_from_config(cfg)
    model = model_from_config(cfg)
    rng = np.random.default_rng(1)
    truth = GridSampler.build(model, area).sample(rng, 1, 30.0)[0]
    xy = rng.uniform(0.0, 4.0, (5000, 2))
    from fieldsense.sensing.readings import field_values

    sensor = PointSensor(cfg.sensor.noise_std)
    readings = observe(sensor, Poses.nadir(xy, 1.0))
    values = field_values(truth, area, readings.footprint) + rng.normal(0, 0.5, len(xy))
    readings = readings.with_values(values)

    def ours() -> tuple[np.ndarray, np.ndarray]:
        prior = make_prior(model, [0.0, 0.0], [4.0, 4.0], mean=30.0)
        est = prior.condition(readings).predict(area)
        return est.mean, est.std

    kernel = ConstantKernel(model.sill, "fixed") * RBF(model.range / math.sqrt(2), "fixed")

    def sklearn() -> tuple[np.ndarray, np.ndarray]:
        gpr = GaussianProcessRegressor(kernel, alpha=0.25, optimizer=None)
        gpr.fit(xy, values - 30.0)
        mu, sd = gpr.predict(area.cells, return_std=True)
        return mu.reshape(area.shape) + 30.0, sd.reshape(area.shape)

    t_ours = median_time(ours, repeats)
    t_sk = median_time(sklearn, max(1, repeats // 2))
    (m1, s1), (m2, s2) = ours(), sklearn()
    ratio = t_ours / t_sk
    print(
        f"fusing 5,000 point readings into 80 x 80 mean and std: fieldsense {t_ours:.3f} s, "
        f"scikit-learn {t_sk:.3f} s, ratio {ratio:.3f} "
        f"(target <= 0.1: {'PASS' if ratio <= 0.1 else 'FAIL'})"
    )
    print(
        f"  same data, largest difference to scikit-learn: mean {np.abs(m1 - m2).max():.1e} "
        f"degC, std {np.abs(s1 - s2).max():.1e} degC"
    )


def bench_dense(repeats: int, cond_only: bool = False) -> None:
    """The exact solver against scikit-learn at N = 5,000 point readings (issue 11): one
    Cholesky factorisation and triangular solves each, maps at the 80 x 80 cells, same data;
    equal accuracy is shown by the largest difference of the maps."""
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel

    from fieldsense.sensing.readings import field_values

    cfg = Config()
    area = area_from_config(cfg)
    model = model_from_config(cfg)
    rng = np.random.default_rng(1)
    truth = GridSampler.build(model, area).sample(rng, 1, 30.0)[0]
    xy = rng.uniform(0.0, 4.0, (5000, 2))
    readings = observe(PointSensor(cfg.sensor.noise_std), Poses.nadir(xy, 1.0))
    values = field_values(truth, area, readings.footprint) + rng.normal(0, 0.5, len(xy))
    readings = readings.with_values(values)

    def ours() -> tuple[np.ndarray, np.ndarray]:
        prior = make_prior(model, [0.0, 0.0], [4.0, 4.0], mean=30.0, method="dense")
        est = prior.condition(readings).predict(area)
        return est.mean, est.std

    kernel = ConstantKernel(model.sill, "fixed") * RBF(model.range / math.sqrt(2), "fixed")

    def sklearn() -> tuple[np.ndarray, np.ndarray]:
        gpr = GaussianProcessRegressor(kernel, alpha=0.25, optimizer=None)
        gpr.fit(xy, values - 30.0)
        mu, sd = gpr.predict(area.cells, return_std=True)
        return mu.reshape(area.shape) + 30.0, sd.reshape(area.shape)

    def condition() -> object:
        prior = make_prior(model, [0.0, 0.0], [4.0, 4.0], mean=30.0, method="dense")
        return prior.condition(readings)

    t_cond = median_time(condition, repeats)
    print(f"dense solver, conditioning alone on 5,000 point readings: {t_cond:.2f} s")
    if cond_only:
        return
    t_ours = median_time(ours, repeats)
    t_sk = median_time(sklearn, repeats)
    (m1, s1), (m2, s2) = ours(), sklearn()
    print(
        f"dense solver, 5,000 point readings into 80 x 80 mean and std: fieldsense "
        f"{t_ours:.2f} s, scikit-learn {t_sk:.2f} s, ratio {t_ours / t_sk:.2f}; largest "
        f"difference: mean {np.abs(m1 - m2).max():.1e} degC, std {np.abs(s1 - s2).max():.1e} degC"
    )


def bench_fields(repeats: int) -> None:
    cfg = Config()
    sampler = GridSampler.build(model_from_config(cfg), area_from_config(cfg))
    rng = np.random.default_rng(2)
    t = median_time(lambda: sampler.sample(rng, 200), repeats)
    print(
        f"200 random fields on 80 x 80 ({sampler.method}): {1e3 * t:.0f} ms "
        f"(target: well under 1 s)"
    )


def bench_outdoor() -> None:
    area = Area(size=(200.0, 200.0), resolution=0.25, flight_region=((5, 5), (195, 195)))
    model = Gaussian(sill=36.0, range=20.0)  # assumed outdoor range (see module docstring)
    sensor = InfraredSensor()
    rng = np.random.default_rng(3)
    n = 55_800  # 30 minutes at 31 Hz
    t0 = time.perf_counter()
    walk = np.cumsum(rng.normal(0.0, 5.0 / 31, (n, 2)), axis=0)
    xy = 100.0 + 90.0 * np.tanh(walk / 90.0)
    readings = observe(sensor, Poses.nadir(xy, 30.0), rng.normal(30.0, 6.0, n))
    post = make_prior(model, [-5.0, -5.0], [205.0, 205.0], mean=30.0, mean_std=math.inf)
    for s in range(0, n, 2000):
        post = post.condition(readings[s : s + 2000])
    t1 = time.perf_counter()
    est = post.predict(area)
    t2 = time.perf_counter()
    modes = getattr(post, "basis").size  # noqa: B009
    print(
        f"outdoor: {n:,} readings over 200 x 200 m, {est.mean.size:,} cells, {modes} modes: "
        f"fusion {t1 - t0:.1f} s + maps {t2 - t1:.1f} s = {t2 - t0:.1f} s "
        f"(later target < 60 s)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7, help="runs per figure (median)")
    parser.add_argument("--skip-outdoor", action="store_true")
    parser.add_argument("--only-dense", action="store_true", help="the dense solver's lines only")
    parser.add_argument("--only-mi", action="store_true", help="the greedy-MI lines only")
    parser.add_argument(
        "--only-conditioning", action="store_true", help="the dense solver's conditioning only"
    )
    parser.add_argument("--threads", type=int, default=1, help="BLAS threads (default 1)")
    args = parser.parse_args()
    from threadpoolctl import threadpool_info, threadpool_limits

    with threadpool_limits(limits=args.threads):
        libs = ", ".join(f"{i['internal_api']} {i['num_threads']}" for i in threadpool_info())
        print(f"BLAS threads: {libs}")
        if args.only_dense or args.only_conditioning:
            bench_dense(args.repeats, args.only_conditioning)
            return
        bench_mi_decision(args.repeats)
        if args.only_mi:
            return
        bench_fusion(max(3, args.repeats // 2))
        bench_dense(max(3, args.repeats // 2))
        bench_fields(args.repeats)
        if not args.skip_outdoor:
            bench_outdoor()


if __name__ == "__main__":
    main()
