"""ROS 2 storage files cut off or damaged (issue 9): every whole message is read.

The bags are written by ``rosbags``' own ROS 2 writer (storage plugins ``mcap`` and
``sqlite3``), then cut at random offsets or damaged. The oracles come from the pristine files,
by means other than the salvage readers:

- MCAP (``rosbags`` writes uncompressed chunks unless asked): each message's serialised bytes
  are known (the typestore's ``serialize_cdr``) and stand verbatim in the file, so a message
  record ends where its bytes end; it is whole in a cut file when that end is at or before
  the cut. For zstd chunks the oracle is the cut chunk decompressed in one call.
- SQLite: SQLite's own ``dbstat`` table of the pristine file gives the ``messages`` leaf pages
  and their row counts; a row is whole when its leaf page lies before the cut.
"""

from __future__ import annotations

import sqlite3
import sys
from pathlib import Path

import numpy as np
import pytest

from fieldsense.errors import InputError
from fieldsense.io.logs import LogOptions, read_log
from fieldsense.io.readings import ReadingsTable

sys.path.insert(0, str(Path(__file__).resolve().parent))
import logbuilders as lb
import test_io_logs as flight

POSE = "geometry_msgs/msg/PoseStamped"
TEMP = "std_msgs/msg/Float64"
LOOSE = LogOptions(max_pose_gap_s=10.0)


def storage(tmp_path: Path, plugin: str, **kw: object) -> Path:
    folder = flight.write_ros(tmp_path / plugin, 2, POSE, TEMP, storage=plugin, **kw)
    (file,) = (p for p in folder.iterdir() if p.suffix in (".mcap", ".db3"))
    return file


def ir_raw() -> list[bytes]:
    """The serialised /ir messages, in order."""
    store = lb.typestore(2)
    return [
        bytes(store.serialize_cdr(lb.ros_temperature(store, TEMP, 0, float(v)), TEMP))
        for v in flight.VALUES
    ]


def mcap_ends(data: bytes) -> list[int]:
    """File offsets where the /ir messages' records end (their bytes end the records)."""
    ends, at = [], 0
    for raw in ir_raw():
        at = data.index(raw, at) + len(raw)
        ends.append(at)
    return ends


def record_ends(data: bytes) -> list[int]:
    """Ends of the records in the (one, uncompressed) chunk that follows the Header record,
    walked by their lengths (MCAP specification: opcode, uint64 length, content)."""
    at = 8 + 9 + int.from_bytes(data[9:17], "little")  # behind the magic and the Header
    assert data[at] == 0x06  # a Chunk
    head = at + 9 + 28  # its start and end times, uncompressed size and CRC
    at = head + 4 + int.from_bytes(data[head : head + 4], "little") + 8  # its records
    end = at + int.from_bytes(data[at - 8 : at], "little")
    ends = []
    while at < end:
        at += 9 + int.from_bytes(data[at + 1 : at + 9], "little")
        ends.append(at)
    return ends


def check_prefix(table: ReadingsTable, kept: int) -> None:
    """The readings are the flight's first ``kept``, exactly (values and positions)."""
    assert np.array_equal(table.value, flight.VALUES[:kept])
    np.testing.assert_allclose(
        table.position, flight.positions(flight.READ_US[:kept]), rtol=0, atol=1e-12
    )


@pytest.mark.parametrize("seed", range(5))
def test_cut_mcap_reads_every_whole_message(tmp_path: Path, seed: int) -> None:
    data = storage(tmp_path, "mcap").read_bytes()
    ir = mcap_ends(data)
    ends = record_ends(data)
    assert set(ir) <= set(ends)  # the two oracles agree on where the /ir records end
    cut = int(np.random.default_rng(seed).integers(ir[0] + 200, ends[-1]))
    path = tmp_path / "c.mcap"
    path.write_bytes(data[:cut])
    table, report = read_log(path, LOOSE)
    assert report.read == sum(e <= cut for e in ir)
    check_prefix(table, report.kept)
    assert report.dropped_bytes == cut - max(e for e in ends if e <= cut)
    assert report.dropped_records == 1
    assert any("left out of the file" in line for line in report.lines())
    with pytest.raises(InputError, match=r"c\.mcap: damaged ROS 2 storage file .* at byte"):
        read_log(path, LogOptions(strict=True))


@pytest.mark.parametrize("past", ["index", "data end"])
def test_mcap_cut_behind_its_messages_reads_every_message(tmp_path: Path, past: str) -> None:
    """Cut in the Message Index records behind the chunk, or in the summary behind the Data
    End record: every message is read, the file is still reported as cut."""
    data = storage(tmp_path, "mcap").read_bytes()
    at = record_ends(data)[-1]  # the end of the chunk: Message Index records follow
    while past == "data end" and data[at] != 0x0F:
        at += 9 + int.from_bytes(data[at + 1 : at + 9], "little")
    path = tmp_path / "c.mcap"
    path.write_bytes(data[: at + 9 + 20])
    table, report = read_log(path, LOOSE)
    flight.check_flight(table)
    assert report.dropped_records == 0
    assert report.dropped_bytes > 0
    with pytest.raises(InputError, match=r"damaged ROS 2 storage file"):
        read_log(path, LogOptions(strict=True))


@pytest.mark.parametrize("seed", range(4))
def test_mcap_damaged_in_the_middle(tmp_path: Path, seed: int) -> None:
    """Random bytes over the middle of the chunk of a cut file: the records before them are
    read, only a message under them can give a wrong value (rosbags writes chunks without
    a CRC, so bytes hit inside one message's data, its framing intact, cannot be found), a
    broken framing is reported at or before the hit."""
    data = storage(tmp_path, "mcap").read_bytes()
    ir = mcap_ends(data)
    rng = np.random.default_rng(seed)
    start = int(rng.integers(int(0.3 * len(data)), int(0.6 * len(data))))
    size = int(rng.integers(20, 120))
    path = tmp_path / "d.mcap"
    path.write_bytes((data[:start] + rng.bytes(size) + data[start + size :])[: ir[-10]])
    table, report = read_log(path, LOOSE)
    assert report.read >= sum(e <= start for e in ir)
    hit = sum(e > start and e - 12 - 31 < start + size for e in ir)  # /ir records under it
    assert np.sum(~np.isin(table.value, flight.VALUES)) <= hit  # no other value is wrong
    placed = [w for w in report.damage if "damaged record" in w and " at byte " in w]
    if placed:  # the framing broke (MCAP has no checksum of its own in rosbags' chunks)
        assert int(placed[0].split(" at byte ")[1].split(":")[0]) <= start + size


def test_cut_zstd_mcap_reads_what_decompresses(tmp_path: Path) -> None:
    """A zstd chunk cut off: what decompresses of it (the oracle: the cut stream decompressed
    in one call) gives its whole messages. 550 KB of hexadecimal noise make the chunk
    several zstd blocks long, so that a cut one yields a part of its records."""
    from backports import zstd  # the decompressor ``rosbags`` itself uses on Python < 3.14

    store = lb.typestore(2)
    rng = np.random.default_rng(7)
    noise = [
        (flight.BASE_NS + int(t) * 1000, store.types["std_msgs/msg/String"](rng.bytes(4500).hex()))
        for t in flight.READ_US
    ]
    extra = {"/noise": ("std_msgs/msg/String", noise)}
    data = storage(tmp_path, "mcap", extra=extra, compression=True).read_bytes()
    cut = int(0.6 * len(data))
    path = tmp_path / "z.mcap"
    path.write_bytes(data[:cut])
    head = data.index(b"zstd") + 4 + 8  # the chunk's compression, then its records' size
    inner = zstd.ZstdDecompressor().decompress(data[head:cut])
    whole, at = 0, 0
    for raw in ir_raw():
        at = inner.find(raw, at)
        if at < 0:
            break
        whole, at = whole + 1, at + len(raw)
    assert 0 < whole < 62
    table, report = read_log(path, LOOSE)
    assert report.read == whole
    check_prefix(table, report.kept)
    assert report.dropped_records == 1


def test_cut_mcap_of_two_chunks(tmp_path: Path) -> None:
    """rosbags closes a chunk past 1 MiB: 1.9 MB of hexadecimal noise makes two. Cut in the
    second, every whole message of both is read (the /ir bytes, 0x00 0x01 first, cannot
    occur in the noise's hexadecimal text)."""
    store = lb.typestore(2)
    rng = np.random.default_rng(7)
    text = store.types["std_msgs/msg/String"]
    noise = [(flight.BASE_NS + int(t) * 1000, text(rng.bytes(15000).hex())) for t in flight.READ_US]
    data = storage(tmp_path, "mcap", extra={"/noise": ("std_msgs/msg/String", noise)})
    raw = data.read_bytes()
    assert raw.count(b"\x06") >= 2
    ir = mcap_ends(raw)
    cut = int(0.7 * len(raw))
    path = tmp_path / "t.mcap"
    path.write_bytes(raw[:cut])
    table, report = read_log(path, LOOSE)
    assert report.read == sum(e <= cut for e in ir)
    check_prefix(table, report.kept)
    assert report.dropped_records == 1
    assert report.damage[0].endswith("whole records were read)")
    chunk = int(report.damage[0].split("in a chunk at byte ")[1].split(",")[0])
    assert chunk > 2**20  # the second chunk


@pytest.mark.parametrize("seed", range(5))
def test_cut_sqlite_reads_every_whole_row(tmp_path: Path, seed: int) -> None:
    db = storage(tmp_path, "sqlite3")
    data = db.read_bytes()
    con = sqlite3.connect(db)
    leaves = con.execute(
        "SELECT pageno, ncell FROM dbstat WHERE name = 'messages' AND pagetype = 'leaf' "
        "ORDER BY path"
    ).fetchall()
    ir_topic = con.execute("SELECT id FROM topics WHERE name = '/ir'").fetchone()[0]
    rows = con.execute("SELECT id, topic_id FROM messages ORDER BY id").fetchall()
    page = con.execute("PRAGMA page_size").fetchone()[0]
    con.close()
    assert [p for p, _ in leaves] == sorted(p for p, _ in leaves)  # written in order
    cut = int(np.random.default_rng(seed).integers(leaves[0][0] * page + 200, len(data)))
    present = sum(n for p, n in leaves if p * page <= cut)
    path = tmp_path / "c.db3"
    path.write_bytes(data[:cut])
    table, report = read_log(path, LOOSE)
    assert report.read == sum(t == ir_topic for _, t in rows[:present])
    check_prefix(table, report.kept)
    assert report.dropped_records == len(rows) - present
    assert report.dropped_bytes == len(data) - cut // page * page
    with pytest.raises(InputError, match=r"c\.db3: damaged ROS 2 storage file"):
        read_log(path, LogOptions(strict=True))


@pytest.mark.parametrize("which", [0, 1, 2])
def test_sqlite_with_a_damaged_page(tmp_path: Path, which: int) -> None:
    """A leaf page of ``messages`` zeroed (a torn write): its rows are lost, counted and
    reported by id; every other row is read."""
    db = storage(tmp_path, "sqlite3")
    con = sqlite3.connect(db)
    leaves = con.execute(
        "SELECT pageno, ncell FROM dbstat WHERE name = 'messages' AND pagetype = 'leaf' "
        "ORDER BY path"
    ).fetchall()
    ir_topic = con.execute("SELECT id FROM topics WHERE name = '/ir'").fetchone()[0]
    rows = con.execute("SELECT id, topic_id FROM messages ORDER BY id").fetchall()
    page = con.execute("PRAGMA page_size").fetchone()[0]
    con.close()
    pageno, ncell = leaves[which]
    first = sum(n for _, n in leaves[:which])
    data = db.read_bytes()
    path = tmp_path / "d.db3"
    path.write_bytes(data[: (pageno - 1) * page] + bytes(page) + data[pageno * page :])
    table, report = read_log(path, LOOSE)
    lost = {r for r, _ in rows[first : first + ncell]}
    assert report.read == sum(t == ir_topic for r, t in rows if r not in lost)
    assert report.dropped_records == ncell
    assert report.damage == (
        f"rows with ids {first + 1} to {first + ncell} of table messages unreadable, skipped "
        "(bytes not known)",
    )
    assert np.all(np.isin(table.value, flight.VALUES))
    with pytest.raises(InputError, match=r"d\.db3: damaged ROS 2 storage file"):
        read_log(path, LogOptions(strict=True))


def test_mcap_chunk_failing_its_crc_is_left_out(tmp_path: Path) -> None:
    """A chunk that carries its CRC-32 (rosbags writes 0, "none"; the CRC is put in here, as
    zlib computes it over the chunk's records) and has one byte changed: no value of it is
    trusted, so all its records are counted lost and none is read (the file is refused:
    rosbags puts the schemas and channels in the chunk too)."""
    import zlib

    from fieldsense.io.logs.mcap_salvage import Salvage

    data = bytearray(storage(tmp_path, "mcap").read_bytes())
    ends = record_ends(bytes(data))
    at = 8 + 9 + int.from_bytes(data[9:17], "little")  # the chunk
    head = at + 9 + 28
    records = head + 4 + int.from_bytes(data[head : head + 4], "little") + 8
    data[head - 4 : head] = zlib.crc32(data[records : ends[-1]]).to_bytes(4, "little")
    assert not Salvage(bytes(data)).damage  # with its right CRC the chunk is taken
    data[(records + ends[-1]) // 2] ^= 0x01
    salvage = Salvage(bytes(data))
    assert salvage.walk.messages == []
    assert salvage.damage.records == 129 + 62  # every message of the flight
    assert salvage.damage.where[0] == (
        f"{ends[-1] - at} bytes at byte {at}: a chunk whose CRC-32 fails, left out"
    )
    path = tmp_path / "x.mcap"
    path.write_bytes(bytes(data[: ends[-1] + 9]))
    with pytest.raises(InputError, match=r"x\.mcap: not a readable ROS bag .*CRC-32 fails"):
        read_log(path)


CONFIG = """\
[area]
size = [3.0, 3.0]
resolution = 0.25
flight_region = [[0.5, 0.5], [2.5, 2.5]]

[platform]
start = [1.5, 1.5]
budget_s = 4.0
decision_period_s = 1.0

[static]
count = 3
candidate_spacing = 0.5
"""


def test_cli_reports_a_cut_mcap_and_strict_refuses(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    from fieldsense.cli.main import main

    config = tmp_path / "c.toml"
    config.write_text(CONFIG, encoding="utf-8")
    data = storage(tmp_path, "mcap").read_bytes()
    ends = record_ends(data)
    cut = ends[-1] - 5  # in the last message record
    log = tmp_path / "f.mcap"
    log.write_bytes(data[:cut])
    out = tmp_path / "e.nc"
    args = [str(a) for a in ("estimate", config, "--readings", log, "--out", out)]
    assert main(args) == 0
    printed = capsys.readouterr().out.splitlines()
    line = f"  left out of the file: {cut - ends[-2]} bytes, 1 record"
    assert f"{line} (--strict-log refuses such a file)" in printed
    assert out.exists()
    out.unlink()
    assert main([*args, "--strict-log"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "f.mcap: damaged ROS 2 storage file" in err
    assert not out.exists()


def test_folder_of_a_cut_recording_names_its_storage_file(tmp_path: Path) -> None:
    """rosbag2 writes metadata.yaml when a recording is closed: a cut one has none."""
    file = storage(tmp_path, "mcap")
    (file.parent / "metadata.yaml").unlink()
    with pytest.raises(InputError, match=r"no metadata\.yaml; a recording cut off has none: "):
        read_log(file.parent)
