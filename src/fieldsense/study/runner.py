"""Running a study: tasks, workers (local processes or Dask), progress and resumption.

A study is split into tasks of ``CHUNK`` runs of one cell, whatever the number of workers,
so the numbers never depend on it. Each finished task is written at once to
``DIR/parts/`` (atomically); an interrupted study (Ctrl-C, a killed worker, a full disk)
keeps them, and running the same command again computes only the missing tasks. The
parts are keyed by the configuration: a folder holding another study is refused. Each
part carries a checksum in its name; a damaged part is set aside and computed again.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import sys
import time
import zipfile
from collections.abc import Callable, Generator, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from contextlib import closing, contextmanager, suppress
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from fieldsense.config import Config
from fieldsense.errors import InputError, OutputError
from fieldsense.gp.prior import area_from_config
from fieldsense.io.tables import atomic_path
from fieldsense.study.cells import (
    cell_config,
    config_text,
    layout_blocks,
    prepare,
    simulate_chunk,
    static_std_at_readings,
)

CHUNK = 25
DIGEST = 16
"""Hex digits of a part's SHA-256 kept in its file name."""
_BLAS_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


@dataclass(frozen=True)
class Task:
    """``runs[start:stop]`` of cell ``(static, planner)``, all of static layout ``layout``."""

    static: int
    planner: str
    start: int
    stop: int
    layout: int = 0

    @property
    def name(self) -> str:
        return f"s{self.static:03d}_{self.planner}_{self.start:05d}"


class StudyInterruptedError(Exception):
    """The study stopped before every task finished; what finished is kept."""


def tasks_of(cfg: Config, runs: int) -> list[Task]:
    """Every task of the study, cell by cell; a task never spans two static layouts."""
    blocks = layout_blocks(cfg.study.layouts, runs)
    return [
        Task(c, p, s, min(s + CHUNK, stop), b)
        for c in cfg.study.static_counts
        for p in cfg.study.planners
        for b, (start, stop) in enumerate(blocks)
        for s in range(start, stop, CHUNK)
    ]


def run_task(text: str, task: Task) -> dict[str, Any]:
    """Compute one task (in a worker): RMSE of its runs; at the start of a layout's block,
    the static-only std at the mobile readings; run 0's final map if it has it."""
    runs = np.arange(task.start, task.stop)
    rmse, finals = simulate_chunk(text, task.static, task.planner, runs, task.layout)
    out: dict[str, Any] = {"rmse": rmse}
    cfg = cell_config(text)
    if task.start == layout_blocks(cfg.study.layouts, cfg.study.runs)[task.layout][0]:
        out["seeking"] = static_std_at_readings(text, task.static, task.planner, task.layout)
    if task.start == 0:  # what the figures show of this cell
        cell = prepare(text, task.static, task.planner)
        static = cell.prior.condition(cell.readings[: int(cell.bounds[0])])
        area = area_from_config(cell_config(text))
        out |= {
            "final": finals[0],
            "path": cell.plan.path,
            "nodes": cell.placement.poses.position[:, :2],
            "static_std": static.prior_std(area),
        }
    return out


class Store:
    """The ``parts`` folder of a study: one ``.npz`` per finished task, checksummed.

    A part is named ``<task>_<stop>.<digest>.npz``, the digest being the first 16 hex
    digits of the SHA-256 of its bytes: a part whose bytes do not match its name (a damaged
    disk, a copy cut short) is not done, is set aside and computed again. Parts of earlier
    versions, without a digest, are trusted when ``numpy`` reads every array (the zip
    members' CRC-32 is checked).
    """

    def __init__(self, out: Path, text: str) -> None:
        self.dir = out / "parts"
        self.key = hashlib.sha256(text.encode()).hexdigest()
        self.damaged: list[Path] = []
        manifest = self.dir / "manifest.json"
        if manifest.exists():
            try:
                key = json.loads(manifest.read_text())["config_sha256"]
            except (OSError, ValueError, KeyError, TypeError):
                raise InputError(f"{manifest}: unreadable study manifest") from None
            if key != self.key:
                raise InputError(
                    f"{out}: holds a study with another configuration; use another --out "
                    f"or remove {self.dir}"
                )
        else:
            try:
                self.dir.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                why = exc.strerror or exc
                raise OutputError(f"{self.dir}: cannot be created ({why})") from None
            _atomic_bytes(manifest, json.dumps({"config_sha256": self.key}).encode())

    def path(self, task: Task, data: bytes) -> Path:
        """Where the part of ``task`` holding ``data`` is written."""
        digest = hashlib.sha256(data).hexdigest()[:DIGEST]
        return self.dir / f"{task.name}_{task.stop:05d}.{digest}.npz"

    def find(self, task: Task) -> Path | None:
        """The sound part of ``task``, if any; damaged ones are recorded in ``damaged``."""
        stem = f"{task.name}_{task.stop:05d}"
        for found in sorted(self.dir.glob(f"{stem}*.npz")):
            if found not in self.damaged and _sound(found, found.name[len(stem) :]):
                return found
            if found not in self.damaged:
                self.damaged.append(found)
        return None

    def done(self, task: Task) -> bool:
        return self.find(task) is not None

    def set_aside(self) -> int:
        """Rename the damaged parts ``*.damaged`` (kept for inspection, never read again);
        how many there were."""
        n = len(self.damaged)
        for bad in self.damaged:
            with suppress(OSError):
                os.replace(bad, bad.with_name(bad.name + ".damaged"))
        self.damaged.clear()  # a part computed again may take the same name
        return n

    def save(self, task: Task, result: dict[str, Any]) -> None:
        import io

        buf = io.BytesIO()
        np.savez(buf, **result)
        data = buf.getvalue()
        _atomic_bytes(self.path(task, data), data)

    def load(self, task: Task) -> dict[str, Any]:
        found = self.find(task)
        if found is None:
            raise StudyInterruptedError(f"the part of task {task.name} is missing or damaged")
        with np.load(found) as data:
            return {k: data[k] for k in data.files}


def _sound(path: Path, tail: str) -> bool:
    """Whether a part's bytes match the digest in its name (``tail``: ``.<digest>.npz``),
    or, for a part without one (``.npz``), whether every array reads back."""
    try:
        if tail == ".npz":
            with np.load(path) as data:
                for k in data.files:
                    data[k]
            return True
        digest = tail.removeprefix(".").removesuffix(".npz")
        return hashlib.sha256(path.read_bytes()).hexdigest()[:DIGEST] == digest
    except (OSError, ValueError, EOFError, zipfile.BadZipFile):
        return False


def _atomic_bytes(path: Path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def run_tasks(
    cfg: Config,
    out: Path,
    runs: int,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Store:
    """Compute every missing task, saving each as it finishes; see the module docstring."""
    text = config_text(cfg)
    client = _connect(scheduler) if scheduler else None
    store = Store(out, text)
    todo = [t for t in tasks_of(cfg, runs) if not store.done(t)]
    damaged = store.set_aside()
    if damaged:
        print(
            f"{damaged} damaged part{'s' * (damaged > 1)} in "
            f"{store.dir} (checksum mismatch or unreadable) set aside as *.damaged; "
            "computing them again",
            file=sys.stderr,
        )
    total = len(cfg.study.static_counts) * len(cfg.study.planners) * runs
    done_runs = total - sum(t.stop - t.start for t in todo)
    if progress:
        progress(done_runs, total)
    results = _dask(client, text, todo) if client is not None else _local(workers, text, todo)
    why = ""
    try:
        with closing(results):
            for task, result in results:
                store.save(task, result)
                done_runs += task.stop - task.start
                if progress:
                    progress(done_runs, total)
    except KeyboardInterrupt:
        why = "interrupted"
    except StudyInterruptedError as exc:
        why = str(exc)
    except OSError as exc:
        why = f"cannot write the results ({exc.strerror or exc})"
    except OutputError as exc:
        why = f"cannot write the results ({exc})"
    if why:
        raise StudyInterruptedError(
            f"{why}: {done_runs} of {total} runs kept in {out}; run the same "
            f"command again to finish"
        )
    return store


def _local(
    workers: int | None, text: str, todo: list[Task]
) -> Generator[tuple[Task, dict[str, Any]], None, None]:
    """Local processes (spawned, one BLAS thread each), results as they finish."""
    from concurrent.futures.process import BrokenProcessPool

    if not todo:
        return
    n = max(1, workers or os.cpu_count() or 1)
    saved = {k: os.environ.get(k) for k in _BLAS_ENV}
    os.environ.update(dict.fromkeys(_BLAS_ENV, "1"))
    pool = ProcessPoolExecutor(
        max_workers=n, mp_context=get_context("spawn"), initializer=_ignore_interrupts
    )
    try:
        pending: dict[Future[dict[str, Any]], Task] = {}
        queue = list(reversed(todo))
        while queue or pending:
            while queue and len(pending) < 2 * n:
                task = queue.pop()
                with _interrupts_held():  # a worker may start here: it must not see Ctrl-C
                    pending[pool.submit(run_task, text, task)] = task
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                task = pending.pop(fut)
                try:
                    yield task, fut.result()
                except BrokenProcessPool:
                    raise StudyInterruptedError("a worker process died") from None
    except BaseException:
        # Ctrl-C or a failure here: the workers' unfinished tasks are not wanted; stop them
        # rather than wait (the pool has no public way, hence its process table)
        for proc in list(getattr(pool, "_processes", {}).values()):
            with suppress(OSError, ValueError):
                proc.terminate()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@contextmanager
def _interrupts_held() -> Iterator[None]:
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


def _ignore_interrupts() -> None:
    """Worker start-up: Ctrl-C is the parent's to handle (it stops the workers); a worker
    started with SIGINT held back ignores it, then lets it through."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def _connect(address: str) -> Any:
    """A Dask distributed client of the scheduler at ``address`` (``tcp://host:8786``)."""
    try:
        from distributed import Client
    except ImportError:
        raise InputError(
            "--scheduler needs Dask distributed: pip install 'fieldsense[distributed]'"
        ) from None
    try:
        return Client(address, timeout="10s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise InputError(f"--scheduler {address}: cannot connect ({exc})") from None


def _dask(
    client: Any, text: str, todo: list[Task]
) -> Generator[tuple[Task, dict[str, Any]], None, None]:
    """Tasks on the Dask cluster behind ``client``, results as they finish."""
    from distributed import as_completed

    try:
        futures = {client.submit(run_task, text, t, pure=False): t for t in todo}
        for fut in as_completed(futures):
            yield futures[fut], fut.result()
    finally:
        client.close()


def print_progress() -> Callable[[int, int], None]:
    """A progress callback: a tqdm bar when available, else a line every 10 %."""
    try:
        from tqdm import tqdm
    except ImportError:
        tqdm = None
    state: dict[str, Any] = {"bar": None, "last": -1, "t0": time.perf_counter()}

    def update(done: int, total: int) -> None:
        if tqdm is not None:
            if state["bar"] is None:
                state["bar"] = tqdm(
                    total=total,
                    initial=done,
                    unit="run",
                    file=sys.stderr,
                    desc="study",
                    dynamic_ncols=True,
                )
            else:
                state["bar"].update(done - state["bar"].n)
            if done >= total:
                state["bar"].close()
            return
        tenth = 10 * done // max(total, 1)
        if tenth != state["last"]:
            state["last"] = tenth
            print(f"study: {done}/{total} runs", file=sys.stderr)

    return update
