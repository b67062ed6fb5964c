"""Cost of the whole-record scan of cut-off and damaged logs (issue 9, item 1).

Run: ``.venv/bin/python benchmarks/bench_logscan.py [--repeats N] [--ulog FILE ...]``.
Prints medians of several runs of :func:`fieldsense.io.logs.resync.dataflash_records` on a
DataFlash log of 129,000 records (the test flight of ``tests/test_io_logs.py`` written 200
times over by ``tests/logbuilders.py``) beside ``pymavlink``'s own index of the same file,
and of :func:`~fieldsense.io.logs.resync.ulog_records` beside ``pyulog`` on any ULog files
given (say pyulog's ``test/sample.ulg``). The scan is pure Python, single-threaded; BLAS
threads are pinned to 1 and printed anyway.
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


if __name__ == "__main__":
    main()
