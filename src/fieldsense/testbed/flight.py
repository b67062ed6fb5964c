"""A quadrotor flying a plan: position controller, speed and acceleration limits, tilt.

The vehicle is a point mass at the plan's (fixed) height, moved horizontally by the
acceleration its thrust makes. A critically damped position controller of natural frequency
``omega`` tracks the plan's reference ``r(t)`` (the waypoints joined linearly in time) with
velocity feed-forward,

    a_cmd = omega^2 (r - p) + 2 omega (r' - v) + w(t),

where ``w`` is a random acceleration (air currents; an Ornstein-Uhlenbeck process of standard
deviation ``disturbance`` and correlation time :data:`DISTURBANCE_TIME_S`). The acceleration is
clipped to the disk ``|a| <= max_accel`` (the thrust's tilt limit), integrated semi-implicitly
with ``substeps`` steps per reading, and the velocity is projected onto ``|v| <= max_speed``;
the projection is non-expansive and the previous velocity lies in the disk, so the realised
acceleration ``(v_new - v) / dt`` also stays within ``max_accel``: neither limit is ever
exceeded. The body's thrust axis is along ``a + g z`` (a quadrotor tilts to accelerate), so
the nadir sensor looks along ``-(a_x, a_y, g) / |.|``: backwards when speeding up.

With ``dynamics`` off the vehicle is exactly on the plan, level, at every reading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from fieldsense._typing import Array
from fieldsense.config import Config
from fieldsense.geometry.poses import NADIR
from fieldsense.planning.planners.base import Plan

G = 9.80665
"""m/s^2, standard gravity."""
DISTURBANCE_TIME_S = 1.0
"""s, correlation time of the random acceleration."""


@dataclass(frozen=True)
class Vehicle:
    """Limits and controller of the quadrotor (module docstring).

    Parameters
    ----------
    max_speed
        Speed limit (m/s).
    max_accel
        Horizontal acceleration limit (m/s^2); the tilt stays below ``atan(max_accel / g)``.
    bandwidth
        Natural frequency ``omega`` of the position controller (rad/s).
    disturbance
        Standard deviation of the random acceleration (m/s^2).
    substeps
        Integration steps per reading interval.
    """

    max_speed: float = 0.5
    max_accel: float = 1.0
    bandwidth: float = 2.0
    disturbance: float = 0.05
    substeps: int = 10

    @classmethod
    def from_config(cls, cfg: Config) -> Vehicle:
        """The vehicle of the ``[testbed]`` table."""
        t = cfg.testbed
        return cls(t.max_speed, t.max_accel, t.bandwidth, t.disturbance)

    @property
    def max_tilt(self) -> float:
        """Largest tilt of the body from the vertical (rad)."""
        return math.atan(self.max_accel / G)


@dataclass(frozen=True)
class Trajectory:
    """A flown path, sampled at every integration step.

    Attributes
    ----------
    t
        ``(m,)`` times (s) from the start.
    position, velocity, acceleration
        ``(m, 3)`` (m, m/s, m/s^2); the acceleration is the one realised over the step
        ending at ``t``.
    facing
        ``(m, 3)`` the sensor's facing: the body's down axis.
    readings
        Indices into ``t`` of the reading times ``k / rate``, ``k >= 1``.
    """

    t: Array
    position: Array
    velocity: Array
    acceleration: Array
    facing: Array
    readings: NDArray[np.intp]


def reference(plan: Plan, t: Array) -> tuple[Array, Array]:
    """The plan's position ``(n, 3)`` and velocity ``(n, 3)`` at times ``t`` (s)."""
    pos = plan.positions(t)
    dt = np.diff(plan.t)
    seg_v = np.diff(plan.path, axis=0) / np.where(dt > 0, dt, 1.0)[:, None]
    seg_v[dt <= 0] = 0.0
    k = np.clip(np.searchsorted(plan.t, t, side="right") - 1, 0, len(dt) - 1)
    vel = np.where((t < plan.t[-1])[:, None], seg_v[k], 0.0) if len(dt) else np.zeros_like(pos)
    return pos, vel


def ideal_trajectory(plan: Plan, rate: float) -> Trajectory:
    """Exactly on the plan, level, sampled at the reading times (``dynamics`` off)."""
    t = plan.sample_times(rate)
    pos, vel = reference(plan, t)
    return Trajectory(
        t,
        pos,
        vel,
        np.zeros_like(pos),
        np.tile(NADIR, (len(t), 1)),
        np.arange(len(t), dtype=np.intp),
    )


def fly(plan: Plan, vehicle: Vehicle, rate: float, rng: np.random.Generator) -> Trajectory:
    """Fly ``plan`` from rest at its first waypoint; readings at ``k / rate`` (s)."""
    reading_t = plan.sample_times(rate)
    n_sub = int(vehicle.substeps)
    m = len(reading_t) * n_sub
    dt = 1.0 / (rate * n_sub)
    t = np.arange(1, m + 1, dtype=np.float64) * dt
    ref_p, ref_v = reference(plan, t - dt)  # the controller acts at each step's start
    w = _disturbance(rng, m, dt, vehicle.disturbance)
    out = np.empty((m, 6))  # x, y, vx, vy, ax, ay after each step
    rows = out.tolist()
    rpx, rpy = ref_p[:, 0].tolist(), ref_p[:, 1].tolist()
    rvx, rvy = ref_v[:, 0].tolist(), ref_v[:, 1].tolist()
    wx, wy = w[:, 0].tolist(), w[:, 1].tolist()
    px, py = float(plan.path[0, 0]), float(plan.path[0, 1])
    vx = vy = 0.0
    kp, kd = vehicle.bandwidth**2, 2.0 * vehicle.bandwidth
    amax, vmax = vehicle.max_accel, vehicle.max_speed
    for i in range(m):
        ax = kp * (rpx[i] - px) + kd * (rvx[i] - vx) + wx[i]
        ay = kp * (rpy[i] - py) + kd * (rvy[i] - vy) + wy[i]
        a = math.hypot(ax, ay)
        if a > amax:
            ax, ay = ax * amax / a, ay * amax / a
        nvx, nvy = vx + ax * dt, vy + ay * dt
        s = math.hypot(nvx, nvy)
        if s > vmax:
            nvx, nvy = nvx * vmax / s, nvy * vmax / s
        ax, ay = (nvx - vx) / dt, (nvy - vy) / dt
        vx, vy = nvx, nvy
        px, py = px + vx * dt, py + vy * dt
        rows[i] = [px, py, vx, vy, ax, ay]
    out = np.array(rows, dtype=float).reshape(m, 6)
    pos, vel, acc = out[:, 0:2], out[:, 2:4], out[:, 4:6]
    z = np.interp(t, plan.t, plan.path[:, 2])
    thrust = np.column_stack([acc, np.full(m, G)])
    facing = -thrust / np.linalg.norm(thrust, axis=1, keepdims=True)
    zeros = np.zeros(m)
    return Trajectory(
        t,
        np.column_stack([pos, z]),
        np.column_stack([vel, zeros]),
        np.column_stack([acc, zeros]),
        facing,
        np.arange(n_sub - 1, m, n_sub, dtype=np.intp),
    )


def _disturbance(rng: np.random.Generator, m: int, dt: float, std: float) -> Array:
    """Ornstein-Uhlenbeck accelerations ``(m, 2)`` of stationary std ``std`` (m/s^2)."""
    if std == 0 or m == 0:
        return np.zeros((m, 2))
    phi = math.exp(-dt / DISTURBANCE_TIME_S)
    kicks = rng.standard_normal((m, 2)) * std * math.sqrt(1 - phi**2)
    start = rng.standard_normal(2) * std  # stationary from the start
    out, _ = signal.lfilter([1.0], [1.0, -phi], kicks, axis=0, zi=(phi * start)[None, :])
    return np.asarray(out, dtype=float)
