"""Scores of an estimate against a truth on the grid: accuracy and calibration.

Calibration asks whether the std map is honest: the fraction of truth cells inside the
central 68 % and 95 % predictive intervals ``mean +- z std`` (``z = Phi^-1((1 + p) / 2)``)
should be 0.68 and 0.95, and the continuous ranked probability score of the Gaussian
predictive distribution (Gneiting & Raftery 2007, Eq. 21; computed by the ``scoringrules``
library) is lower for a sharper *and* honest map. An over-confident model shows as
coverage below the nominal level.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fieldsense._typing import Array

LEVELS = (0.68, 0.95)
"""Nominal probabilities of the central intervals whose coverage is reported."""
_Z = {0.68: 0.994457883209753, 0.95: 1.959963984540054}  # scipy.stats.norm.ppf((1 + p) / 2)


def rmse(estimate: Array, truth: Array) -> float:
    """Root-mean-square error over the grid's cells where the truth is known (degC).

    Cells whose truth is NaN (a mosaic no image covered) are left out.
    """
    known = np.isfinite(truth)
    return float(np.sqrt(np.mean((estimate[known] - truth[known]) ** 2)))


@dataclass(frozen=True)
class Calibration:
    """How honest a predictive std map is against a truth.

    Attributes
    ----------
    coverage
        ``{p: fraction of known truth cells inside mean +- z_p std}`` for ``p`` in
        :data:`LEVELS`.
    crps
        Mean CRPS over the known cells (degC); NaN when ``scoringrules`` is not installed.
    cells
        Number of known cells scored.
    """

    coverage: dict[float, float]
    crps: float
    cells: int

    def line(self) -> str:
        """One report line."""
        cover = ", ".join(
            f"{100 * p:.0f} % interval holds {100 * c:.1f} %" for p, c in self.coverage.items()
        )
        crps = (
            f"CRPS {self.crps:.3f} degC"
            if np.isfinite(self.crps)
            else "CRPS not computed: install scoringrules (pip install 'fieldsense[scores]')"
        )
        return f"calibration over {self.cells} cells: {cover} of the truth; {crps}"


def calibration(mean: Array, std: Array, truth: Array, nugget: float = 0.0) -> Calibration:
    """Coverage of the 68 % / 95 % intervals and the mean CRPS of ``N(mean, std^2 + nugget)``.

    ``nugget`` (degC^2) is the model's white variance of a cell, which the posterior std of
    the smooth field leaves out and a measured truth contains. NaN truth cells are left out.
    """
    known = np.isfinite(truth)
    m, t = mean[known], truth[known]
    s = np.sqrt(std[known] ** 2 + nugget)
    coverage = {p: float(np.mean(np.abs(t - m) <= _Z[p] * s)) for p in LEVELS}
    try:
        import scoringrules
    except ImportError:  # the optional 'scores' extra; the line says so
        return Calibration(coverage, float("nan"), int(known.sum()))
    crps = np.asarray(scoringrules.crps_normal(t, m, np.maximum(s, 1e-300)), dtype=np.float64)
    return Calibration(coverage, float(np.mean(crps)), int(known.sum()))
