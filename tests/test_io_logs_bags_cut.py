"""ROS 1 bags cut off mid-recording (issue 9, item 1): the whole records are read.

A bag cut off has no index (``rosbags`` refuses it); the salvage reader walks its records.
The oracle is ``rosbags``' own index of the pristine bag: each message's chunk and offset in
the chunk's data (the chunks ``rosbags`` writes are uncompressed, so data offsets are file
offsets behind the chunk record's header). A reading is whole in a cut file when the next
message record starts at or before the cut (the last one: when its chunk ends there); one
that starts after the cut cannot be read.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from fieldsense.errors import InputError
from fieldsense.io.logs import LogOptions, read_log

sys.path.insert(0, str(Path(__file__).resolve().parent))
import test_io_logs as flight

POSE = "geometry_msgs/msg/PoseStamped"


def message_spans(path: Path) -> tuple[list[tuple[int, int, str]], int]:
    """``(start, next start or chunk end, topic)`` of every message in file order, by the
    bag's own index, and the end of the last chunk."""
    from rosbags.rosbag1 import Reader

    data = path.read_bytes()
    starts: list[tuple[int, str, int]] = []
    with Reader(path) as reader:
        topic = {c.id: c.topic for c in reader.connections}
        ends = {}
        for info in reader.chunk_infos:
            hlen = int.from_bytes(data[info.pos : info.pos + 4], "little")
            body = info.pos + 8 + hlen
            dlen = int.from_bytes(data[body - 4 : body], "little")
            ends[info.pos] = body + dlen
        for conn, entries in reader.indexes.items():
            for e in entries:
                hlen = int.from_bytes(data[e.chunk_pos : e.chunk_pos + 4], "little")
                starts.append((e.chunk_pos + 8 + hlen + e.offset, topic[conn], e.chunk_pos))
    starts.sort()
    spans = []
    for k, (start, name, chunk) in enumerate(starts):
        same = k + 1 < len(starts) and starts[k + 1][2] == chunk
        spans.append((start, starts[k + 1][0] if same else ends[chunk], name))
    return spans, max(ends.values())


@pytest.mark.parametrize("seed", range(5))
def test_cut_bag_reads_every_whole_message(tmp_path: Path, seed: int) -> None:
    pristine = flight.write_ros(tmp_path / "p.bag", 1, POSE, "std_msgs/msg/Float64")
    spans, _ = message_spans(pristine)
    data = pristine.read_bytes()
    first_ir = next(s for s, _, t in spans if t == "/ir")
    cut = int(np.random.default_rng(seed).integers(first_ir + 200, len(data)))
    path = tmp_path / "f.bag"
    path.write_bytes(data[:cut])
    table, report = read_log(path, LogOptions(max_pose_gap_s=10.0))
    whole = sum(end <= cut for _, end, t in spans if t == "/ir")
    started = sum(start < cut for start, _, t in spans if t == "/ir")
    assert whole <= report.read <= started
    assert np.array_equal(table.value, flight.VALUES[: report.kept])  # a prefix, exact
    np.testing.assert_allclose(
        table.position, flight.positions(flight.READ_US[: report.kept]), rtol=0, atol=1e-12
    )
    assert report.dropped_bytes > 0
    assert report.dropped_records == 1
    with pytest.raises(InputError, match=r"f\.bag: ROS bag without a readable index .* at byte"):
        read_log(path, LogOptions(strict=True))


def test_bag_cut_before_any_message_is_refused(tmp_path: Path) -> None:
    pristine = flight.write_ros(tmp_path / "p.bag", 1, POSE, "std_msgs/msg/Float64")
    path = tmp_path / "f.bag"
    path.write_bytes(pristine.read_bytes()[:4200])  # the bag header and a chunk's start
    with pytest.raises(InputError, match=r"f\.bag: not a readable ROS bag") as err:
        read_log(path)
    assert "\n" not in str(err.value)


def test_sqlite_bag_cut_before_its_topics_is_refused_in_one_line(tmp_path: Path) -> None:
    """A SQLite bag cut before its topics table (the fourth page rosbags writes) cannot be
    salvaged (tests/test_io_logs_ros2_cut.py reads those cut later): one line, no traceback."""
    folder = flight.write_ros(tmp_path / "s", 2, POSE, "std_msgs/msg/Float64")
    (db,) = folder.glob("*.db3")
    path = tmp_path / "c.db3"
    path.write_bytes(db.read_bytes()[: 3 * 4096 + 100])
    with pytest.raises(InputError, match=r"c\.db3: a ROS 2 SQLite bag whose schema") as err:
        read_log(path)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("seed", range(4))
def test_bag_damaged_in_the_middle(tmp_path: Path, seed: int) -> None:
    """Random bytes over the middle of the (cut, unindexed) bag: the messages before the
    damaged one are read, every value read is the flight's, nothing crashes. (A ROS 1 bag
    has no checksums: bytes hit inside one message's data, every length intact, are not
    detectable, so the damage is not always reported; when the framing breaks, it is.)"""
    pristine = flight.write_ros(tmp_path / "p.bag", 1, POSE, "std_msgs/msg/Float64")
    spans, _ = message_spans(pristine)
    data = pristine.read_bytes()
    rng = np.random.default_rng(seed)
    start = int(rng.integers(int(0.3 * len(data)), int(0.6 * len(data))))
    size = int(rng.integers(20, 120))
    cut = int(0.9 * len(data))
    path = tmp_path / "f.bag"
    path.write_bytes((data[:start] + rng.bytes(size) + data[start + size :])[:cut])
    table, report = read_log(path, LogOptions(max_pose_gap_s=10.0))
    ir = [(s, e) for s, e, t in spans if t == "/ir"]
    before = sum(e <= start for _, e in ir)
    assert report.read >= before - 1  # the message in front of the damage may go with it
    k = np.searchsorted(flight.VALUES, table.value)
    assert np.array_equal(flight.VALUES[np.minimum(k, 61)], table.value)  # no garbage value
    skipped = [w for w in report.damage if "damaged record" in w]
    if skipped:  # the framing broke: the first stretch reported starts at or before the hit
        assert int(skipped[0].split(" at byte ")[1].split(":")[0]) <= start + size
