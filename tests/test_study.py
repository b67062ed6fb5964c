"""The simulation study end to end (issue 3): outputs, resumption, workers, Dask."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fieldsense.cli.main import main
from fieldsense.config import load
from fieldsense.gp.prior import area_from_config
from fieldsense.study.cells import _filtered, _generic, config_text, prepare, run_fields, run_noise
from fieldsense.study.runner import CHUNK
from studies import small_study

# A small study with the paper's physics: 2 x 2 m, 10 s of flight at 5 Hz, 0 and 3 nodes.
SMALL = small_study()


@pytest.fixture
def cfg_path(tmp_path: Path) -> Path:
    path = tmp_path / "study.toml"
    path.write_text(SMALL)
    return path


def _rmse(out: Path) -> np.ndarray:
    with xr.open_dataset(out / "results.nc") as ds:
        return ds["rmse"].values


def test_small_study_end_to_end(
    cfg_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    assert main(["simulate", str(cfg_path), "--out", str(out), "--workers", "2", "--quiet"]) == 0
    with xr.open_dataset(out / "results.nc") as ds:
        assert ds["rmse"].dims == ("static", "planner", "run", "time")
        assert ds["rmse"].shape == (2, 3, 30, 11)  # 0..10 s every decision_period_s = 1 s
        assert list(ds["static"].values) == [0, 3]
        assert list(ds["planner"].values) == ["grid", "entropy", "mi"]
        np.testing.assert_allclose(ds["time"].values, np.arange(11.0))
        assert ds["time"].attrs["units"] == "s"
        assert not np.isnan(ds["rmse"].values).any()
        assert "[study]" in ds.attrs["config"]
        assert "default_rng" in ds.attrs["seeds"]
        assert ds.attrs["fieldsense_version"]
        rmse = ds["rmse"].values
    # the mobile node learns: every cell's mean RMSE ends below where it started
    assert np.all(rmse.mean(axis=2)[..., -1] < rmse.mean(axis=2)[..., 0])
    lines = (out / "summary.csv").read_text().splitlines()
    assert lines[0].split(",")[:5] == ["static", "planner", "time_s", "mean", "std"]
    assert len(lines) == 1 + 2 * 3 * 11
    first = lines[1].split(",")
    assert float(first[3]) == pytest.approx(rmse[0, 0, :, 0].mean(), rel=1e-5)  # %.6g
    for name in (
        "rmse.png",
        "trajectories_static0.png",
        "trajectories_static3.png",
        "final_run0.png",
    ):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "claim 1" in capsys.readouterr().out
    assert (out / "claims.csv").exists()


def test_fast_path_equals_conditioning_each_run(cfg_path: Path) -> None:
    """The batched Kalman-gain path equals conditioning every run's posterior step by step
    through the Posterior API (same solver), to 1e-9 degC."""
    cfg = load(cfg_path)
    text = config_text(cfg)
    area = area_from_config(cfg)
    runs = np.arange(4)
    for static, planner in ((0, "grid"), (3, "mi")):
        cell = prepare(text, static, planner)
        fields = run_fields(text, runs)
        values = cell.sampling @ fields.reshape(len(runs), -1).T + run_noise(cfg, cell, runs)
        fast, fast_final = _filtered(cfg, cell, area, fields, values)
        slow, slow_final = _generic(cfg, cell, area, fields, values)
        np.testing.assert_allclose(fast, slow, atol=1e-9)
        np.testing.assert_allclose(fast_final, slow_final, atol=1e-9)


def test_same_numbers_with_one_or_several_workers_and_through_dask(
    cfg_path: Path, tmp_path: Path
) -> None:
    distributed = pytest.importorskip("distributed")
    one, two, dask_out = tmp_path / "one", tmp_path / "two", tmp_path / "dask"
    assert main(["simulate", str(cfg_path), "--out", str(one), "--workers", "1", "--quiet"]) == 0
    assert main(["simulate", str(cfg_path), "--out", str(two), "--workers", "2", "--quiet"]) == 0
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        assert (
            main(
                [
                    "simulate",
                    str(cfg_path),
                    "--out",
                    str(dask_out),
                    "--scheduler",
                    cluster.scheduler_address,
                    "--quiet",
                ]
            )
            == 0
        )
    np.testing.assert_array_equal(_rmse(one), _rmse(two))
    np.testing.assert_array_equal(_rmse(one), _rmse(dask_out))


def _start_study(tmp_path: Path, name: str, parts: int) -> tuple[Path, Path, subprocess.Popen[str]]:
    """A study of 8 tasks per cell started in its own process group, returned once it has
    written ``parts`` parts (or ended): its configuration, folder and process."""
    big = tmp_path / "big.toml"
    big.write_text(SMALL.replace("runs = 30", f"runs = {8 * CHUNK}"))
    out = tmp_path / name
    cmd = [
        sys.executable,
        "-m",
        "fieldsense",
        "simulate",
        str(big),
        "--out",
        str(out),
        "--workers",
        "1",
        "--quiet",
    ]
    proc = subprocess.Popen(
        cmd, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list((out / "parts").glob("*.npz"))) < parts:
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    return big, out, proc


def test_resume_after_a_killed_run_gives_the_uninterrupted_results(
    cfg_path: Path, tmp_path: Path
) -> None:
    """Kill a running study (SIGKILL to its whole process group) once some parts exist,
    run the same command again, and compare with an uninterrupted study."""
    big, out, proc = _start_study(tmp_path, "killed", parts=2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.communicate()
    parts = out / "parts"
    kept = len(list(parts.glob("*.npz")))
    assert 0 < kept < 2 * 3 * 8  # killed part-way
    # A kill during an atomic write may leave its temporary file (never under a part's
    # name); add a half-written one of our own so that the resume must not trust either.
    first = sorted(parts.glob("*.npz"))[0]
    (parts / f".{first.name}.half.tmp").write_bytes(first.read_bytes()[:100])
    assert main(["simulate", str(big), "--out", str(out), "--quiet"]) == 0
    fresh = tmp_path / "fresh"
    assert main(["simulate", str(big), "--out", str(fresh), "--quiet"]) == 0
    np.testing.assert_array_equal(_rmse(out), _rmse(fresh))


def test_more_runs_reuse_the_finished_ones(cfg_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "grow"
    assert main(["simulate", str(cfg_path), "--out", str(out), "--runs", "25", "--quiet"]) == 0
    before = _rmse(out)
    stamp = {p: p.stat().st_mtime_ns for p in (out / "parts").glob("*.npz")}
    assert main(["simulate", str(cfg_path), "--out", str(out), "--runs", "30", "--quiet"]) == 0
    after = _rmse(out)
    np.testing.assert_array_equal(after[:, :, :25], before)
    assert all(p.stat().st_mtime_ns == t for p, t in stamp.items())  # not recomputed


def test_different_seeds_give_different_fields(cfg_path: Path, tmp_path: Path) -> None:
    other = tmp_path / "seed.toml"
    other.write_text(SMALL + "seed = 7\n")
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["simulate", str(cfg_path), "--out", str(a), "--runs", "3", "--quiet"]) == 0
    assert main(["simulate", str(other), "--out", str(b), "--runs", "3", "--quiet"]) == 0
    assert not np.allclose(_rmse(a), _rmse(b))


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--runs", "0"], "--runs"),
        (["--workers", "0"], "--workers"),
        (["--scheduler", "tcp://127.0.0.1:1"], "--scheduler"),
    ],
)
def test_bad_study_settings_fail_with_one_line(
    cfg_path: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    extra: list[str],
    needle: str,
) -> None:
    pytest.importorskip("distributed")
    status = main(["simulate", str(cfg_path), "--out", str(tmp_path / "x"), "--quiet", *extra])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2
    assert len(err) == 1
    assert needle in err[0]


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ('[study]\nplanners = ["grid", "random"]\n', "[study].planners"),
        ("[study]\nstatic_counts = [0, -1]\n", "[study].static_counts"),
        ("[study]\nruns = 0\n", "[study].runs"),
    ],
)
def test_bad_study_keys_fail_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, key: str
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    status = main(["simulate", str(path), "--out", str(tmp_path / "x"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2
    assert len(err) == 1
    assert key in err[0]
    assert not (tmp_path / "x").exists()


def test_a_folder_of_another_study_is_refused(
    cfg_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    assert main(["simulate", str(cfg_path), "--out", str(out), "--runs", "2", "--quiet"]) == 0
    other = tmp_path / "other.toml"
    other.write_text(SMALL.replace("budget_s = 10.0", "budget_s = 8.0"))
    assert main(["simulate", str(other), "--out", str(out), "--quiet"]) == 2
    assert "another configuration" in capsys.readouterr().err


def test_ctrl_c_keeps_the_finished_runs_and_says_so(tmp_path: Path) -> None:
    """SIGINT (Ctrl-C) to the study's process group: exit status 130, one line saying how
    many runs were kept, and the same command then finishes the study."""
    big, out, proc = _start_study(tmp_path, "interrupted", parts=1)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    lines = err.strip().splitlines()
    assert lines[-1].startswith("fieldsense simulate: interrupted: ")
    assert "runs kept" in lines[-1]
    assert main(["simulate", str(big), "--out", str(out), "--quiet"]) == 0
    assert not np.isnan(_rmse(out)).any()


def test_a_part_that_cannot_be_written_stops_the_study_keeping_the_rest(
    cfg_path: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A full disk (here: the third part's write fails with ENOSPC) ends the study with
    exit 1 and one line; the parts written before it are kept and reused."""
    import errno

    from fieldsense.study import runner as study_runner

    real = study_runner._atomic_bytes
    calls = {"n": 0}

    def failing(path: Path, data: bytes) -> None:
        if path.suffix == ".npz":
            calls["n"] += 1
            if calls["n"] == 3:
                raise OSError(errno.ENOSPC, "No space left on device")
        real(path, data)

    monkeypatch.setattr(study_runner, "_atomic_bytes", failing)
    out = tmp_path / "full"
    assert main(["simulate", str(cfg_path), "--out", str(out), "--workers", "1", "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "No space left on device" in err[0]
    assert "runs kept" in err[0]
    assert len(list((out / "parts").glob("*.npz"))) == 2
    monkeypatch.setattr(study_runner, "_atomic_bytes", real)
    assert main(["simulate", str(cfg_path), "--out", str(out), "--quiet"]) == 0
