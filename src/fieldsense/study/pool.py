"""A study's local worker processes: spawned once, one BLAS thread each, Ctrl-C-safe.

One pool serves a whole ``fieldsense simulate``: the cells' preparations, the tasks of
runs, then the figures (each figure a job of its own, since matplotlib state is
process-local), so the workers start once and the figures are drawn side by side while
the study's process writes ``results.nc``. Ctrl-C is the study's process to handle: the
workers ignore it, and are stopped (``SIGTERM``) when the study gives up; a worker stopped
in a job unwinds it first (:class:`Stopped`), so a file it was writing atomically (a cell's
preparation, a figure) is removed and an interrupted study leaves only complete files; a
worker stopped between jobs (perhaps sending a result) ends before its next job or at the
pool's shutdown, so no result is cut in half.
"""

from __future__ import annotations

import atexit
import importlib
import os
import signal
import sys
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from contextlib import contextmanager, suppress
from multiprocessing import get_context
from types import FrameType
from typing import Any, TypeVar

_BLAS_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
R = TypeVar("R")


class Stopped(SystemExit):
    """Raised in a worker by ``SIGTERM``: its job unwinds (a file being written atomically
    is removed), then the process ends; between jobs it is not raised (see :func:`_terminated`)."""


def cores() -> int:
    """The cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def size(workers: int | None) -> int:
    """How many processes ``--workers`` stands for (default: every core)."""
    return max(1, workers or cores())


class Workers:
    """Local worker processes: spawned as the first jobs arrive, one BLAS thread each."""

    def __init__(self, workers: int | None) -> None:
        self.size = size(workers)
        self._pool = ProcessPoolExecutor(
            max_workers=self.size, mp_context=get_context("spawn"), initializer=_worker_start
        )

    def submit(self, fn: Callable[..., R], /, *args: Any) -> Future[R]:
        """Run ``fn(*args)`` in a worker (``fn`` and ``args`` picklable)."""
        with interrupts_held():  # a worker may start here: it must not see Ctrl-C
            return self._pool.submit(_job, fn, *args)

    def stop(self) -> None:
        """Stop the processes now (their unfinished jobs are not wanted; the pool has no
        public way, hence its process table). Each unwinds its job first (:class:`Stopped`)."""
        for proc in list(getattr(self._pool, "_processes", {}).values()):
            with suppress(OSError, ValueError):
                proc.terminate()

    def shutdown(self, cancel: bool = False) -> None:
        """End the processes once their jobs are done (``cancel``: the jobs not started
        are dropped)."""
        self._pool.shutdown(wait=True, cancel_futures=cancel)


@contextmanager
def local_pool(workers: int | None, warm: tuple[str, ...] = ()) -> Iterator[Workers]:
    """``workers`` processes (default: every core), one BLAS thread each (the numbers then
    do not depend on the machine). ``warm``: modules every process imports at once (they
    start now, importing while this process does the same, rather than at the first
    job). Leaving on an exception (Ctrl-C included) stops them at once rather than waiting
    for their jobs; otherwise their jobs are waited for."""
    saved = {k: os.environ.get(k) for k in _BLAS_ENV}
    os.environ.update(dict.fromkeys(_BLAS_ENV, "1"))  # read by each process as it spawns
    pool = Workers(workers)
    try:
        if warm:
            for _ in range(pool.size):  # each submission starts a process while none is idle
                pool.submit(_imported, warm)
        yield pool
    except BaseException:
        pool.stop()
        raise
    finally:
        pool.shutdown()
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@contextmanager
def interrupts_held() -> Iterator[None]:
    """Hold SIGINT back from this thread (and from processes started meanwhile, which
    inherit the mask); one that arrived meanwhile is delivered on leaving."""
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    before = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, before)


def _imported(modules: tuple[str, ...]) -> None:
    for name in modules:
        importlib.import_module(name)


def _job(fn: Callable[..., R], *args: Any) -> R:
    """A job in a worker; stopped, the worker ends once the job has unwound (stopped
    between jobs, it ends here, before starting another)."""
    if _STATUS[0]:
        os._exit(_STATUS[0])
    _IN_JOB[0] = True
    try:
        return fn(*args)
    except Stopped:
        os._exit(128 + signal.SIGTERM)
    finally:
        _IN_JOB[0] = False


def _worker_start() -> None:
    """Worker start-up: Ctrl-C is the parent's to handle (it stops the workers); a worker
    started with SIGINT held back ignores it, then lets it through. ``SIGTERM`` raises
    :class:`Stopped`. A worker whose jobs are over ends without tearing its modules down
    (:func:`_quick_exit`)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _terminated)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    atexit.register(_quick_exit)


_STATUS = [0]
"""The exit status of this worker: 0, or ``128 + SIGTERM`` once stopped."""
_IN_JOB = [False]
"""Whether this worker is inside a job's function (where a stop may unwind it)."""


def _terminated(signum: int, frame: FrameType | None) -> None:
    """``SIGTERM``: inside a job, unwind it (:class:`Stopped`). Outside one the worker may be
    sending a result: an exception there would leave half a message in the pipe, which the
    pool's result reader then waits on for ever (the executor catches it and sends another
    result after the half), so the worker ends at the next job or at the pool's shutdown
    instead, with the same status."""
    _STATUS[0] = 128 + signum
    if _IN_JOB[0]:
        raise Stopped(_STATUS[0])


def _quick_exit() -> None:
    """A worker's exit handler, registered at its start, so run after those of the modules
    its jobs imported: its jobs' results are sent and its files written and closed, so
    only its streams need flushing; the interpreter's tear-down of numpy, scipy and
    matplotlib (0.3-0.7 s a process, which the study would wait for) is skipped, and so
    are exit handlers registered before the worker started (a coverage tool measuring
    subprocesses would lose the workers' data)."""
    for stream in (sys.stdout, sys.stderr):
        with suppress(Exception):
            stream.flush()
    os._exit(_STATUS[0])
