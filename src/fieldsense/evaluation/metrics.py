"""Scores of an estimate against a truth on the grid."""

from __future__ import annotations

import numpy as np

from fieldsense._typing import Array


def rmse(estimate: Array, truth: Array) -> float:
    """Root-mean-square error over the grid's cells where the truth is known (degC).

    Cells whose truth is NaN (a mosaic no image covered) are left out.
    """
    known = np.isfinite(truth)
    return float(np.sqrt(np.mean((estimate[known] - truth[known]) ** 2)))
