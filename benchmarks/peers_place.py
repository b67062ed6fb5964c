"""The placement and path contenders of ``benchmarks/peers.py``, and the one function that
scores them all.

Problem: the paper's 4 x 4 m area and Gaussian field (sill 1 degC^2, range 0.646 m), point
readings with noise std 0.5 degC.

* Placement: 20 sensors among the 41 x 41 cell-centred candidates (spacing 4/41 m).
  fieldsense ``place`` (lazy greedy MI, Krause et al. 2008) with ``auto`` and ``dense``
  solvers; sgptools ``ContinuousSGP`` (inducing points of a sparse GP optimised on the ELBO,
  Jakkala & Akella 2024) snapped to the candidates; chama ``CoverageFormulation`` (a MIP
  maximising the candidates covered, solved by GLPK through Pyomo), a candidate covering
  those within the distance at which one reading halves the prior variance.
* Path: an informative path of at most 20 m from (2, 2) m inside the area. fieldsense's
  greedy MI planner (``GreedyPlanner("mi")``, 0.3 m/s for 66.7 s) and sgptools'
  ``ContinuousSGP`` with ``IPPTransform(distance_budget=20)`` (20 waypoints, the start fixed).

Scoring (:func:`score`, the same for every tool): a placement is its sensors; a path is
read every 0.3 / 31 m of arc length (31 Hz at 0.3 m/s) up to its first 20 m. Budgets are
checked (count, distinct candidates, path length, inside the area); a path over its length
is scored on its first 20 m and says so.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import linalg

from fieldsense._typing import Array
from fieldsense.geometry.area import Area
from fieldsense.gp.covariance import Gaussian
from fieldsense.planning.lattice import lattice_points

SILL, RANGE, NOISE = 1.0, 0.646, 0.5
COUNT, PATH_M, START, SPEED, RATE = 20, 20.0, (2.0, 2.0), 0.3, 31.0
STEPS = 100  # sgptools L-BFGS-B steps (its default 500 is over the time cap on this machine)
MODEL = Gaussian(sill=SILL, range=RANGE)


def candidates() -> Array:
    """The 41 x 41 candidate positions ``(1681, 2)`` (m), row by row from the lowest y."""
    return lattice_points(Area(), 4.0 / 41)


def _logdet(c: Array) -> float:
    return 2.0 * float(np.sum(np.log(np.diag(linalg.cholesky(c, lower=True)))))


def score(points: Array, chosen: Array | None = None) -> dict[str, float | None]:
    """Exact information of point readings at ``points`` ``(k, 2)`` (m).

    ``mi_field``: ``I(y_A; f) = 1/2 log det(I + K_AA / noise^2)`` (nats), the information
    about the whole noise-free field (Srinivas et al. 2010, Lemma 5.3).
    ``var_reduction``: the prior minus the posterior variance averaged over the 80 x 80
    cells (degC^2; Rasmussen & Williams 2006, Eq. 2.26).
    ``mi_candidates`` (placements only, ``chosen`` indices into :func:`candidates`): Krause
    et al.'s objective ``I(A; V \\ A) = H(A) + H(V \\ A) - H(V)`` (nats).
    """
    k = MODEL.matrix(points)
    c = k + NOISE**2 * np.eye(len(points))
    mi_field = 0.5 * (_logdet(c) - len(points) * math.log(NOISE**2))
    low = linalg.cholesky(c, lower=True)
    w = linalg.solve_triangular(low, MODEL.matrix(points, Area().cells), lower=True)
    var_reduction = float(np.mean(np.einsum("ij,ij->j", w, w)))
    mi_cand = None
    if chosen is not None:
        v = MODEL.matrix(candidates()) + NOISE**2 * np.eye(len(candidates()))
        rest = np.setdiff1d(np.arange(len(v)), chosen)
        mi_cand = 0.5 * (
            _logdet(v[np.ix_(chosen, chosen)]) + _logdet(v[np.ix_(rest, rest)]) - _logdet(v)
        )
    return {"mi_field": mi_field, "var_reduction": var_reduction, "mi_candidates": mi_cand}


def path_readings(path: Array) -> tuple[Array, float]:
    """Reading positions every ``SPEED / RATE`` m along the polyline ``path`` ``(k, 2)`` up
    to ``PATH_M``, and the polyline's whole length (m)."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    length = float(s[-1])
    count = math.floor(min(length, PATH_M) * RATE / SPEED + 1e-9)
    at = np.arange(1, count + 1) * (SPEED / RATE)
    return np.column_stack([np.interp(at, s, path[:, i]) for i in range(2)]), length


def _placement(idx: Array, note: str, t: float) -> dict[str, Any]:
    idx = np.asarray(idx, dtype=np.intp)
    distinct = np.unique(idx)
    budget = f"{distinct.size} distinct of {COUNT}"
    if idx.size != COUNT or distinct.size != COUNT:
        budget = f"**{budget}** (scored as chosen)"
    return {"time": t, "note": note, "budget": budget, **score(candidates()[distinct], distinct)}


def _path(path: Array, note: str, t: float) -> dict[str, Any]:
    pts, length = path_readings(path)
    inside = bool(np.all((path >= -1e-9) & (path <= 4.0 + 1e-9)))
    start_ok = bool(np.allclose(path[0], START, atol=1e-6))
    budget = f"{length:.2f} m of {PATH_M:g} m"
    if length > PATH_M + 1e-6:
        budget = f"**{budget}: over, first {PATH_M:g} m scored**"
    if not inside:
        budget += ", **leaves the area**"
    if not start_ok:
        budget += f", **starts at {path[0].round(3).tolist()}**"
    return {"time": t, "note": f"{note}; {len(pts)} readings", "budget": budget, **score(pts)}


def fieldsense_place(method: str) -> tuple[NDArray[np.intp], str]:
    """fieldsense's ``place`` on the candidates with the ``method`` solver."""
    from fieldsense.geometry.poses import Poses
    from fieldsense.gp.prior import make_prior
    from fieldsense.planning.placement import place
    from fieldsense.sensing.readings import observe
    from fieldsense.sensing.sensors import PointSensor
    from peers_estimate import solver_name

    prior = make_prior(MODEL, [0.0, 0.0], [4.0, 4.0], method=method)
    poses = Poses.nadir(candidates(), 1.0)
    got = place(prior, poses, observe(PointSensor(NOISE), poses), COUNT)
    return got.indices, f"lazy greedy MI, {solver_name(prior)}"


def fieldsense_path() -> tuple[Array, str]:
    """fieldsense's greedy MI planner for the 20 m budget."""
    from fieldsense.config import from_mapping
    from fieldsense.gp.prior import prior_from_config
    from fieldsense.planning.mission import problem
    from fieldsense.planning.planners.greedy import GreedyPlanner
    from peers_estimate import solver_name

    cfg = from_mapping(
        {
            "field": {"model": "gaussian", "sill": SILL, "range": RANGE, "nugget": 0.0,
                      "mean": 0.0, "mean_std": 0.0},
            "sensor": {"kind": "point", "noise_std": NOISE, "rate_hz": RATE},
            "platform": {"start": list(START), "speed": SPEED, "budget_s": PATH_M / SPEED},
        }
    )  # fmt: skip
    prior = prior_from_config(cfg)
    plan = GreedyPlanner("mi").plan(problem(cfg, prior))
    return plan.path[:, :2], f"greedy MI, {solver_name(prior)}"


def _gpflow_kernel() -> Any:
    import gpflow

    return gpflow.kernels.SquaredExponential(variance=SILL, lengthscales=RANGE / math.sqrt(2))


def sgptools_place() -> tuple[NDArray[np.intp], str]:
    """sgptools ``ContinuousSGP`` placement snapped to the candidates."""
    from sgptools.methods import ContinuousSGP

    cand = candidates()
    method = ContinuousSGP(COUNT, cand, _gpflow_kernel(), NOISE**2, X_candidates=cand)
    sol = np.asarray(method.optimize(max_steps=STEPS)).reshape(-1, 2)
    d = np.linalg.norm(sol[:, None, :] - cand[None, :, :], axis=2)
    return np.argmin(d, axis=1).astype(np.intp), "ContinuousSGP (ELBO), snapped to candidates"


def sgptools_path() -> tuple[Array, str]:
    """sgptools ``ContinuousSGP`` IPP with a 20 m distance budget and the start fixed."""
    from sgptools.core.transformations import IPPTransform
    from sgptools.methods import ContinuousSGP
    from sgptools.utils.misc import get_inducing_pts
    from sgptools.utils.tsp import run_tsp

    cand = candidates()
    init = get_inducing_pts(cand, COUNT)
    init[0] = START
    route, _ = run_tsp(init, start_nodes=np.array([START]), time_limit=2)
    transform = IPPTransform(sampling_rate=10, distance_budget=PATH_M, Xu_fixed=np.array([[START]]))
    method = ContinuousSGP(
        COUNT, cand, _gpflow_kernel(), NOISE**2, transform, X_init=np.asarray(route[0])
    )
    sol = np.asarray(method.optimize(max_steps=STEPS)).reshape(-1, 2)
    return sol, "ContinuousSGP IPP, 20 waypoints, distance budget 20 m"


def chama_place() -> tuple[NDArray[np.intp], str]:
    """chama's coverage MIP (GLPK): each candidate covers those within the distance at
    which one reading halves the prior variance; GLPK from apt (glpk-utils)."""
    import pandas as pd
    from chama.optimize import CoverageFormulation

    cand = candidates()
    # one reading y at distance d: Var(f | y) = sill - sill^2 rho(d)^2 / (sill + noise^2)
    rho = math.sqrt((SILL + NOISE**2) / (2 * SILL))
    radius = RANGE * math.sqrt(-math.log(rho))  # Gaussian rho(d) = exp(-(d / a)^2)
    d = np.linalg.norm(cand[:, None, :] - cand[None, :, :], axis=2)
    cover = [[f"c{j}" for j in np.nonzero(row <= radius)[0]] for row in d]
    frame = pd.DataFrame({"Sensor": [f"s{i}" for i in range(len(cand))], "Coverage": cover})
    res = CoverageFormulation().solve(frame, sensor_budget=COUNT, mip_solver_name="glpk")
    idx = np.array(sorted(int(s[1:]) for s in res["Sensors"]), dtype=np.intp)
    return idx, f"coverage MIP (GLPK), radius {radius:.3f} m"


def run(tool: str, out: Path) -> dict[str, Any]:
    """Run ``tool`` (``place:NAME`` or ``path:NAME``) once (after a warm-up of the imports),
    save its choice at ``out`` and return the timing, budget check and scores."""
    kind, name = tool.split(":")
    jobs: dict[str, Any] = {
        "place:fieldsense": lambda: fieldsense_place("auto"),
        "place:fieldsense-dense": lambda: fieldsense_place("dense"),
        "place:sgptools": sgptools_place,
        "place:chama": chama_place,
        "path:fieldsense": fieldsense_path,
        "path:sgptools": sgptools_path,
    }
    job = jobs[tool]
    _warm(name)
    t = time.perf_counter()
    choice, note = job()
    wall = time.perf_counter() - t
    np.save(out, np.asarray(choice))
    if kind == "place":
        return _placement(np.asarray(choice), note, wall)
    return _path(np.asarray(choice, dtype=float), note, wall)


def _warm(name: str) -> None:
    """Import the tool's modules so that imports are not timed."""
    if name.startswith("sgptools"):
        import sgptools.methods  # noqa: F401
    elif name == "chama":
        import chama.optimize  # noqa: F401
        import pandas  # noqa: F401
        import pyomo.environ  # noqa: F401
    else:
        import fieldsense.planning.mission  # noqa: F401
