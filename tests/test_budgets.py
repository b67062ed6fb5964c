"""Budgets before allocation (issue 8, item 2): fieldsense.budgets."""

from __future__ import annotations

import pytest

from fieldsense import budgets
from fieldsense.config import Config

COMMANDS = ("place", "plan", "estimate", "simulate", "groundtruth", "psf", "variogram")


@pytest.mark.parametrize("command", COMMANDS)
def test_defaults_fit_in_a_small_machine(command: str) -> None:
    """DESIGN section 9's defaults must run on a 4 GiB machine: the estimates may not be so
    pessimistic that they refuse the documented study."""
    budgets.check(Config(), command, 4 * 2**30)


def test_outdoor_scale_fits_in_a_workstation() -> None:
    """The README's outdoor scale (200 m x 200 m at 0.25 m, 30 minutes at 31 Hz, 1 m
    candidate spacing) is within 32 GiB for the spectral solver's commands."""
    cfg = Config().with_values(
        area={"size": [200.0, 200.0], "resolution": 0.25, "flight_region": [[1, 1], [199, 199]]},
        platform={"budget_s": 1800.0, "start": [100.0, 100.0]},
        static={"candidate_spacing": 5.0},
    )
    for command in ("estimate", "plan"):
        budgets.check(cfg, command, 32 * 2**30)


@pytest.mark.parametrize(
    ("tables", "command", "fix"),
    [
        ({"area": {"resolution": 1e-4}}, "estimate", "[area] resolution"),
        ({"static": {"candidate_spacing": 1e-3}}, "place", "[static] candidate_spacing"),
        ({"sensor": {"quadrature": [3000, 3000]}}, "estimate", "[sensor] quadrature"),
        ({"sensor": {"rate_hz": 1e8}}, "plan", "[sensor] rate_hz"),
        ({"planner": {"candidates": 10**6}}, "plan", "[planner] candidates"),
        ({"solver": {"max_modes": 10**6}}, "estimate", "[solver] max_modes"),
        ({"solver": {"method": "dense"}, "sensor": {"rate_hz": 1e4}}, "plan", "rate_hz"),
    ],
)
def test_memory_refusal_names_the_estimate_and_the_key(
    tables: dict[str, dict[str, object]], command: str, fix: str
) -> None:
    cfg = Config().with_values(**tables)
    with pytest.raises(budgets.BudgetError) as info:
        budgets.check(cfg, command, 8 * 2**30)
    text = str(info.value)
    assert text.startswith("would need ")
    assert "limit 8 GiB, --max-memory" in text
    assert fix in text


def test_steps_refusal() -> None:
    """decision_period_s = 1e-9 ran forever: 1.2e11 decisions x 16 candidates."""
    cfg = Config().with_values(platform={"decision_period_s": 1e-9})
    with pytest.raises(budgets.BudgetError, match=r"1\.2e\+11 decisions.*decision_period_s"):
        budgets.check(cfg, "plan", 8 * 2**30)
    budgets.check(cfg, "estimate", 8 * 2**30)  # no planning: no decisions


@pytest.mark.parametrize(
    ("text", "size"),
    [("8G", 8 * 2**30), ("512M", 512 * 2**20), ("1.5TiB", int(1.5 * 2**40)), ("1000", 1000)],
)
def test_parse_size(text: str, size: int) -> None:
    assert budgets.parse_size(text) == size


@pytest.mark.parametrize("text", ["", "lots", "-1G", "0", "nan", "1X"])
def test_parse_size_refuses(text: str) -> None:
    with pytest.raises(budgets.BudgetError, match="--max-memory"):
        budgets.parse_size(text)


def test_format_size() -> None:
    assert budgets.format_size(233 * 2**40) == "233 TiB"
    assert budgets.format_size(512) == "512 B"
    assert budgets.format_size(1.5 * 2**30) == "1.5 GiB"


def test_count_option() -> None:
    budgets.check_count("--bins", 1000, 64, 2**20)
    with pytest.raises(budgets.BudgetError, match=r"--bins: would need 59\.6 GiB"):
        budgets.check_count("--bins", 10**9, 64, 2**30)
