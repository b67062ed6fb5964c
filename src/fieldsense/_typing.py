"""The array types used across the package, and the progress callback type."""

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
"""A float64 array; shapes and units are given where it is used."""

Progress = Callable[[int, int], None]
"""``progress(done, total)``: called by long computations as they advance (the command line
draws a bar with it; the core never prints)."""
