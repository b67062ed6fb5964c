"""Static-node placement by greedy mutual information (DESIGN section 6; Krause, Singh &
Guestrin, JMLR 2008, Algorithm 1).

Over a finite set ``V`` of candidate poses, greedily add the ``y`` maximising

    delta(y | A) = H(y | A) - H(y | V \\ (A u y))                    (Krause et al., Eq. 6)

with the covariances of readings from Eq. 7. ``sum(delta)`` telescopes to the objective
``I(A; V \\ A)``, reported as the MI reached. Every candidate is evaluated at every step
(the plain greedy algorithm, no lazy bounds), each in ``O(1)`` from two conditional
variances kept exactly for all candidates by rank-one updates:

* ``Var(y | A)``: with ``c = (S[:, a] - C C[a]') / sqrt(Var(a | A))`` the new column of the
  whitened cross-covariances ``C = S_VA L_AA^-T``, ``Var(y | A u a) = Var(y | A) - c_y^2``;
* ``Var(y | V \\ (A u y)) = 1 / P_yy`` with ``P = S_UU^-1`` on the unselected ``U = V \\ A``
  (Schur complement); removing ``a`` from ``U`` is the rank-one downdate
  ``P <- P - P[:, a] P[a, :] / P_aa``, kept as ``P = S^-1 - W W'``, so a step needs one
  column of ``S^-1`` and ``O(n k)`` work.

The columns and diagonals of ``S`` and ``S^-1`` come from
:mod:`fieldsense.planning.candidates`: exact and ``n^3 / 24`` flops for candidates on a
lattice (``method="lattice"``), or from the prior's covariance matrix of the candidates
(``method="matrix"``: the dense solver's is exact, the spectral solver's has its rank). In
exact arithmetic both variances are at least the reading's noise variance; a value below
half of it is refused as rounding (:class:`~fieldsense.gp.numerics.NumericalError`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from fieldsense._typing import Array, Progress
from fieldsense.geometry.poses import Poses
from fieldsense.gp.numerics import FIX, NumericalError, effective_noise, noise_floor
from fieldsense.gp.posterior import Posterior
from fieldsense.planning.candidates import Grid, LatticeCovariance, MatrixCovariance, find_grid
from fieldsense.planning.information import best
from fieldsense.sensing.readings import Readings

Method = Literal["auto", "lattice", "matrix"]


@dataclass(frozen=True)
class Placement:
    """Selected static nodes, in the order chosen.

    Attributes
    ----------
    indices
        ``(k,)`` indices into the candidate set.
    poses
        The selected poses.
    gains
        ``(k,)`` gain of each selection (nats).
    mutual_information
        ``I(A; V \\ A)`` reached (nats) for ``mi``; for ``entropy`` the joint entropy gain.
    evaluations
        Criterion evaluations made (``sum_k (|V| - k)``: every candidate at every step).
    method
        How the candidates' covariance was computed (:func:`describe`).
    """

    indices: NDArray[np.intp]
    poses: Poses
    gains: Array
    mutual_information: float
    evaluations: int
    method: str = ""


def candidate_covariance(prior: Posterior, candidates: Readings) -> Array:
    """Covariance of the candidate readings, noise and nugget included (Eq. 7), at the
    solver's noise floor like every fused reading (:mod:`fieldsense.gp.numerics`)."""
    cov = prior.covariance(candidates.footprint)
    cov[np.diag_indices_from(cov)] += effective_noise(
        candidates.noise_var, prior.model.nugget, prior.noise_floor()
    )
    return 0.5 * (cov + cov.T)


def _lattice(
    prior: Posterior, candidates: Readings, method: Method
) -> tuple[Grid | None, str, Array]:
    """The candidates' lattice when the lattice form applies (else ``None`` and why not),
    and the noise variances it fuses them with (the exact kernel's floor)."""
    noise = effective_noise(candidates.noise_var, prior.model.nugget, noise_floor(prior.model.sill))
    if method == "matrix":
        return None, "method 'matrix'", noise
    grid, why = find_grid(candidates.footprint, noise)
    if len(prior):
        grid, why = None, "the prior is conditioned on readings"
    elif not prior.stationary:
        grid, why = None, "the field is nonstationary ([field] amplitude)"
    if grid is None and method == "lattice":
        raise ValueError(f"placement method 'lattice' does not apply: {why}")
    return grid, why, noise


def describe(prior: Posterior, candidates: Readings, method: Method = "auto") -> str:
    """One line saying how :func:`place` computes the candidates' covariance (the command
    line prints it before the work)."""
    grid, why, _ = _lattice(prior, candidates, method)
    head = f"placement over {len(candidates):,} candidates"
    if grid is not None:
        return f"{head}: the kernel's covariance, {why}"
    basis = getattr(prior, "basis", None)
    if basis is None:
        return f"{head}: the dense solver's covariance matrix, exact ({why})"
    note = (
        ", below the candidates': layouts may differ from exact ones"
        if basis.size < len(candidates)
        else ""
    )
    return f"{head}: the spectral solver's covariance matrix, rank {basis.size}{note} ({why})"


def _structure(
    prior: Posterior, candidates: Readings, method: Method, precision: bool
) -> LatticeCovariance | MatrixCovariance:
    """The candidates' covariance in the form ``method`` asks for, factorised if needed."""
    grid, _, noise = _lattice(prior, candidates, method)
    cov: LatticeCovariance | MatrixCovariance
    if grid is not None:
        cov = LatticeCovariance(prior.model, candidates.footprint, noise, grid)
    else:
        noise = effective_noise(candidates.noise_var, prior.model.nugget, prior.noise_floor())
        cov = MatrixCovariance(candidate_covariance(prior, candidates), noise)
    if precision:
        cov.factorise()
    return cov


def place(
    prior: Posterior,
    poses: Poses,
    candidates: Readings,
    count: int,
    criterion: Literal["mi", "entropy"] = "mi",
    progress: Progress | None = None,
    method: Method = "auto",
) -> Placement:
    """Choose ``count`` of the candidate ``poses`` (whose readings are ``candidates``);
    ``progress(nodes placed, count)`` after each node.

    ``method``: ``"lattice"`` computes the candidates' covariance exactly from the kernel in
    the mirror-symmetric blocks of :class:`~fieldsense.planning.candidates.LatticeCovariance`
    (an unconditioned prior and candidates on a full lattice, else refused); ``"matrix"``
    takes the prior's covariance matrix of the candidates (its solver's: exact for the
    dense solver, of the basis' rank for the spectral one); ``"auto"`` the first when it
    applies, else the second.

    Gains within :data:`~fieldsense.planning.information.TIE_NATS` of the best are ties,
    broken to the lowest candidate index (candidates are ordered row by row from the lowest
    y, then x): the rule of the planners, and one that rounding noise cannot flip on a
    symmetric lattice.
    """
    if not 0 <= count <= len(poses) or len(poses) != len(candidates):
        raise ValueError(f"cannot place {count} nodes among {len(poses)} candidates")
    mi = criterion == "mi"
    what = describe(prior, candidates, method)
    cov = _structure(prior, candidates, method, mi)
    n = cov.n
    var_a = cov.diagonal()
    prec = cov.precision_diagonal() if mi else np.ones(n)
    whiten = np.zeros((n, count))  # C = S_VA L_AA^-T
    down = np.zeros((n, count))  # W, with S_UU^-1 = S^-1 - W W' on U
    free = np.ones(n, dtype=bool)
    chosen: list[int] = []
    gains: list[float] = []
    for k in range(count):
        _check(var_a, prec if mi else None, cov.noise, free)
        gain = np.full(n, -np.inf)
        gain[free] = 0.5 * (np.log(var_a[free]) + np.log(prec[free]))
        a = best(gain)
        chosen.append(a)
        gains.append(float(gain[a]))
        c = (cov.column(a) - whiten[:, :k] @ whiten[a, :k]) / math.sqrt(var_a[a])
        whiten[:, k] = c
        var_a = var_a - c * c
        if mi:
            p = cov.precision_column(a) - down[:, :k] @ down[a, :k]
            w = p / math.sqrt(p[a])
            down[:, k] = w
            prec = prec - w * w
        free[a] = False
        if progress is not None:
            progress(k + 1, count)
    idx = np.array(chosen, dtype=np.intp)
    evaluations = count * n - count * (count - 1) // 2
    return Placement(idx, poses[idx], np.array(gains), float(np.sum(gains)), evaluations, what)


def _check(var_a: Array, prec: Array | None, noise: Array, free: NDArray[np.bool_]) -> None:
    """Refuse conditional variances below half the noise variance (rounding; see module)."""
    checks = [(free & ~(var_a >= 0.5 * noise), "Var(y | A)", var_a)]
    if prec is not None:
        rest = 1.0 / np.where(prec > 0, prec, np.nan)
        checks.append((free & ~(rest >= 0.5 * noise), "Var(y | V \\ (A u y))", rest))
    for bad, name, value in checks:
        if np.any(bad):
            y = int(np.flatnonzero(bad)[0])
            raise NumericalError(
                f"placement: {name} of candidate {y} is {float(value[y]):.3g} degC^2, below "
                f"the reading's noise variance {float(noise[y]):.3g} (rounding); {FIX}"
            )
