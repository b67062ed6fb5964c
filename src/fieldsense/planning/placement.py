"""Static-node placement by lazy greedy mutual information (DESIGN section 6; Krause,
Singh & Guestrin, JMLR 2008, Algorithm 1 with lazy evaluations).

Over a finite set ``V`` of candidate poses, greedily add the ``y`` maximising

    delta(y | A) = H(y | A) - H(y | V \\ (A u y))

with the covariances of readings from Eq. 7. ``sum(delta)`` telescopes to the objective
``I(A; V \\ A)``, reported as the MI reached. The two conditional variances are
maintained exactly:

* ``Var(y | A)``: Cholesky factor of ``Sigma_AA``, one row per selected node, evaluated
  lazily for the candidates that reach the top of the priority queue;
* ``Var(y | V \\ (A u y)) = 1 / P_yy`` with ``P = Sigma_UU^-1`` for the unselected set
  ``U = V \\ A``; removing a selected ``a`` from ``U`` is the rank-one Schur downdate
  ``P <- P - P[:, a] P[a, :] / P_aa``.

Because ``delta`` is submodular (Krause et al., Sec. 5), a stale value is an upper bound,
and the lazy queue picks the same nodes as the plain greedy algorithm (tested).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import solve_triangular

from fieldsense._typing import Array, Progress
from fieldsense.geometry.poses import Poses
from fieldsense.gp.numerics import effective_noise
from fieldsense.gp.posterior import Posterior
from fieldsense.planning.information import TIE_NATS
from fieldsense.sensing.readings import Readings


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
        Criterion evaluations made (lazy greedy makes far fewer than ``k |V|``).
    """

    indices: NDArray[np.intp]
    poses: Poses
    gains: Array
    mutual_information: float
    evaluations: int


def candidate_covariance(prior: Posterior, candidates: Readings) -> Array:
    """Covariance of the candidate readings, noise and nugget included (Eq. 7), at the
    solver's noise floor like every fused reading (:mod:`fieldsense.gp.numerics`)."""
    cov = prior.covariance(candidates.footprint)
    cov[np.diag_indices_from(cov)] += effective_noise(
        candidates.noise_var, prior.model.nugget, prior.noise_floor()
    )
    return 0.5 * (cov + cov.T)


def place(
    prior: Posterior,
    poses: Poses,
    candidates: Readings,
    count: int,
    criterion: Literal["mi", "entropy"] = "mi",
    progress: Progress | None = None,
) -> Placement:
    """Choose ``count`` of the candidate ``poses`` (whose readings are ``candidates``);
    ``progress(nodes placed, count)`` after each node.

    Gains within :data:`~fieldsense.planning.information.TIE_NATS` of the best are ties, broken
    to the
    lowest candidate index (candidates are ordered row by row from the lowest y, then x):
    the rule of the planners, and one that rounding noise cannot flip on a symmetric
    lattice.
    """
    if not 0 <= count <= len(poses):
        raise ValueError(f"cannot place {count} nodes among {len(poses)} candidates")
    cov = candidate_covariance(prior, candidates)
    n = cov.shape[0]
    prec = np.asarray(np.linalg.inv(cov) if criterion == "mi" else np.zeros((n, n)), np.float64)
    chosen: list[int] = []
    chol = np.zeros((0, 0))
    gains: list[float] = []
    heap = [(-math.inf, i, -1) for i in range(n)]  # (-bound, index, round evaluated)
    heapq.heapify(heap)
    evaluations = 0

    def gain(y: int) -> float:
        var_a = cov[y, y]
        if chosen:
            w = solve_triangular(chol, cov[chosen, y], lower=True)
            var_a -= float(w @ w)
        if criterion == "entropy":
            return 0.5 * math.log(var_a)
        return 0.5 * (math.log(var_a) + math.log(prec[y, y]))

    while len(chosen) < count:
        neg, y, stamp = heapq.heappop(heap)
        if stamp != len(chosen):
            evaluations += 1
            heapq.heappush(heap, (-gain(y), y, len(chosen)))
            continue
        # y has the largest fresh gain: gather every candidate within TIE_NATS of it
        tied = [(y, -neg)]
        while heap and -heap[0][0] >= -neg - TIE_NATS:
            neg2, y2, stamp2 = heapq.heappop(heap)
            if stamp2 != len(chosen):
                evaluations += 1
                heapq.heappush(heap, (-gain(y2), y2, len(chosen)))
            else:
                tied.append((y2, -neg2))
        pick, value = min(tied)  # the lowest index among the ties
        for other, g in tied:
            if other != pick:
                heapq.heappush(heap, (-g, other, len(chosen)))
        chosen, chol = _select(cov, chosen, chol, pick)
        if criterion == "mi":
            prec = _remove(prec, pick)
        gains.append(value)
        if progress is not None:
            progress(len(chosen), count)
    idx = np.array(chosen, dtype=np.intp)
    return Placement(idx, poses[idx], np.array(gains), float(np.sum(gains)), evaluations)


def _select(cov: Array, chosen: list[int], chol: Array, y: int) -> tuple[list[int], Array]:
    """Append ``y`` to the selection and one row to the Cholesky factor of ``Sigma_AA``."""
    k = len(chosen)
    row = solve_triangular(chol, cov[chosen, y], lower=True) if k else np.zeros(0)
    diag = math.sqrt(max(cov[y, y] - float(row @ row), 1e-300))
    out = np.zeros((k + 1, k + 1))
    out[:k, :k] = chol
    out[k, :k] = row
    out[k, k] = diag
    return [*chosen, y], out


def _remove(prec: Array, a: int) -> Array:
    """Precision of ``U \\ a`` from that of ``U`` (kept full-size, rows of ``V \\ U`` zero)."""
    col = prec[:, a].copy()
    out = prec - np.outer(col, col) / col[a]
    out[a, :] = 0.0
    out[:, a] = 0.0
    return np.asarray(out, dtype=np.float64)
