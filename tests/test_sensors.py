"""Sensor models (fieldsense.sensing.sensors): footprints against Eqs. 1-3 from their definition.

The oracles are built here, independently of the code under test: the ray-to-ground
intersection, the frame around the facing direction, and the direction-space and
ground-plane integrals of DESIGN section 4, evaluated with scipy's adaptive quadrature.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate, optimize

from fieldsense.geometry.poses import Poses, euler_to_matrix, facing_from_attitude
from fieldsense.sensing.sensors import Footprint, InfraredSensor, PointSensor

HEIGHT = 1.8  # m: the paper's flight height (DESIGN section 1, [platform] height)
FOV = 10.0  # deg: Phidgets 1045 field of view (DESIGN section 1, [sensor] fov_deg)
SIGMA = 2.5  # deg: [sensor] sigma_deg default (DESIGN section 9, an assumption)
THETA_S = math.radians(FOV / 2)  # Eq. 1: FOV = 2 theta_s
XY = (1.3, 2.1)  # m: a point inside the 4 m x 4 m area (any point will do)
ORACLE_RTOL = 1e-9  # relative: dblquad asked for 1e-11; measured agreement is ~1e-15
DEFAULT_RTOL = 1e-8  # relative: default (6, 12) rule, measured 6e-11 (nadir), 1.4e-10 (20 deg)
GEOM = 1e-12  # m: rounding of ground coordinates of a few metres


def field(x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
    """A smooth analytic field (degC), the brief's: 30 + 3 sin(2x) cos(y) + x y."""
    return np.asarray(30.0 + 3.0 * np.sin(2 * x) * np.cos(y) + x * y)


def reading(fp: Footprint) -> np.ndarray:
    """Noise-free readings ``(n,)`` of :func:`field`: Eq. 3, ``sum_i w_i x_i``."""
    return np.asarray(np.sum(fp.weights * field(fp.points[..., 0], fp.points[..., 1]), axis=1))


def attitude_pose(
    roll_deg: float,
    pitch_deg: float,
    yaw_deg: float,
    xy: tuple[float, float] = XY,
    h: float = HEIGHT,
) -> Poses:
    """One pose at ``(xy, h)`` facing the body's down axis under a Z-Y-X attitude (DESIGN 2)."""
    rot = euler_to_matrix(*(math.radians(a) for a in (roll_deg, pitch_deg, yaw_deg)))
    return Poses(np.array([[*xy, h]]), facing_from_attitude(rot))


def tilt_deg(facing: np.ndarray) -> float:
    """Angle (deg) between a facing direction and nadir."""
    return math.degrees(math.acos(-facing[2] / np.linalg.norm(facing)))


# ------------------------------------------------------------------------ the oracles


def ground_hit(position: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """``(x, y)`` where the ray ``position + t direction`` (t > 0) meets z = 0."""
    assert direction[2] < 0, "the oracle's rays all point down"
    t = -position[2] / direction[2]
    return np.asarray((position + t * direction)[:2])


def direction_oracle(position: np.ndarray, facing: np.ndarray, fov: float, sigma: float) -> float:
    """DESIGN section 4, direction space::

        v = int int N(theta; 0, sigma_s) x(g(theta, phi)) sin(theta) dtheta dphi
            / int int N(theta; 0, sigma_s) sin(theta) dtheta dphi,   theta <= theta_s

    with its own frame around ``facing`` (e1 = f x east, unlike the sensor's) and its own ray
    intersection; the azimuth origin does not matter to the exact integral.
    """
    f = facing / np.linalg.norm(facing)
    e1 = np.cross(f, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(f, e1)
    theta_s, s = math.radians(fov / 2), math.radians(sigma)

    def psf(theta: float) -> float:  # Eq. 1 up to its constant, which cancels in the ratio
        return math.exp(-0.5 * (theta / s) ** 2) * math.sin(theta)

    def value(phi: float, theta: float) -> float:
        ray = math.cos(theta) * f + math.sin(theta) * (math.cos(phi) * e1 + math.sin(phi) * e2)
        x, y = ground_hit(position, ray)
        return psf(theta) * float(field(x, y))

    opts = {"epsabs": 0.0, "epsrel": 1e-11}
    num, _ = integrate.dblquad(value, 0.0, theta_s, 0.0, 2 * math.pi, **opts)
    den, _ = integrate.dblquad(lambda phi, th: psf(th), 0.0, theta_s, 0.0, 2 * math.pi, **opts)
    return float(num / den)


def ground_oracle(position: np.ndarray, facing: np.ndarray, fov: float, sigma: float) -> float:
    """DESIGN section 4, ground plane: ``d omega = cos(incidence) dA / distance^2``.

    Polar coordinates ``(rho, psi)`` on the ground around the axis' hit point ``c``; each
    azimuth runs out to the cone's edge ``theta(c + rho u) = theta_s`` (found by brentq), and
    ``cos(incidence) = z_s / distance`` for the horizontal ground. ``dA = rho drho dpsi``.
    """
    f = facing / np.linalg.norm(facing)
    c = ground_hit(position, f)
    theta_s, s = math.radians(fov / 2), math.radians(sigma)
    h = position[2]

    def theta(x: float, y: float) -> float:  # Eq. 2: angle between f and the ray to p
        ray = np.array([x - position[0], y - position[1], -h])
        return math.acos(min(1.0, float(ray @ f) / float(np.linalg.norm(ray))))

    def edge(psi: float) -> float:
        u = (math.cos(psi), math.sin(psi))
        root = optimize.brentq(
            lambda r: theta(c[0] + r * u[0], c[1] + r * u[1]) - theta_s, 0.0, 50 * h, xtol=1e-14
        )
        return float(root)

    def weight(rho: float, psi: float) -> float:
        x, y = c[0] + rho * math.cos(psi), c[1] + rho * math.sin(psi)
        dist = math.sqrt((x - position[0]) ** 2 + (y - position[1]) ** 2 + h * h)
        cos_inc = h / dist
        return float(math.exp(-0.5 * (theta(x, y) / s) ** 2) * cos_inc / dist**2 * rho)

    def xy(rho: float, psi: float) -> tuple[float, float]:
        return c[0] + rho * math.cos(psi), c[1] + rho * math.sin(psi)

    opts = {"epsabs": 0.0, "epsrel": 1e-11}
    num, _ = integrate.dblquad(
        lambda rho, psi: weight(rho, psi) * float(field(*xy(rho, psi))),
        0.0,
        2 * math.pi,
        0.0,
        edge,
        **opts,
    )
    den, _ = integrate.dblquad(weight, 0.0, 2 * math.pi, 0.0, edge, **opts)
    return float(num / den)


ORACLE_CASES = {
    # the brief's case: 20 deg roll from nadir, the paper's sensor
    "roll-20": (attitude_pose(20.0, 0.0, 0.0), FOV, SIGMA),
    # a compound attitude (tilt 38 deg) and a 40 deg field of view: "tilt and wide FOVs stay
    # right" (DESIGN section 4); the whole cone still meets the ground (38 + 20 < 90)
    "compound-wide": (attitude_pose(25.0, -30.0, 70.0), 40.0, 10.0),
    "nadir": (Poses.nadir([XY], HEIGHT), FOV, SIGMA),
}


@pytest.mark.parametrize(("poses", "fov", "sigma"), ORACLE_CASES.values(), ids=ORACLE_CASES)
def test_reading_equals_the_direction_space_integral(
    poses: Poses, fov: float, sigma: float
) -> None:
    expected = direction_oracle(poses.position[0], poses.facing[0], fov, sigma)
    fine = InfraredSensor(fov_deg=fov, sigma_deg=sigma, n_theta=12, n_phi=48)
    assert float(reading(fine.footprint(poses))[0]) == pytest.approx(expected, rel=ORACLE_RTOL)


@pytest.mark.parametrize(("poses", "fov", "sigma"), ORACLE_CASES.values(), ids=ORACLE_CASES)
def test_reading_equals_the_ground_plane_integral(poses: Poses, fov: float, sigma: float) -> None:
    # a second oracle, in ground coordinates, sharing nothing with the first but the field
    expected = ground_oracle(poses.position[0], poses.facing[0], fov, sigma)
    fine = InfraredSensor(fov_deg=fov, sigma_deg=sigma, n_theta=12, n_phi=48)
    assert float(reading(fine.footprint(poses))[0]) == pytest.approx(expected, rel=ORACLE_RTOL)


@pytest.mark.parametrize("case", ["nadir", "roll-20"])
def test_default_quadrature_has_converged(case: str) -> None:
    # the paper's sensor with the default rule (n_theta, n_phi) = (6, 12): within 1e-8 of the
    # integral, i.e. 3e-7 degC on a 32 degC reading, six orders below the 0.5 degC noise
    # ([sensor] noise_std); a (3, 6) rule misses by 1.4e-7 and would fail
    poses, fov, sigma = ORACLE_CASES[case]
    expected = direction_oracle(poses.position[0], poses.facing[0], fov, sigma)
    default = InfraredSensor()
    assert (default.n_theta, default.n_phi) == (6, 12)
    assert float(reading(default.footprint(poses))[0]) == pytest.approx(expected, rel=DEFAULT_RTOL)


# ------------------------------------------------------------------ footprint properties


def _mixed_poses() -> Poses:
    """Nadir and tilted poses (random Z-Y-X angles within 25 deg each) at random heights."""
    rng = np.random.default_rng(11)
    n = 8
    xy = rng.uniform(0.0, 4.0, size=(n, 2))  # the 4 m x 4 m area
    h = rng.uniform(0.5, 3.0, size=n)  # m: around the paper's 1.8 m
    rot = euler_to_matrix(*(np.radians(rng.uniform(-25.0, 25.0, size=n)) for _ in range(3)))
    tilted = Poses(np.column_stack([xy, h]), facing_from_attitude(rot))
    nadir = Poses(np.column_stack([xy, h]), np.tile([0.0, 0.0, -1.0], (n, 1)))
    return Poses.concat([nadir, tilted])


def test_weights_are_a_normalised_quadrature() -> None:
    poses = _mixed_poses()
    assert max(tilt_deg(f) for f in poses.facing) < 45.0  # the whole 10 deg cone sees ground
    fp = InfraredSensor().footprint(poses)
    assert fp.points.shape == (len(poses), 6 * 12, 2)
    assert fp.weights.shape == (len(poses), 6 * 12)
    assert np.all(fp.weights >= 0)
    np.testing.assert_allclose(fp.weights.sum(axis=1), 1.0, rtol=0, atol=1e-12)  # Eq. 3


def test_every_ground_point_is_inside_the_cone() -> None:
    # Eq. 2: theta_i, the angle between f_s and the ray from p_s to p_i, is <= theta_s
    poses = _mixed_poses()
    fp = InfraredSensor().footprint(poses)
    for p, f, pts in zip(poses.position, poses.facing, fp.points, strict=True):
        rays = np.column_stack([pts - p[:2], np.full(len(pts), -p[2])])
        cos = rays @ f / np.linalg.norm(rays, axis=1)
        assert np.all(np.arccos(np.clip(cos, -1, 1)) <= THETA_S + 1e-12)


@pytest.mark.parametrize("height", [0.5, HEIGHT, 3.0])  # m: low, the paper's, high
def test_nadir_footprint_is_the_disk_below(height: float) -> None:
    sensor = InfraredSensor()
    radius = height * math.tan(THETA_S)  # DESIGN section 4: the cone meets the ground
    assert sensor.footprint_radius(height) == pytest.approx(radius, rel=1e-15)
    xy = np.array([[0.4, 3.1], [2.0, 2.0]])
    fp = sensor.footprint(Poses.nadir(xy, height))
    dist = np.linalg.norm(fp.points - xy[:, None, :], axis=2)
    assert np.all(dist <= radius + GEOM)
    # and it fills the disk: the outermost of 6 Gauss-Legendre nodes in theta is at
    # (1 + 0.9325) theta_s / 2 = 0.966 theta_s, i.e. tan(0.966 theta_s) / tan(theta_s) = 0.966
    assert np.all(dist.max(axis=1) >= 0.96 * radius)
    # the centre of a nadir footprint is the point below (rotational symmetry)
    np.testing.assert_allclose(fp.centres(), xy, rtol=0, atol=GEOM)


def test_paper_footprint_radius() -> None:
    # 1.8 m tan(5 deg) = 0.1575 m: the paper's sensor at its flight height
    assert InfraredSensor().footprint_radius(HEIGHT) == pytest.approx(0.15748, abs=1e-5)
    assert PointSensor().footprint_radius(HEIGHT) == 0.0


def test_nadir_reading_of_a_linear_field_is_the_field_below() -> None:
    # the footprint is symmetric about the point below and weights sum to 1, so any linear
    # field is read exactly at that point (coefficients arbitrary)
    xy = np.array([[0.7, 1.9], [3.2, 0.4]])
    fp = InfraredSensor().footprint(Poses.nadir(xy, HEIGHT))
    linear = 30.0 + 2.0 * fp.points[..., 0] - 1.5 * fp.points[..., 1]
    expected = 30.0 + 2.0 * xy[:, 0] - 1.5 * xy[:, 1]
    np.testing.assert_allclose(np.sum(fp.weights * linear, axis=1), expected, rtol=1e-14)


def test_rolled_footprint_is_symmetric_about_the_tilt_plane() -> None:
    # a roll about x keeps f in the plane x = x_s; the cone, and so its footprint's centre,
    # is mirror-symmetric about it (to the quadrature's accuracy, DEFAULT_RTOL)
    poses = attitude_pose(20.0, 0.0, 0.0)
    f = poses.facing[0]
    np.testing.assert_allclose(f, [0.0, math.sin(math.radians(20)), -math.cos(math.radians(20))])
    centre = InfraredSensor().footprint(poses).centres()[0]
    assert centre[0] == pytest.approx(XY[0], abs=1e-9)


# ------------------------------------------------------------------------- point sensor


def test_point_sensor_reads_where_the_facing_ray_lands() -> None:
    sensor = PointSensor()
    nadir = sensor.footprint(Poses.nadir([XY, (3.0, 0.5)], HEIGHT))
    assert nadir.points.shape == (2, 1, 2)
    np.testing.assert_array_equal(nadir.weights, 1.0)
    np.testing.assert_allclose(nadir.points[:, 0], [XY, (3.0, 0.5)], rtol=0, atol=GEOM)
    # tilted: p_s + t f_s with t = -z_s / f_z (the oracle's intersection)
    for case in ("roll-20", "compound-wide"):
        poses = ORACLE_CASES[case][0]
        fp = sensor.footprint(poses)
        hit = ground_hit(poses.position[0], poses.facing[0])
        np.testing.assert_allclose(fp.points[0, 0], hit, rtol=0, atol=GEOM)
        assert float(reading(fp)[0]) == pytest.approx(float(field(*hit)), rel=1e-14)
    # roll 20 deg from 1.8 m lands 1.8 tan(20 deg) = 0.655 m north of the point below
    hit = sensor.footprint(ORACLE_CASES["roll-20"][0]).points[0, 0]
    assert hit[1] - XY[1] == pytest.approx(HEIGHT * math.tan(math.radians(20)), rel=1e-12)


def test_infrared_converges_to_the_point_sensor_as_the_cone_shrinks() -> None:
    # DESIGN section 4: "a point sensor is the limit sigma_s -> 0"; sigma_s shrinks with the
    # field of view (ratio 1/4, the default 2.5 / 10)
    poses = ORACLE_CASES["roll-20"][0]
    point = float(reading(PointSensor().footprint(poses))[0])

    def gap(fov: float) -> tuple[float, Footprint]:
        fp = InfraredSensor(fov_deg=fov, sigma_deg=fov / 4).footprint(poses)
        return abs(float(reading(fp)[0]) - point), fp

    g1, _ = gap(1.0)
    g01, fp01 = gap(0.1)
    # the error is O(theta_s^2): the cone is symmetric about its axis to first order, so the
    # gradient term cancels; a tenth of the cone leaves a hundredth of the gap (measured
    # 1.8e-4 and 1.8e-6 degC); 20 % of slack for the next order
    assert 0.8e-2 <= g01 / g1 <= 1.2e-2
    # and a rigorous first-order bound at 0.1 deg: |v - x(c)| <= max |grad x| max |p_i - c|,
    # with |grad x| <= sqrt((6 + |y|)^2 + (3 + |x|)^2) <= sqrt(9^2 + 6^2) for |x|, |y| <= 3 m
    hit = ground_hit(poses.position[0], poses.facing[0])
    assert np.all(np.abs(fp01.points) <= 3.0)
    spread = np.linalg.norm(fp01.points[0] - hit, axis=1).max()
    assert g01 <= math.hypot(9.0, 6.0) * spread
    # the footprint's extent: d(h tan alpha) / d alpha = h / cos^2 alpha per radian of cone
    # at alpha = 20 deg tilt, over theta_s = 0.05 deg; a factor 2 for the cone's other axis
    assert spread <= 2 * HEIGHT * math.radians(0.05) / math.cos(math.radians(20)) ** 2


# ---------------------------------------------------------------------------- refusals


@pytest.mark.parametrize("sensor", [InfraredSensor(), PointSensor()], ids=["infrared", "point"])
def test_sensor_facing_up_is_refused(sensor: InfraredSensor | PointSensor) -> None:
    up = Poses(np.array([[*XY, HEIGHT]]), np.array([[0.0, 0.0, 1.0]]))
    with pytest.raises(ValueError, match="does not meet the ground"):
        sensor.footprint(up)
    # reported by index in a batch: the second reading of two
    both = Poses.concat([Poses.nadir([XY], HEIGHT), up])
    with pytest.raises(ValueError, match="reading 1"):
        sensor.footprint(both)


def test_horizontal_point_sensor_is_refused() -> None:
    level = Poses(np.array([[*XY, HEIGHT]]), np.array([[1.0, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="does not meet the ground"):
        PointSensor().footprint(level)


def test_horizontal_infrared_sensor_keeps_only_the_directions_below_the_horizon() -> None:
    # sensors.py docstring: directions above the horizon see no field and are dropped, the
    # rest renormalised. A horizontal axis splits the symmetric node set in halves.
    level = Poses(np.array([[*XY, HEIGHT]]), np.array([[1.0, 0.0, 0.0]]))
    fp = InfraredSensor().footprint(level)
    kept = fp.weights[0] > 0
    assert kept.sum() == 6 * 12 // 2
    assert fp.weights[0].sum() == pytest.approx(1.0, abs=1e-12)
    pts = fp.points[0, kept]
    rays = np.column_stack([pts - XY, np.full(len(pts), -HEIGHT)])
    cos = rays @ [1.0, 0.0, 0.0] / np.linalg.norm(rays, axis=1)
    assert np.all(np.arccos(np.clip(cos, -1, 1)) <= THETA_S + 1e-12)  # Eq. 2, kept directions


@pytest.mark.parametrize("sensor", [InfraredSensor(), PointSensor()], ids=["infrared", "point"])
@pytest.mark.parametrize("z", [0.0, -1.0])
def test_sensor_on_or_below_the_ground_is_refused(
    sensor: InfraredSensor | PointSensor, z: float
) -> None:
    with pytest.raises(ValueError, match="above the ground"):
        sensor.footprint(Poses.nadir([XY], z))


# ------------------------------------------------------------------------------ concat


def test_concat_pads_with_zero_weights_and_keeps_readings() -> None:
    poses = _mixed_poses()
    parts = [
        InfraredSensor().footprint(poses[:3]),  # 72 nodes
        PointSensor().footprint(poses[3:5]),  # 1 node
        InfraredSensor(n_theta=3, n_phi=4).footprint(poses[5:]),  # 12 nodes
        PointSensor().footprint(poses[:0]),  # an empty batch
    ]
    joined = Footprint.concat(parts)
    assert len(joined) == len(poses)
    assert joined.points.shape == (len(poses), 72, 2)
    np.testing.assert_allclose(reading(joined), np.concatenate([reading(p) for p in parts]))
    np.testing.assert_allclose(joined.centres(), np.concatenate([p.centres() for p in parts]))
    np.testing.assert_array_equal(joined.weights[3:5, 1:], 0.0)  # padding of the point part
    np.testing.assert_array_equal(joined.weights[5:, 12:], 0.0)  # and of the 12-node part
    np.testing.assert_allclose(joined.weights.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    assert np.all(np.isfinite(joined.points))
    # slicing back gives the parts (their own nodes first)
    np.testing.assert_array_equal(joined[:3].weights, parts[0].weights)
    empty = Footprint.concat([])
    assert empty.points.shape == (0, 1, 2)
    assert empty.weights.shape == (0, 1)
