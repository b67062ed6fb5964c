"""The long fuzzing campaign's harness (``benchmarks/fuzz/campaign.py``): its watchdog and its
accumulating results file.

A stand-in reader that hangs, kills its own process or raises on chosen cases runs through
two campaign runs: each such case must come back as a finding of the right kind, with its
case number, the worker replaced, and the two runs' ranges adding up to every case once.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks" / "fuzz"))
import campaign

import fuzzing

SEED = 6
"""With this campaign seed, cases 0..23 of the stand-in below include one hang (case 10), one
death (case 15) and one error (case 13), found by listing ``case_rng(SEED, "standin", i)``."""
BEHAVIOUR = {0: b"hang", 1: b"die", 2: b"raise"}


def _standin(path: Path) -> None:
    data = path.read_bytes()
    if data == b"hang":
        time.sleep(600)
    if data == b"die":
        os._exit(3)
    if data == b"raise":
        raise ValueError("boom")


def _mutate(data: bytes, rng: np.random.Generator, donors: Any) -> tuple[bytes, str]:
    kind = int(rng.integers(0, 12))
    return BEHAVIOUR.get(kind, b"fine"), f"kind {kind}"


def test_hangs_deaths_and_errors_are_findings_over_accumulated_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(fuzzing.TARGETS, "standin", fuzzing.Target("standin", ".x", _standin))
    monkeypatch.setattr(fuzzing, "mutate", _mutate)
    monkeypatch.setattr(campaign, "HANG_S", 1.0)
    out = tmp_path / "results.json"
    for cases in (12, 24):  # the second run goes on from where the first ended
        args = argparse.Namespace(
            cases=cases, seconds=120.0, workers=1, seed=SEED, targets=["standin"],
            json=out, no_memo=True,
        )  # fmt: skip
        campaign.Campaign(args, {"standin": b"fine"}, tmp_path).run()
    results = json.loads(out.read_text())
    t = results["targets"]["standin"]
    expected = {
        i: BEHAVIOUR[k]
        for i in range(24)
        if (k := int(fuzzing.case_rng(SEED, "standin", i).integers(0, 12))) in BEHAVIOUR
    }
    assert expected == {10: b"hang", 13: b"raise", 15: b"die"}  # the docstring's cases
    found = {case: detail for case, _, detail in t["finding_cases"]}
    assert sorted(found) == sorted(expected)
    assert found[10].startswith("hang: still running after 1 s")
    assert found[15] == "died: exit 3"
    assert found[13] == "ValueError: boom"
    assert t["ranges"] == [[0, 12, 0], [12, 24, 1]]
    assert (t["cases"], t["accepted"], t["refused"], t["findings"]) == (24, 21, 0, 3)
    assert [r["cases"] for r in results["runs"]] == [12, 12]


def test_first_gap_and_merged_ranges() -> None:
    assert campaign._first_gap([], 10) == (0, 10)
    assert campaign._first_gap([(0, 4), (6, 10)], 10) == (4, 6)
    assert campaign._first_gap([(0, 4), (4, 12)], 10) is None
    assert campaign._merged([[4, 8, 0], [0, 4, 0], [8, 9, 1]]) == [[0, 8, 0], [8, 9, 1]]
