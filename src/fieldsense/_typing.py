"""The array types used across the package."""

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
"""A float64 array; shapes and units are given where it is used."""
