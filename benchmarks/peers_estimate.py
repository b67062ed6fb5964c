"""The estimation contenders of ``benchmarks/peers.py``: the 80 x 80 mean and std maps from
N point readings, one function per tool, every convention converted to fieldsense's.

Problem (one per kernel and N): the paper's 4 x 4 m area on its 80 x 80 grid, a field of sill
1 degC^2 and range 0.646 m (``fieldsense.gp.covariance`` convention), a known zero mean, point
readings at uniform random places with noise std 0.5 degC. Each tool returns the posterior
mean and the std of the noise-free field at the 6,400 cell centres, in the order of
``Area().cells``. The exact answer is :func:`cholesky`: the definition (Rasmussen & Williams
2006, Eqs. 2.25-2.26) with one Cholesky factorisation.

Convention conversions (each checked numerically by :func:`check_conventions` against
``CovarianceModel.__call__`` before a run; a mismatch refuses the tool):

* scikit-learn: ``RBF(length_scale = a / sqrt(2))``, ``Matern(length_scale = a, nu)``;
* GSTools: ``Gaussian(len_scale = a, rescale = 1)``, ``Exponential(len_scale = a)``,
  ``Matern(nu, len_scale = a, rescale = sqrt(2))`` (GSTools scales by ``sqrt(nu)``, not
  ``sqrt(2 nu)``);
* PyKrige: ``gaussian`` with ``range = 7 a / 4``, ``exponential`` with ``range = 3 a``,
  Matérn 3/2 as a custom variogram ``sill (1 - rho(d / a)) + nugget``;
* GPy: ``RBF(lengthscale = a / sqrt(2))``, ``Exponential(lengthscale = a)``,
  ``Matern32(lengthscale = a)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from fieldsense._typing import Array
from fieldsense.geometry.area import Area
from fieldsense.gp.covariance import CovarianceModel, make_model

SILL, RANGE, NOISE = 1.0, 0.646, 0.5
KERNELS = ("gaussian", "exponential", "matern32")
Maps = tuple[Array, Array, str]  # mean, std at the cells, and a note (e.g. the solver used)


def problem(n: int, seed: int = 0) -> tuple[Array, Array, Array]:
    """Reading positions ``(n, 2)`` (m), values ``(n,)`` (degC) and the cell centres."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0.0, 4.0, (n, 2))
    values = np.sin(xy[:, 0] * 1.7) * np.cos(xy[:, 1] * 1.3) + rng.normal(0.0, NOISE, n)
    return xy, values, Area().cells


def model(kernel: str) -> CovarianceModel:
    """fieldsense's covariance model of ``kernel``."""
    return make_model(kernel, SILL, RANGE)


def fieldsense(kernel: str, n: int, method: str) -> Maps:
    """fieldsense with the solver ``method`` (``auto`` as on this checkout, or a named one);
    the note names the solver ``auto`` picked."""
    from fieldsense.gp.prior import make_prior
    from fieldsense.sensing.readings import Readings
    from fieldsense.sensing.sensors import Footprint

    xy, v, _ = problem(n)
    obs = Readings(Footprint(xy[:, None, :], np.ones((n, 1))), np.full(n, NOISE**2), v)
    post = make_prior(model(kernel), [0.0, 0.0], [4.0, 4.0], method=method).condition(obs)
    est = post.predict(Area())
    return est.mean.ravel(), est.std.ravel(), solver_name(post)


def solver_name(post: object) -> str:
    """The solver behind a posterior: its class name without ``Posterior``, with the basis
    size for the spectral solver."""
    name = type(post).__name__.removesuffix("Posterior").lower()
    basis = getattr(post, "basis", None)
    return f"{name}, {basis.size} modes" if basis is not None else name


def cholesky(kernel: str, n: int) -> Maps:
    """The exact answer from the definition: one Cholesky of ``K + noise^2 I``."""
    from scipy import linalg

    xy, v, cells = problem(n)
    m = model(kernel)
    c = m.matrix(xy)
    c[np.diag_indices_from(c)] += NOISE**2
    low = linalg.cholesky(c, lower=True, overwrite_a=True, check_finite=False)
    del c
    k = m.matrix(xy, cells)  # (n, cells)
    alpha = linalg.cho_solve((low, True), v, check_finite=False)
    mean = k.T @ alpha
    w = linalg.solve_triangular(low, k, lower=True, overwrite_b=True, check_finite=False)
    var = SILL - np.einsum("ij,ij->j", w, w)
    return mean, np.sqrt(np.maximum(var, 0.0)), "exact"


def sklearn(kernel: str, n: int) -> Maps:
    """scikit-learn ``GaussianProcessRegressor`` with the kernel fixed (no optimiser)."""
    from sklearn.gaussian_process import GaussianProcessRegressor

    xy, v, cells = problem(n)
    gpr = GaussianProcessRegressor(_sk_kernel(kernel), alpha=NOISE**2, optimizer=None)
    gpr.fit(xy, v)
    mu, sd = gpr.predict(cells, return_std=True)
    return np.asarray(mu), np.asarray(sd), "fixed kernel"


def _sk_kernel(kernel: str) -> Any:
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Matern

    base = {
        "gaussian": RBF(RANGE / math.sqrt(2), "fixed"),
        "matern32": Matern(RANGE, "fixed", nu=1.5),
        "exponential": Matern(RANGE, "fixed", nu=0.5),
    }[kernel]
    return ConstantKernel(SILL, "fixed") * base


def _gs_model(kernel: str) -> Any:
    import gstools as gs

    if kernel == "gaussian":
        return gs.Gaussian(dim=2, var=SILL, len_scale=RANGE, rescale=1.0)
    if kernel == "exponential":
        return gs.Exponential(dim=2, var=SILL, len_scale=RANGE, rescale=1.0)
    return gs.Matern(dim=2, var=SILL, len_scale=RANGE, nu=1.5, rescale=math.sqrt(2.0))


def gstools(kernel: str, n: int) -> Maps:
    """GSTools simple kriging with the known mean and the noise as ``cond_err``; a direct
    inverse (``pseudo_inv=False``) rather than GSTools' default pseudo-inverse."""
    import gstools as gs

    xy, v, cells = problem(n)
    krig = gs.krige.Simple(
        _gs_model(kernel),
        (xy[:, 0], xy[:, 1]),
        v,
        mean=0.0,
        cond_err=NOISE**2,
        pseudo_inv=False,
    )
    mean, var = krig((cells[:, 0], cells[:, 1]), mesh_type="unstructured", return_var=True)
    return np.asarray(mean), np.sqrt(np.maximum(np.asarray(var), 0.0)), "pseudo_inv=False"


def _pk_model(kernel: str) -> dict[str, Any]:
    """PyKrige's arguments for ``kernel`` (nugget = the noise variance)."""
    if kernel == "gaussian":
        p = {"psill": SILL, "range": 7 * RANGE / 4, "nugget": NOISE**2}
        return {"variogram_model": "gaussian", "variogram_parameters": p}
    if kernel == "exponential":
        p = {"psill": SILL, "range": 3 * RANGE, "nugget": NOISE**2}
        return {"variogram_model": "exponential", "variogram_parameters": p}
    m = model(kernel)

    def gamma(params: list[float], d: Array) -> Array:
        return params[0] * (1.0 - m.correlation(np.asarray(d) / params[1])) + params[2]

    return {
        "variogram_model": "custom",
        "variogram_parameters": [SILL, RANGE, NOISE**2],
        "variogram_function": gamma,
    }


def pykrige(kernel: str, n: int, backend: str) -> Maps:
    """PyKrige ordinary kriging (the mean estimated): ``vectorized`` on all readings, or the
    ``C`` backend on the 50 nearest readings of each cell. The std is of the noise-free
    field (PyKrige's variance minus the nugget)."""
    from pykrige.ok import OrdinaryKriging

    xy, v, cells = problem(n)
    args = _pk_model(kernel)
    if backend == "C" and args["variogram_model"] == "custom":
        raise RuntimeError(f"PyKrige's C backend has no {kernel} (custom variograms are Python)")
    ok = OrdinaryKriging(xy[:, 0], xy[:, 1], v, **args)
    extra = {} if backend == "vectorized" else {"n_closest_points": 50}
    z, ss = ok.execute("points", cells[:, 0], cells[:, 1], backend=backend, **extra)
    std = np.sqrt(np.maximum(np.asarray(ss) - NOISE**2, 0.0))
    note = "ordinary kriging" + ("" if backend == "vectorized" else ", 50 nearest")
    return np.asarray(z), std, note


def _gpy_kernel(kernel: str) -> Any:
    import GPy

    if kernel == "gaussian":
        return GPy.kern.RBF(2, variance=SILL, lengthscale=RANGE / math.sqrt(2))
    if kernel == "exponential":
        return GPy.kern.Exponential(2, variance=SILL, lengthscale=RANGE)
    return GPy.kern.Matern32(2, variance=SILL, lengthscale=RANGE)


def gpy(kernel: str, n: int) -> Maps:
    """GPy ``GPRegression`` with the kernel and noise fixed (no optimisation)."""
    import GPy

    xy, v, cells = problem(n)
    m = GPy.models.GPRegression(xy, v[:, None], _gpy_kernel(kernel), noise_var=NOISE**2)
    mu, var = m.predict_noiseless(cells)
    return np.asarray(mu).ravel(), np.sqrt(np.maximum(np.asarray(var).ravel(), 0.0)), "fixed"


def check_conventions(tool: str, kernel: str) -> None:
    """Refuse a tool whose covariance at 0.05-3 m differs from fieldsense's by > 1e-9."""
    d = np.linspace(0.05, 3.0, 60)
    want = model(kernel)(d)
    if tool == "sklearn":
        got = _sk_kernel(kernel)(np.column_stack([d, 0 * d]), np.zeros((1, 2)))[:, 0]
    elif tool == "gstools":
        got = _gs_model(kernel).covariance(d)
    elif tool == "gpy":
        got = _gpy_kernel(kernel).K(np.column_stack([d, 0 * d]), np.zeros((1, 2)))[:, 0]
    elif tool.startswith("pykrige"):
        # the nugget is the noise: off the diagonal the covariance is sill + nugget - gamma
        args = _pk_model(kernel)
        if args["variogram_model"] == "custom":
            got = SILL + NOISE**2 - args["variogram_function"](args["variogram_parameters"], d)
        else:
            from pykrige import variogram_models as vm

            p = args["variogram_parameters"]
            fn = getattr(vm, args["variogram_model"] + "_variogram_model")
            got = SILL + NOISE**2 - fn([p["psill"], p["range"], p["nugget"]], d)
    else:
        return
    err = float(np.max(np.abs(np.asarray(got, dtype=float) - want)))
    if not err <= 1e-9:
        raise RuntimeError(f"{tool}'s {kernel} covariance differs from fieldsense's by {err:.1e}")


TOOLS: dict[str, Callable[[str, int], Maps]] = {
    "cholesky": cholesky,
    "sklearn": sklearn,
    "gstools": gstools,
    "pykrige-vectorized": lambda k, n: pykrige(k, n, "vectorized"),
    "pykrige-c50": lambda k, n: pykrige(k, n, "C"),
    "gpy": gpy,
}


def run(tool: str, kernel: str, n: int) -> Maps:
    """Mean, std and note of ``tool`` (``fieldsense:METHOD`` or a key of :data:`TOOLS`)."""
    if tool.startswith("fieldsense:"):
        return fieldsense(kernel, n, tool.split(":", 1)[1])
    return TOOLS[tool](kernel, n)
