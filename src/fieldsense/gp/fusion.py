"""Fusing a table of readings: observations, the prior's extent, chunked conditioning.

Readings are conditioned on in order, in chunks (each chunk one incremental update), so
memory stays bounded by the solver's state, not by the number of readings. The prior is
built over the area grown to cover every reading's footprint, so a tilted sensor looking
past the border is modelled, not clipped; but only up to ``[area].margin`` metres: a reading
whose footprint reaches farther out (one bad attitude at 80 degrees of roll lands rays tens
of metres away) is dropped by :func:`within` and counted, so it cannot inflate the model's
extent (and the spectral basis with it).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from fieldsense._typing import Array, Progress
from fieldsense.config import Config
from fieldsense.errors import InputError
from fieldsense.geometry.area import Area
from fieldsense.geometry.poses import Poses
from fieldsense.gp.posterior import Posterior
from fieldsense.gp.prior import sensor_from_config
from fieldsense.sensing.readings import Readings
from fieldsense.sensing.sensors import Footprint

CHUNK = 2000
"""Largest batch of readings conditioned on at once."""


def observations(poses: Poses, values: Array, cfg: Config, where: str) -> Readings:
    """Readings taken at ``poses`` with ``values`` (degC), as functionals of the field, with the
    configured sensor; ``where`` names the source in errors."""
    sensor = sensor_from_config(cfg)
    try:
        fp = sensor.footprint(poses)
    except ValueError as exc:
        raise InputError(f"{where}: {exc}") from None
    return Readings(fp, np.full(len(fp), sensor.noise_std**2), values)


def within(obs: Readings, area: Area, margin: float) -> tuple[Readings, NDArray[np.bool_]]:
    """The readings whose footprint (every node with weight) lies within ``margin`` metres
    of the area, and the mask of those kept."""
    lo, hi = -margin - 1e-9, np.asarray(area.size, dtype=float) + margin + 1e-9
    fp = obs.footprint
    inside = np.all((fp.points >= lo) & (fp.points <= hi), axis=2) | (fp.weights <= 0)
    keep = np.all(inside, axis=1)
    return (obs if bool(np.all(keep)) else obs[keep]), keep


def dropped_line(dropped: int, margin: float) -> str:
    """The line reporting readings dropped by :func:`within`."""
    return (
        f"dropped {dropped} reading(s) whose footprint reaches more than {margin:g} m outside "
        f"the area ([area].margin)"
    )


def extent(parts: list[Footprint], area: Area) -> tuple[Array, Array]:
    """Corners (m) of the area grown to every footprint node with weight."""
    pts = np.concatenate([p.points[p.weights > 0] for p in parts] + [np.zeros((0, 2))])
    lower, upper = np.zeros(2), np.asarray(area.size, dtype=float)
    if len(pts):
        lower, upper = np.minimum(pts.min(axis=0), lower), np.maximum(pts.max(axis=0), upper)
    return lower - 1e-6, upper + 1e-6


def condition_in_chunks(
    post: Posterior, obs: Readings, progress: Progress | None = None
) -> Posterior:
    """``post`` conditioned on ``obs`` in order, :data:`CHUNK` readings per update;
    ``progress(readings done, readings)`` after each update."""
    for k in range(0, len(obs), CHUNK):
        post = post.condition(obs[k : k + CHUNK])
        if progress is not None:
            progress(min(k + CHUNK, len(obs)), len(obs))
    return post
