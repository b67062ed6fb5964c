"""Fuzzing the text inputs (issue 8, item 4): TOML configuration and camera, CSV tables.

Mutated valid files (``tests/fuzzing.py``) through :func:`fieldsense.config.load`,
:func:`~fieldsense.io.thermal.read_camera`, :func:`~fieldsense.io.readings.read_readings`,
:func:`~fieldsense.io.tables.read_nodes`, :func:`~fieldsense.io.tables.read_waypoints` and
:func:`~fieldsense.io.thermal.read_poses`: read, or refused with one ``InputError`` line.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import fuzzing

CASES = {
    "config-toml": 500,
    "camera-toml": 300,
    "readings-csv": 300,
    "nodes-csv": 300,
    "waypoints-csv": 300,
    "poses-csv": 300,
}


@pytest.fixture(scope="module")
def seeds(tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    return fuzzing.seeds(str(tmp_path_factory.mktemp("seeds")))


@pytest.mark.parametrize("name", list(CASES))
def test_mutated_inputs_are_read_or_refused_in_one_line(
    name: str, seeds: dict[str, bytes], tmp_path: Path
) -> None:
    fuzzing.assert_handled(name, seeds, CASES[name], tmp_path)
