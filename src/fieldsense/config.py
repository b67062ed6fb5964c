"""Configuration: one TOML file, validated into frozen dataclasses (DESIGN section 9).

Every key has a default, a unit and a rule; a bad value is refused with a
:class:`ConfigError` whose one-line message names the key, what is allowed and what was
given. The table and key names are the public contract.
"""

from __future__ import annotations

import dataclasses as dc
import itertools
import math
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import MISSING, dataclass, fields, replace
from pathlib import Path
from typing import Any, TypeVar

from fieldsense.errors import InputError


class ConfigError(InputError):
    """A configuration key with a value outside what it allows."""


Check = Callable[[Any], bool]


def _key(
    default: Any, unit: str, doc: str, kind: str, rule: str = "", check: Check | None = None
) -> Any:
    """A configuration key: its default, unit, description, kind and the rule it obeys."""
    meta = {"unit": unit, "doc": doc, "kind": kind, "rule": rule, "check": check}
    return dc.field(default=default, metadata=meta)


def _positive(v: float) -> bool:
    return v > 0


def _nonnegative(v: float) -> bool:
    return v >= 0


# Bounds that keep every product of the computations finite in double precision (issue 8):
# variances up to 1e30 degC^2, lengths up to 1e4 m above ground and 1e6 m for ranges.
def _variance(v: float) -> bool:
    return 1e-30 <= v <= 1e30


def _height(v: float) -> bool:
    return 0 < v <= 1e4


@dataclass(frozen=True)
class AreaConfig:
    size: tuple[float, float] = _key(
        (4.0, 4.0),
        "m",
        "the field spans [0, size_x] x [0, size_y]",
        "pair",
        "> 0",
        lambda v: all(x > 0 for x in v),
    )
    resolution: float = _key(
        0.05, "m", "grid spacing (cell centres at resolution/2, ...)", "number", "> 0", _positive
    )
    flight_region: tuple[tuple[float, float], tuple[float, float]] = _key(
        ((0.0, 0.0), (4.0, 4.0)),
        "m",
        "min and max corner the mobile node may visit (the paper's arena: the whole area)",
        "box",
    )
    margin: float = _key(
        1.0,
        "m",
        "readings whose footprint reaches farther outside the area are dropped (counted)",
        "number",
        ">= 0",
        _nonnegative,
    )


@dataclass(frozen=True)
class FieldConfig:
    model: str = _key(
        "gaussian",
        "",
        "gaussian | exponential | matern32 | matern52 | spherical",
        "choice",
        "gaussian|exponential|matern32|matern52|spherical",
    )
    sill: float = _key(
        36.0, "degC^2", "sigma^2 of the smooth part", "number", "in [1e-30, 1e30]", _variance
    )
    range: float = _key(
        0.646,
        "m",
        "a of K(d) = sill exp(-(d/a)^2) for the Gaussian model",
        "number",
        "in [1e-6, 1e6]",
        lambda v: 1e-6 <= v <= 1e6,
    )
    nugget: float = _key(
        0.0,
        "degC^2",
        "white variance below the footprint scale",
        "number",
        "in [0, 1e30]",
        lambda v: 0 <= v <= 1e30,
    )
    mean: float = _key(30.0, "degC", "prior mean", "number")
    mean_std: float = _key(
        0.0,
        "degC",
        "prior std of the constant mean: 0 known (the paper's Eq. 4), inf = GLS",
        "std",
        ">= 0, or inf",
        _nonnegative,
    )
    amplitude: tuple[tuple[float, ...], ...] = _key(
        (),
        "degC",
        "nonstationary std of the smooth part at a (ky, kx) grid of control points evenly "
        "over the area, corners included (replaces sill; [] = stationary)",
        "grid",
        "> 0, at most 16 x 16",
        lambda v: len(v) <= 16 and all(len(r) <= 16 and all(x > 0 for x in r) for r in v),
    )

    @property
    def estimate_mean(self) -> bool:
        """Whether the constant mean is estimated from the readings (``mean_std > 0``)."""
        return self.mean_std > 0


@dataclass(frozen=True)
class SensorConfig:
    kind: str = _key("infrared", "", "infrared | point", "choice", "infrared|point")
    fov_deg: float = _key(
        10.0,
        "deg",
        "full field of view (2 theta_s)",
        "number",
        "in (0, 180)",
        lambda v: 0 < v < 180,
    )
    sigma_deg: float = _key(2.5, "deg", "sigma_s of Eq. 1", "number", "> 0", _positive)
    noise_std: float = _key(
        0.5, "degC", "sigma_n", "number", "in (0, 1e15]", lambda v: 0 < v <= 1e15
    )
    rate_hz: float = _key(
        31.0, "Hz", "readings per second along the path", "number", "> 0", _positive
    )
    quadrature: tuple[int, int] = _key(
        (6, 12),
        "",
        "quadrature nodes (polar angle, azimuth)",
        "intpair",
        ">= 1",
        lambda v: all(x >= 1 for x in v),
    )


MAX_DRONES = 16
"""Most mobile nodes ``[platform] count`` allows (sequential greedy costs ``count`` decisions
per period)."""


@dataclass(frozen=True)
class PlatformConfig:
    height: float = _key(1.8, "m", "above ground", "number", "in (0, 1e4]", _height)
    speed: float = _key(0.3, "m/s", "maximum", "number", "in (0, 1e3]", lambda v: 0 < v <= 1e3)
    start: tuple[float, float] = _key((2.0, 2.0), "m", "start position (x, y)", "pair")
    budget_s: float = _key(120.0, "s", "of flight", "number", "> 0", _positive)
    decision_period_s: float = _key(
        1.0,
        "s",
        "between planning decisions (disk radius = speed x this)",
        "number",
        "> 0",
        _positive,
    )
    count: int = _key(
        1,
        "",
        "mobile nodes planned jointly, each with this speed and budget (docs/fleet.md)",
        "int",
        "in [1, 16]",
        lambda v: 1 <= v <= MAX_DRONES,
    )
    starts: tuple[tuple[float, float], ...] = _key(
        (),
        "m",
        "start (x, y) of each mobile node; [] = start for one, else spread across the region",
        "points",
    )
    separation: float = _key(
        0.5,
        "m",
        "least distance between two mobile nodes at any time",
        "number",
        "in [0, 1e4]",
        lambda v: 0 <= v <= 1e4,
    )


@dataclass(frozen=True)
class PlannerConfig:
    candidates: int = _key(
        16, "", "candidate directions on the disk's circle", "int", ">= 1", lambda v: v >= 1
    )
    rings: int = _key(
        1, "", "rings of candidates (1: the circle only)", "int", ">= 1", lambda v: v >= 1
    )
    learn: bool = _key(
        False,
        "",
        "refit [field] from the readings during the flight; greedy planners replan",
        "bool",
    )
    learn_period_s: float = _key(
        10.0, "s", "of flight between refits when learn = true", "number", "> 0", _positive
    )
    horizon: int = _key(
        4,
        "",
        "decisions the horizon planner's receding-horizon MI candidate looks ahead (1: none)",
        "int",
        "in [1, 100]",
        lambda v: 1 <= v <= 100,
    )
    relays: int = _key(
        4,
        "",
        "relay candidates of the horizon planner (greedy MI, entropy, then receding MI; "
        "each adds a receding-MI continuation to the planning time)",
        "int",
        "in [0, 4]",
        lambda v: 0 <= v <= 4,
    )
    refine: int = _key(
        600,
        "",
        "rounds of local search on the horizon planner's best candidates against the "
        "rivals' best: a third of them on each of the two, the rest on the one ahead "
        "(two moves a round; 0: none)",
        "int",
        "in [0, 100000]",
        lambda v: 0 <= v <= 100_000,
    )
    refine_seed: int = _key(
        0,
        "",
        "random seed of the horizon planner's local search (its plan is a function of the "
        "problem and this)",
        "int",
        ">= 0",
        lambda v: v >= 0,
    )


@dataclass(frozen=True)
class StaticConfig:
    count: int = _key(0, "", "static nodes, placed by greedy MI", "int", ">= 0", lambda v: v >= 0)
    height: float = _key(
        1.8,
        "m",
        "nadir-looking infrared sensors like the mobile one",
        "number",
        "in (0, 1e4]",
        _height,
    )
    candidate_spacing: float = _key(
        0.2,
        "m",
        "lattice of the static nodes' candidate poses over the area (MI's S has its own, "
        "at the footprint radius)",
        "number",
        "> 0",
        _positive,
    )


@dataclass(frozen=True)
class SolverConfig:
    method: str = _key(
        "auto",
        "",
        "auto | dense | spectral | local (see docs/solver.md)",
        "choice",
        "auto|dense|spectral|local",
    )
    tolerance: float = _key(
        1e-6,
        "",
        "spectral solver's kernel error, relative to the sill",
        "number",
        "in (0, 0.1]",
        lambda v: 0 < v <= 0.1,
    )
    max_modes: int = _key(
        4096, "", "largest spectral basis 'auto' accepts", "int", ">= 16", lambda v: v >= 16
    )
    neighbours: int = _key(
        256,
        "",
        "readings each block of cells is conditioned on by the local solver",
        "int",
        ">= 8",
        lambda v: v >= 8,
    )


@dataclass(frozen=True)
class StudyConfig:
    runs: int = _key(
        200, "", "Monte-Carlo runs per (static count, planner)", "int", ">= 1", lambda v: v >= 1
    )
    planners: tuple[str, ...] = _key(
        ("grid", "entropy", "mi"),
        "",
        "grid | entropy | mi | horizon",
        "choices",
        "grid|entropy|mi|horizon",
    )
    static_counts: tuple[int, ...] = _key(
        (0, 10, 20),
        "",
        "static-node counts to compare",
        "ints",
        ">= 0",
        lambda v: all(x >= 0 for x in v),
    )
    seed: int = _key(0, "", "master seed of the study", "int", ">= 0", lambda v: v >= 0)
    layouts: int = _key(
        1,
        "",
        "layouts, one per block of runs: the static candidate lattice and MI's quadrature "
        "lattice shifted within a cell (1: the paper's single layout and path)",
        "int",
        ">= 1",
        lambda v: v >= 1,
    )
    score_region: tuple[tuple[float, float], ...] = _key(
        (),
        "m",
        "min and max corner of the cells RMSE is scored on; [] = the whole area",
        "optbox",
    )


def _fraction(v: float) -> bool:
    return 0 <= v < 1


@dataclass(frozen=True)
class TestbedConfig:
    """The software testbed (docs/testbed.md): heater fields, the quadrotor and its errors."""

    __test__ = False  # not a test class, whatever its name

    heaters: int = _key(4, "", "electric heaters per floor", "int", ">= 0", lambda v: v >= 0)
    ambient_c: float = _key(25.0, "degC", "floor temperature far from every heater", "number")
    hottest_c: float = _key(65.0, "degC", "temperature of a floor's hottest cell", "number")
    tilt_deg: float = _key(
        10.0,
        "deg",
        "heater axis below the horizontal (90: straight down)",
        "number",
        "in (0, 90]",
        lambda v: 0 < v <= 90,
    )
    emitter_height: float = _key(
        0.35, "m", "height of the heater's emitter above the floor", "number", "> 0", _positive
    )
    beam_exponent: float = _key(
        6.0,
        "",
        "radiant intensity ~ cos^n of the angle off the axis",
        "number",
        ">= 0",
        _nonnegative,
    )
    spread: float = _key(
        0.08,
        "m",
        "std of the lateral spreading of heat in the floor",
        "number",
        ">= 0",
        _nonnegative,
    )
    calibration_fields: int = _key(
        10,
        "",
        "heater fields the variogram is fitted on (Fig. 7)",
        "int",
        ">= 1",
        lambda v: v >= 1,
    )
    runs: int = _key(
        5,
        "",
        "runs per planner and static count of the testbed study",
        "int",
        ">= 1",
        lambda v: v >= 1,
    )
    ablation: bool = _key(True, "", "also fly with each non-ideality alone", "bool")
    max_speed: float = _key(0.5, "m/s", "the quadrotor's speed limit", "number", "> 0", _positive)
    max_accel: float = _key(
        1.0, "m/s^2", "the quadrotor's horizontal acceleration limit", "number", "> 0", _positive
    )
    bandwidth: float = _key(
        2.0,
        "rad/s",
        "position controller's natural frequency (critically damped)",
        "number",
        "> 0",
        _positive,
    )
    dynamics: bool = _key(
        True, "", "controller, limits and tilt (false: on the plan, level)", "bool"
    )
    disturbance: float = _key(
        0.05,
        "m/s^2",
        "std of random accelerations (air currents)",
        "number",
        ">= 0",
        _nonnegative,
    )
    vibration: bool = _key(True, "", "attitude vibration of the sensor", "bool")
    vibration_deg: float = _key(
        1.0, "deg", "std of the vibration's tilt about each axis", "number", ">= 0", _nonnegative
    )
    self_heating: bool = _key(True, "", "drift of the sensor as it warms up", "bool")
    self_heating_c: float = _key(1.5, "degC", "bias the drift settles at", "number")
    self_heating_tau_s: float = _key(
        60.0, "s", "time constant of the drift", "number", "> 0", _positive
    )
    downwash: bool = _key(True, "", "rotor downwash cooling the floor below the drone", "bool")
    downwash_cooling: float = _key(
        0.15,
        "",
        "fraction of the floor's excess over ambient removed below the drone",
        "number",
        "in [0, 1)",
        _fraction,
    )
    downwash_radius: float = _key(
        0.3, "m", "std of the downwash's Gaussian footprint", "number", "> 0", _positive
    )
    pose_noise: bool = _key(True, "", "motion-capture noise in the logged pose", "bool")
    pose_noise_m: float = _key(
        0.002,
        "m",
        "std of the logged position's error per axis",
        "number",
        ">= 0",
        _nonnegative,
    )
    pose_noise_deg: float = _key(
        0.2,
        "deg",
        "std of the logged attitude's error about each axis",
        "number",
        ">= 0",
        _nonnegative,
    )

    def __post_init__(self) -> None:
        if not self.hottest_c > self.ambient_c:
            raise ConfigError(
                f"config [testbed].hottest_c: must be above ambient_c = {self.ambient_c} degC, "
                f"got {self.hottest_c!r}"
            )


@dataclass(frozen=True)
class Config:
    """The whole configuration; each attribute is one TOML table."""

    area: AreaConfig = dc.field(default_factory=AreaConfig)
    field: FieldConfig = dc.field(default_factory=FieldConfig)
    sensor: SensorConfig = dc.field(default_factory=SensorConfig)
    platform: PlatformConfig = dc.field(default_factory=PlatformConfig)
    planner: PlannerConfig = dc.field(default_factory=PlannerConfig)
    static: StaticConfig = dc.field(default_factory=StaticConfig)
    solver: SolverConfig = dc.field(default_factory=SolverConfig)
    study: StudyConfig = dc.field(default_factory=StudyConfig)
    testbed: TestbedConfig = dc.field(default_factory=TestbedConfig)

    def __post_init__(self) -> None:
        _check_geometry(self)

    def with_values(self, **tables: Mapping[str, Any]) -> Config:
        """A copy with some keys replaced, validated like a file: ``with_values(static={...})``."""
        for name in tables:
            if name not in _TABLES:
                raise ConfigError(
                    f"config: unknown table [{name}]; known tables: {', '.join(_TABLES)}"
                )
        merged = {
            name: {**_table_dict(getattr(self, name)), **_resolve_aliases(name, values)}
            for name, values in tables.items()
        }
        return replace(self, **{name: _build(_TABLES[name], name, merged[name]) for name in merged})


_TABLES: dict[str, type] = {f.name: f.default_factory for f in fields(Config)}  # type: ignore[misc]


def _table_dict(obj: Any) -> dict[str, Any]:
    return {f.name: getattr(obj, f.name) for f in fields(obj)}


def _check_geometry(cfg: Config) -> None:
    (x0, y0), (x1, y1) = cfg.area.flight_region
    sx, sy = cfg.area.size
    if not (0 <= x0 < x1 <= sx and 0 <= y0 < y1 <= sy):
        raise ConfigError(
            f"config [area].flight_region: must be [[xmin, ymin], [xmax, ymax]] with "
            f"0 <= min < max <= size (m), got {[list(c) for c in cfg.area.flight_region]}"
        )
    for name, length in (("x", sx), ("y", sy)):
        n = length / cfg.area.resolution
        if abs(n - round(n)) > 1e-6 or round(n) < 2:
            raise ConfigError(
                f"config [area].resolution: must divide size_{name} = {length} m into at least "
                f"2 cells, got {cfg.area.resolution}"
            )
    nodes = max(1, round(sx / cfg.static.candidate_spacing)) * max(
        1, round(sy / cfg.static.candidate_spacing)
    )
    wanted = max(cfg.static.count, *cfg.study.static_counts)
    if wanted > nodes:
        raise ConfigError(
            f"config [static].count / [study].static_counts: {wanted} static nodes exceed the "
            f"{nodes} candidate poses of [static].candidate_spacing = "
            f"{cfg.static.candidate_spacing} m; lower the count or the spacing"
        )
    if cfg.study.score_region:
        (a0, b0), (a1, b1) = cfg.study.score_region
        res = cfg.area.resolution
        if not (0 <= a0 < a1 <= sx and 0 <= b0 < b1 <= sy) or min(a1 - a0, b1 - b0) < res:
            raise ConfigError(
                f"config [study].score_region: must be [] or [[xmin, ymin], [xmax, ymax]] with "
                f"0 <= min < max <= size and sides >= [area].resolution (m), got "
                f"{[list(c) for c in cfg.study.score_region]}"
            )
    if cfg.study.layouts > cfg.study.runs:
        raise ConfigError(
            f"config [study].layouts: must be at most [study].runs = {cfg.study.runs}, "
            f"got {cfg.study.layouts}"
        )
    px, py = cfg.platform.start
    if not (x0 - 1e-9 <= px <= x1 + 1e-9 and y0 - 1e-9 <= py <= y1 + 1e-9):
        raise ConfigError(
            f"config [platform].start: must lie in [area].flight_region, got {[px, py]}"
        )
    _check_starts(cfg)


def fleet_starts(cfg: Config) -> tuple[tuple[float, float], ...]:
    """Start ``(x, y)`` (m) of each of the ``[platform] count`` mobile nodes.

    ``starts`` when given; else ``start`` for a single node, and for ``k > 1`` nodes the
    centres of ``k`` equal strips of the flight region along x, at ``start``'s y.
    """
    p = cfg.platform
    if p.starts:
        return p.starts
    if p.count == 1:
        return (p.start,)
    (x0, _), (x1, _) = cfg.area.flight_region
    width = (x1 - x0) / p.count
    return tuple((x0 + (i + 0.5) * width, p.start[1]) for i in range(p.count))


def _check_starts(cfg: Config) -> None:
    p = cfg.platform
    (x0, y0), (x1, y1) = cfg.area.flight_region
    if p.starts and len(p.starts) != p.count:
        raise ConfigError(
            f"config [platform].starts: must be [] or {p.count} pairs [x, y] "
            f"([platform].count), got {len(p.starts)}"
        )
    starts = fleet_starts(cfg)
    for i, (px, py) in enumerate(starts):
        if not (x0 - 1e-9 <= px <= x1 + 1e-9 and y0 - 1e-9 <= py <= y1 + 1e-9):
            raise ConfigError(
                f"config [platform].starts: start {i + 1} must lie in [area].flight_region, "
                f"got {[px, py]}"
            )
    for i, j in itertools.combinations(range(len(starts)), 2):
        d = math.dist(starts[i], starts[j])
        if d < p.separation:
            which = "starts" if p.starts else "count (its default starts)"
            raise ConfigError(
                f"config [platform].{which}: starts {i + 1} and {j + 1} are {d:.3g} m apart, "
                f"closer than [platform].separation = {p.separation} m"
            )


T = TypeVar("T")

# Old key names still accepted: (table, old) -> (new, conversion of a checked bool).
ALIASES: dict[tuple[str, str], tuple[str, Callable[[bool], Any]]] = {
    ("field", "estimate_mean"): ("mean_std", lambda v: math.inf if v else 0.0),
}


def _resolve_aliases(table: str, values: Mapping[str, Any]) -> dict[str, Any]:
    """``values`` with every old key name replaced by the key it stands for."""
    out = dict(values)
    for (t, old), (new, convert) in ALIASES.items():
        if t != table or old not in out:
            continue
        value = out.pop(old)
        if not isinstance(value, bool):
            raise ConfigError(
                f"config [{table}].{old}: must be true or false (an alias of {new}: true = inf, "
                f"false = 0), got {value!r}"
            )
        if new in values:
            raise ConfigError(f"config [{table}]: give {new} or its old name {old}, not both")
        out[new] = convert(value)
    return out


def _build(cls: type[T], table: str, values: Mapping[str, Any]) -> T:
    known = {f.name: f for f in fields(cls)}  # type: ignore[arg-type]
    values = _resolve_aliases(table, values)
    for key in values:
        if key not in known:
            raise ConfigError(
                f"config [{table}]: unknown key {key!r}; known keys: {', '.join(known)}"
            )
    kwargs = {}
    for key, value in values.items():
        kwargs[key] = _coerce(f"[{table}].{key}", known[key].metadata, value)
    return cls(**kwargs)


def _coerce(name: str, meta: Mapping[str, Any], value: Any) -> Any:
    kind, rule, unit = meta["kind"], meta["rule"], meta["unit"]
    unit_text = f" ({unit})" if unit else ""

    def fail(what: str) -> ConfigError:
        return ConfigError(f"config {name}: must be {what}{unit_text}, got {value!r}")

    out: Any
    if kind == "number":
        if not _is_number(value):
            raise fail("a finite number" + (f" {rule}" if rule else ""))
        out = float(value)
    elif kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise fail("an integer" + (f" {rule}" if rule else ""))
        out = value
    elif kind == "std":
        if isinstance(value, bool) or not isinstance(value, int | float) or math.isnan(value):
            raise fail("a number " + rule)
        out = float(value)
    elif kind == "bool":
        if not isinstance(value, bool):
            raise fail("true or false")
        out = value
    elif kind == "choice":
        if value not in rule.split("|"):
            raise fail("one of " + ", ".join(repr(c) for c in rule.split("|")))
        out = value
    elif kind == "choices":
        allowed = rule.split("|")
        if (
            not isinstance(value, list | tuple)
            or not value
            or any(not isinstance(v, str) or v not in allowed for v in value)
            or len(set(value)) != len(value)
        ):
            raise fail("a non-empty list of distinct names from " + ", ".join(allowed))
        out = tuple(value)
    elif kind in ("pair", "intpair"):
        want = int if kind == "intpair" else (int, float)
        if (
            not isinstance(value, list | tuple)
            or len(value) != 2
            or any(not _is_number(v) or not isinstance(v, want) for v in value)
        ):
            raise fail("a list of two " + ("integers" if kind == "intpair" else "numbers"))
        out = tuple(int(v) if kind == "intpair" else float(v) for v in value)
    elif kind == "ints":
        if (
            not isinstance(value, list | tuple)
            or not value
            or any(isinstance(v, bool) or not isinstance(v, int) for v in value)
        ):
            raise fail("a non-empty list of integers" + (f" {rule}" if rule else ""))
        out = tuple(value)
    elif kind == "grid":
        rows = value if isinstance(value, list | tuple) else None
        if rows is None or not all(
            isinstance(r, list | tuple) and r and len(r) == len(rows[0]) and all(map(_is_number, r))
            for r in rows
        ):
            raise fail("[] or a rectangular list of rows of numbers")
        out = tuple(tuple(float(v) for v in r) for r in rows)
    elif kind == "points":
        if not isinstance(value, list | tuple) or not all(
            isinstance(c, list | tuple) and len(c) == 2 and all(_is_number(v) for v in c)
            for c in value
        ):
            raise fail("a list of [x, y] pairs ([] for the default)")
        out = tuple(tuple(float(v) for v in c) for c in value)
    elif kind == "optbox" and isinstance(value, list | tuple) and len(value) == 0:
        out = ()
    elif kind in ("box", "optbox"):
        corners = value if isinstance(value, list | tuple) and len(value) == 2 else None
        if corners is None or not all(
            isinstance(c, list | tuple) and len(c) == 2 and all(_is_number(v) for v in c)
            for c in corners
        ):
            raise fail(("[] or " if kind == "optbox" else "") + "[[xmin, ymin], [xmax, ymax]]")
        out = tuple(tuple(float(v) for v in c) for c in corners)
    else:  # pragma: no cover - a key declared with an unknown kind is a programming error
        raise AssertionError(kind)
    check = meta["check"]
    if check is not None and not check(out):
        raise fail(rule)
    return out


def _is_number(value: Any) -> bool:
    """A finite int or float, not a bool (TOML integers may exceed the float range)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    try:
        return math.isfinite(float(value))
    except OverflowError:
        return False


def from_mapping(data: Mapping[str, Any]) -> Config:
    """Validate a parsed TOML document into a :class:`Config`."""
    tables: dict[str, Any] = {}
    for name, values in data.items():
        if name not in _TABLES:
            raise ConfigError(f"config: unknown table [{name}]; known tables: {', '.join(_TABLES)}")
        if not isinstance(values, Mapping):
            raise ConfigError(f"config [{name}]: must be a table")
        tables[name] = _build(_TABLES[name], name, values)
    return Config(**tables)


def load(path: str | Path | None) -> Config:
    """Read and validate a TOML configuration file; ``None`` gives the defaults."""
    if path is None:
        return Config()
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"config {p}: cannot be read ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"config {p}: not a UTF-8 text file") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config {p}: not valid TOML ({exc})") from None
    return from_mapping(data)


def render(cfg: Config | None = None) -> str:
    """The configuration as commented TOML (every key with its unit and meaning)."""
    cfg = cfg or Config()
    lines: list[str] = []
    for table in fields(Config):
        obj = getattr(cfg, table.name)
        lines.append(f"[{table.name}]")
        for f in fields(obj):
            value = toml_value(getattr(obj, f.name))
            unit = f.metadata["unit"]
            note = f"{unit}; {f.metadata['doc']}" if unit else f.metadata["doc"]
            lines.append(f"{f.name + ' = ' + value:<38} # {note}")
        lines.append("")
    return "\n".join(lines)


def toml_value(v: Any) -> str:
    """A Python value as a TOML literal (bools, strings, numbers and lists of them)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return str(v)


def default_value(table: str, key: str) -> Any:
    """The documented default of ``[table].key``."""
    f = {f.name: f for f in fields(_TABLES[table])}[key]
    if f.default is not MISSING:
        return f.default
    factory: Callable[[], Any] = f.default_factory  # type: ignore[assignment]
    return factory()
