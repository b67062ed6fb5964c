"""Static placement by lazy greedy MI (Krause, Singh & Guestrin 2008) against brute force."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fieldsense.geometry.area import Area
from fieldsense.geometry.poses import Poses
from fieldsense.gp.covariance import Gaussian
from fieldsense.gp.posterior import Posterior
from fieldsense.gp.prior import make_prior
from fieldsense.planning.lattice import lattice_points
from fieldsense.planning.placement import candidate_covariance, place
from fieldsense.sensing.readings import Readings, observe
from fieldsense.sensing.sensors import InfraredSensor

MODEL = Gaussian(sill=36.0, range=0.646)  # the paper's fitted model (Section V)
SENSOR = InfraredSensor(noise_std=0.5)  # DESIGN section 9 defaults
AREA = Area(size=(2.0, 2.0), resolution=0.1, flight_region=((0.2, 0.2), (1.8, 1.8)))


def _problem(method: str = "dense") -> tuple[Posterior, Poses, Readings]:
    poses = Poses.nadir(lattice_points(AREA, 0.25), 1.8)
    readings = observe(SENSOR, poses)
    prior = make_prior(MODEL, [-0.2, -0.2], [2.2, 2.2], method=method)
    return prior, poses, readings


def _brute_gain(cov: np.ndarray, chosen: list[int], y: int, criterion: str) -> float:
    """H(y | A) - H(y | V minus (A u y)) from log-determinants (Krause et al., Eq. 6)."""

    def h(given: list[int]) -> float:
        both = [*given, y]
        ld = np.linalg.slogdet(cov[np.ix_(both, both)])[1]
        return float(
            0.5 * (ld - (np.linalg.slogdet(cov[np.ix_(given, given)])[1] if given else 0.0))
        )

    rest = [i for i in range(cov.shape[0]) if i not in chosen and i != y]
    return h(chosen) - (h(rest) if criterion == "mi" else 0.0)


@pytest.mark.parametrize("criterion", ["mi", "entropy"])
@pytest.mark.parametrize("method", ["dense", "spectral"])
def test_lazy_greedy_equals_plain_greedy_by_log_determinants(criterion: str, method: str) -> None:
    """Oracle: the plain greedy algorithm evaluating every candidate by brute-force
    log-determinants: each lazy pick is the lowest-index candidate within the 1e-6 nats
    tie window of the best brute-force gain (the symmetric lattice has exact ties), and
    reports its gain to 1e-8 nats."""
    prior, poses, readings = _problem(method)
    result = place(prior, poses, readings, 6, criterion)  # type: ignore[arg-type]
    cov = candidate_covariance(prior, readings)
    chosen: list[int] = []
    for k in range(6):
        gains = {
            y: _brute_gain(cov, chosen, y, criterion) for y in range(len(poses)) if y not in chosen
        }
        pick = int(result.indices[k])
        best = max(gains.values())
        # the pick is the lowest index within TIE_NATS (1e-6 nats) of the best
        assert pick == min(y for y, g in gains.items() if g >= best - 1e-6)
        assert result.gains[k] == pytest.approx(gains[pick], abs=1e-8)
        chosen.append(pick)
    assert result.evaluations < 6 * len(poses)  # lazy evaluation saved work


def test_mutual_information_reached_is_i_of_a_and_the_rest() -> None:
    """sum of greedy gains telescopes to I(A; V minus A) =
    1/2 (log|S_AA| + log|S_UU| - log|S_VV|) (Krause et al., Sec. 4)."""
    prior, poses, readings = _problem()
    result = place(prior, poses, readings, 5)
    cov = candidate_covariance(prior, readings)
    a = list(result.indices)
    u = [i for i in range(len(poses)) if i not in a]

    def ld(idx: list[int]) -> float:
        return float(np.linalg.slogdet(cov[np.ix_(idx, idx)])[1])

    mi = 0.5 * (ld(a) + ld(u) - ld(list(range(len(poses)))))
    assert result.mutual_information == pytest.approx(mi, rel=1e-8)


def test_mi_placement_keeps_further_from_the_border_than_entropy() -> None:
    """Krause et al. (Sec. 3): entropy places sensors along the borders, MI does not."""
    prior, poses, readings = _problem("spectral")

    def border_distance(idx: np.ndarray) -> float:
        xy = poses.position[idx, :2]
        return float(np.mean(np.minimum(xy, 2.0 - xy).min(axis=1)))

    mi = place(prior, poses, readings, 8, "mi")
    ent = place(prior, poses, readings, 8, "entropy")
    assert border_distance(mi.indices) > border_distance(ent.indices)


def test_gains_are_positive_and_decreasing() -> None:
    """Submodularity (Krause et al., Lemma 4) makes successive greedy gains non-increasing."""
    prior, poses, readings = _problem("spectral")
    result = place(prior, poses, readings, 10)
    assert np.all(result.gains > 0)
    assert np.all(np.diff(result.gains) <= 1e-9)
    assert math.isclose(result.mutual_information, float(result.gains.sum()))


def test_bad_count_is_refused() -> None:
    prior, poses, readings = _problem("spectral")
    with pytest.raises(ValueError, match="cannot place"):
        place(prior, poses, readings, len(poses) + 1)


def test_solvers_agree_on_the_placement_despite_symmetric_ties() -> None:
    """The exact and the spectral solver differ by rounding-level amounts (1e-6 of the
    sill); with the tie window their greedy placements on a symmetric lattice coincide."""
    dense = place(*_problem("dense"), 8)
    spectral = place(*_problem("spectral"), 8)
    np.testing.assert_array_equal(dense.indices, spectral.indices)
