"""The spectral path against its flop floor: 5,000 point readings into the 80 x 80 maps.

Run: ``.venv/bin/python benchmarks/bench_spectral.py [--repeats N] [--threads T]``.

Then the Woodbury step of a few readings against the previous release's, and (section
"threads") how the library calls the planners make in their threads scale from one thread
to two: scipy's and numpy's wrappers against :mod:`fieldsense.gp.nogil`'s, the same
routines with the interpreter's lock released.

The floor is the work no implementation of the information-form update can skip
(:func:`fieldsense.gp.spectral.flop_floor`: the rank-``N`` update ``N M^2``, one Cholesky
``M^3 / 3``, the inverse from it ``2 M^3 / 3``; plus the std map's largest separable
product ``2 n_x J_x M``), divided by the dgemm rate measured here on a 1,500 x 1,500 product
with the same BLAS and threads, timed in turn with each update so that both see the same
machine. The target (issue 11) is a time within 2x of that floor.
BLAS threads are pinned with threadpoolctl and printed; the machine may be shared.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from functools import partial

import numpy as np
from scipy.linalg import blas, lapack
from threadpoolctl import threadpool_info, threadpool_limits

from fieldsense._typing import Array
from fieldsense.config import Config
from fieldsense.geometry.poses import Poses
from fieldsense.gp import nogil
from fieldsense.gp.fields import GridSampler
from fieldsense.gp.prior import (
    area_from_config,
    make_prior,
    model_from_config,
    prior_from_config,
)
from fieldsense.gp.spectral import SpectralPosterior, _triangular_inverse, flop_floor
from fieldsense.sensing.readings import field_values, observe
from fieldsense.sensing.sensors import PointSensor


def wall(fn: Callable[[], object]) -> float:
    """Wall time (s) of one call."""
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    threadpool_limits(args.threads)
    pools = [
        f"{i['internal_api']} {i['num_threads']} thr ({i['filepath']})" for i in threadpool_info()
    ]
    print(f"BLAS pools: {'; '.join(pools)}; machine may be shared")
    cfg = Config()
    area = area_from_config(cfg)
    model = model_from_config(cfg)
    rng = np.random.default_rng(1)
    truth = GridSampler.build(model, area).sample(rng, 1, 30.0)[0]
    xy = rng.uniform(0.0, 4.0, (5000, 2))
    readings = observe(PointSensor(cfg.sensor.noise_std), Poses.nadir(xy, 1.0))
    readings = readings.with_values(
        field_values(truth, area, readings.footprint) + rng.normal(0, 0.5, len(xy))
    )
    prior = make_prior(model, [0.0, 0.0], [4.0, 4.0], mean=30.0)
    assert isinstance(prior, SpectralPosterior)
    m, (jx, _) = prior.basis.size, prior.basis.modes

    def run() -> object:
        return prior.condition(readings).predict(area)

    # the update and the dgemm that sets the floor alternate, so that both see the same
    # machine: each repeat gives its own ratio, and the medians are printed
    a = np.asfortranarray(np.random.default_rng(0).standard_normal((1500, 1500)))
    flops = flop_floor(len(readings), m) + 2 * area.shape[1] * jx * m
    times, rates = [], []
    run()
    blas.dgemm(1.0, a, a)
    for _ in range(args.repeats):
        times.append(wall(run))
        rates.append(2 * 1500**3 / wall(lambda: blas.dgemm(1.0, a, a)))
    ratios = [t * r / flops for t, r in zip(times, rates, strict=True)]
    t, rate, ratio = (statistics.median(v) for v in (times, rates, ratios))
    print(
        f"spectral, 5,000 point readings -> 80 x 80 mean and std, M = {m}: {1e3 * t:.1f} ms "
        f"(median of {args.repeats}); floor {flops / 1e9:.2f} GFLOP at the measured dgemm "
        f"{rate / 1e9:.1f} GFLOP/s = {1e3 * flops / rate:.1f} ms; ratio {ratio:.2f} (median "
        f"of the repeats' ratios, {min(ratios):.2f}-{max(ratios):.2f}; target <= 2: "
        f"{'PASS' if ratio <= 2 else 'FAIL'})"
    )
    # the update's triangular inverse by halves against one LAPACK dtrtri, same factor
    spd = np.cov(rng.standard_normal((m, 2 * m))) + np.eye(m)
    low: Array = np.asfortranarray(np.linalg.cholesky(spd), dtype=np.float64)
    halves, whole = [], []
    for _ in range(args.repeats):
        halves.append(wall(lambda: _triangular_inverse(low, "test")))
        whole.append(wall(lambda: lapack.dtrtri(low, lower=1)))
    th, tw = statistics.median(halves), statistics.median(whole)
    print(
        f"triangular inverse, M = {m}: by halves {1e3 * th:.1f} ms, one dtrtri {1e3 * tw:.1f} ms "
        f"({tw / th:.2f}x; medians of {args.repeats})"
    )
    small_batches(args.repeats)
    threads(args.repeats)


def small_batches(repeats: int) -> None:
    """The Woodbury step of a few readings on the planners' default basis (28 x 28 modes),
    against the previous release's, written out here: the update formed as ``K B'``
    (``K`` by ``solve``), subtracted and symmetrised, six passes over ``M x M`` memory.
    Both take the same features and noise and return the covariance, the summary and the
    means' steps; timed in turn on the same covariance."""
    cfg = Config()
    prior = prior_from_config(cfg)
    assert isinstance(prior, SpectralPosterior)
    lo, hi = cfg.area.flight_region
    rng = np.random.default_rng(2)
    m = prior.basis.size
    a = rng.standard_normal((m, m))
    sigma = np.asarray(np.linalg.inv(np.eye(m) + a @ a.T / m), dtype=np.float64)
    post = replace(prior, sigma=sigma)
    for k in (1, 4, 16, 64):
        xy = rng.uniform(lo, hi, (k, 2))
        readings = observe(PointSensor(cfg.sensor.noise_std), Poses.nadir(xy, 1.0))
        h = prior.basis.features(readings.footprint)
        r = np.full(k, cfg.sensor.noise_std**2)
        e1 = np.ones(k)

        def before(h: Array = h, r: Array = r, e1: Array = e1) -> object:
            b = sigma @ h.T
            s = h @ b
            s[np.diag_indices_from(s)] += r
            summary = post.summary.extend(s, None, e1, r)
            kk = np.linalg.solve(s, b.T).T
            out = sigma - kk @ b.T
            return 0.5 * (out + out.T), summary, kk @ e1

        def now(h: Array = h, r: Array = r, e1: Array = e1) -> object:
            return post._woodbury(h, r, None, e1, False)

        np.testing.assert_allclose(now()[0], before()[0], rtol=0, atol=1e-12)  # type: ignore[index]
        ours, theirs = [], []
        for _ in range(repeats):
            ours.append(wall(now))
            theirs.append(wall(before))
        to, tb = statistics.median(ours), statistics.median(theirs)
        print(
            f"Woodbury step, {k} readings, M = {m}: {1e3 * to:.2f} ms, the previous "
            f"release's {1e3 * tb:.2f} ms ({tb / to:.2f}x; medians of {repeats}; equal to "
            f"1e-12)"
        )


def _call(fn: Callable[[], object]) -> object:
    return fn()


def _each(mapper: Callable[..., Iterable[object]], batch: list[Callable[[], object]]) -> object:
    """Every call of ``batch``, through ``mapper`` (``map``, or a pool's)."""
    return list(mapper(_call, batch))


def threads(repeats: int) -> None:
    """Calls the planners make from their threads, ``CALLS`` of them in one thread and then
    shared by two: the Woodbury step's triangular solve (31 readings, ``M = 784``) and the
    mean RMSE's eigenvalues (297 x 297, the default scored directions), scipy's or numpy's
    wrapper against :mod:`fieldsense.gp.nogil` (the same routine, the same numbers: both
    are checked equal here to the bit). Two threads can at best halve the time."""
    from scipy.linalg import solve_triangular

    rng = np.random.default_rng(3)
    calls = 64
    b = rng.standard_normal((31, 784))
    s = rng.standard_normal((31, 62))
    low = np.linalg.cholesky(s @ s.T / 62 + np.eye(31))
    a = rng.standard_normal((297, 600))
    sym = a @ a.T / 600

    cases: list[tuple[str, Callable[[], object], Callable[[], object]]] = [
        (
            "triangular solve, 31 x 31 factor, 784 right-hand sides",
            lambda: solve_triangular(low, b, lower=True, check_finite=False),
            lambda: nogil.solve_triangular(low, b, lower=True),
        ),
        (
            "eigenvalues, 297 x 297",
            lambda: np.linalg.eigvalsh(sym),
            lambda: nogil.eigvalsh(sym),
        ),
    ]
    with threadpool_limits(1), ThreadPoolExecutor(2) as pool:
        for name, theirs, ours in cases:
            assert np.array_equal(np.asarray(theirs()), np.asarray(ours()))
            line = []
            for who, fn in (("wrapper", theirs), ("nogil", ours)):
                one, two = [], []
                batch = [fn] * calls
                for _ in range(repeats):
                    one.append(wall(partial(_each, map, batch)))
                    two.append(wall(partial(_each, pool.map, batch)))
                t1, t2 = statistics.median(one), statistics.median(two)
                line.append(
                    f"{who} {1e3 * t1 / calls:.2f} -> {1e3 * t2 / calls:.2f} ms ({t1 / t2:.2f}x)"
                )
            print(
                f"threads, {name}: one thread -> two, per call: {'; '.join(line)} "
                f"(BLAS 1 thread; medians of {repeats}; equal to the bit)"
            )


if __name__ == "__main__":
    main()
