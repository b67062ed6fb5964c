"""Static placement by greedy MI (Krause, Singh & Guestrin 2008) against the plain greedy
algorithm written from the definition of the criterion, for every kernel."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fieldsense.geometry.area import Area
from fieldsense.geometry.poses import Poses
from fieldsense.gp.covariance import MODELS, Gaussian, make_model
from fieldsense.gp.dense import DensePosterior, footprint_covariance
from fieldsense.gp.posterior import Posterior
from fieldsense.gp.prior import make_prior
from fieldsense.planning.candidates import LatticeCovariance, MatrixCovariance, find_grid
from fieldsense.planning.lattice import lattice_points
from fieldsense.planning.placement import Method, candidate_covariance, describe, place
from fieldsense.sensing.readings import Readings, observe
from fieldsense.sensing.sensors import InfraredSensor, PointSensor

MODEL = Gaussian(sill=36.0, range=0.646)  # the paper's fitted model (Section V)
SENSOR = InfraredSensor(noise_std=0.5)  # DESIGN section 9 defaults
AREA = Area(size=(2.0, 2.0), resolution=0.1, flight_region=((0.2, 0.2), (1.8, 1.8)))
KERNELS = sorted(MODELS)


def _problem(method: str = "dense") -> tuple[Posterior, Poses, Readings]:
    poses = Poses.nadir(lattice_points(AREA, 0.25), 1.8)
    readings = observe(SENSOR, poses)
    prior = make_prior(MODEL, [-0.2, -0.2], [2.2, 2.2], method=method)
    return prior, poses, readings


def _lattice(
    nx: int, ny: int, sensor: InfraredSensor | PointSensor = SENSOR, dy: float = 0.3
) -> Readings:
    """Nadir readings at 1.8 m on an ``nx x ny`` lattice 0.3 m (``dy`` in y) apart, row by
    row from y = 0."""
    xx, yy = np.meshgrid(0.3 * np.arange(nx), dy * np.arange(ny))
    return observe(sensor, Poses.nadir(np.column_stack([xx.ravel(), yy.ravel()]), 1.8))


def _cov(model: object, readings: Readings) -> np.ndarray:
    """Eq. 7 plus the noise, from the kernel at every pair of quadrature nodes."""
    s = footprint_covariance(model, readings.footprint, readings.footprint)  # type: ignore[arg-type]
    s[np.diag_indices_from(s)] += readings.noise_var + model.nugget  # type: ignore[attr-defined]
    return s


def _conditional_variance(cov: np.ndarray, y: int, given: list[int]) -> float:
    """Var(y | given) = S_yy - S_yB S_BB^-1 S_By (the Gaussian conditional, by a solve)."""
    if not given:
        return float(cov[y, y])
    sb = cov[np.ix_(given, given)]
    return float(cov[y, y] - cov[y, given] @ np.linalg.solve(sb, cov[given, y]))


def plain_greedy(
    cov: np.ndarray, count: int, criterion: str = "mi"
) -> tuple[list[int], list[float]]:
    """Oracle, from the definition (Krause et al., Eq. 6 and Algorithm 1): at each step every
    unselected y gets delta = 1/2 log Var(y | A) - 1/2 log Var(y | V minus (A u y)) (the
    second term dropped for entropy), each variance by its own solve; the pick is the lowest
    index within 1e-6 nats of the best (fieldsense.planning.information.TIE_NATS)."""
    n = cov.shape[0]
    chosen: list[int] = []
    gains: list[float] = []
    for _ in range(count):
        delta = {}
        for y in range(n):
            if y in chosen:
                continue
            rest = [i for i in range(n) if i not in chosen and i != y]
            g = 0.5 * math.log(_conditional_variance(cov, y, chosen))
            if criterion == "mi":
                g -= 0.5 * math.log(_conditional_variance(cov, y, rest))
            delta[y] = g
        top = max(delta.values())
        pick = min(y for y, g in delta.items() if g >= top - 1e-6)
        chosen.append(pick)
        gains.append(delta[pick])
    return chosen, gains


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize(("nx", "ny", "dy"), [(5, 4, 0.3), (6, 7, 0.3), (6, 5, 0.25), (1, 5, 0.3)])
def test_lattice_covariance_equals_the_dense_matrix_and_its_inverse(
    kernel: str, nx: int, ny: int, dy: float
) -> None:
    """Oracle: Eq. 7 from the kernel at every pair of quadrature nodes, numpy's inverse and
    log-determinant; the mirror-symmetric blocks are exact, so agreement is to rounding
    (1e-10 relative). Equal steps use the x-y exchange symmetry of the table, unequal ones
    and single rows do not."""
    model = make_model(kernel, 36.0, 0.6)
    readings = _lattice(nx, ny, dy=dy)
    grid, why = find_grid(readings.footprint, readings.noise_var)
    assert grid is not None, why
    assert grid.swap == (nx > 1 and dy == 0.3)
    lat = LatticeCovariance(model, readings.footprint, readings.noise_var, grid)
    s = _cov(model, readings)
    p = np.linalg.inv(s)
    top, ptop = float(np.abs(s).max()), float(np.abs(p).max())
    assert np.abs(lat.diagonal() - np.diag(s)).max() <= 1e-12 * top
    assert np.abs(lat.precision_diagonal() - np.diag(p)).max() <= 1e-10 * ptop
    for a in range(len(readings)):
        assert np.abs(lat.column(a) - s[:, a]).max() <= 1e-12 * top
        assert np.abs(lat.precision_column(a) - p[:, a]).max() <= 1e-10 * ptop
    assert lat.logdet() == pytest.approx(np.linalg.slogdet(s)[1], rel=1e-12)
    mat = MatrixCovariance(s.copy(), readings.noise_var)
    assert np.abs(mat.precision_diagonal() - np.diag(p)).max() <= 1e-10 * ptop
    assert np.abs(mat.precision_column(3) - p[:, 3]).max() <= 1e-10 * ptop


def test_lattices_that_do_not_qualify_are_recognised() -> None:
    """The lattice form needs translates of one mirror-symmetric footprint filling a full
    lattice, with equal noise; anything else takes the matrix form."""
    full = _lattice(4, 3)
    assert find_grid(full.footprint, full.noise_var)[0] is not None
    gap = full[np.arange(1, len(full))]  # one lattice point missing
    assert "full lattice" in find_grid(gap.footprint, gap.noise_var)[1]
    odd = _lattice(4, 3, InfraredSensor(n_phi=7))  # 7 azimuths: no mirror line in x
    assert "mirror" in find_grid(odd.footprint, odd.noise_var)[1]
    noisy = Readings(full.footprint, full.noise_var * np.linspace(1, 2, len(full)))
    assert "noise" in find_grid(noisy.footprint, noisy.noise_var)[1]
    moved = Readings(full.footprint, full.noise_var)
    pts = moved.footprint.points.copy()
    pts[5, :, 0] += 0.01  # one candidate off the lattice
    off = observe(SENSOR, Poses.nadir(pts.mean(axis=1), 1.8))
    assert find_grid(off.footprint, off.noise_var)[0] is None


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("method", ["lattice", "matrix"])
def test_layout_equals_the_plain_greedy_for_every_kernel(kernel: str, method: str) -> None:
    """Oracle: :func:`plain_greedy` on Eq. 7's matrix. Same picks (ties included), gains to
    1e-9 nats, over a 7 x 6 lattice (an odd and an even axis) and 6 nodes."""
    model = make_model(kernel, 36.0, 0.6)
    readings = _lattice(7, 6)
    poses = Poses.nadir(readings.footprint.centres(), 1.8)
    result = place(DensePosterior(model), poses, readings, 6, method=method)  # type: ignore[arg-type]
    chosen, gains = plain_greedy(_cov(model, readings), 6)
    assert result.indices.tolist() == chosen
    np.testing.assert_allclose(result.gains, gains, rtol=0, atol=1e-9)
    assert result.evaluations == sum(42 - k for k in range(6))
    assert ("lattice" in result.method) == (method == "lattice")


@pytest.mark.parametrize("criterion", ["mi", "entropy"])
def test_spectral_variant_equals_the_plain_greedy_on_its_own_covariance(criterion: str) -> None:
    """``method="matrix"`` on a spectral prior places by the spectral covariance: the plain
    greedy on that matrix picks the same nodes with the same gains (1e-9 nats)."""
    prior, poses, readings = _problem("spectral")
    result = place(prior, poses, readings, 6, criterion, method="matrix")  # type: ignore[arg-type]
    chosen, gains = plain_greedy(candidate_covariance(prior, readings), 6, criterion)
    assert result.indices.tolist() == chosen
    np.testing.assert_allclose(result.gains, gains, rtol=0, atol=1e-9)
    assert "spectral" in result.method


def test_exact_ties_go_to_the_lowest_index() -> None:
    """On a 6 x 6 lattice the four central candidates are images of one another under the
    lattice's mirrors, so their first gains are equal (to rounding, checked by the oracle);
    the first pick is the lowest of them, index 2 * 6 + 2 = 14, by both methods, every time."""
    readings = _lattice(6, 6)
    cov = _cov(MODEL, readings)
    centre = [14, 15, 20, 21]
    first = [
        0.5 * math.log(cov[y, y] / _conditional_variance(cov, y, [i for i in range(36) if i != y]))
        for y in centre
    ]
    assert max(first) - min(first) <= 1e-9
    poses = Poses.nadir(readings.footprint.centres(), 1.8)
    methods: list[Method] = ["lattice", "matrix", "lattice"]
    picks = {
        int(place(DensePosterior(MODEL), poses, readings, 1, method=m).indices[0]) for m in methods
    }
    assert picks == {14}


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


def test_progress_reports_each_node() -> None:
    prior, poses, readings = _problem()
    calls: list[tuple[int, int]] = []
    place(prior, poses, readings, 4, progress=lambda d, t: calls.append((d, t)))
    assert calls == [(k, 4) for k in range(1, 5)]


def test_bad_count_and_inapplicable_lattice_are_refused() -> None:
    prior, poses, readings = _problem("spectral")
    with pytest.raises(ValueError, match="cannot place"):
        place(prior, poses, readings, len(poses) + 1)
    conditioned = DensePosterior(MODEL).condition(readings[np.arange(2)])
    with pytest.raises(ValueError, match="conditioned"):
        place(conditioned, poses, readings, 2, method="lattice")
    # auto falls back to the conditioned posterior's matrix, and says so
    assert "dense solver's covariance matrix" in describe(conditioned, readings)
    assert "lattice" in describe(prior, readings)


def test_solvers_agree_on_the_placement_despite_symmetric_ties() -> None:
    """The exact and the spectral solver's matrices differ by rounding-level amounts (1e-6
    of the sill); with the tie window their greedy placements on a symmetric lattice
    coincide."""
    dense = place(*_problem("dense"), 8, method="matrix")
    spectral = place(*_problem("spectral"), 8, method="matrix")
    np.testing.assert_array_equal(dense.indices, spectral.indices)
