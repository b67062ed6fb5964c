"""Cost of the whole-record scan of cut-off and damaged logs (issue 9, item 1).

Run: ``.venv/bin/python benchmarks/bench_logscan.py [--repeats N] [--ulog FILE ...]``.
Prints medians of several runs of :func:`fieldsense.io.logs.resync.dataflash_records` on a
DataFlash log of 129,000 records (the test flight of ``tests/test_io_logs.py`` written 200
times over by ``tests/logbuilders.py``) beside ``pymavlink``'s own index of the same file,
and of :func:`~fieldsense.io.logs.resync.ulog_records` beside ``pyulog`` on any ULog files
given (say pyulog's ``test/sample.ulg``). With ``--ros2``, the ROS 2 salvage readers
(:mod:`fieldsense.io.logs.mcap_salvage`, :mod:`~fieldsense.io.logs.db3_salvage`) on the test
flight's messages written 200 times over (38,200 messages, by ``rosbags``' writer) beside
``rosbags``' own reading of every message of the same, undamaged files. The scan is pure
Python, single-threaded; BLAS threads are pinned to 1 and printed anyway.
"""

from __future__ import annotations

import argparse
import io
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from threadpoolctl import threadpool_info, threadpool_limits

from fieldsense.io.logs.resync import dataflash_records, ulog_records

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def median_time(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time (s) of ``repeats`` calls, after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--ulog", type=Path, nargs="*", default=[])
    parser.add_argument("--ros2", action="store_true")
    args = parser.parse_args()
    from pymavlink.DFReader import DFReader_binary

    import logbuilders as lb
    import test_io_logs as flight

    with threadpool_limits(1):
        print("BLAS threads:", [(i["internal_api"], i["num_threads"]) for i in threadpool_info()])
        data = lb.dataflash_bytes(flight.dataflash_messages()) * 200
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "big.bin"
            path.write_bytes(data)
            scan = median_time(lambda: dataflash_records(data), args.repeats)
            index = median_time(lambda: DFReader_binary(str(path)).close(), args.repeats)
        print(f"DataFlash {len(data)} bytes: scan {scan:.2f} s, pymavlink index {index:.2f} s")
        for ulog in args.ulog:
            from pyulog import ULog

            raw = ulog.read_bytes()

            def scan_it(raw: bytes = raw) -> object:
                return ulog_records(raw)

            def parse_it(raw: bytes = raw) -> object:
                return ULog(io.BytesIO(raw))

            scan = median_time(scan_it, args.repeats)
            parse = median_time(parse_it, args.repeats)
            print(f"ULog {ulog.name} {len(raw)} bytes: scan {scan:.2f} s, pyulog {parse:.2f} s")
        if args.ros2:
            ros2(args.repeats)


def ros2(repeats: int) -> None:
    """Time the ROS 2 salvage readers beside ``rosbags`` on a 38,200-message bag."""
    from rosbags.highlevel import AnyReader

    import logbuilders as lb
    import test_io_logs as flight
    from fieldsense.io.logs.db3_salvage import DbSalvage
    from fieldsense.io.logs.mcap_salvage import Salvage

    store = lb.typestore(2)
    pose, temp = "geometry_msgs/msg/PoseStamped", "std_msgs/msg/Float64"
    q = flight.wxyz(flight.enu_rotation(flight.POSE_US))
    p = flight.positions(flight.POSE_US)
    poses, temps = [], []
    for k in range(200):
        base = flight.BASE_NS + k * 2 * 10**9
        for j, us in enumerate(flight.POSE_US):
            t = base + int(us) * 1000
            poses.append((t, lb.ros_pose(store, pose, t, p[j], q[j])))
        for us, v in zip(flight.READ_US, flight.VALUES, strict=True):
            t = base + int(us) * 1000
            temps.append((t, lb.ros_temperature(store, temp, t, float(v))))
    topics = {"/mocap": (pose, poses), "/ir": (temp, temps)}
    with tempfile.TemporaryDirectory() as tmp:
        for plugin in ("mcap", "sqlite3"):
            folder = lb.write_bag(Path(tmp) / plugin, 2, topics, storage=plugin)
            (file,) = (f for f in folder.iterdir() if f.suffix in (".mcap", ".db3"))

            def salvage(file: Path = file) -> object:
                return Salvage(file.read_bytes()) if file.suffix == ".mcap" else DbSalvage(file)

            def read(file: Path = file) -> object:
                with AnyReader([file], default_typestore=store) as reader:
                    return sum(1 for _ in reader.messages())

            scan = median_time(salvage, repeats)
            whole = median_time(read, repeats)
            size = file.stat().st_size
            print(f"ROS 2 {plugin} {size} bytes: salvage {scan:.2f} s, rosbags {whole:.2f} s")


if __name__ == "__main__":
    main()
