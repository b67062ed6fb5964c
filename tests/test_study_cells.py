"""A study prepares each cell once, shares it with every worker and reuses it on resume
(issue 11, item 4): counted in the workers themselves, local processes and Dask alike."""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from fieldsense.config import Config, from_mapping
from fieldsense.study.cells import cell_layout, config_text, lattice_shift, layout_offset
from fieldsense.study.report import collect
from fieldsense.study.runner import run_task, run_tasks, tasks_of

sys.path.insert(0, str(Path(__file__).resolve().parent))
from studies import small_study

# test_study.py's small study (2 x 2 m, 10 s at 5 Hz, 0 and 3 nodes) with two static
# layouts: without nodes the grid and entropy cells do not depend on the layout, MI's does
# (its quadrature lattice is re-drawn per layout); with 3 nodes every planner's does
SMALL = small_study(extra="layouts = 2\n")
RUNS = 30
CELLS = 2 + 1 * 2 + 3 * 2


@pytest.fixture
def cfg() -> Config:
    return from_mapping(tomllib.loads(SMALL))


def _rmse(cfg: Config, out: Path) -> np.ndarray:
    return collect(cfg, run_tasks(cfg, out, RUNS, workers=1), RUNS).rmse


def _clear_parts(out: Path) -> None:
    for part in (out / "parts").glob("*.npz"):
        part.unlink()


def test_each_cell_is_prepared_once_and_a_resumed_study_reuses_it(
    cfg: Config, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Two local workers on two cores (each writes the cells it prepares): every cell
    prepared once in all (the workers count what they prepare, the runs' tasks included),
    stored once; a task computed alone in this process, preparing its cell itself, gives
    the same numbers bitwise. Resumed with every part gone and one preparation damaged,
    only that one is prepared again, and the numbers are bitwise the same; resumed on one
    worker (a core left free: this process writes the preparations), nothing is prepared
    again and the numbers are the same."""
    from fieldsense.study import runner

    monkeypatch.setattr(runner, "cores", lambda: 2)
    out = tmp_path / "study"
    store = run_tasks(cfg, out, RUNS, workers=2)
    assert (store.prepared, store.reused) == (CELLS, 0)
    files = sorted((out / "parts" / "cells").glob("*.pkl"))
    assert len(files) == CELLS
    first = collect(cfg, store, RUNS).rmse
    assert not np.isnan(first).any()
    tasks = tasks_of(cfg, RUNS)
    for task in (tasks[0], tasks[-1]):  # no nodes, layout 0; three nodes, layout 1
        alone = run_task(config_text(cfg), task)["rmse"]
        np.testing.assert_array_equal(alone, store.load(task)["rmse"])

    _clear_parts(out)
    data = bytearray(files[0].read_bytes())
    data[len(data) // 2] ^= 0xFF
    files[0].write_bytes(bytes(data))
    again = run_tasks(cfg, out, RUNS, workers=2)
    assert (again.prepared, again.reused) == (1, CELLS - 1)
    assert files[0].with_name(files[0].name + ".damaged").exists()
    assert len(list((out / "parts" / "cells").glob("*.pkl"))) == CELLS
    np.testing.assert_array_equal(collect(cfg, again, RUNS).rmse, first)

    _clear_parts(out)
    last = run_tasks(cfg, out, RUNS, workers=1)
    assert (last.prepared, last.reused) == (0, CELLS)
    np.testing.assert_array_equal(collect(cfg, last, RUNS).rmse, first)


def test_a_dask_cluster_prepares_each_cell_once(cfg: Config, tmp_path: Path) -> None:
    """Two Dask worker processes: each cell prepared once on the cluster (counted on the
    workers), its preparation written here; a local resume then prepares nothing and the
    numbers equal a study from scratch on one local worker, bitwise."""
    distributed = pytest.importorskip("distributed")
    out = tmp_path / "dask"
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        store = run_tasks(cfg, out, RUNS, scheduler=cluster.scheduler_address)
    assert (store.prepared, store.reused) == (CELLS, 0)
    assert len(list((out / "parts" / "cells").glob("*.pkl"))) == CELLS
    dask_rmse = collect(cfg, store, RUNS).rmse
    _clear_parts(out)
    local = run_tasks(cfg, out, RUNS, workers=2)
    assert (local.prepared, local.reused) == (0, CELLS)
    np.testing.assert_array_equal(collect(cfg, local, RUNS).rmse, dask_rmse)
    np.testing.assert_array_equal(_rmse(cfg, tmp_path / "fresh"), dask_rmse)


def test_layouts_redraw_mi_lattice_but_not_the_other_planners_cells(cfg: Config) -> None:
    """``[study] layouts``: without static nodes the grid's and entropy's cells are the same
    for every layout (one preparation serves all), MI's is re-drawn per layout; layout 0 is
    unshifted and layout b's shift is the static offset's uniform deviates in cells."""
    assert [cell_layout(0, p, 1) for p in ("grid", "entropy", "mi", "horizon")] == [0, 0, 1, 1]
    assert cell_layout(3, "grid", 1) == 1
    assert lattice_shift(cfg, 0) == (0.0, 0.0)
    s = cfg.static.candidate_spacing
    shift, offset = np.array(lattice_shift(cfg, 1)), np.array(layout_offset(cfg, 1))
    assert np.all(np.abs(shift) <= 0.5)
    np.testing.assert_allclose(shift * s, offset, atol=1e-12)


def test_a_folder_of_the_previous_layout_scheme_is_refused(cfg: Config, tmp_path: Path) -> None:
    """A folder keyed as before layouts shifted MI's lattice (the configuration's SHA-256
    alone) may hold other numbers for the same configuration: refused, with one layout
    and with several. The key covers the seed scheme."""
    import hashlib
    import json

    from fieldsense.errors import InputError
    from fieldsense.study.cells import STUDY_SEEDS
    from fieldsense.study.runner import Store

    for layouts in (1, 2):
        text = config_text(cfg.with_values(study={"layouts": layouts}))
        folder = tmp_path / f"l{layouts}"
        old = {"config_sha256": hashlib.sha256(text.encode()).hexdigest()}
        (folder / "parts").mkdir(parents=True)
        (folder / "parts" / "manifest.json").write_text(json.dumps(old))
        with pytest.raises(InputError, match="another configuration"):
            Store(folder, text)
        new = hashlib.sha256(f"{text}\n{STUDY_SEEDS}".encode()).hexdigest()
        assert Store(tmp_path / f"new{layouts}", text).key == new


def test_a_preparation_is_written_past_the_page_cache_with_the_same_bytes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A preparation's file holds exactly its bytes, whether written past the page cache
    (``O_DIRECT``, sizes padded to 4096 bytes and cut back) or, where that is refused (as
    some file systems do), as usual."""
    import errno
    import os

    from fieldsense.study import prepared

    data = os.urandom(3 * 4096 + 123)  # not a whole number of blocks
    prepared._write_uncached(tmp_path / "a", data)
    assert (tmp_path / "a").read_bytes() == data
    prepared._write_uncached(tmp_path / "b", data[:4096])
    assert (tmp_path / "b").read_bytes() == data[:4096]
    real = os.open

    def refuse_direct(path: str, flags: int, *args: int) -> int:
        if flags & getattr(os, "O_DIRECT", 0):
            raise OSError(errno.EINVAL, "Invalid argument")
        return real(path, flags, *args)

    monkeypatch.setattr(os, "open", refuse_direct)
    prepared._write_uncached(tmp_path / "c", data[:100])
    assert (tmp_path / "c").read_bytes() == data[:100]
