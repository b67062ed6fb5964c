"""The score of one flight over time: what scoring computes and its figures draw."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fieldsense._typing import Array
from fieldsense.geometry.area import Area
from fieldsense.gp.posterior import Estimate


@dataclass(frozen=True)
class FlightScore:
    """The estimate of one flight over time, against the truth.

    Attributes
    ----------
    area
        The area whose grid the maps are on.
    t
        ``(k,)`` evaluation times, seconds since ``start``.
    rmse, mean_std
        ``(k,)`` RMSE of the posterior mean and grid-RMS posterior std (degC).
    mobile_readings
        ``(k,)`` mobile readings conditioned on by each time.
    estimate
        Final posterior maps (all readings).
    truth
        ``(ny, nx)`` ground truth (degC).
    static_std
        ``(ny, nx)`` posterior std after the static readings only, mean known (degC).
    path
        ``(m, 3)`` mobile reading positions in time order (m).
    nodes
        ``(s, 3)`` static node positions (m), one per id, ids in ``node_ids``.
    start
        The flight's start in the readings' clock (s).
    solver
        Name of the posterior's class.
    """

    area: Area
    t: Array
    rmse: Array
    mean_std: Array
    mobile_readings: NDArray[np.int_]
    estimate: Estimate
    truth: Array
    static_std: Array
    path: Array
    nodes: Array
    node_ids: tuple[str, ...] = ()
    start: float = 0.0
    solver: str = ""
    static_readings: int = 0

    @property
    def error(self) -> Array:
        """``(ny, nx)`` final ``mean - truth`` (degC)."""
        return self.estimate.mean - self.truth

    def lines(self) -> list[str]:
        """Human-readable report lines."""
        return [
            f"solver: {self.solver}",
            f"readings: {self.static_readings} static from {len(self.node_ids)} nodes, "
            f"{len(self.path)} mobile over {self.t[-1]:.1f} s",
            f"RMSE against truth: {self.rmse[0]:.3f} degC at t = {self.t[0]:g} s, "
            f"{self.rmse[-1]:.3f} degC at the end (t = {self.t[-1]:.1f} s)",
            f"grid-RMS posterior std at the end: {self.mean_std[-1]:.3f} degC",
        ]
