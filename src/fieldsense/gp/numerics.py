"""Numerical safeguards of both solvers: the noise floor and the checks that refuse.

Double precision cannot resolve a readings' covariance ``C = Cov(v) + R`` whose noise is
far below the field's variance: the Cholesky pivots (conditional variances, each at least
the reading's own noise variance ``r_i``) are then computed from differences of numbers of
the size of the sill, and vanish into rounding. Two measures keep every answer right or
refused (issue 8):

* **A stated noise floor.** The dense solver fuses every reading with the variance
  ``max(sigma_n^2 + nugget, JITTER * sill)``, ``JITTER = 1e-10``: a standard deviation of
  ``1e-5 sqrt(sill)`` (6e-5 degC for the default sill), far below any real sensor. It bounds
  the condition number of ``C`` by ``trace(C) / min r <= n (1 + r_max / sill) / JITTER``
  (``lambda_min(C) >= min r`` since ``Cov(v)`` is positive semi-definite). The spectral
  solver's floor is :data:`SPECTRAL_FLOOR` times its measured kernel error times the sill
  (at least ``JITTER``): far below it, the basis' own error, not the readings, shapes the
  map (tests/test_numerics.py measures it). When a floor changes a reading's variance,
  :func:`floor_note` gives the line the commands print.
* **Checks of identities that hold in exact arithmetic** and fail only when rounding has
  destroyed the answer; each raises :class:`NumericalError` (an
  :class:`~fieldsense.errors.InputError`: one line naming the cause and the key to change):

  - every Cholesky pivot satisfies ``L_ii^2 >= r_i`` (:func:`check_pivots`);
  - the spectral weights' posterior variances lie in ``[0, 1]`` (their prior is ``N(0, I)``,
    :func:`check_weight_variances`);
  - by Cauchy-Schwarz in the ``C^-1`` inner product, ``|k' C^-1 u| <= sqrt(K(p,p) u'C^-1 u)``
    and ``|k' C^-1 1| <= sqrt(K(p,p) 1'C^-1 1)`` at every point, and the GLS mean of the
    normal equation ``(1'C^-1 1) beta = 1'C^-1 u`` obeys ``|beta| <= sqrt(uu / oo)``;
    the known-mean variance is non-negative (:func:`check_terms`, :func:`check_level`).
"""

from __future__ import annotations

import math

import numpy as np

from fieldsense._typing import Array
from fieldsense.errors import InputError

JITTER = 1e-10
"""Smallest noise variance of a reading, relative to the sill (see the module docstring)."""

SPECTRAL_FLOOR = 0.1
"""The spectral solver's noise floor relative to its measured kernel error (times the sill).

Measured with tests/test_numerics.py's cells at sill 1, ranges 0.3 and 1e3 of the area
(noise 1e-6 and 1e-14): largest map error 4e-9 of the data's scale at 0.1, 3e-8 at 0.01,
3e-5 at 1e-3, 4e-2 at the dense floor (2e-4): the basis' error shapes the map below it.
"""

FIX = "raise [sensor] noise_std or [field] nugget, or lower [field] sill"
"""What a refusal suggests changing."""
SPECTRAL_FIX = "set [solver] method = 'dense', or " + FIX
"""What a refusal of the spectral solver's answer suggests changing."""
_SLACK = 1e-6  # relative rounding allowance of the exact-arithmetic bounds


class NumericalError(InputError):
    """A solver's answer failed a check that holds in exact arithmetic: it is refused."""


def noise_floor(sill: float) -> float:
    """Smallest noise variance (degC^2) a reading is fused with: ``JITTER * sill``."""
    return JITTER * sill


def effective_noise(noise_var: Array, nugget: float, floor: float) -> Array:
    """Noise variances ``(n,)`` the solvers use: ``max(sigma_n^2 + nugget, floor)``."""
    return np.maximum(np.asarray(noise_var, dtype=float) + nugget, floor)


def floor_note(noise_std: float, nugget: float, floor: float, reason: str) -> str | None:
    """The line to print when readings of ``noise_std`` (degC) are fused at ``floor``
    (degC^2) rather than at their own variance; ``reason`` says why the floor is there."""
    if noise_std**2 + nugget >= floor:
        return None
    return (
        f"noise floor: readings are fused with noise_std {math.sqrt(max(floor - nugget, 0)):.3g}"
        f" degC, not [sensor] noise_std = {noise_std:.3g} degC ({reason})"
    )


def dense_reason() -> str:
    """Why the dense solver has a floor (for :func:`floor_note`)."""
    return (
        f"below {JITTER:g} x [field] sill the readings' covariance cannot be factorised "
        f"accurately in double precision"
    )


def spectral_reason(kernel_error: float) -> str:
    """Why the spectral solver's floor is its kernel error (for :func:`floor_note`)."""
    return (
        f"the spectral solver's kernel error, {kernel_error:.2g} x [field] sill, bounds the "
        f"noise it resolves to {SPECTRAL_FLOOR:g} of it; set [solver] method = 'dense' to "
        f"fuse at {JITTER:g} x sill"
    )


def cholesky(S: Array, r: Array, what: str, fix: str = FIX) -> Array:
    """Lower Cholesky factor of ``S``, whose pivots must be at least ``r`` (see module);
    ``what`` names the solver and ``fix`` what a refusal suggests."""
    try:
        L = np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        raise NumericalError(
            f"{what}: the readings' covariance is not positive definite in double precision; {fix}"
        ) from None
    check_pivots(np.diag(L), r, what, fix)
    return np.asarray(L, dtype=np.float64)


def check_pivots(diag: Array, r: Array, what: str, fix: str = FIX) -> None:
    """Refuse a factor whose pivots ``diag**2`` fall below half the noise variances ``r``.

    In exact arithmetic each pivot is a conditional variance ``Var(v_i | v_<i) >= r_i``.
    """
    bad = ~(diag**2 >= 0.5 * r)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise NumericalError(
            f"{what}: pivot {i} of the readings' Cholesky factor is {float(diag[i]) ** 2:.3g}, "
            f"below the reading's noise variance {float(r[i]):.3g} degC^2 (rounding); {fix}"
        )


def check_weight_variances(diag: Array, what: str) -> None:
    """Refuse spectral weights whose posterior variances leave ``[0, 1]``."""
    if not np.all((diag >= -_SLACK) & (diag <= 1.0 + _SLACK)):
        lo, hi = float(np.min(diag)), float(np.max(diag))
        raise NumericalError(
            f"{what}: posterior variances of the spectral weights span [{lo:.3g}, {hi:.3g}], "
            f"outside the prior's [0, 1] (rounding); {SPECTRAL_FIX}"
        )


def check_terms(
    ku: Array,
    k1: Array,
    var: Array | None,
    sill: float,
    uu: float,
    oo: float,
    fix: str = FIX,
    var_slack: float = 1e-6,
) -> None:
    """Refuse map terms that break the Cauchy-Schwarz bounds (see the module docstring).

    ``ku = k' C^-1 u``, ``k1 = k' C^-1 1`` and ``var = K(0) - k' C^-1 k`` at some points;
    ``uu``, ``oo`` the summary's ``u' C^-1 u`` and ``1' C^-1 1`` (``nan`` uu: no values);
    ``fix`` what the refusal suggests; ``var`` may fall below zero by ``var_slack * sill``
    (rounding; the local solver passes its tables' stated error).
    """
    top = 1.25 * sill  # the spectral kernel may exceed K(0) by its tolerance ([solver], <= 0.1)
    checks = [("k' C^-1 1", k1, math.sqrt(top * max(oo, 0.0)))]
    if math.isfinite(uu):
        checks.append(("k' C^-1 u", ku, math.sqrt(top * max(uu, 0.0))))
    for name, t, bound in checks:
        worst = float(np.max(np.abs(t))) if t.size else 0.0
        if not worst <= bound * (1.0 + _SLACK) + 1e-12 * math.sqrt(top):
            raise NumericalError(
                f"posterior mean: |{name}| reaches {worst:.3g}, above its exact bound "
                f"{bound:.3g} (rounding); {fix}"
            )
    if var is not None and var.size and not float(np.min(var)) >= -var_slack * sill:
        raise NumericalError(
            f"posterior variance: reaches {float(np.min(var)):.3g} degC^2 < 0 (rounding); {fix}"
        )


def check_level(uu: float, u1: float, oo: float, fix: str = FIX) -> None:
    """Refuse a GLS mean ``u1 / oo`` beyond ``sqrt(uu / oo)`` or from a non-positive ``oo``."""
    if not (oo > 0 and math.isfinite(oo) and math.isfinite(u1)):
        raise NumericalError(
            f"mean level: the GLS normal equation (1' C^-1 1) beta = 1' C^-1 u has "
            f"1' C^-1 1 = {oo:.3g}; {fix}, or give the mean a finite [field] mean_std"
        )
    if abs(u1 / oo) > math.sqrt(max(uu, 0.0) / oo) * (1.0 + _SLACK) + 1e-300:
        raise NumericalError(
            f"mean level: the GLS estimate {u1 / oo:.6g} degC from the prior mean breaks its "
            f"exact bound {math.sqrt(max(uu, 0.0) / oo):.3g} (rounding); {fix}"
        )
