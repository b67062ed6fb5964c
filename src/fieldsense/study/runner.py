"""Running a study: tasks, workers (local processes or Dask), progress and resumption.

A study is split into tasks of ``CHUNK`` runs of one cell, whatever the number of workers,
so the numbers never depend on it. Each finished task is written at once to
``DIR/parts/`` (atomically); an interrupted study (Ctrl-C, a killed worker, a full disk)
keeps them, and running the same command again computes only the missing tasks. The
parts are keyed by the configuration: a folder holding another study is refused. Each
part carries a checksum in its name; a damaged part is set aside and computed again.
The cells the tasks need are prepared first, once per study, on the same workers, and
shared with every task of their runs (:mod:`fieldsense.study.prepared`). Local workers are
a :func:`~fieldsense.study.pool.local_pool`, which the caller may pass in and keep for the
figures.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
import zipfile
from collections.abc import Callable, Generator
from concurrent.futures import FIRST_COMPLETED, Future, wait
from contextlib import closing, nullcontext, suppress
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fieldsense.config import Config
from fieldsense.errors import InputError, OutputError
from fieldsense.gp.prior import area_from_config
from fieldsense.io.tables import atomic_path
from fieldsense.study.cells import (
    STUDY_SEEDS,
    Cell,
    _single_thread_blas,
    built,
    cell_config,
    config_text,
    layout_blocks,
    prepare,
    simulate_chunk,
    static_std_at_readings,
)
from fieldsense.study.pool import Workers, cores, local_pool
from fieldsense.study.prepared import (
    CellKey,
    CellStore,
    DamagedCellError,
    Shared,
    cells_of,
    key_of,
    load,
    placements,
    prepare_job,
    store_job,
)
from fieldsense.study.solver import describe_study

CHUNK = 25
DIGEST = 16
"""Hex digits of a part's SHA-256 kept in its file name."""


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


def run_task(text: str, task: Task, cell: Cell | None = None) -> dict[str, Any]:
    """Compute one task (in a worker): RMSE of its runs; at the start of a layout's block,
    the static-only std at the mobile readings; run 0's final map if it has it. ``cell``:
    the task's cell, prepared (default: :func:`~fieldsense.study.cells.prepare` it here)."""
    if cell is None:
        with _single_thread_blas():  # as the workers prepare: the same numbers
            cell = prepare(text, task.static, task.planner, task.layout)
    runs = np.arange(task.start, task.stop)
    rmse, finals = simulate_chunk(text, task.static, task.planner, runs, task.layout, cell)
    out: dict[str, Any] = {"rmse": rmse}
    cfg = cell_config(text)
    if task.start == layout_blocks(cfg.study.layouts, cfg.study.runs)[task.layout][0]:
        out["seeking"] = static_std_at_readings(text, task.static, task.planner, task.layout, cell)
    if task.start == 0:  # what the figures show of this cell (layout 0)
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
        # the seed scheme too: when it changes (as when layouts began to shift MI's
        # lattice), the same configuration computes other numbers, and an older folder
        # must not be resumed
        self.key = hashlib.sha256(f"{text}\n{STUDY_SEEDS}".encode()).hexdigest()
        self.damaged: list[Path] = []
        self.prepared = 0  # cells prepared by the last run_tasks, in whichever process
        self.reused = 0  # cells it read back from the folder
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


def run_job(text: str, task: Task, ref: str, source: Path | bytes) -> tuple[dict[str, Any], int]:
    """:func:`run_task` in a worker, on its cell's stored preparation ``ref`` (a file, or
    its bytes on a Dask worker): its result and how many cells it prepared (none)."""
    before = built()
    result = run_task(text, task, load(ref, source))
    return result, built() - before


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
    announce: Callable[[str], None] | None = None,
    pool: Workers | None = None,
) -> Store:
    """Compute every missing task, saving each as it finishes; see the module docstring.
    The cells the missing tasks need are prepared first, each once, on the same workers
    (:mod:`fieldsense.study.prepared`); the store returned counts them (``prepared``: by
    this call, in whichever process; ``reused``: read back from the folder). ``pool``: the
    local processes to use (:func:`~fieldsense.study.pool.local_pool`, of ``workers``
    processes), kept for the caller's next jobs; default: a pool of its own."""
    if pool is not None and scheduler:
        raise ValueError("run_tasks: give a local pool or a Dask scheduler, not both")
    text = config_text(cfg)
    client = _connect(scheduler) if scheduler else None
    store = Store(out, text)
    cells = CellStore(store.dir, text)
    todo = [t for t in tasks_of(cfg, runs) if not store.done(t)]
    needed = cells_of(todo)
    stored = {k: p for k in needed if (p := cells.find(k)) is not None}
    _report_damaged(store.set_aside(), store.dir, "part", "computing them")
    _report_damaged(cells.set_aside(), cells.dir, "cell preparation", "preparing them")
    missing = placements(text, [k for k in needed if k not in stored])
    store.reused = len(stored)
    if announce and needed:
        announce(describe_study(cfg))
        announce(
            f"study: {len(missing)} of {len(needed)} cells to prepare (plan, readings, "
            f"gains), once each, shared by the workers; {len(stored)} read back from "
            f"{cells.dir}"
        )
    total = len(cfg.study.static_counts) * len(cfg.study.planners) * runs
    done_runs = total - sum(t.stop - t.start for t in todo)
    if progress:
        progress(done_runs, total)
    shared = Shared(cells, stored, missing)
    results = (
        _dask(client, text, todo, shared)
        if client is not None
        else _local(pool, workers, text, todo, shared)
    )
    why = ""
    try:
        with closing(results):
            for item, result, prepared in results:
                store.prepared += prepared
                if isinstance(item, CellKey):
                    if isinstance(result, Path):  # written by the local worker
                        cells.written[item] = result
                    else:
                        cells.save(item, result)
                    continue
                store.save(item, result)
                done_runs += item.stop - item.start
                if progress:
                    progress(done_runs, total)
    except KeyboardInterrupt:
        why = "interrupted"
    except (StudyInterruptedError, DamagedCellError) as exc:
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


def _report_damaged(n: int, folder: Path, what: str, again: str) -> None:
    if n:
        print(
            f"{n} damaged {what}{'s' * (n > 1)} in {folder} (checksum mismatch or "
            f"unreadable) set aside as *.damaged; {again} again",
            file=sys.stderr,
        )


Event = tuple["Task | CellKey", Any, int]
"""A finished job: a task and its result, or a cell and its preparation (the file a local
worker wrote, or the bytes a Dask worker sent); and how many cells the job prepared."""


def _local(
    pool: Workers | None,
    workers: int | None,
    text: str,
    todo: list[Task],
    shared: Shared,
) -> Generator[Event, None, None]:
    """Local processes (``pool``, or a :func:`~fieldsense.study.pool.local_pool` of
    ``workers`` of its own), jobs as they finish: the missing cells' preparations first,
    each cell's tasks once its preparation is written (see :func:`_jobs`)."""
    from concurrent.futures.process import BrokenProcessPool

    if not todo:
        return
    with nullcontext(pool) if pool is not None else local_pool(workers) as local:
        try:
            yield from _jobs(local, text, todo, shared)
        except BrokenProcessPool:
            local.stop()
            raise StudyInterruptedError("a worker process died") from None
        except BaseException:
            local.stop()  # Ctrl-C or a failure here: the unfinished jobs are not wanted
            raise


def _jobs(
    pool: Workers, text: str, todo: list[Task], shared: Shared
) -> Generator[Event, None, None]:
    """:func:`_local`'s jobs on ``pool``, at most two per process at a time. Who writes a
    cell's preparation: while the workers leave a core free, this process (it is idle
    meanwhile, and the workers go on computing: the write, about 60 MB, costs a fraction
    of a second); when they take every core, the worker that prepared it (saving the copy
    of its bytes to this process)."""
    cells = shared.cells
    here = pool.size < cores()
    preps = list(shared.missing)
    sources = dict(shared.stored)
    ready, waiting = shared.split(todo)
    pending: dict[Future[tuple[Any, int]], Task | CellKey] = {}
    while preps or ready or pending:
        while (preps or ready) and len(pending) < 2 * pool.size:
            if preps:
                key = preps.pop(0)
                place = shared.missing[key]
                pending[
                    pool.submit(prepare_job, text, key, place, cells.ref(key))
                    if here
                    else pool.submit(store_job, text, key, place, cells)
                ] = key
            else:
                task = ready.pop(0)
                ref, path = cells.ref(key_of(task)), sources[key_of(task)]
                pending[pool.submit(run_job, text, task, ref, path)] = task
        finished, _ = wait(pending, return_when=FIRST_COMPLETED)
        for fut in finished:
            item = pending.pop(fut)
            result, prepared = fut.result()
            yield item, result, prepared
            if isinstance(item, CellKey):  # written by the worker, or just now by the study
                sources[item] = result if isinstance(result, Path) else cells.written[item]
                ready += waiting.pop(item, [])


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


def _dask(client: Any, text: str, todo: list[Task], shared: Shared) -> Generator[Event, None, None]:
    """Jobs on the Dask cluster behind ``client``, as they finish: each missing cell is
    prepared once on some worker and its bytes passed by Dask to the workers running its
    tasks (stored cells are scattered from here); each preparation also comes back here
    to be written."""
    from distributed import as_completed

    try:
        cells = shared.cells
        data: dict[CellKey, Any] = {}
        jobs: dict[Any, Task | CellKey] = {}
        for key, place in shared.missing.items():
            prep = client.submit(
                prepare_job, text, key, place, cells.ref(key), pure=False, priority=1
            )
            jobs[prep] = key
            data[key] = client.submit(_bytes_of, prep, pure=False, priority=1)
        for key, path in shared.stored.items():
            data[key] = client.scatter(path.read_bytes())
        for t in todo:
            ref = cells.ref(key_of(t))
            jobs[client.submit(run_job, text, t, ref, data[key_of(t)], pure=False)] = t
        for fut in as_completed(list(jobs)):
            result, prepared = fut.result()
            yield jobs[fut], result, prepared
    finally:
        client.close()


def _bytes_of(prepared: tuple[bytes, int]) -> bytes:
    """A preparation's bytes (on the Dask worker that holds them)."""
    return prepared[0]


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
