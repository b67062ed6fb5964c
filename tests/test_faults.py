"""Faults (issue 8, item 5): full disks, device targets, damaged study parts, Ctrl-C at start-up.

Every write goes through :func:`fieldsense.io.tables.atomic_path`: a failure leaves no file
behind (no temporary, no truncated output) and the command exits 1 with one line; a target
that is not a regular file is refused (exit 2) and left as it was.
"""

from __future__ import annotations

import os
import signal
import stat
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from fieldsense.cli.main import main
from fieldsense.errors import InputError, OutputError
from fieldsense.io.readings import ReadingsTable, write_readings
from fieldsense.io.tables import atomic_write_text

sys.path.insert(0, str(Path(__file__).resolve().parent))
from figure_faults import half_then_enospc, with_rmse_on_a_full_disk

# A small study: 2 x 2 m, 4 s of flight at 2 Hz, no static node, 2 runs per cell.
STUDY = """
[area]
size = [2.0, 2.0]
resolution = 0.2
flight_region = [[0.3, 0.3], [1.7, 1.7]]
[platform]
start = [1.0, 1.0]
budget_s = 4.0
[sensor]
rate_hz = 2.0
[static]
candidate_spacing = 0.5
[study]
runs = 2
static_counts = [0]
"""
ENV = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1] / "src")}


def _cli(capsys: pytest.CaptureFixture[str], *args: object) -> tuple[int, str]:
    status = main([str(a) for a in args])
    return status, capsys.readouterr().err


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A 256 KiB tmpfs (root only; skipped elsewhere: the injected-error tests still run)."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mnt)], capture_output=True
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def _fill(disk: Path, leave: int) -> None:
    """Fill ``disk`` up to ``leave`` bytes of free space."""
    st = os.statvfs(disk)
    (disk / "filler").write_bytes(bytes(max(0, st.f_bavail * st.f_frsize - leave)))


# --- full disk ---------------------------------------------------------------------------------


def test_full_disk_config_exit_1_one_line_nothing_left(
    small_disk: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _fill(small_disk, 0)
    status, err = _cli(capsys, "config", "--out", small_disk / "cfg.toml")
    assert status == 1
    assert "cfg.toml: cannot be written (No space left on device)" in _one_line(err)
    assert sorted(p.name for p in small_disk.iterdir()) == ["filler"]


def _estimate_inputs(root: Path) -> tuple[Path, Path]:
    cfg = root / "tiny.toml"
    cfg.write_text(STUDY)
    rng = np.random.default_rng(8)  # any readings: the test is about the write
    n = 40
    xyz = np.column_stack([rng.uniform(0.3, 1.7, (n, 2)), np.full(n, 1.8)])
    readings = root / "readings.csv"
    write_readings(
        readings, ReadingsTable.from_arrays(np.arange(n) / 2.0, xyz, rng.normal(25, 1, n))
    )
    return cfg, readings


@pytest.mark.parametrize("fraction", [0.0, 0.1, 0.5, 0.9])  # room left, of what it needs
def test_almost_full_disk_estimate_exit_1_one_line_nothing_left(
    small_disk: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], fraction: float
) -> None:
    """NetCDF's HDF errors and ENOSPC, wherever they strike, end the same way."""
    cfg, readings = _estimate_inputs(tmp_path)
    args = ["estimate", cfg, "--readings", readings, "--out"]
    assert _cli(capsys, *args, tmp_path / "e.nc")[0] == 0
    needs = (tmp_path / "e.nc").stat().st_size
    _fill(small_disk, int(fraction * needs))
    status, err = _cli(capsys, *args, small_disk / "e.nc")
    line = _one_line(err)
    assert status == 1, err
    assert "e.nc: cannot be written" in line
    assert sorted(p.name for p in small_disk.iterdir()) == ["filler"]


def test_full_disk_during_a_study_keeps_sound_parts(
    small_disk: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The study stops with exit 1 and one line; whatever part is on disk is whole."""
    cfg = tmp_path / "study.toml"
    cfg.write_text(STUDY)
    _fill(small_disk, 20_000)
    out = small_disk / "study"
    status, err = _cli(capsys, "simulate", cfg, "--out", out, "--workers", "1", "--quiet")
    assert status == 1
    assert "cannot" in _one_line(err)
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp")]
    assert not (out / "results.nc").exists()


def test_full_disk_at_a_figure_leaves_no_truncated_png(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """ENOSPC injected after half of a figure's bytes are written: nothing is left."""
    from matplotlib.figure import Figure

    from fieldsense.io.tables import save_figure

    monkeypatch.setattr(Figure, "savefig", half_then_enospc(Figure.savefig))
    fig = Figure()
    fig.add_subplot().plot([0, 1], [1, 0])
    with pytest.raises(OutputError, match=r"f\.png: cannot be written \(No space left on device"):
        save_figure(fig, tmp_path / "f.png", dpi=50)
    assert list(tmp_path.iterdir()) == []


def test_hdf_error_is_an_output_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """netCDF4 reports a full disk as ``RuntimeError: NetCDF: HDF error``: exit-1 error."""
    from fieldsense.geometry.area import Area
    from fieldsense.io.rasters import write_fields

    def hdf(self: xr.Dataset, target: Path, **_: object) -> None:
        Path(target).write_bytes(b"\x89HDF partial")
        raise RuntimeError("NetCDF: HDF error")

    monkeypatch.setattr(xr.Dataset, "to_netcdf", hdf)
    area = Area((1.0, 1.0), 0.5)
    with pytest.raises(OutputError, match=r"f\.nc: cannot be written \(NetCDF: HDF error; "):
        write_fields(tmp_path / "f.nc", area, {"truth": np.zeros(area.shape)})
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "target",
    ["read-only", "under-a-file", "name-too-long"],
)
def test_unwritable_targets_exit_1_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], target: str
) -> None:
    if target == "read-only":
        folder = tmp_path / "ro"
        folder.mkdir()
        ro = tmp_path / "ro-mount"
        ro.mkdir()
        # root ignores permission bits: a read-only bind mount where possible, else chmod
        bound = (
            os.geteuid() == 0
            and subprocess.run(
                ["mount", "--bind", "-o", "ro", str(folder), str(ro)], capture_output=True
            ).returncode
            == 0
        )
        if bound:
            subprocess.run(["mount", "-o", "remount,bind,ro", str(ro)], check=False)
        if not bound or (os.access(ro, os.W_OK) and _writable(ro)):
            if bound:
                subprocess.run(["umount", "-l", str(ro)], check=False)
            pytest.skip("no read-only folder can be made here")
        path = ro / "cfg.toml"
    elif target == "under-a-file":
        (tmp_path / "file").write_text("x")
        path = tmp_path / "file" / "cfg.toml"
    else:
        path = tmp_path / ("n" * 300 + ".toml")
    try:
        status, err = _cli(capsys, "config", "--out", path)
        assert status == 1
        assert "cannot be written" in _one_line(err)
    finally:
        if target == "read-only":
            subprocess.run(["umount", "-l", str(tmp_path / "ro-mount")], check=False)


def _writable(folder: Path) -> bool:
    try:
        (folder / ".probe").write_text("")
    except OSError:
        return False
    (folder / ".probe").unlink()
    return True


def test_a_long_name_that_fits_is_written(tmp_path: Path) -> None:
    """The temporary name is shortened, so a 250-byte target name still works."""
    path = tmp_path / ("n" * 245 + ".toml")
    atomic_write_text(path, "x = 1\n")
    assert path.read_text() == "x = 1\n"
    assert [p.name for p in tmp_path.iterdir()] == [path.name]


# --- targets that are not regular files --------------------------------------------------------


def _special(tmp_path: Path, kind: str) -> Path:
    path = tmp_path / kind
    if kind == "fifo":
        os.mkfifo(path)
    else:
        try:  # a null device node of our own: never the system's /dev/full
            os.mknod(path, stat.S_IFCHR | 0o666, os.makedev(1, 3))
        except (PermissionError, OSError) as exc:
            pytest.skip(f"cannot create a device node here ({exc})")
    return path


@pytest.mark.parametrize("kind", ["fifo", "device"])
def test_device_or_fifo_target_is_refused_and_kept(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], kind: str
) -> None:
    path = _special(tmp_path, kind)
    before = os.stat(path)
    status, err = _cli(capsys, "config", "--out", path)
    assert status == 2
    assert f"is a {'FIFO' if kind == 'fifo' else 'device'}" in _one_line(err)
    after = os.stat(path)
    assert (after.st_mode, after.st_ino, after.st_rdev) == (
        before.st_mode,
        before.st_ino,
        before.st_rdev,
    )
    assert [p.name for p in tmp_path.iterdir()] == [kind]


def test_folder_target_is_refused(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="is a folder"):
        atomic_write_text(tmp_path, "x")


# --- damaged study parts -----------------------------------------------------------------------


def test_damaged_parts_are_recomputed_and_a_failed_figure_keeps_the_old_one(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """One part with a flipped byte and one cut short: the next run says so, computes them
    again, and its results equal the undamaged study's bit for bit. That run's Fig. 8
    then fails half-written (ENOSPC injected in the worker process that draws it): exit 1,
    one line, the old figure untouched, no temporary file left (one study serves both
    faults, to keep the test short)."""
    from fieldsense.study import report

    cfg = tmp_path / "study.toml"
    cfg.write_text(STUDY)
    out = tmp_path / "out"
    args = ["simulate", cfg, "--out", out, "--workers", "1", "--quiet"]
    assert _cli(capsys, *args)[0] == 0
    with xr.open_dataset(out / "results.nc") as ds:
        first = ds["rmse"].values
    figure = (out / "rmse.png").read_bytes()
    parts = sorted((out / "parts").glob("*.npz"))
    assert len(parts) == 3  # 1 static count x 3 planners x 1 task of 2 runs
    data = bytearray(parts[1].read_bytes())
    data[len(data) // 2] ^= 0x01
    parts[1].write_bytes(bytes(data))
    parts[2].write_bytes(parts[2].read_bytes()[:100])
    monkeypatch.setattr(report, "figure_jobs", with_rmse_on_a_full_disk(report.figure_jobs))
    status, err = _cli(capsys, *args)
    lines = err.strip().splitlines()
    assert lines[0].startswith("2 damaged parts in")
    assert "computing them again" in lines[0]
    assert status == 1
    assert "rmse.png: cannot be written (No space left on device)" in _one_line(lines[1])
    for p in parts[1:]:
        assert (p.parent / (p.name + ".damaged")).exists()
    assert len(list((out / "parts").glob("*.npz"))) == 3
    with xr.open_dataset(out / "results.nc") as ds:
        np.testing.assert_array_equal(ds["rmse"].values, first)
    assert (out / "rmse.png").read_bytes() == figure
    assert not list(out.glob(".*.tmp"))


# --- Ctrl-C at start-up and while workers start ------------------------------------------------


def _mapped(pid: int, needle: str) -> bool:
    try:
        return needle in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="needs /proc")
@pytest.mark.parametrize(("needle", "after_s"), [("_multiarray_umath", 0.0), ("scipy", 0.3)])
def test_ctrl_c_during_start_up_exit_130_one_line(
    tmp_path: Path, needle: str, after_s: float
) -> None:
    """SIGINT while the command imports its libraries: once numpy's core extension, or
    scipy, is loaded into the process (seen in /proc/PID/maps), the command's own code is
    running (the interpreter's start before it is Python's own, and not covered)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "fieldsense", "config", "--out", str(tmp_path / "c.toml")],
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 60
    while not _mapped(proc.pid, needle) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.002)
    time.sleep(after_s)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    if proc.returncode == 0:
        pytest.skip("the command finished before the signal; nothing to interrupt")
    assert proc.returncode == 130, err
    assert _one_line(err).endswith("interrupted")
    assert not list(tmp_path.iterdir())


def _children(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                found.append(int(entry.name))
    return found


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_ctrl_c_while_workers_start_exit_130_one_line(tmp_path: Path) -> None:
    """SIGINT to the whole process group (as a terminal sends it) half a second after the
    first worker process exists, while the workers are still starting."""
    cfg = tmp_path / "study.toml"
    cfg.write_text(STUDY)
    cmd = [sys.executable, "-m", "fieldsense", "simulate", str(cfg), "--out", str(tmp_path / "o")]
    proc = subprocess.Popen(
        [*cmd, "--workers", "2", "--quiet"],
        env=ENV,
        start_new_session=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 120
    while not _children(proc.pid) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.5)  # the workers are importing (without the fix: a traceback from each)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert _one_line(err).startswith("fieldsense simulate: interrupted")
