"""A full disk while a figure is written, in whichever process draws it (tests/test_faults.py):
the study's figures are drawn in its worker processes, where a test's monkeypatch does not
reach, so the failing figure function is handed to them by name from this module."""

from __future__ import annotations

import errno
from collections.abc import Callable
from pathlib import Path
from typing import Any


def half_then_enospc(real: Any) -> Any:
    """``Figure.savefig`` that writes half of the file, then fails as a full disk does."""

    def half(self: Any, fname: object, **kw: object) -> None:
        real(self, fname, **kw)
        data = Path(str(fname)).read_bytes()
        Path(str(fname)).write_bytes(data[: len(data) // 2])
        raise OSError(errno.ENOSPC, "No space left on device")

    return half


def rmse_figure_on_a_full_disk(*args: Any) -> None:
    """:func:`fieldsense.study.plots.rmse_figure`, its ``savefig`` failing half-written."""
    from matplotlib.figure import Figure

    from fieldsense.study.plots import rmse_figure

    real = Figure.savefig
    Figure.savefig = half_then_enospc(real)  # type: ignore[method-assign]
    try:
        rmse_figure(*args)
    finally:
        Figure.savefig = real  # type: ignore[method-assign]


def with_rmse_on_a_full_disk(real: Callable[..., list[Any]]) -> Callable[..., list[Any]]:
    """``figure_jobs`` whose Fig. 8 job is :func:`rmse_figure_on_a_full_disk`."""
    from fieldsense.study.plots import rmse_figure

    def jobs(*args: Any) -> list[Any]:
        return [
            (rmse_figure_on_a_full_disk if draw is rmse_figure else draw, a)
            for draw, a in real(*args)
        ]

    return jobs
