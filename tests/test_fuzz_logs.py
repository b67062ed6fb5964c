"""Fuzzing the flight-log readers (issue 8, item 4): mutated bags, ULog and DataFlash logs.

Each case is a valid log from the tests' builders, mutated (``tests/fuzzing.py``), read by
:func:`fieldsense.io.logs.read_log`: it must be read or refused with one ``InputError`` line,
within ``fuzzing.SLOW_S`` seconds. Seeded: the same cases on every run. The longer campaign
is ``benchmarks/fuzz/campaign.py`` (``docs/fuzzing.md``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import fuzzing

CASES = {  # per reader; about 25 s in all on a quiet machine (the bag readers cost the most)
    "rosbag1": 120,
    "rosbag2-sqlite": 100,
    "rosbag2-mcap": 100,
    "ulog": 300,
    "dataflash-bin": 100,
    "dataflash-text": 100,
    "log-csv": 300,
}


@pytest.fixture(scope="module")
def seeds(tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    return fuzzing.seeds(str(tmp_path_factory.mktemp("seeds")))


@pytest.mark.parametrize("name", list(CASES))
def test_mutated_logs_are_read_or_refused_in_one_line(
    name: str, seeds: dict[str, bytes], tmp_path: Path
) -> None:
    fuzzing.assert_handled(name, seeds, CASES[name], tmp_path)


def test_a_numeric_warning_on_the_way_is_a_finding(tmp_path: Path) -> None:
    """The harness itself: a reader that reads (or refuses) a file while numpy warns of an
    overflow has computed a garbage number on the way, and the case is a finding."""
    import numpy as np

    from fieldsense.errors import InputError

    def overflowing(_: Path) -> None:
        np.array([1e308]) * 10.0

    def refusing(_: Path) -> None:
        np.array([1e308]) * 10.0
        raise InputError("x: refused")

    for read in (overflowing, refusing):
        outcome, detail = fuzzing.check(fuzzing.Target("t", ".bin", read), b"", tmp_path / "c")
        assert outcome == "finding"
        assert detail.startswith("RuntimeWarning")
        assert "overflow" in detail
    assert fuzzing.check(fuzzing.Target("t", ".bin", lambda _: None), b"", tmp_path / "d")[0] == (
        "accepted"
    )
