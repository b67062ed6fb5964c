"""A study's local worker processes (fieldsense.study.pool, issue 11 item 4): jobs, a
stop that leaves no half-written file, and workers that end with the right status."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fieldsense.study.pool import local_pool
from pool_jobs import square, write_slowly


class _GiveUpError(Exception):
    """What makes the test leave the pool as a failure (or Ctrl-C) would."""


def test_a_stopped_worker_removes_what_it_was_writing(tmp_path: Path) -> None:
    """A worker stopped while it writes a file atomically (leaving the pool on an
    exception, as Ctrl-C does) unwinds its job: the temporary file is removed, the target
    never appears, the pool does not wait for the job's minute, and the worker ends with
    status 128 + SIGTERM (its job unwound) rather than being killed outright."""
    target, started = tmp_path / "out.txt", tmp_path / "started"
    tic = time.perf_counter()
    procs: list[Any] = []

    def give_up_while_writing() -> None:
        with local_pool(1, ("pool_jobs",)) as pool:
            assert pool.submit(square, 7).result(timeout=60) == 49
            pool.submit(write_slowly, target, started)
            while not started.exists():
                assert time.perf_counter() - tic < 60, "the job never started"
                time.sleep(0.01)
            procs.extend(pool._pool._processes.values())
            raise _GiveUpError

    with pytest.raises(_GiveUpError):
        give_up_while_writing()
    assert time.perf_counter() - tic < 30  # not the job's 60 s
    assert [p.exitcode for p in procs] == [143]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["started"]


def test_workers_end_with_status_0_after_their_jobs(tmp_path: Path) -> None:
    """Leaving the pool normally waits for every job, those not started too; the workers
    (which skip the interpreter's tear-down) end with status 0."""
    with local_pool(2) as pool:
        futures = [pool.submit(square, k) for k in range(6)]
        procs = list(pool._pool._processes.values())
    assert [f.result(timeout=0) for f in futures] == [k * k for k in range(6)]
    assert procs
    assert all(p.exitcode == 0 for p in procs)


@pytest.mark.parametrize("delay", [0.2, 0.3, 0.4, 0.6])
def test_a_worker_stopped_while_sending_a_result_does_not_hang_the_pool(
    tmp_path: Path, delay: float
) -> None:
    """A stop (leaving the pool on an exception) that reaches a worker while it sends a
    400 MB result: the worker finishes sending, then ends with 128 + SIGTERM, and leaving
    the pool returns. Before, the stop's exception cut the result in half, the executor sent
    another result after the half, and the pool's result reader waited for ever (with the
    previous code these delays hung on this machine from 0.3 s on). Each case runs in a
    process of its own, under a time cap."""
    tests = str(Path(__file__).resolve().parent)
    code = (
        f"import sys; sys.path.insert(0, {tests!r}); import pool_jobs; from pathlib import Path; "
        f"print(pool_jobs.stop_while_sending(Path({str(tmp_path / 'started')!r}), {delay}, "
        "400_000_000))"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[143]"
