"""The small study the study tests share: the paper's physics on a 2 x 2 m area, 10 s of
flight at 5 Hz (tests/test_study.py, test_study_cells.py, test_study_solver.py,
test_sweep.py)."""

from __future__ import annotations


def small_study(runs: int = 30, static_counts: str = "[0, 3]", extra: str = "") -> str:
    """The study's TOML text; ``extra`` lines are appended to its ``[study]`` table (the
    last one), so they may add keys to it or open further tables."""
    return f"""
[area]
size = [2.0, 2.0]
resolution = 0.1
flight_region = [[0.3, 0.3], [1.7, 1.7]]
[platform]
start = [1.0, 1.0]
budget_s = 10.0
[sensor]
rate_hz = 5.0
[static]
candidate_spacing = 0.25
[study]
runs = {runs}
static_counts = {static_counts}
{extra}"""
