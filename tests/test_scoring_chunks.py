"""Scoring computes a flight's footprints and clips them to ``[area].margin`` 2,000 rows at a
time (``evaluation.scoring._observations``); the oracle is the same two functions applied
to the whole table at once (``gp.fusion.observations`` and ``within``)."""

from __future__ import annotations

import numpy as np
import pytest

from fieldsense.config import Config
from fieldsense.errors import InputError
from fieldsense.evaluation.scoring import _observations, evaluate_flight
from fieldsense.gp.fusion import observations, within
from fieldsense.gp.prior import area_from_config
from fieldsense.io.readings import ReadingsTable

N = 4500  # three chunks


def _table(rng: np.random.Generator) -> ReadingsTable:
    xy = rng.uniform(-0.5, 4.5, (N, 2))  # some footprints reach past the 0.2 m margin
    position = np.column_stack([xy, np.full(N, 1.8)])
    facing = np.tile([0.0, 0.0, -1.0], (N, 1))
    facing[3100] = [0.9, 0.0, -0.1]  # one tilted far out in the second chunk
    return ReadingsTable.from_arrays(np.arange(N) / 31.0, position, rng.normal(size=N), facing)


def test_chunks_equal_the_whole_table() -> None:
    cfg = Config()
    area = area_from_config(cfg)
    table = _table(np.random.default_rng(1))
    parts, keep = _observations(table, cfg, area, "readings")
    whole, want = within(observations(table.poses(), table.value, cfg, "r"), area, cfg.area.margin)
    assert np.array_equal(keep, want)
    assert not keep[3100]
    assert 0 < np.sum(~keep) < N
    got = np.concatenate([p.footprint.points for p in parts])
    assert np.array_equal(got, whole.footprint.points)
    assert np.array_equal(
        np.concatenate([p.footprint.weights for p in parts]), whole.footprint.weights
    )
    assert whole.values is not None
    assert np.array_equal(
        np.concatenate([p.values for p in parts if p.values is not None]), whole.values
    )


def test_a_refusal_names_the_row_of_the_whole_table() -> None:
    cfg = Config()
    rng = np.random.default_rng(2)
    table = _table(rng)
    position = table.position.copy()
    position[2600, 2] = -1.0  # below ground, in the second chunk
    bad = ReadingsTable.from_arrays(table.t, position, table.value, table.facing)
    with pytest.raises(InputError) as want:
        observations(bad.poses(), bad.value, cfg, "readings")
    assert "2600" in str(want.value)
    truth = np.zeros(area_from_config(cfg).shape)
    with pytest.raises(InputError) as got:
        evaluate_flight(cfg, bad, truth)
    assert str(got.value) == str(want.value)
