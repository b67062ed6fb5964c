"""Mutation fuzzing of every file reader: seeds, mutations, and the one property checked.

The property: a reader given any bytes either returns or raises
:class:`~fieldsense.errors.InputError` whose message is one line, and it does so within
:data:`SLOW_S` seconds. Anything else (another exception, a message of several lines, a slow
case) is a *finding*, reported with the mutation that made it, so it can be replayed.

Seeds are valid files built by the tests' builders (``logbuilders``, ``test_io_logs``,
``test_io_thermal``): every flight-log format, FLIR FFF / SEQ / radiometric JPEG, a NumPy
image, the TOML configuration and camera file, and the CSV tables (readings, nodes,
waypoints, poses). Mutations (seeded ``numpy`` generator): bit flips, bytes set to boundary
values, 2/4/8-byte fields overwritten with boundary integers or floats (NaN, inf, 1e308),
truncation, deletion, duplication and insertion of chunks, and splicing in part of another
valid file (the issue's "insertion of valid files from the tests' builders").

Used by ``tests/test_fuzz_*.py`` (a few thousand cases in ``make test``) and by the longer
campaign ``benchmarks/fuzz/campaign.py`` (results in ``docs/fuzzing.md``).
"""

from __future__ import annotations

import functools
import io
import struct
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fieldsense.errors import InputError
from fieldsense.io.readings import ReadingsTable, write_readings

SLOW_S = 10.0
"""A case that takes longer than this (s) is a finding (a shared, loaded machine allows it)."""

BOUNDARY_INTS = (0, 1, 0x7F, 0x80, 0xFF, 0x7FFF, 0x8000, 0xFFFF, 0x7FFFFFFF, 0xFFFFFFFF, 2**63 - 1)
BOUNDARY_FLOATS = (0.0, -0.0, float("nan"), float("inf"), -float("inf"), 1e308, 1e-320, 1e215)


def mutate(data: bytes, rng: np.random.Generator, donors: Sequence[bytes]) -> tuple[bytes, str]:
    """One to four mutations of ``data``; the mutated bytes and what was done (for replay)."""
    out = bytearray(data)
    done = []
    for _ in range(int(rng.integers(1, 5))):
        kind = int(rng.integers(0, 8))
        n = len(out)
        at = int(rng.integers(0, n)) if n else 0
        if kind == 0 and n:  # bit flip
            out[at] ^= 1 << int(rng.integers(0, 8))
            done.append(f"flip@{at}")
        elif kind == 1 and n:  # a byte set to a boundary value
            out[at] = int(rng.choice([0, 1, 0x7F, 0x80, 0xFF]))
            done.append(f"byte@{at}")
        elif kind == 2 and n >= 8:  # an integer field overwritten
            size = int(rng.choice([2, 4, 8]))
            at = min(at, n - size)
            value = int(rng.choice(BOUNDARY_INTS)) % (1 << (8 * size))
            out[at : at + size] = value.to_bytes(size, "little" if rng.random() < 0.7 else "big")
            done.append(f"int{size}@{at}")
        elif kind == 3 and n >= 8:  # a float field overwritten
            size = int(rng.choice([4, 8]))
            at = min(at, n - size)
            real = float(rng.choice(BOUNDARY_FLOATS))
            if size == 4 and abs(real) > 3.4e38 and np.isfinite(real):
                real = float("inf")  # float32 overflow: what a large value stored becomes
            out[at : at + size] = struct.pack("<f" if size == 4 else "<d", real)
            done.append(f"float{size}@{at}")
        elif kind == 4 and n:  # truncation
            del out[at:]
            done.append(f"cut@{at}")
        elif kind == 5 and n:  # deletion of a chunk
            del out[at : at + int(rng.integers(1, 64))]
            done.append(f"del@{at}")
        elif kind == 6 and n:  # duplication of a chunk
            chunk = out[at : at + int(rng.integers(1, 256))]
            out[at:at] = chunk
            done.append(f"dup@{at}")
        elif donors:  # splice of part of another valid file
            donor = donors[int(rng.integers(0, len(donors)))]
            start = int(rng.integers(0, len(donor)))
            out[at:at] = donor[start : start + int(rng.integers(1, 4096))]
            done.append(f"splice@{at}")
    return bytes(out), ",".join(done) or "none"


def case_rng(seed: int, target: str, case: int) -> np.random.Generator:
    """The generator of case number ``case`` of ``target`` under campaign seed ``seed``: each
    case is replayable alone, and any range of cases can be run in any order or process."""
    return np.random.default_rng([seed, list(TARGETS).index(target), case])


@dataclass(frozen=True)
class Target:
    """A reader under test: the file suffix it reads and how to call it."""

    name: str
    suffix: str
    read: Callable[[Path], Any]


def _log(path: Path) -> Any:
    from fieldsense.io.logs import read_log

    return read_log(path)


def _text_log(path: Path) -> Any:
    from fieldsense.io.logs import LogOptions, read_log

    return read_log(path, LogOptions(pose_topic="XKF1"))


def _image(path: Path) -> Any:
    from fieldsense.io.thermal import read_image

    return read_image(path)


def _seq(path: Path) -> Any:
    from fieldsense.io.thermal import read_image

    return read_image(path, frame=1)


def _config(path: Path) -> Any:
    from fieldsense.config import load

    return load(path)


def _camera(path: Path) -> Any:
    from fieldsense.io.thermal import read_camera

    return read_camera(path)


def _readings(path: Path) -> Any:
    from fieldsense.io.readings import read_readings

    return read_readings(path)


def _nodes(path: Path) -> Any:
    from fieldsense.io.tables import read_nodes

    return read_nodes(path)


def _waypoints(path: Path) -> Any:
    from fieldsense.io.tables import read_waypoints

    return read_waypoints(path)


def _poses(path: Path) -> Any:
    from fieldsense.io.thermal import read_poses

    return read_poses(path)


TARGETS = {
    t.name: t
    for t in (
        Target("rosbag1", ".bag", _log),
        Target("rosbag2-sqlite", ".db3", _log),
        Target("rosbag2-mcap", ".mcap", _log),
        Target("ulog", ".ulg", _log),
        Target("dataflash-bin", ".bin", _log),
        Target("dataflash-text", ".log", _text_log),
        Target("readings-csv", ".csv", _readings),
        Target("log-csv", ".csv", _log),
        Target("fff", ".fff", _image),
        Target("seq", ".seq", _seq),
        Target("flir-jpeg", ".jpg", _image),
        Target("npy", ".npy", _image),
        Target("config-toml", ".toml", _config),
        Target("camera-toml", ".toml", _camera),
        Target("nodes-csv", ".csv", _nodes),
        Target("waypoints-csv", ".csv", _waypoints),
        Target("poses-csv", ".csv", _poses),
    )
}


POSE_EVERY = 16
"""Seeds of the flight logs keep every 16th pose of the tests' flight (9 poses over 2 s)."""
READ_EVERY = 8
"""... and every 8th reading (8 readings): a valid log, read, that costs little per case."""


def _thin(us: Any, every: int) -> set[int]:
    return {int(u) for u in np.asarray(us)[::every]}


def _small_bag(root: Path, name: str, ros: int, pose: str, temp: str, storage: str) -> Path:
    """The tests' flight as a bag (``test_io_logs.write_ros``), thinned to a few messages."""
    import logbuilders as lb
    import test_io_logs as logs

    store = lb.typestore(ros)
    us = logs.POSE_US[::POSE_EVERY]
    q, p = logs.wxyz(logs.enu_rotation(us)), logs.positions(us)
    ns = logs.BASE_NS + us * 1000
    poses = [(int(t), lb.ros_pose(store, pose, int(t), p[k], q[k])) for k, t in enumerate(ns)]
    rns = logs.BASE_NS + logs.READ_US[::READ_EVERY] * 1000
    values = logs.VALUES[::READ_EVERY]
    temps = [
        (int(t), lb.ros_temperature(store, temp, int(t), float(v)))
        for t, v in zip(rns, values, strict=True)
    ]
    topics = {"/mocap": (pose, poses), "/ir": (temp, temps)}
    return lb.write_bag(root / name, ros, topics, storage=storage)


def _small_dataflash() -> dict[str, tuple[str, str, list[tuple[Any, ...]]]]:
    """The tests' DataFlash flight (``test_io_logs.dataflash_messages``), thinned."""
    import test_io_logs as logs

    keep = _thin(logs.POSE_US, POSE_EVERY) | _thin(logs.READ_US, READ_EVERY)
    return {
        n: (f, c, [r for r in rows if int(r[0]) in keep])
        for n, (f, c, rows) in logs.dataflash_messages().items()
    }


def _small_ulog() -> bytes:
    """The tests' ULog flight (``test_io_logs.ulog_topics``), thinned."""
    import logbuilders as lb
    import test_io_logs as logs

    keep = _thin(logs.POSE_US, POSE_EVERY) | _thin(logs.READ_US, READ_EVERY)
    topics = {
        n: lb.Topic(t.fields, [r for r in t.rows if int(r[0]) in keep])
        for n, t in logs.ulog_topics().items()
    }
    return lb.ulog_bytes(topics)


@functools.cache
def seeds(folder: str) -> dict[str, bytes]:
    """A valid file for every target, built in ``folder`` (a scratch folder).

    The flight logs are the tests' flight thinned (:data:`POSE_EVERY`, :data:`READ_EVERY`):
    every format's structure is all there, with fewer records to decode per case.
    """
    import logbuilders as lb
    import test_io_logs as logs
    import test_io_thermal as thermal
    from fieldsense.config import render

    root = Path(folder)
    root.mkdir(parents=True, exist_ok=True)
    out: dict[str, bytes] = {}
    pose1, temp1 = "geometry_msgs/msg/PoseStamped", "sensor_msgs/msg/Temperature"
    out["rosbag1"] = _small_bag(root, "f.bag", 1, pose1, temp1, "sqlite3").read_bytes()
    for storage, key in (("sqlite3", "rosbag2-sqlite"), ("mcap", "rosbag2-mcap")):
        folder2 = _small_bag(
            root, f"bag2-{storage}", 2, "nav_msgs/msg/Odometry", "std_msgs/msg/Float64", storage
        )
        (storage_file,) = folder2.glob("*.db3" if storage == "sqlite3" else "*.mcap")
        out[key] = storage_file.read_bytes()
    out["ulog"] = _small_ulog()
    messages = _small_dataflash()
    out["dataflash-bin"] = lb.dataflash_bytes(messages)
    text = {  # as test_dataflash_text_log writes it: values float32-rounded
        n: (f, c, [tuple(float(np.float32(v)) if isinstance(v, float) else v for v in r)
                   for r in rows])
        for n, (f, c, rows) in messages.items()
    }  # fmt: skip
    out["dataflash-text"] = lb.dataflash_text(text).encode()
    table = ReadingsTable.from_arrays(
        logs.READ_US / 1e6, np.column_stack([np.full((62, 2), 1.0), np.full(62, 1.8)]), logs.VALUES
    )
    write_readings(root / "r.csv", table)
    out["readings-csv"] = out["log-csv"] = (root / "r.csv").read_bytes()
    frame = thermal.make_fff(thermal.counts((6, 8)))
    out["fff"] = frame
    out["seq"] = frame + thermal.make_fff(thermal.counts((6, 8), 17000, 21000)) + frame
    out["flir-jpeg"] = thermal.make_jpeg(thermal.make_fff(thermal.counts((12, 16))), chunk=300)
    buf = io.BytesIO()
    np.save(buf, np.linspace(10.0, 30.0, 48).reshape(6, 8))
    out["npy"] = buf.getvalue()
    out["config-toml"] = render().encode()
    out["camera-toml"] = b"width = 320\nheight = 240\nhfov_deg = 25.0\nk1 = 0.01\n"
    out["nodes-csv"] = (
        b"node,x,y,z,qw,qx,qy,qz,mi_gain\na,1.0,2.0,0.5,1,0,0,0,0.3\nb,3,4,0.5,0,1,0,0,0.1\n"
    )
    out["waypoints-csv"] = b"t,x,y,z\n0,1.0,1.0,1.8\n1.5,2.0,1.0,1.8\n3,2.0,2.0,1.8\n"
    out["poses-csv"] = (
        b"image,x,y,z,roll,pitch,yaw\na.npy,1.0,2.0,3.0,3.14159,0,0\nb.tif,1.5,2,3,3.1,0.1,0.2\n"
    )
    return out


def check(target: Target, data: bytes, path: Path) -> tuple[str, str]:
    """Write ``data`` to ``path`` and read it with ``target``: ``("accepted", "")``,
    ``("refused", message)`` or ``("finding", what went wrong)`` (one line). A numeric
    RuntimeWarning on the way (an overflow, an invalid cast) is a finding too: a number
    was garbage somewhere, even if the case was then read or refused."""
    path.write_bytes(data)
    tic = time.perf_counter()
    outcome, detail = "accepted", ""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        try:
            target.read(path)
        except InputError as exc:
            outcome, detail = "refused", str(exc)
            if "\n" in detail:
                outcome = "finding"
                detail = f"InputError of {len(detail.splitlines())} lines: {detail[:120]!r}"
        except Exception as exc:  # the finding this harness looks for
            first = str(exc).splitlines()[0][:160] if str(exc).strip() else ""
            return "finding", f"{type(exc).__name__}: {first}"
    numeric = [w for w in caught if issubclass(w.category, RuntimeWarning)]
    if numeric:
        w = numeric[0]
        return "finding", f"RuntimeWarning ({outcome}): {w.message} at {w.filename}:{w.lineno}"
    elapsed = time.perf_counter() - tic
    if elapsed > SLOW_S:
        return "finding", f"slow: {elapsed:.1f} s ({outcome})"
    return outcome, detail


@dataclass
class Tally:
    """One target's run: cases, refusals (InputError), accepted files, findings."""

    cases: int = 0
    refused: int = 0
    accepted: int = 0
    findings: list[str] = field(default_factory=list)


def run(
    target: Target, seed: bytes, donors: Sequence[bytes], n: int, rng_seed: int, scratch: Path
) -> Tally:
    """Cases ``0 .. n - 1`` of ``target`` (:func:`case_rng` of ``rng_seed``): ``seed``
    mutated, read; findings with their mutations."""
    tally = Tally()
    path = scratch / f"case{target.suffix}"
    for i in range(n):
        data, how = mutate(seed, case_rng(rng_seed, target.name, i), donors)
        outcome, detail = check(target, data, path)
        tally.cases += 1
        if outcome == "finding":
            tally.findings.append(f"case {i} ({how}): {detail}")
        elif outcome == "refused":
            tally.refused += 1
        else:
            tally.accepted += 1
    return tally


def assert_handled(name: str, seeds: dict[str, bytes], cases: int, tmp: Path) -> None:
    """``cases`` mutations of target ``name``'s valid seed are each read or refused in one
    line: the seed itself is accepted, no mutation is a finding, and some are refused (a
    harness whose mutations never break a file could not fail)."""
    target = TARGETS[name]
    assert check(target, seeds[name], tmp / f"seed{target.suffix}")[0] == "accepted"
    tally = run(target, seeds[name], list(seeds.values()), cases, 8, tmp)
    assert tally.findings == [], f"{len(tally.findings)} findings: {tally.findings[:5]}"
    assert tally.cases == cases
    assert tally.refused > 0
