"""Budgets before allocation: the memory and the steps a configuration implies (issue 8).

Every command checks its configuration here before any work, so that a size that would
allocate terabytes or loop for days (``[area] resolution = 1e-6``, ``[platform]
decision_period_s = 1e-9``) is refused with one line, the estimate and the key to change,
instead of being OOM-killed or hanging. The estimates are upper bounds of the dominant
allocations of the code paths each command runs (bytes of float64 arrays), not exact
accounting; the memory limit is ``--max-memory`` (default: the machine's physical memory),
the step limit :data:`MAX_STEPS`.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass

from fieldsense.config import Config
from fieldsense.errors import InputError

MAX_STEPS = 1e9
"""Largest number of elementary steps (planner evaluations, readings) a command may imply."""

_CELL_BYTES = 256  # per grid cell: maps, truth, errors, the sampler's padded FFT
_UNITS = {"": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40, "P": 2**50}


class BudgetError(InputError):
    """A configuration (or option) implying more memory or steps than allowed."""


@dataclass(frozen=True)
class Need:
    """One estimated cost: ``amount`` (bytes, or steps) for ``what``; lower it by ``fix``."""

    what: str
    amount: float
    fix: str


def parse_size(text: str) -> int:
    """Bytes of a size such as ``"512M"``, ``"8G"``, ``"1.5TiB"`` or ``"1000000"``."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([KMGTP]?)(?:i?B)?\s*", text)
    if m is None or not math.isfinite(float(m.group(1))) or float(m.group(1)) <= 0:
        raise BudgetError(f"--max-memory: must be a size > 0 such as 8G or 512M, got {text!r}")
    return int(float(m.group(1)) * _UNITS[m.group(2)])


def format_size(n: float) -> str:
    """``n`` bytes in binary units: ``"233 TiB"``."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n:.3g} {unit}"
        n /= 1024
    raise AssertionError  # pragma: no cover


def physical_memory() -> int:
    """Bytes of physical memory of this machine (16 GiB where it cannot be read)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):  # pragma: no cover - non-POSIX
        return 16 * 2**30


def memory_needs(cfg: Config, command: str) -> list[Need]:
    """The dominant allocations (bytes) of ``command`` run with ``cfg``."""
    a, s, p = cfg.area, cfg.sensor, cfg.platform
    cells = (a.size[0] / a.resolution) * (a.size[1] / a.resolution)
    out = [Need(f"the {cells:.3g} grid cells", cells * _CELL_BYTES, "raise [area] resolution")]
    if command in ("groundtruth", "psf", "variogram"):
        return out
    nodes = float(s.quadrature[0] * s.quadrature[1]) if s.kind == "infrared" else 1.0
    m = float(cfg.solver.max_modes)
    if cfg.solver.method != "dense":
        nx = a.size[0] / a.resolution
        out.append(
            Need(
                f"up to {m:.0f} spectral modes",
                8 * (4 * m * m + nx * m**1.5),
                "lower [solver] max_modes",
            )
        )
    chunk = 2000.0  # readings per update (gp.fusion.CHUNK)
    out.append(
        Need(
            f"a batch of {chunk:.0f} readings of {nodes:.0f} quadrature nodes",
            24 * chunk * nodes + 8 * chunk * chunk,
            "lower [sensor] quadrature",
        )
    )
    if command == "estimate":
        return out
    cand = (a.size[0] / cfg.static.candidate_spacing) * (a.size[1] / cfg.static.candidate_spacing)
    out.append(
        Need(
            f"the {cand:.3g} candidate poses' covariance",
            8 * (3 * cand * cand + 3 * cand * nodes),
            "raise [static] candidate_spacing",
        )
    )
    if command == "place":
        return out
    readings = p.count * s.rate_hz * p.budget_s + max(cfg.static.count, *cfg.study.static_counts)
    out.append(
        Need(
            f"{readings:.3g} readings of {nodes:.0f} quadrature nodes",
            24 * readings * nodes,
            "lower [sensor] rate_hz or quadrature, or [platform] budget_s or count",
        )
    )
    if cfg.solver.method == "dense":  # `auto` takes the local solver for rough kernels
        out.append(
            Need(
                f"the dense solver's factor of {readings:.3g} readings",
                16 * readings**2,
                "lower [sensor] rate_hz or [platform] budget_s",
            )
        )
    per_step = (
        cfg.planner.candidates * cfg.planner.rings * max(1.0, s.rate_hz * p.decision_period_s)
    )
    out.append(
        Need(
            f"{per_step:.3g} candidate readings per decision",
            24 * per_step * nodes + 8 * per_step * per_step,
            "lower [planner] candidates or rings, or [platform] decision_period_s",
        )
    )
    return out


def step_needs(cfg: Config, command: str) -> list[Need]:
    """The number of elementary steps of one flight's loops (``plan``, each run of
    ``simulate``) with ``cfg``."""
    if command not in ("plan", "simulate"):
        return []
    p = cfg.platform
    decisions = p.count * p.budget_s / p.decision_period_s  # every drone's
    per = cfg.planner.candidates * cfg.planner.rings
    return [
        Need(
            f"{decisions:.3g} decisions x {per} candidates",
            decisions * per,
            "raise [platform] decision_period_s, or lower [planner] candidates or rings",
        ),
        Need(
            f"{p.count * cfg.sensor.rate_hz * p.budget_s:.3g} readings per flight",
            p.count * cfg.sensor.rate_hz * p.budget_s,
            "lower [sensor] rate_hz or [platform] budget_s",
        ),
    ]


def check(cfg: Config, command: str, max_memory: float | None = None) -> None:
    """Refuse ``cfg`` for ``command`` when one estimate exceeds its limit (see the module)."""
    limit = float(physical_memory() if max_memory is None else max_memory)
    for need in memory_needs(cfg, command):
        if not need.amount <= limit:
            raise BudgetError(
                f"would need {format_size(need.amount)} for {need.what} (limit "
                f"{format_size(limit)}, --max-memory); {need.fix}"
            )
    for need in step_needs(cfg, command):
        if not need.amount <= MAX_STEPS:
            raise BudgetError(
                f"would take {need.amount:.3g} steps for {need.what} (limit {MAX_STEPS:.0e}); "
                f"{need.fix}"
            )


def check_count(option: str, count: int, bytes_each: float, max_memory: float | None) -> None:
    """Refuse a command-line count (e.g. ``--bins``) whose arrays exceed the memory limit."""
    limit = float(physical_memory() if max_memory is None else max_memory)
    if not count * bytes_each <= limit:
        raise BudgetError(
            f"{option}: would need {format_size(count * bytes_each)} for {count} (limit "
            f"{format_size(limit)}, --max-memory); lower {option}"
        )
