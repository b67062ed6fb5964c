"""Static-node placement against a plain greedy written from the definition of the criterion.

Run: ``.venv/bin/python benchmarks/bench_placement.py [--repeats N] [--kernels gaussian,...]``.

Two problems, nadir infrared static nodes (10 deg FOV, noise 0.5 degC), sill 36 degC^2:

* ``41 x 41``: 20 nodes over 1,681 candidates on the paper's 4 x 4 m area, 1.8 m high,
  range 0.646 m (the paper's fitted Gaussian model; the other kernels at the same range);
* ``100 x 100``: 50 nodes over 10,000 candidates on the outdoor 200 x 200 m area (2 m apart),
  2 m high, range 20 m (assumed, as in ``bench_core.py``).

For each kernel it prints the median wall time of ``fieldsense.place`` (everything from the
candidates' readings to the layout, covariance included) and of the plain greedy, their
ratio, the exact mutual information ``I(A; V minus A)`` of both layouts and whether the
layouts are identical. The plain greedy (:func:`plain_greedy`) re-evaluates every
candidate at every step from Krause, Singh & Guestrin (2008), Eq. 6:

    delta(y | A) = 1/2 log Var(y | A) - 1/2 log Var(y | V minus (A u y)),
    Var(y | A) = S_yy - S_yA S_AA^-1 S_Ay,   Var(y | U minus y) = 1 / (S_UU^-1)_yy,

the second from a fresh Cholesky factor of ``S_UU`` (``U = V minus A``) and its triangular
inverse (LAPACK ``dpotrf`` + ``dtrtri``, 2/3 n^3 flops a step); it is given the candidates'
covariance matrix ``S`` (Eq. 7 plus noise), whose construction is not counted in its time
(so the ratio is conservative). ``S`` is built from a table of covariances between one
footprint and its translates (stationarity), and checked entry by entry against
``footprint_covariance`` on random pairs. Gains within 1e-6 nats of the best are ties,
broken to the lowest index (the rule of ``fieldsense.place``).

At 100 x 100 the plain greedy takes tens of minutes per kernel; by default it runs for the
Gaussian kernel only (``--oracle-kernels``), once, and its time does not depend on the
kernel (the same factorisations). ``--oracle-only KERNEL --json FILE`` runs just that and
saves it; ``--oracle-json FILE`` reads such a result instead of re-running it (the file
says when and under what load it was measured). BLAS threads are pinned (``--threads``,
default 1) with threadpoolctl and printed, with the load average; on a shared machine read
the CPU times. ``--spectral`` prints the spectral variant instead (``place(...,
method="matrix")`` on a spectral prior, Gaussian kernel): its time and the exact MI of its
layout against the exact layout's.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import lapack, solve_triangular

from fieldsense._typing import Array
from fieldsense.geometry.area import Area
from fieldsense.geometry.poses import Poses
from fieldsense.gp.covariance import CovarianceModel, make_model
from fieldsense.gp.dense import DensePosterior, footprint_covariance
from fieldsense.planning.lattice import lattice_points
from fieldsense.planning.placement import place
from fieldsense.sensing.readings import Readings, observe
from fieldsense.sensing.sensors import Footprint, InfraredSensor

KERNELS = ("gaussian", "exponential", "matern32", "matern52", "spherical")
TIE = 1e-6  # nats (fieldsense.planning.information.TIE_NATS)
SILL, NOISE = 36.0, 0.5


@dataclass(frozen=True)
class Case:
    """One placement problem: ``n x n`` candidates over a ``size`` m square."""

    name: str
    size: float
    n: int
    height: float
    range: float
    count: int

    def readings(self) -> Readings:
        """The candidates' readings, ordered row by row from the lowest y."""
        area = Area((self.size, self.size), self.size / self.n)
        pts = lattice_points(area, self.size / self.n)
        return observe(InfraredSensor(noise_std=NOISE), Poses.nadir(pts, self.height))


SMALL = Case("41 x 41", 4.0, 41, 1.8, 0.646, 20)
LARGE = Case("100 x 100", 200.0, 100, 2.0, 20.0, 50)


def exact_covariance(model: CovarianceModel, case: Case, readings: Readings) -> Array:
    """``S`` (Eq. 7 plus the noise) of the candidates from a table of signed translates."""
    fp, n = readings.footprint, case.n
    step = case.size / case.n
    d = np.arange(-(n - 1), n)
    shifts = np.stack(np.meshgrid(d * step, d * step), axis=-1).reshape(-1, 2)  # (dy, dx) rows
    table = np.empty(len(shifts))
    ref = fp[np.array([0])]
    for s in range(0, len(shifts), 512):
        pts = ref.points[0][None] + shifts[s : s + 512, None, :]
        moved = Footprint(pts, np.broadcast_to(ref.weights, pts.shape[:2]).copy())
        table[s : s + 512] = footprint_covariance(model, ref, moved)[0]
    t = table.reshape(2 * n - 1, 2 * n - 1)  # [dy, dx] + n - 1
    i, j = np.arange(n * n) % n, np.arange(n * n) // n
    cov = t[j[None, :] - j[:, None] + n - 1, i[None, :] - i[:, None] + n - 1]
    cov[np.diag_indices_from(cov)] += readings.noise_var + model.nugget
    rng = np.random.default_rng(0)
    pairs = rng.integers(0, n * n, (100, 2))
    direct = np.array(
        [footprint_covariance(model, fp[np.array([a])], fp[np.array([b])])[0, 0] for a, b in pairs]
    )
    noise = np.where(pairs[:, 0] == pairs[:, 1], NOISE**2 + model.nugget, 0.0)
    err = float(np.max(np.abs(cov[pairs[:, 0], pairs[:, 1]] - direct - noise)))
    if not err <= 1e-9 * SILL:
        raise AssertionError(f"translated covariance differs from Eq. 7 by {err:.3g}")
    return np.asarray(cov, dtype=np.float64)


def plain_greedy(
    cov: Array, count: int, step: Callable[[int, float], None] | None = None
) -> tuple[NDArray[np.intp], Array]:
    """Greedy MI from the definition (see the module docstring): indices and gains (nats);
    ``step(pick, gain)`` after each step."""
    n = cov.shape[0]
    chosen: list[int] = []
    gains: list[float] = []
    for _ in range(count):
        free = np.ones(n, dtype=bool)
        free[chosen] = False
        u = np.flatnonzero(free)
        var_a = np.diag(cov).copy()
        if chosen:
            la = np.linalg.cholesky(cov[np.ix_(chosen, chosen)])
            w = solve_triangular(la, cov[chosen, :], lower=True)
            var_a -= np.sum(w * w, axis=0)
        lu, info = lapack.dpotrf(cov[np.ix_(u, u)], lower=1, clean=1, overwrite_a=1)
        if info:
            raise AssertionError(f"dpotrf failed ({info})")
        inv, info = lapack.dtrtri(lu, lower=1, overwrite_c=1)
        if info:
            raise AssertionError(f"dtrtri failed ({info})")
        prec = np.einsum("ij,ij->j", inv, inv)  # diag of (L L')^-1: column norms of L^-1
        gain = 0.5 * (np.log(var_a[u]) + np.log(prec))
        k = int(np.flatnonzero(gain >= np.max(gain) - TIE)[0])
        chosen.append(int(u[k]))
        gains.append(float(gain[k]))
        if step is not None:
            step(chosen[-1], gains[-1])
    return np.array(chosen, dtype=np.intp), np.array(gains)


def exact_mi(cov: Array, indices: NDArray[np.intp], logdet_all: float) -> float:
    """``I(A; V minus A) = 1/2 (log|S_AA| + log|S_UU| - log|S_VV|)`` (nats)."""
    free = np.ones(cov.shape[0], dtype=bool)
    free[indices] = False
    return 0.5 * (
        _logdet(cov[np.ix_(indices, indices)]) + _logdet(cov[np.ix_(free, free)]) - logdet_all
    )


def _logdet(a: Array) -> float:
    c, info = lapack.dpotrf(a, lower=1, clean=0)
    if info:
        raise AssertionError(f"dpotrf failed ({info})")
    return 2.0 * float(np.sum(np.log(np.diag(c))))


def load() -> str:
    """The load average, for the record (the machine is shared)."""
    return "load average " + ", ".join(f"{x:.2f}" for x in os.getloadavg())


class _Steps:
    """Wall and CPU time of each step of one plain-greedy run; saved after each step."""

    def __init__(self, res: dict[str, object], save: Path | None) -> None:
        self.res, self.save = res, save
        self.wall: list[float] = []
        self.cpu: list[float] = []
        self.picks: list[int] = []
        self.clock = (time.perf_counter(), time.process_time())

    def __call__(self, pick: int, gain: float) -> None:
        now = (time.perf_counter(), time.process_time())
        self.wall.append(now[0] - self.clock[0])
        self.cpu.append(now[1] - self.clock[1])
        self.clock = now
        self.picks.append(pick)
        if self.save is not None:
            self.res.update(
                steps=len(self.picks), indices=self.picks, wall_steps=self.wall, cpu_steps=self.cpu
            )
            self.res["measured"] = _stamp()
            self.save.write_text(json.dumps(self.res) + "\n", encoding="utf-8")


def _stamp() -> str:
    return time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()) + ", " + load()


def run_oracle(
    kernel: str, case: Case, repeats: int, save: Path | None = None
) -> dict[str, object]:
    """The plain greedy on ``case``: median wall and CPU time, layout and gains; with
    ``save``, the steps done so far are written there after every step."""
    model = make_model(kernel, SILL, case.range)
    cov = exact_covariance(model, case, case.readings())
    walls, cpus = [], []
    res: dict[str, object] = {"kernel": kernel, "case": case.name, "count": case.count}
    for _ in range(repeats):
        steps = _Steps(res, save)
        plain_greedy(cov, case.count, steps)
        walls.append(sum(steps.wall))
        cpus.append(sum(steps.cpu))
        res.update(steps=len(steps.picks), indices=steps.picks)
    res.update(wall=statistics.median(walls), cpu=statistics.median(cpus), runs=repeats)
    res["measured"] = _stamp()
    return res


def oracle_times(oracle: dict[str, object]) -> tuple[float, float, str]:
    """Wall and CPU time (s) of the plain greedy's ``count`` steps, and how they were had:
    measured, or (a saved run stopped early) the measured steps' mean CPU and wall times
    times ``count``, which overstates the remaining steps by at most ``1 - ((n - count) /
    (n - steps))^3`` (their matrices shrink by one row a step; under 1.5% at 10,000 / 50)."""
    count, steps = int(oracle["count"]), int(oracle["steps"])  # type: ignore[call-overload]
    if "wall" in oracle:
        return float(oracle["wall"]), float(oracle["cpu"]), f"{oracle['runs']} run(s)"  # type: ignore[arg-type]
    wall = statistics.fmean(oracle["wall_steps"]) * count  # type: ignore[arg-type]
    cpu = statistics.fmean(oracle["cpu_steps"]) * count  # type: ignore[arg-type]
    return wall, cpu, f"{steps} of {count} steps run, times x {count / steps:.3g}"


def row(kernel: str, case: Case, repeats: int, oracle: dict[str, object] | None) -> None:
    """Time fieldsense (median of ``repeats``), compare with the plain greedy, print a line."""
    model = make_model(kernel, SILL, case.range)
    readings = case.readings()
    poses = Poses.nadir(readings.footprint.centres(), case.height)
    prior = DensePosterior(model)
    walls, cpus = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        result = place(prior, poses, readings, case.count)
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    wall, cpu = statistics.median(walls), statistics.median(cpus)
    line = (
        f"{case.name:>9} {kernel:>11}  fieldsense {wall:6.2f} s wall {cpu:6.2f} s CPU, "
        f"MI {result.mutual_information:9.4f} (sum of gains)"
    )
    if oracle is not None:
        cov = exact_covariance(model, case, readings)
        logdet_all = _logdet(cov.copy())
        mi_fs = exact_mi(cov, result.indices, logdet_all)
        idx = np.array(oracle["indices"], dtype=np.intp)
        k = idx.size
        mi_pl = exact_mi(cov, idx, logdet_all)
        w_pl, c_pl, how = oracle_times(oracle)
        first = next((j for j in range(k) if idx[j] != result.indices[j]), None)
        same = "identical" if first is None else f"differ from pick {first + 1}"
        line += (
            f"\n{'':21}exact MI {mi_fs:9.4f} | plain greedy {w_pl:8.1f} s wall {c_pl:8.1f} s "
            f"CPU ({how}), exact MI of its {k} picks {mi_pl:9.4f} | ratio {w_pl / wall:5.1f}x "
            f"wall {c_pl / cpu:5.1f}x CPU | layouts ({k} picks) {same}"
        )
        if k == case.count:
            line += f", MI rel. diff {abs(mi_fs - mi_pl) / abs(mi_pl):.1e}"
    print(line + f"\n{'':21}[{result.method}]", flush=True)


def spectral_row(case: Case, repeats: int) -> None:
    """The spectral variant (``method="matrix"`` on the spectral prior, Gaussian kernel):
    its time, and the exact MI of its layout against the exact layout's."""
    from fieldsense.gp.prior import make_prior

    model = make_model("gaussian", SILL, case.range)
    readings = case.readings()
    poses = Poses.nadir(readings.footprint.centres(), case.height)
    pad = InfraredSensor().footprint_radius(case.height) + 1e-6
    prior = make_prior(model, [-pad, -pad], [case.size + pad] * 2, method="spectral")
    cpus = []
    for _ in range(repeats):
        c = time.process_time()
        spec = place(prior, poses, readings, case.count, method="matrix")
        cpus.append(time.process_time() - c)
    exact = place(DensePosterior(model), poses, readings, case.count)
    cov = exact_covariance(model, case, readings)
    logdet_all = _logdet(cov.copy())
    mi_s, mi_e = (exact_mi(cov, r.indices, logdet_all) for r in (spec, exact))
    first = next((j for j in range(case.count) if spec.indices[j] != exact.indices[j]), None)
    print(
        f"{case.name:>9}    gaussian  spectral variant {statistics.median(cpus):6.2f} s CPU, "
        f"exact MI of its layout {mi_s:9.4f} vs the exact layout's {mi_e:9.4f} "
        f"(rel. diff {(mi_s - mi_e) / mi_e:+.1e}); layouts "
        f"{'identical' if first is None else f'differ from pick {first + 1}'}\n"
        f"{'':21}[{spec.method}]",
        flush=True,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="runs per figure (median)")
    parser.add_argument("--kernels", default=",".join(KERNELS))
    parser.add_argument("--sizes", default="small,large", help="small (41 x 41), large (100 x 100)")
    parser.add_argument("--oracle-kernels", default="gaussian", help="plain greedy at 100 x 100")
    parser.add_argument("--oracle-only", metavar="KERNEL", help="only the 100 x 100 plain greedy")
    parser.add_argument("--json", type=Path, help="where --oracle-only saves its result")
    parser.add_argument("--oracle-json", type=Path, nargs="*", default=[], help="saved results")
    parser.add_argument("--spectral", action="store_true", help="only the spectral variant")
    parser.add_argument("--threads", type=int, default=1, help="BLAS threads (default 1)")
    args = parser.parse_args()
    from threadpoolctl import threadpool_info, threadpool_limits

    with threadpool_limits(limits=args.threads):
        libs = ", ".join(f"{i['internal_api']} {i['num_threads']}" for i in threadpool_info())
        print(f"BLAS threads: {libs}; {load()}", flush=True)
        if args.oracle_only:
            res = run_oracle(args.oracle_only, LARGE, 1, args.json)
            if args.json is not None:
                args.json.write_text(json.dumps(res) + "\n", encoding="utf-8")
            print(f"plain greedy, {LARGE.name}, {args.oracle_only}: {res['wall']:.1f} s wall")
            return
        if args.spectral:
            for size in args.sizes.split(","):
                spectral_row(SMALL if size == "small" else LARGE, args.repeats)
            return
        saved = {}  # kernel -> saved result, read when its row is printed (a run may go on)
        for path in args.oracle_json:
            saved[json.loads(path.read_text(encoding="utf-8"))["kernel"]] = path
        kernels = args.kernels.split(",")
        for size in args.sizes.split(","):
            case = SMALL if size == "small" else LARGE
            for kernel in kernels:
                oracle: dict[str, object] | None
                if case is SMALL:
                    oracle = run_oracle(kernel, case, max(1, args.repeats))
                elif kernel in saved:
                    oracle = json.loads(saved[kernel].read_text(encoding="utf-8"))
                    print(
                        f"plain greedy {case.name} {kernel}: read from {saved[kernel]} "
                        f"({oracle['measured']})"
                    )
                elif kernel in args.oracle_kernels.split(","):
                    oracle = run_oracle(kernel, case, 1)
                else:
                    oracle = None
                row(kernel, case, args.repeats, oracle)
        print(load())


if __name__ == "__main__":
    main()
