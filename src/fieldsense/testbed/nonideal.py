"""The readings a real flight takes: the sensor's and the platform's non-idealities.

The paper (Section VI-C) names the errors that made its real flights worse than its
simulations: vibration of the sensor, changes of the sensor's own temperature, and airflow
from the rotors disturbing the floor's temperature; the flight itself adds tracking error and
tilt, and the motion-capture system a (small) pose error. Each is switched and sized
separately (``[testbed]`` table; docs/testbed.md):

``dynamics``
    the quadrotor of :mod:`fieldsense.testbed.flight` (tracking error, limits, tilt); off, the
    sensor is exactly on the plan and level.
``vibration``
    each reading averages :data:`VIBRATION_LOOKS` looks whose facing is tilted by independent
    Gaussian angles of std ``vibration_deg`` about two horizontal axes (rotor vibration is far
    faster than 31 Hz: it jitters and widens the footprint). The logged attitude does not see
    it.
``self_heating``
    a bias ``self_heating_c (1 - exp(-t / self_heating_tau_s))`` (degC) as the sensor warms up
    after take-off (``t`` from the flight's start).
``downwash``
    the floor below the drone loses the fraction ``downwash_cooling g(p)`` of its excess over
    ambient, ``g(p) = exp(-|p - p_d|^2 / (2 r^2))`` around the drone's ground point ``p_d``
    with ``r = downwash_radius``: the sensor reads the cooled floor.
``pose_noise``
    the logged position is the true one plus Gaussian noise of std ``pose_noise_m`` per axis,
    the logged facing the true one tilted by Gaussian angles of std ``pose_noise_deg``.

Reproducibility: the reading noise is drawn first from the generator passed in, exactly as
:func:`fieldsense.sensing.readings.simulate` draws it; every non-ideality then draws from its
own child stream (``rng.spawn``), so switching one never changes another's draws, and with
every switch off the readings are bit for bit those of the ideal simulation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from fieldsense._typing import Array
from fieldsense.config import Config
from fieldsense.geometry.area import Area
from fieldsense.geometry.poses import Poses
from fieldsense.planning.planners.base import Plan
from fieldsense.sensing.readings import field_values
from fieldsense.sensing.sensors import Footprint, Sensor
from fieldsense.testbed.flight import Trajectory, Vehicle, fly, ideal_trajectory

NAMES = ("dynamics", "vibration", "self_heating", "downwash", "pose_noise")
"""The switches, in the order of their random streams."""
VIBRATION_LOOKS = 4
"""Looks averaged per reading when the sensor vibrates."""


@dataclass(frozen=True)
class Nonidealities:
    """Which non-idealities are on, and their sizes (module docstring; units there)."""

    dynamics: bool = True
    vibration: bool = True
    self_heating: bool = True
    downwash: bool = True
    pose_noise: bool = True
    vibration_deg: float = 1.0
    self_heating_c: float = 1.5
    self_heating_tau_s: float = 60.0
    downwash_cooling: float = 0.15
    downwash_radius: float = 0.3
    pose_noise_m: float = 0.002
    pose_noise_deg: float = 0.2

    @classmethod
    def from_config(cls, cfg: Config) -> Nonidealities:
        """The switches and sizes of the ``[testbed]`` table."""
        return cls(**{f.name: getattr(cfg.testbed, f.name) for f in fields(cls)})

    def only(self, *names: str) -> Nonidealities:
        """The same sizes with only ``names`` switched on (none: the ideal flight)."""
        unknown = set(names) - set(NAMES)
        if unknown:
            raise ValueError(f"unknown non-idealities {sorted(unknown)}; known: {NAMES}")
        return replace(self, **{n: n in names for n in NAMES})

    @property
    def active(self) -> tuple[str, ...]:
        """The names switched on."""
        return tuple(n for n in NAMES if getattr(self, n))


@dataclass(frozen=True)
class FlightLog:
    """What a flight logs, and what really happened.

    Attributes
    ----------
    t
        ``(n,)`` reading times (s) from the start, ``k / rate``.
    position, facing
        ``(n, 3)`` the logged pose (m; unit facing).
    value
        ``(n,)`` the readings (degC).
    true_position, true_facing
        ``(n, 3)`` the sensor's real pose (the facing without vibration).
    trajectory
        The flown path at every integration step.
    """

    t: Array
    position: Array
    facing: Array
    value: Array
    true_position: Array
    true_facing: Array
    trajectory: Trajectory


def fly_and_read(
    plan: Plan,
    field: Array,
    area: Area,
    sensor: Sensor,
    rate: float,
    vehicle: Vehicle,
    effects: Nonidealities,
    ambient_c: float,
    rng: np.random.Generator,
) -> FlightLog:
    """Fly ``plan`` over ``field`` ``(ny, nx)`` (degC, on ``area``'s grid) and log readings.

    Parameters
    ----------
    plan
        The waypoints to follow.
    field, area
        The floor's temperature (degC) and its grid; read by bilinear interpolation.
    sensor
        The mobile node's sensor (its noise std is the reading noise, degC).
    rate
        Readings per second (Hz).
    vehicle, effects
        The quadrotor and the non-idealities switched on.
    ambient_c
        Temperature the downwash cools towards (degC).
    rng
        The run's generator (see the module docstring for how it is used).
    """
    t = plan.sample_times(rate)
    n = len(t)
    noise = rng.standard_normal(n) * np.sqrt(np.full(n, sensor.noise_std**2))
    streams = rng.spawn(len(NAMES))
    traj = (
        fly(plan, vehicle, rate, streams[0]) if effects.dynamics else ideal_trajectory(plan, rate)
    )
    pos, facing = traj.position[traj.readings], traj.facing[traj.readings]
    looks = facing[:, None, :]
    if effects.vibration:
        looks = tilted(facing, effects.vibration_deg, streams[1], VIBRATION_LOOKS)
    k = looks.shape[1]
    fp = sensor.footprint(Poses(np.repeat(pos, k, axis=0), looks.reshape(-1, 3)))
    q = fp.weights.shape[1]
    points, weights = fp.points.reshape(n, k * q, 2), fp.weights.reshape(n, k * q)
    if k > 1:
        weights = weights / k
    offset = None
    if effects.downwash:
        d2 = np.sum((points - pos[:, None, :2]) ** 2, axis=2)
        g = effects.downwash_cooling * np.exp(-d2 / (2 * effects.downwash_radius**2))
        offset = ambient_c * np.sum(weights * g, axis=1)
        weights = weights * (1 - g)
    if k == 1 and offset is None:  # the ideal simulation's own computation, bit for bit
        clean = field_values(field, area, Footprint(points, weights))
    else:
        clean = np.sum(weights * bilinear(field, area, points), axis=1)
        if offset is not None:
            clean = clean + offset
    value = clean + noise
    if effects.self_heating:
        value = value + effects.self_heating_c * (1 - np.exp(-t / effects.self_heating_tau_s))
    logged_p, logged_f = pos, facing
    if effects.pose_noise:
        logged_p = pos + streams[4].standard_normal(pos.shape) * effects.pose_noise_m
        logged_f = tilted(facing, effects.pose_noise_deg, streams[4], 1)[:, 0]
    return FlightLog(t, logged_p, logged_f, value, pos, facing, traj)


def tilted(facing: Array, std_deg: float, rng: np.random.Generator, looks: int) -> Array:
    """``(n, looks, 3)`` unit vectors: ``facing (n, 3)`` tilted by independent Gaussian
    angles of std ``std_deg`` (deg) about two axes perpendicular to it."""
    f = facing / np.linalg.norm(facing, axis=1, keepdims=True)
    helper = np.where(np.abs(f[:, [0]]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    e1 = helper - np.sum(helper * f, axis=1, keepdims=True) * f
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(f, e1)
    angles = np.tan(rng.standard_normal((len(f), looks, 2)) * math.radians(std_deg))
    out = f[:, None, :] + angles[..., :1] * e1[:, None, :] + angles[..., 1:] * e2[:, None, :]
    return np.asarray(out / np.linalg.norm(out, axis=2, keepdims=True), dtype=float)


def bilinear(field: Array, area: Area, points: Array) -> Array:
    """``field (ny, nx)`` at ``points (..., 2)`` (m): bilinear between cell centres, constant
    beyond the outermost ones (the rule of :func:`fieldsense.sensing.readings.sampling_matrix`)."""
    ny, nx = area.shape
    fx = np.clip((points[..., 0] - area.x[0]) / area.resolution, 0.0, nx - 1.0)
    fy = np.clip((points[..., 1] - area.y[0]) / area.resolution, 0.0, ny - 1.0)
    ix = np.minimum(np.floor(fx).astype(np.intp), nx - 2)
    iy = np.minimum(np.floor(fy).astype(np.intp), ny - 2)
    tx, ty = fx - ix, fy - iy
    top = field[iy, ix] * (1 - tx) + field[iy, ix + 1] * tx
    bottom = field[iy + 1, ix] * (1 - tx) + field[iy + 1, ix + 1] * tx
    return np.asarray(top * (1 - ty) + bottom * ty, dtype=float)
