"""Cut-off and damaged logs, and every DataFlash time convention (issue 9, items 1, 2 and 5).

The logs are the known flight of ``test_io_logs`` written by the formats' own rules
(``tests/logbuilders.py``; ``pymavlink`` and ``pyulog`` read them back there). Each is then
cut at random offsets, or overwritten with random bytes in the middle. The record layout of
the pristine file is the oracle: ``pymavlink``'s own index (record offsets and lengths) for
DataFlash, the message headers (``uint16`` size, ``uint8`` type; the ULog specification) for
ULog. What must hold, for every seed:

- a cut file: every whole record before the cut is read (the temperature records counted
  exactly), the bytes after the last whole record and the one cut record are reported;
- a damaged file: every temperature record ending before the record in front of the
  damaged one is read, every one starting after the damage is read again (resynchronised),
  none overlapping the damage is, and every reading kept is the known flight's (so no
  garbage was taken for a record);
- ``--strict-log`` refuses either, naming the byte offset; nothing crashes.
"""

from __future__ import annotations

import struct
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fieldsense.errors import InputError
from fieldsense.geometry.geodesy import GeodeticOrigin, geodetic_to_enu
from fieldsense.io.logs import LogOptions, read_log

sys.path.insert(0, str(Path(__file__).resolve().parent))
import logbuilders as lb
import test_io_logs as flight

SEEDS = range(6)
LOOSE = LogOptions(pose_topic="XKF1", max_pose_gap_s=10.0)  # DataFlash: local poses, no gaps
ULOG_LOOSE = LogOptions(max_pose_gap_s=10.0)


@dataclass(frozen=True)
class Span:
    """One record of a pristine file: byte offset, length, and whether it is a reading (and
    which: its index in ``flight.VALUES``, or -1)."""

    start: int
    length: int
    reading: int

    @property
    def end(self) -> int:
        return self.start + self.length


def dataflash_spans(data: bytes, path: Path) -> list[Span]:
    """Records of a pristine DataFlash file by ``pymavlink``'s index; TEMP instance 0 are the
    readings (``TimeUS`` Q then ``Instance`` B: the instance byte is at offset 3 + 8)."""
    from pymavlink.DFReader import DFReader_binary

    path.write_bytes(data)
    reader = DFReader_binary(str(path))
    spans = []
    temp = reader.name_to_id["TEMP"]
    for type_id, fmt in reader.formats.items():
        spans += [Span(o, fmt.len, -2 if type_id == temp else -1) for o in reader.offsets[type_id]]
    reader.close()
    spans.sort(key=lambda s: s.start)
    assert sum(s.length for s in spans) == len(data)  # the index tiles the file
    k = 0
    for i, s in enumerate(spans):
        if s.reading == -2:
            zero = data[s.start + 11] == 0
            spans[i] = Span(s.start, s.length, k if zero else -1)
            k += zero
    assert k == flight.VALUES.size
    return spans


def ulog_spans(data: bytes) -> list[Span]:
    """Messages of a pristine ULog file by their headers; data messages of subscription 2
    (``sensor_temperature``, the third topic added) are the readings."""
    starts = flight.ulog_boundaries(data)
    spans, k = [Span(0, 16, -1)], 0
    for at in starts:
        size, kind = struct.unpack_from("<HB", data, at)
        is_reading = kind == ord("D") and struct.unpack_from("<H", data, at + 3)[0] == 2
        spans.append(Span(at, 3 + size, k if is_reading else -1))
        k += is_reading
    assert k == flight.VALUES.size
    assert spans[-1].end == len(data)
    return spans


def check_known(table: Any) -> None:
    """Every reading kept is the known flight's: value, time and position."""
    k = np.searchsorted(lb.as_f32(flight.VALUES), table.value)
    assert np.array_equal(lb.as_f32(flight.VALUES)[k], table.value)
    assert np.array_equal(table.t, flight.READ_US[k] / 1e6)
    want = flight.positions(flight.READ_US[k])
    np.testing.assert_allclose(table.position, want, rtol=0, atol=flight.EXACT)


def check_cut(path: Path, data: bytes, spans: list[Span], cut: int, options: LogOptions) -> None:
    path.write_bytes(data[:cut])
    table, report = read_log(path, options)
    whole = [s for s in spans if s.end <= cut]
    last = whole[-1].end
    assert report.read == sum(s.reading >= 0 for s in whole)
    assert (report.dropped_bytes, report.dropped_records) == (cut - last, int(cut > last))
    if cut > last:
        assert report.damage == (f"{cut - last} bytes at byte {last}: a cut-off last record",)
        with pytest.raises(InputError, match=rf"{path.name}: truncated .* at byte {last}"):
            read_log(path, LogOptions(**{**options.__dict__, "strict": True}))
    check_known(table)
    assert np.array_equal(table.value, lb.as_f32(flight.VALUES[: report.kept]))  # a prefix


def check_damage(
    path: Path, data: bytes, spans: list[Span], seed: int, options: LogOptions
) -> None:
    rng = np.random.default_rng(seed)
    start = int(rng.integers(int(0.3 * len(data)), int(0.7 * len(data))))
    size = int(rng.integers(40, 300))
    path.write_bytes(data[:start] + rng.bytes(size) + data[start + size :])
    table, report = read_log(path, options)
    hit = next(i for i, s in enumerate(spans) if s.start <= start < s.end)
    safe = spans[hit - 1].start  # the record in front of the damaged one may go with it
    required = {
        s.reading for s in spans if s.reading >= 0 and (s.end <= safe or s.start >= start + size)
    }
    allowed = {
        s.reading for s in spans if s.reading >= 0 and (s.end <= start or s.start >= start + size)
    }
    got = set(np.searchsorted(lb.as_f32(flight.VALUES), table.value).tolist())
    assert required <= got <= allowed
    assert report.dropped_bytes >= size
    assert report.dropped_records >= 1
    first_at = int(report.damage[0].split(" at byte ")[1].split(":")[0])
    assert safe <= first_at <= start
    check_known(table)
    with pytest.raises(InputError, match=rf"{path.name}: corrupt .* at byte {first_at}"):
        read_log(path, LogOptions(**{**options.__dict__, "strict": True}))


@pytest.mark.parametrize("seed", SEEDS)
def test_dataflash_cut_at_random_offsets(tmp_path: Path, seed: int) -> None:
    data = lb.dataflash_bytes(flight.dataflash_messages())
    spans = dataflash_spans(data, tmp_path / "pristine.bin")
    cut = int(np.random.default_rng(seed).integers(int(0.4 * len(data)), len(data)))
    check_cut(tmp_path / "f.bin", data, spans, cut, LOOSE)


@pytest.mark.parametrize("seed", SEEDS)
def test_dataflash_damaged_in_the_middle(tmp_path: Path, seed: int) -> None:
    data = lb.dataflash_bytes(flight.dataflash_messages())
    spans = dataflash_spans(data, tmp_path / "pristine.bin")
    check_damage(tmp_path / "f.bin", data, spans, seed, LOOSE)


@pytest.mark.parametrize("seed", SEEDS)
def test_ulog_cut_at_random_offsets(tmp_path: Path, seed: int) -> None:
    data = lb.ulog_bytes(flight.ulog_topics())
    cut = int(np.random.default_rng(seed).integers(int(0.4 * len(data)), len(data)))
    check_cut(tmp_path / "f.ulg", data, ulog_spans(data), cut, ULOG_LOOSE)


@pytest.mark.parametrize("seed", SEEDS)
def test_ulog_damaged_in_the_middle(tmp_path: Path, seed: int) -> None:
    data = lb.ulog_bytes(flight.ulog_topics())
    check_damage(tmp_path / "f.ulg", data, ulog_spans(data), seed, ULOG_LOOSE)


def test_cut_on_a_record_boundary_is_no_damage(tmp_path: Path) -> None:
    data = lb.dataflash_bytes(flight.dataflash_messages())
    spans = dataflash_spans(data, tmp_path / "pristine.bin")
    check_cut(tmp_path / "f.bin", data, spans, spans[len(spans) // 2].end, LOOSE)


def test_damage_is_reported(tmp_path: Path) -> None:
    data = lb.dataflash_bytes(flight.dataflash_messages())
    path = tmp_path / "f.bin"
    path.write_bytes(data[:-5])
    lines = read_log(path, LOOSE)[1].lines()
    assert "  left out of the file: 26 bytes, 1 record (--strict-log refuses such a file)" in lines
    assert "    26 bytes at byte 20200: a cut-off last record" in lines  # 31-byte TEMP record


# ---------------------------------------------------------------- DataFlash time conventions

POSE_MS = np.arange(101) * 20  # 50 Hz for 2 s, integer milliseconds
READ_MS = np.round((np.arange(62) + 0.5) * 1000 / 31).astype(np.int64)
F32_M = 1e-6  # positions stored as float32: < 6e-8 relative of at most 3 m


def ms_messages(time_column: str) -> dict[str, tuple[str, str, list[tuple[Any, ...]]]]:
    """The flight on a millisecond clock: local NED poses, angles, readings, each stamped in
    ``time_column`` (``TimeMS``, ArduPilot before 2015; ``TimeUS`` in microseconds)."""
    scale = 1000 if time_column == "TimeUS" else 1
    code = "Q" if time_column == "TimeUS" else "I"
    enu = flight.positions(POSE_MS * 1000)
    ned = np.column_stack([enu[:, 1], enu[:, 0], -enu[:, 2]])
    yaw, pitch, roll = (np.degrees(a) for a in flight.flight_angles(POSE_MS * 1000))
    return {
        "NKF1": (f"{code}fff", f"{time_column},PN,PE,PD",
                 [(int(t) * scale, *p) for t, p in zip(POSE_MS, ned, strict=True)]),
        "ATT": (f"{code}fff", f"{time_column},Roll,Pitch,Yaw",
                [(int(t) * scale, r, p, y) for t, r, p, y in zip(POSE_MS, roll, pitch, yaw,
                                                                   strict=True)]),
        "TEMP": (f"{code}f", f"{time_column},Temp",
                 [(int(t) * scale, float(v)) for t, v in zip(READ_MS, flight.VALUES,
                                                             strict=True)]),
    }  # fmt: skip


@pytest.mark.parametrize("time_column", ["TimeUS", "TimeMS"])
def test_dataflash_time_conventions(tmp_path: Path, time_column: str) -> None:
    """Both clocks give the same readings at the same times (ms stamps become us ticks)."""
    path = tmp_path / "f.bin"
    path.write_bytes(lb.dataflash_bytes(ms_messages(time_column)))
    table, report = read_log(path, LogOptions(pose_topic="NKF1"))
    assert report.kept == 62
    assert np.array_equal(table.t, READ_MS / 1000)
    want = flight.positions(READ_MS * 1000)
    np.testing.assert_allclose(table.position, want, rtol=0, atol=F32_M)
    np.testing.assert_allclose(table.facing, flight.enu_facing(READ_MS * 1000), atol=flight.F32)


def test_dataflash_old_gps_is_timed_by_boot_clock(tmp_path: Path) -> None:
    """ArduPilot's GPS message of 2014 (``Status,TimeMS,Week,...,T``): ``TimeMS`` is the GPS
    time of week, ``T`` the boot clock in ms, which the other messages use."""
    lat = flight.LAT0 + 10 * np.arange(POSE_MS.size)  # 1e-6 deg north per sample
    week_ms = 302_400_000 + POSE_MS  # mid-week: far from the boot clock
    gps = [(3, int(w), 1800, int(la), flight.LNG0, 40000, int(t))
           for w, la, t in zip(week_ms, lat, POSE_MS, strict=True)]  # fmt: skip
    messages = ms_messages("TimeMS")
    messages["GPS"] = ("BIHLLeI", "Status,TimeMS,Week,Lat,Lng,Alt,T", gps)
    path = tmp_path / "f.bin"
    path.write_bytes(lb.dataflash_bytes(messages))
    table, report = read_log(path, LogOptions(pose_topic="GPS"))
    assert report.kept == 62
    assert np.array_equal(table.t, READ_MS / 1000)
    origin = GeodeticOrigin(flight.LAT0 * 1e-7, flight.LNG0 * 1e-7, 400.0)  # Alt 'e': 0.01 m
    enu = geodetic_to_enu(lat * 1e-7, np.full(lat.size, flight.LNG0 * 1e-7), 400.0, origin)
    want = np.column_stack([np.interp(READ_MS, POSE_MS, enu[:, j]) for j in range(3)])
    # the decoder scales by pymavlink's multiplier (a division by 1e7): a few ulps of
    # 46.5 deg (7e-15 deg each, 8e-10 m) apart from lat * 1e-7 here
    np.testing.assert_allclose(table.position, want, rtol=0, atol=1e-8)


def test_dataflash_message_without_time_refused(tmp_path: Path) -> None:
    messages = ms_messages("TimeMS")
    messages["IRT"] = ("ff", "Obj,Amb", [(30.0, 20.0)] * 3)
    path = tmp_path / "f.bin"
    path.write_bytes(lb.dataflash_bytes({"IRT": messages.pop("IRT"), **messages}))
    with pytest.raises(InputError, match=r"f\.bin: message 'IRT' has no time column") as err:
        read_log(path, LogOptions(pose_topic="NKF1", temperature_topic="IRT",
                                  temperature_field="Obj"))  # fmt: skip
    assert "--temperature-topic" in str(err.value)
    assert "\n" not in str(err.value)
