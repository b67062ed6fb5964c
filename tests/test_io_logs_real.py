"""A real PX4 log, cut off (issue 9, item 1): ``tests/data/px4_sample_log_small_cut.ulg``.

The first 192 KiB of pyulog's ``sample_log_small.ulg`` (source and licence in
``tests/data/SOURCES.md``). Oracle: ``pyulog`` itself, which reads every whole message of a
file up to where it is cut: the whole records fieldsense extracts must give ``pyulog``
exactly the same topics, rows and values, with one cut-off message reported at the end.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest

from fieldsense.errors import InputError
from fieldsense.io.logs import LogOptions, read_log
from fieldsense.io.logs.resync import ulog_records

CUT = Path(__file__).resolve().parent / "data" / "px4_sample_log_small_cut.ulg"


def test_real_cut_ulog_whole_messages_match_pyulog() -> None:
    from pyulog import ULog

    data = CUT.read_bytes()
    whole, damage = ulog_records(data)
    assert (damage.records, len(damage.where)) == (1, 1)
    assert damage.where[0].endswith("a cut-off last record")
    assert len(whole) + damage.bytes == len(data)
    theirs, ours = ULog(str(CUT)), ULog(io.BytesIO(whole))
    assert not ours.file_corruption
    key = {(d.name, d.multi_id): d for d in theirs.data_list}
    assert sorted(key) == sorted((d.name, d.multi_id) for d in ours.data_list)
    for d in ours.data_list:
        for field, values in d.data.items():
            assert np.array_equal(values, key[d.name, d.multi_id].data[field], equal_nan=True)


def test_real_log_without_horizontal_position_is_refused_clearly() -> None:
    """A bench log: every vehicle_local_position sample has xy_valid = 0."""
    options = LogOptions(
        temperature_topic="vehicle_air_data", temperature_field="baro_temp_celcius"
    )
    with pytest.raises(
        InputError, match=r"no valid position sample in vehicle_local_position"
    ) as e:
        read_log(CUT, options)
    assert "flagged invalid" in str(e.value)
