"""Heater fields: floors warmed by electric radiant heaters (paper Section V; docs/testbed.md).

Each heater stands on the floor at ``(x_h, y_h)`` with its emitter at height ``z_e`` and its
axis pointing along the heading ``psi`` and ``delta`` below the horizontal (the paper's
heaters are tilted about 10° down), ``u = (cos delta cos psi, cos delta sin psi, -sin delta)``.
The emitter is a reflector lobe of radiant intensity ``I(alpha) = I_0 cos^n(alpha)`` for an
angle ``alpha < 90°`` off the axis (none behind it). A floor point ``p`` at distance ``d``
from the emitter receives the irradiance (inverse square and Lambert's cosine at the floor)

    E(p) = I(alpha) cos(beta) / d^2,   cos(alpha) = u . (p - e) / d,   cos(beta) = z_e / d,

so a heater tilted low warms an elongated patch in front of it, and one pointing straight
down (``delta = 90°``) a round patch below it. The floor's surface temperature follows a
linearised energy balance, absorbed irradiance = ``h (T - T_amb)`` with ``h`` the combined
convective and linearised radiative loss, spread laterally by conduction in the floor, which
is modelled as a Gaussian blur of standard deviation ``spread`` (m). Heaters add. The one
free scale (the heaters' power, common to all, over ``h``) is set so that the hottest cell of
the area is at ``hottest_c``: every floor spans ``[ambient_c, hottest_c]`` (the paper's
25–65 °C), whatever the overlaps, and the floor far from every heater is at ambient.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from fieldsense._typing import Array
from fieldsense.config import Config
from fieldsense.geometry.area import Area
from fieldsense.gp.prior import area_from_config

SPREAD_TRUNCATE = 4.0
"""The lateral-spreading kernel is cut at this many standard deviations."""


@dataclass(frozen=True)
class Heater:
    """One heater: position ``(x, y)`` (m) of its foot and heading (rad, from +x, counter-
    clockwise) of its axis."""

    x: float
    y: float
    heading: float


@dataclass(frozen=True)
class HeaterModel:
    """The physics of :mod:`fieldsense.testbed.heaters` (units in the module docstring).

    Parameters
    ----------
    ambient_c, hottest_c
        Floor temperature far from the heaters and at the hottest cell (degC).
    tilt_deg
        Axis below the horizontal (deg); 90 points straight down.
    emitter_height
        Height of the emitter above the floor (m).
    beam_exponent
        ``n`` of the lobe ``cos^n(alpha)``; 0 is an isotropic half-space emitter.
    spread
        Standard deviation of the lateral spreading in the floor (m); 0 for none.
    """

    ambient_c: float = 25.0
    hottest_c: float = 65.0
    tilt_deg: float = 10.0
    emitter_height: float = 0.35
    beam_exponent: float = 6.0
    spread: float = 0.08

    @classmethod
    def from_config(cls, cfg: Config) -> HeaterModel:
        """The model of the ``[testbed]`` table."""
        t = cfg.testbed
        return cls(
            t.ambient_c, t.hottest_c, t.tilt_deg, t.emitter_height, t.beam_exponent, t.spread
        )

    def irradiance(self, heater: Heater, x: Array, y: Array) -> Array:
        """Relative irradiance ``E / I_0`` (m^-2) on floor points ``(x, y)`` (m), any shape."""
        delta, psi = math.radians(self.tilt_deg), heater.heading
        u = np.array([math.cos(delta) * math.cos(psi), math.cos(delta) * math.sin(psi)])
        uz = -math.sin(delta)
        rx, ry, rz = x - heater.x, y - heater.y, -self.emitter_height
        d = np.sqrt(rx**2 + ry**2 + rz**2)
        cos_alpha = (u[0] * rx + u[1] * ry + uz * rz) / d
        lobe = np.where(cos_alpha > 0, np.maximum(cos_alpha, 0.0) ** self.beam_exponent, 0.0)
        cos_beta = self.emitter_height / d
        return np.asarray(lobe * cos_beta / d**2, dtype=float)

    def rise(self, heaters: list[Heater], area: Area) -> Array:
        """Unscaled temperature rise ``(ny, nx)`` on the area's grid: the heaters' summed
        irradiance, spread laterally (computed on a grid padded by the kernel's reach)."""
        res = area.resolution
        sigma = self.spread / res
        pad = math.ceil(SPREAD_TRUNCATE * sigma) if sigma > 0 else 0
        x = area.x[0] + res * np.arange(-pad, area.shape[1] + pad)
        y = area.y[0] + res * np.arange(-pad, area.shape[0] + pad)
        gx, gy = np.meshgrid(x, y)
        total = np.zeros_like(gx)
        for h in heaters:
            total += self.irradiance(h, gx, gy)
        if sigma > 0:
            total = ndimage.gaussian_filter(total, sigma, mode="nearest", truncate=SPREAD_TRUNCATE)
        inner = total[pad : pad + area.shape[0], pad : pad + area.shape[1]]
        return np.asarray(inner, dtype=float)

    def field(self, heaters: list[Heater], area: Area) -> Array:
        """Floor temperature ``(ny, nx)`` (degC): ambient plus the rise, scaled so that the
        hottest cell is at ``hottest_c`` (ambient everywhere when no heater warms the area)."""
        rise = self.rise(heaters, area)
        top = float(rise.max()) if rise.size else 0.0
        if not top > 0:
            return np.full(area.shape, self.ambient_c)
        return self.ambient_c + (self.hottest_c - self.ambient_c) * (rise / top)


def draw_heaters(rng: np.random.Generator, count: int, area: Area) -> list[Heater]:
    """``count`` heaters at uniformly random positions in the area and headings in
    ``[0, 2 pi)`` (the paper: "uniformly random position and orientation")."""
    xy = rng.uniform(0.0, 1.0, (count, 2)) * np.asarray(area.size, dtype=float)
    heading = rng.uniform(0.0, 2 * math.pi, count)
    return [Heater(float(a), float(b), float(c)) for (a, b), c in zip(xy, heading, strict=True)]


def draw_field(
    model: HeaterModel, count: int, area: Area, rng: np.random.Generator
) -> tuple[Array, list[Heater]]:
    """A random floor: ``count`` heaters from :func:`draw_heaters` and their field (degC)."""
    heaters = draw_heaters(rng, count, area)
    return model.field(heaters, area), heaters


def draw_fields(
    cfg: Config, seeds: NDArray[np.intp], stream: int
) -> tuple[Array, list[list[Heater]]]:
    """Fields ``(len(seeds), ny, nx)`` of the ``[testbed]`` table; field ``k`` is drawn from
    ``default_rng([study.seed, stream, seeds[k]])``."""
    area, model = area_from_config(cfg), HeaterModel.from_config(cfg)
    fields, heaters = [], []
    for k in seeds:
        rng = np.random.default_rng([cfg.study.seed, stream, int(k)])
        f, h = draw_field(model, cfg.testbed.heaters, area, rng)
        fields.append(f)
        heaters.append(h)
    return np.stack(fields) if fields else np.zeros((0, *area.shape)), heaters
