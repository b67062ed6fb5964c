"""Cell preparations as tasks of their own: each cell of a study is prepared once and shared.

Preparing a cell (:func:`fieldsense.study.cells.build`: the plan, the readings' poses, the
sampling map and the Kalman gains) costs seconds, a task of 25 runs a fraction of that. A
study therefore prepares each cell it still needs once, as a task on its workers (cells in
parallel, the costliest planners first), before any of that cell's runs; the static
placements the cells start from are computed once beforehand, in the study's own process.
Each preparation is written to ``DIR/parts/cells/`` and handed to the runs of its cell: a
local worker writes the file itself (:func:`store_job`; only its name goes back to the
study's process) and keeps the cell for the runs that come to it, the other workers read
the file; a Dask cluster passes the bytes from the worker that prepared them to the others
and back to the study's process, which writes them. A resumed study reads the stored
preparations and prepares nothing again.

A preparation is the pickled :class:`~fieldsense.study.cells.Cell` (protocol 5; numpy arrays
round-trip bitwise), named ``<cell>.<key>.<digest>.pkl``: ``<key>`` the first 16 hex digits
of the SHA-256 of the study's configuration, the cell and the fieldsense version (another
configuration or version never reads it), ``<digest>`` those of the SHA-256 of its bytes.
A file whose bytes do not match, or which does not unpickle to its cell, is set aside as
``*.damaged`` and prepared again. Unpickling runs code named in the file: resume only from
folders you trust, as for any pickle.
"""

from __future__ import annotations

import hashlib
import mmap
import os
import pickle
import threading
from collections import OrderedDict
from collections.abc import Iterable
from contextlib import suppress
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, TypeVar

from fieldsense._version import __version__
from fieldsense.errors import OutputError
from fieldsense.io.tables import atomic_path
from fieldsense.planning.placement import Placement
from fieldsense.study.cells import (
    Cell,
    _single_thread_blas,
    build,
    built,
    cell_layout,
    placement_of,
)

DIGEST = 16
"""Hex digits of a SHA-256 kept in a preparation's file name."""
COST_ORDER = ("mi", "entropy", "grid")
"""Planners from the costliest preparation to the cheapest (the greedy planners score
every candidate move); preparations start in this order, so the longest come first."""
_CACHE = 2
"""Preparations a worker keeps unpickled (a study's tasks come cell by cell)."""


class _Task(Protocol):
    """What a task of runs says about its cell."""

    @property
    def static(self) -> int: ...
    @property
    def planner(self) -> str: ...
    @property
    def layout(self) -> int: ...


T = TypeVar("T", bound=_Task)


@dataclass(frozen=True)
class CellKey:
    """One cell of a study: static count, planner and layout (:func:`cell_layout`)."""

    static: int
    planner: str
    layout: int = 0

    @property
    def name(self) -> str:
        return f"s{self.static:03d}_{self.planner}_l{self.layout:03d}"


def key_of(task: _Task) -> CellKey:
    """The cell a task of runs belongs to."""
    return CellKey(task.static, task.planner, cell_layout(task.static, task.planner, task.layout))


def cells_of(tasks: Iterable[_Task]) -> list[CellKey]:
    """The cells the tasks need, each once, costliest preparation first."""
    keys = dict.fromkeys(key_of(t) for t in tasks)
    rank = {p: i for i, p in enumerate(COST_ORDER)}
    return sorted(keys, key=lambda k: (rank.get(k.planner, len(rank)), -k.static, k.layout))


def prepare_job(text: str, key: CellKey, placement: Placement, ref: str) -> tuple[bytes, int]:
    """Prepare one cell (in a worker, with one BLAS thread): its pickled bytes and how many
    cells this call prepared (1). The cell stays unpickled here under ``ref``
    (:meth:`CellStore.ref`) for the tasks of its runs that come to this worker."""
    before = built()
    with _single_thread_blas():
        cell = build(text, key.static, key.planner, key.layout, placement)
    data = pickle.dumps(cell, protocol=5)
    _remember(ref, cell)
    return data, built() - before


def store_job(text: str, key: CellKey, placement: Placement, cells: CellStore) -> tuple[Path, int]:
    """:func:`prepare_job` in a local worker, which writes the preparation to ``cells``
    itself (:meth:`CellStore.save`: atomically, checksummed): its path and how many cells
    this call prepared (1). The study's process never handles the bytes."""
    data, prepared = prepare_job(text, key, placement, cells.ref(key))
    return cells.save(key, data), prepared


def placements(text: str, keys: list[CellKey]) -> dict[CellKey, Placement]:
    """The static placement each cell to prepare starts from, each computed once (here,
    with one BLAS thread, as the workers compute)."""
    with _single_thread_blas():
        found = {(k.static, k.layout): placement_of(text, k.static, k.layout) for k in keys}
    return {k: found[k.static, k.layout] for k in keys}


_LOADED: OrderedDict[str, Cell] = OrderedDict()
_LOCK = threading.Lock()  # a Dask worker may run several tasks at once, in threads


class DamagedCellError(Exception):
    """A preparation handed to a worker does not unpickle to a cell."""


def load(ref: str, source: Path | bytes) -> Cell:
    """The cell of preparation ``ref`` (:meth:`CellStore.ref`) from its file or bytes, kept
    unpickled for the next tasks of the same cell in this process. The file is not hashed
    again: the study's process wrote it, or checked it, just before handing it out."""
    with _LOCK:
        cell = _LOADED.get(ref)
    if cell is None:
        data = source.read_bytes() if isinstance(source, Path) else source
        cell = _unpickle(data)
        if cell is None:
            where = source if isinstance(source, Path) else ref
            raise DamagedCellError(f"{where}: the cell preparation is damaged")
    _remember(ref, cell)
    return cell


def _remember(ref: str, cell: Cell) -> None:
    with _LOCK:
        _LOADED[ref] = cell
        _LOADED.move_to_end(ref)
        while len(_LOADED) > _CACHE:
            _LOADED.popitem(last=False)


def _unpickle(data: bytes) -> Cell | None:
    try:
        cell = pickle.loads(data)  # the study's own file, checksummed
    except Exception:  # any failure to unpickle: not a sound preparation
        return None
    return cell if isinstance(cell, Cell) else None


class CellStore:
    """The ``cells`` folder beside a study's parts: one checksummed file per preparation."""

    def __init__(self, parts: Path, text: str) -> None:
        self.dir = parts / "cells"
        self.text = text
        self.damaged: list[Path] = []
        self.written: dict[CellKey, Path] = {}

    def key(self, key: CellKey) -> str:
        """The first hex digits of the SHA-256 of what determines the cell."""
        what = f"{self.text}\n[cell]\n{key.static} {key.planner} {key.layout}\n{__version__}"
        return hashlib.sha256(what.encode()).hexdigest()[:DIGEST]

    def ref(self, key: CellKey) -> str:
        """The name of cell ``key`` of this study (configuration and version included)."""
        return f"{key.name}.{self.key(key)}"

    def path(self, key: CellKey, data: bytes) -> Path:
        """Where the preparation of ``key`` holding ``data`` is written."""
        digest = hashlib.sha256(data).hexdigest()[:DIGEST]
        return self.dir / f"{self.ref(key)}.{digest}.pkl"

    def find(self, key: CellKey) -> Path | None:
        """The sound preparation of ``key``, if any (its bytes match their digest and
        unpickle to a cell of that name); damaged ones are recorded in ``damaged``."""
        stem = f"{self.ref(key)}."
        for found in sorted(self.dir.glob(f"{stem}*.pkl")):
            if found in self.damaged:
                continue
            digest = found.name[len(stem) : -len(".pkl")]
            with suppress(OSError):
                data = found.read_bytes()
                if hashlib.sha256(data).hexdigest()[:DIGEST] == digest:
                    cell = _unpickle(data)
                    if cell is not None and CellKey(cell.static, cell.planner, cell.layout) == key:
                        return found
            self.damaged.append(found)
        return None

    def save(self, key: CellKey, data: bytes) -> Path:
        """Write one preparation atomically; its path."""
        path = self.path(key, data)
        try:
            self.dir.mkdir(exist_ok=True)
        except OSError as exc:
            raise OutputError(f"{self.dir}: cannot be created ({exc.strerror or exc})") from None
        with atomic_path(path) as tmp:
            _write_uncached(tmp, data)
        self.written[key] = path
        return path

    def set_aside(self) -> int:
        """Rename the damaged preparations ``*.damaged``; how many there were."""
        n = len(self.damaged)
        for bad in self.damaged:
            with suppress(OSError):
                os.replace(bad, bad.with_name(bad.name + ".damaged"))
        self.damaged.clear()
        return n


_BLOCK = 4096
"""Alignment (bytes) of a write that bypasses the page cache: address, size and offset."""
_BUFFER: list[mmap.mmap] = []
"""This process's page-aligned buffer for such writes, kept for the next preparation."""


def _write_uncached(path: Path, data: bytes) -> None:
    """Create ``path`` holding ``data``, written past the page cache (``O_DIRECT``) where
    the system and the file system allow it, else as usual (the bytes on disk are the
    same). A preparation is written once and read by a few workers: a buffered write of
    its 60 MB cost 0.5-0.9 s of system time on the 2-core machine the study is timed on
    (allocating the cache's pages), a direct one 0.05 s, and the readers' buffered reads
    0.05 s."""
    direct = getattr(os, "O_DIRECT", 0)
    if direct:
        try:
            _write_direct(path, data, direct)
            return
        except OSError:  # refused (file system, alignment) or failed: write as usual
            pass
    path.write_bytes(data)


def _write_direct(path: Path, data: bytes, flag: int) -> None:
    size = -(-len(data) // _BLOCK) * _BLOCK
    if not _BUFFER or len(_BUFFER[0]) < size:
        _BUFFER[:] = [mmap.mmap(-1, size)]  # anonymous memory is page-aligned
    view = memoryview(_BUFFER[0])[:size]
    view[: len(data)] = data
    view[len(data) :] = bytes(size - len(data))
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | flag, 0o644)
    try:
        done = 0
        while done < size:
            done += os.write(fd, view[done:])
        os.ftruncate(fd, len(data))
    finally:
        os.close(fd)
        view.release()


@dataclass(frozen=True)
class Shared:
    """The cells a study's missing tasks need: those stored (by path) and those to prepare
    (with their static placements)."""

    cells: CellStore
    stored: dict[CellKey, Path]
    missing: dict[CellKey, Placement]

    def split(self, todo: list[T]) -> tuple[list[T], dict[CellKey, list[T]]]:
        """The tasks whose cells are stored, and the others by cell."""
        ready: list[T] = []
        waiting: dict[CellKey, list[T]] = {}
        for t in todo:
            if key_of(t) in self.stored:
                ready.append(t)
            else:
                waiting.setdefault(key_of(t), []).append(t)
        return ready, waiting
