"""Configuration (DESIGN section 9): the documented defaults, their TOML rendering, and the
refusal of every bad key with one line naming ``[table].key``.

The expected defaults are copied from DESIGN section 9's listing. The rules tested for each
key are the ones the key documents (its ``rule`` in ``fieldsense.config``, which ``fieldsense
config`` prints); wrong-type values are chosen from the type of the key's default, not from
the implementation's declared kind, so a key declared with the wrong kind is caught too.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any

import pytest

from fieldsense.config import (
    Config,
    ConfigError,
    default_value,
    from_mapping,
    load,
    render,
)
from fieldsense.errors import InputError

# DESIGN section 9, the `[area]` ... `[study]` listing, value for value (TOML types: lists).
DESIGN_DEFAULTS: dict[str, dict[str, Any]] = {
    "area": {
        "size": [4.0, 4.0],
        "resolution": 0.05,
        "flight_region": [[0.0, 0.0], [4.0, 4.0]],
    },
    "field": {
        "model": "gaussian",
        "sill": 36.0,
        "range": 0.646,
        "nugget": 0.0,
        "mean": 30.0,
        "mean_std": 0.0,
    },
    "sensor": {
        "kind": "infrared",
        "fov_deg": 10.0,
        "sigma_deg": 2.5,
        "noise_std": 0.5,
        "rate_hz": 31.0,
    },
    "platform": {
        "height": 1.8,
        "speed": 0.3,
        "start": [2.0, 2.0],
        "budget_s": 120.0,
        "decision_period_s": 1.0,
    },
    "static": {"count": 0, "height": 1.8, "candidate_spacing": 0.2},
    "study": {
        "runs": 200,
        "planners": ["grid", "entropy", "mi"],
        "static_counts": [0, 10, 20],
        "seed": 0,
    },
}

TABLES: dict[str, type] = {f.name: f.default_factory for f in dataclasses.fields(Config)}  # type: ignore[misc]
KEYS: list[tuple[str, str]] = [
    (table, f.name) for table, cls in TABLES.items() for f in dataclasses.fields(cls)
]

NAN_STD = math.nan  # TOML `nan`: no std

# Values outside each key's documented rule (the `rule` string of the key in
# fieldsense.config, as printed by `fieldsense config`); one or more per ruled key.
OUT_OF_RANGE: dict[tuple[str, str], list[Any]] = {
    ("area", "size"): [[0.0, 4.0], [4.0, -4.0]],  # > 0
    ("area", "resolution"): [0.0, -0.05],  # > 0
    ("area", "margin"): [-0.1],  # >= 0
    ("field", "model"): ["gauss", "Gaussian"],  # gaussian|exponential|... (exact names)
    ("field", "sill"): [0.0, -36.0],  # > 0
    ("field", "range"): [0.0, -0.646],  # > 0
    ("field", "nugget"): [-0.1],  # >= 0
    ("sensor", "kind"): ["thermal"],  # infrared|point
    ("sensor", "fov_deg"): [0.0, 180.0, 190.0],  # in (0, 180): a cone narrower than a plane
    ("sensor", "sigma_deg"): [0.0, -2.5],  # > 0
    ("sensor", "noise_std"): [0.0, -0.5],  # > 0
    ("sensor", "rate_hz"): [0.0, -31.0],  # > 0
    ("sensor", "quadrature"): [[0, 12], [6, 0]],  # >= 1 node each way
    ("platform", "height"): [0.0, -1.8],  # > 0
    ("platform", "speed"): [0.0, -0.3],  # > 0
    ("platform", "budget_s"): [0.0, -120.0],  # > 0
    ("platform", "decision_period_s"): [0.0, -1.0],  # > 0
    ("planner", "candidates"): [0, -16],  # >= 1
    ("planner", "rings"): [0],  # >= 1
    ("planner", "learn_period_s"): [0.0, -10.0],  # > 0
    ("planner", "horizon"): [0, -1, 101, 2.5],  # int in [1, 100]
    ("planner", "relays"): [-1, 5, 1.5],  # int in [0, 4]
    ("planner", "refine"): [-1, 100_001, 2.5],  # int in [0, 100000]
    ("planner", "refine_seed"): [-1, 1.5],  # int >= 0
    ("static", "count"): [-1],  # >= 0
    ("static", "height"): [0.0, -1.8],  # > 0
    ("static", "candidate_spacing"): [0.0, -0.2],  # > 0
    ("solver", "method"): ["cholesky"],  # auto|dense|spectral|local
    ("solver", "tolerance"): [0.0, 0.5, -1e-6],  # in (0, 0.1]
    ("solver", "max_modes"): [15, 0],  # >= 16
    ("solver", "neighbours"): [7, 0],  # >= 8
    ("study", "runs"): [0, -1],  # >= 1
    ("study", "planners"): [[], ["grid", "astar"], ["mi", "mi"]],  # non-empty, known, distinct
    ("study", "static_counts"): [[], [0, -1]],  # non-empty, each >= 0
    ("study", "seed"): [-1],  # >= 0
    ("testbed", "heaters"): [-1],  # >= 0
    ("testbed", "tilt_deg"): [0.0, -10.0, 90.5],  # in (0, 90]
    ("testbed", "emitter_height"): [0.0, -0.35],  # > 0
    ("testbed", "beam_exponent"): [-1.0],  # >= 0
    ("testbed", "spread"): [-0.01],  # >= 0
    ("testbed", "calibration_fields"): [0],  # >= 1
    ("testbed", "runs"): [0],  # >= 1
    ("testbed", "max_speed"): [0.0, -0.5],  # > 0
    ("testbed", "max_accel"): [0.0],  # > 0
    ("testbed", "bandwidth"): [0.0],  # > 0
    ("testbed", "disturbance"): [-0.05],  # >= 0
    ("testbed", "vibration_deg"): [-1.0],  # >= 0
    ("testbed", "self_heating_tau_s"): [0.0],  # > 0
    ("testbed", "downwash_cooling"): [1.0, -0.1],  # in [0, 1)
    ("testbed", "downwash_radius"): [0.0],  # > 0
    ("testbed", "pose_noise_m"): [-0.002],  # >= 0
    ("testbed", "pose_noise_deg"): [-0.2],  # >= 0
    ("field", "mean_std"): [-1.0, NAN_STD],  # >= 0, or inf
    ("field", "amplitude"): [[[1.0, 0.0]], [[1.0]] * 17],  # > 0, at most 16 x 16
    ("study", "layouts"): [0, -1],  # >= 1
    ("platform", "count"): [0, 17, -1],  # in [1, 16]
    ("platform", "separation"): [-0.1, 1e5],  # in [0, 1e4]
}
# Keys any value of the right type suits, and keys whose range is a cross-key rule.
NO_RULE = {("field", "mean"), ("planner", "learn")} | {
    ("testbed", k)
    for k in (
        "ambient_c",
        "self_heating_c",
        "ablation",
        "dynamics",
        "vibration",
        "self_heating",
        "downwash",
        "pose_noise",
    )
}
CROSS_KEY = {
    ("area", "flight_region"),
    ("platform", "start"),
    ("platform", "starts"),  # as many as count, in the flight region, separation apart
    ("study", "score_region"),
    ("testbed", "hottest_c"),
}

NAN, INF = math.nan, math.inf  # TOML `nan` and `inf`: not finite, so no valid number


GRIDS = {("field", "amplitude")}
"""Keys holding a rectangular grid of numbers (default ``[]``)."""
WRONG_GRIDS = ["1.0", 1.0, [1.0], [[1.0], [1.0, 2.0]], [[True]], [[NAN]], [["1.0"]], [[]]]


def wrong_types(default: Any) -> list[Any]:
    """TOML values of the wrong type for a key whose default is ``default``."""
    if isinstance(default, bool):
        return [1, 0, 1.0, "true"]
    if isinstance(default, int):
        return ["1", 1.5, True, [1]]
    if isinstance(default, float):
        return ["1.0", True, [1.0], {"value": 1.0}, NAN, INF, -INF]
    if isinstance(default, str):
        return [1, True, [default]]
    assert isinstance(default, tuple)
    if all(isinstance(v, tuple) for v in default):  # a box [[xmin, ymin], [xmax, ymax]]
        return [
            "0.5",
            0.5,
            [[0.5, 0.5]],
            [[0.5, 0.5], [3.5, 3.5], [1.0, 1.0]],
            [[0.5, 0.5, 0.5], [3.5, 3.5]],
            [[True, 0.5], [3.5, 3.5]],
            [[0.5, NAN], [3.5, 3.5]],
        ]
    if all(isinstance(v, str) for v in default):  # a list of names
        return [default[0], 1, [1], [True]]
    if all(isinstance(v, int) for v in default):  # a list of integers
        return ["6", 6, [6.5, 12], [True, 1], ["6", "12"]]
    assert all(isinstance(v, float) for v in default)  # a pair of numbers
    return ["1.0, 2.0", 1.0, [1.0], [1.0, 2.0, 3.0], [1.0, "2.0"], [True, 1.0], [1.0, NAN]]


def toml_literal(value: Any) -> str:
    """``value`` as TOML text (enough for the values above)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {toml_literal(v)}" for k, v in value.items()) + "}"
    return "[" + ", ".join(toml_literal(v) for v in value) + "]"


def parse_one(table: str, key: str, value: Any) -> Config:
    """Validate a TOML document that sets only ``[table].key = value``."""
    return from_mapping(tomllib.loads(f"[{table}]\n{key} = {toml_literal(value)}\n"))


def assert_one_line_naming(exc: pytest.ExceptionInfo[ConfigError], *names: str) -> None:
    message = str(exc.value)
    assert isinstance(exc.value, InputError)  # the CLI turns it into exit status 2
    assert "\n" not in message, message
    for name in names:
        assert name in message, message


# [platform].starts is a list of [x, y] pairs (default []): one pair is a valid list for the
# default count = 1, so its wrong types are its own.
POINTS = ("platform", "starts")
POINTS_WRONG: list[Any] = [
    "0.5",
    0.5,
    [0.5, 0.5],
    [[0.5, 0.5, 0.5]],
    [[True, 0.5]],
    [[0.5, NAN]],
    [["0.5", 0.5]],
    [[0.5, 0.5], [3.5, 3.5]],  # right type, but two starts for count = 1
]

BAD_VALUES = [
    pytest.param(table, key, value, id=f"{table}.{key}-type-{toml_literal(value)}")
    for table, key in KEYS
    for value in (
        WRONG_GRIDS
        if (table, key) in GRIDS
        else POINTS_WRONG
        if (table, key) == POINTS
        else wrong_types(default_value(table, key))
    )
    if not (key == "mean_std" and value == INF)  # inf is its GLS value (DESIGN section 3)
] + [
    pytest.param(table, key, value, id=f"{table}.{key}-range-{toml_literal(value)}")
    for (table, key), values in OUT_OF_RANGE.items()
    for value in values
]


# --- defaults and rendering ------------------------------------------------------------


def test_estimate_mean_is_an_alias_of_mean_std() -> None:
    """DESIGN section 3: mean_std = inf is GLS (the old estimate_mean = true), 0 the known
    mean; both names at once are refused."""
    assert parse_one("field", "estimate_mean", True).field.mean_std == INF
    assert parse_one("field", "estimate_mean", False).field.mean_std == 0.0
    assert parse_one("field", "mean_std", INF).field.estimate_mean
    assert Config().with_values(field={"estimate_mean": True}).field.mean_std == INF
    with pytest.raises(ConfigError) as exc:
        from_mapping({"field": {"estimate_mean": True, "mean_std": 1.0}})
    assert_one_line_naming(exc, "[field]", "mean_std", "estimate_mean")
    with pytest.raises(ConfigError) as exc:
        parse_one("field", "estimate_mean", 1)
    assert_one_line_naming(exc, "[field].estimate_mean")


def test_every_design_key_has_the_design_default() -> None:
    rendered = tomllib.loads(render())
    cfg = Config()
    for table, keys in DESIGN_DEFAULTS.items():
        for key, expected in keys.items():
            assert rendered[table][key] == expected, (table, key)
            as_python = getattr(getattr(cfg, table), key)
            assert as_python == _as_tuples(expected), (table, key)
    # The listing itself, read as a configuration file, is the default configuration.
    assert from_mapping(DESIGN_DEFAULTS) == cfg


def _as_tuples(value: Any) -> Any:
    return tuple(_as_tuples(v) for v in value) if isinstance(value, list) else value


def test_render_parses_back_to_the_defaults() -> None:
    text = render()
    assert from_mapping(tomllib.loads(text)) == Config()
    assert render(None) == text


def test_render_of_a_changed_config_parses_back_to_it() -> None:
    # Every table changed away from its default (values chosen inside each key's rule).
    changed = {
        "area": {"size": [2.0, 3.0], "resolution": 0.1, "flight_region": [[0.4, 0.4], [1.6, 2.6]]},
        "field": {"model": "matern32", "sill": 4.5, "nugget": 0.25, "estimate_mean": False},
        "sensor": {"kind": "point", "fov_deg": 20.0, "quadrature": [3, 8]},
        "platform": {"start": [1.0, 1.5], "budget_s": 10.0},
        "planner": {"candidates": 8, "rings": 2},
        "static": {"count": 2, "candidate_spacing": 0.4},
        "solver": {"method": "dense", "tolerance": 0.1, "max_modes": 16},
        "study": {"runs": 2, "planners": ["mi"], "static_counts": [0, 2], "seed": 7},
    }
    cfg = from_mapping(changed)
    assert cfg != Config()
    assert from_mapping(tomllib.loads(render(cfg))) == cfg


def test_rendered_keys_carry_their_unit() -> None:
    # DESIGN section 9: every key has a documented default and unit; render() comments each.
    sections: dict[str, list[str]] = {}
    current = ""
    for line in render().splitlines():
        if line.startswith("["):
            current = line.strip("[]")
            sections[current] = []
        elif line:
            sections[current].append(line)
    assert list(sections) == list(TABLES)
    for table, cls in TABLES.items():
        names = [line.split(" = ")[0] for line in sections[table]]
        assert names == [f.name for f in dataclasses.fields(cls)], table
        for f, line in zip(dataclasses.fields(cls), sections[table], strict=True):
            unit = f.metadata["unit"]
            assert ("# " + unit + "; " if unit else "# ") in line, line


def test_default_value_is_the_dataclass_default() -> None:
    cfg = Config()
    for table, key in KEYS:
        assert default_value(table, key) == getattr(getattr(cfg, table), key), (table, key)


# --- every key refused with one line naming it ------------------------------------------


def test_every_key_is_covered_by_a_rule_test() -> None:
    """A new key must be added to OUT_OF_RANGE (or, with a reason, to NO_RULE/CROSS_KEY)."""
    assert set(OUT_OF_RANGE) | NO_RULE | CROSS_KEY == set(KEYS)
    assert not (set(OUT_OF_RANGE) & (NO_RULE | CROSS_KEY))
    assert NO_RULE.isdisjoint(CROSS_KEY)


@pytest.mark.parametrize(("table", "key", "value"), BAD_VALUES)
def test_bad_value_is_refused_naming_the_key(table: str, key: str, value: Any) -> None:
    with pytest.raises(ConfigError) as exc:
        parse_one(table, key, value)
    assert_one_line_naming(exc, f"[{table}].{key}", "must be")


@pytest.mark.parametrize(("table", "key"), KEYS, ids=[f"{t}.{k}" for t, k in KEYS])
def test_the_default_value_written_as_toml_is_accepted(table: str, key: str) -> None:
    # The counterpart of the refusals: the same path accepts the key's own default.
    assert parse_one(table, key, _as_lists(default_value(table, key))) == Config()


def _as_lists(value: Any) -> Any:
    return [_as_lists(v) for v in value] if isinstance(value, tuple) else value


@pytest.mark.parametrize(
    ("value", "why"),
    [
        ([["0.5", "0.5"], ["3.5", "3.5"]], "numbers written as strings"),
        # unpacks to ((1, 1), (3, 3)): a valid region around the default start (2, 2)
        (["11", "33"], "two 2-character strings unpack into four 'digits'"),
    ],
)
def test_flight_region_refuses_strings(value: Any, why: str) -> None:
    with pytest.raises(ConfigError) as exc:
        parse_one("area", "flight_region", value)
    assert_one_line_naming(exc, "[area].flight_region")


@pytest.mark.parametrize(
    ("table", "key"), [("field", "sill"), ("area", "size")], ids=["number", "pair"]
)
def test_integer_beyond_float_range_is_refused(table: str, key: str) -> None:
    huge = "1" + "0" * 400  # 1e400 > sys.float_info.max (about 1.8e308)
    value = huge if key == "sill" else f"[{huge}, 4.0]"
    with pytest.raises(ConfigError) as exc:
        from_mapping(tomllib.loads(f"[{table}]\n{key} = {value}\n"))
    assert_one_line_naming(exc, f"[{table}].{key}")


def test_unknown_table_and_key_are_refused_naming_them() -> None:
    with pytest.raises(ConfigError) as exc:
        from_mapping(tomllib.loads("[areas]\nsize = [4.0, 4.0]\n"))
    assert_one_line_naming(exc, "[areas]")
    with pytest.raises(ConfigError) as exc:
        from_mapping(tomllib.loads("[area]\nsizes = [4.0, 4.0]\n"))
    assert_one_line_naming(exc, "[area]", "'sizes'")
    with pytest.raises(ConfigError) as exc:
        from_mapping(tomllib.loads("area = 4.0\n"))  # a key where a table belongs
    assert_one_line_naming(exc, "[area]")


# --- cross-key rules ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("doc", "name"),
    [
        # default size 4 x 4 m: the region's max x beyond it
        ("[area]\nflight_region = [[0.5, 0.5], [4.5, 3.5]]", "[area].flight_region"),
        ("[area]\nflight_region = [[-0.1, 0.5], [3.5, 3.5]]", "[area].flight_region"),
        # min not below max
        ("[area]\nflight_region = [[3.5, 0.5], [0.5, 3.5]]", "[area].flight_region"),
        # a smaller area leaves the default region (to 3.5 m) outside
        ("[area]\nsize = [2.0, 2.0]\nresolution = 0.1", "[area].flight_region"),
        # start outside the default region [0.5, 3.5]^2 but inside the area
        (
            "[area]\nflight_region = [[0.5, 0.5], [3.5, 3.5]]\n[platform]\nstart = [0.2, 2.0]",
            "[platform].start",
        ),
        ("[study]\nscore_region = [[0.0, 0.0], [4.5, 4.0]]", "[study].score_region"),
        ("[study]\nscore_region = [[1.0, 0.0], [1.0, 4.0]]", "[study].score_region"),
        ("[study]\nscore_region = [[0.0, 0.0]]", "[study].score_region"),
        ("[study]\nruns = 4\nlayouts = 5", "[study].layouts"),
        ("[platform]\nstart = [2.0, 4.1]", "[platform].start"),
        # starts: as many as count, inside the flight region, at least separation apart
        ("[platform]\ncount = 2\nstarts = [[1.0, 1.0]]", "[platform].starts"),
        ("[platform]\ncount = 2\nstarts = [[1.0, 1.0], [4.5, 1.0]]", "[platform].starts"),
        ("[platform]\ncount = 2\nstarts = [[1.0, 1.0], [1.3, 1.4]]", "[platform].starts"),
        ("[platform]\nstarts = [1.0, 1.0]", "[platform].starts"),
        # 16 default starts across 4 m are 0.25 m apart, below the default 0.5 m
        ("[platform]\ncount = 16", "[platform].count"),
        # 4 m / 0.3 m = 13.33 cells; 4 m / 4 m = 1 cell (at least 2 needed)
        ("[area]\nresolution = 0.3", "[area].resolution"),
        ("[area]\nresolution = 4.0\nflight_region = [[0.0, 0.0], [4.0, 4.0]]", "[area].resolution"),
        (
            "[area]\nsize = [4.0, 3.0]\nflight_region = [[0.5, 0.5], [3.5, 2.5]]\n"
            "resolution = 0.4\n[platform]\nstart = [2.0, 1.5]",
            "[area].resolution",
        ),
    ],
)
def test_cross_key_rules(doc: str, name: str) -> None:
    with pytest.raises(ConfigError) as exc:
        from_mapping(tomllib.loads(doc + "\n"))
    assert_one_line_naming(exc, name)


def test_cross_key_rules_accept_their_edges() -> None:
    # The region may be the whole area and the start may sit on its corner.
    cfg = from_mapping(
        {
            "area": {"size": [4.0, 3.0], "resolution": 0.5, "flight_region": [[0, 0], [4, 3]]},
            "platform": {"start": [0.0, 3.0]},
        }
    )
    assert cfg.area.flight_region == ((0.0, 0.0), (4.0, 3.0))
    assert cfg.platform.start == (0.0, 3.0)


# --- load ------------------------------------------------------------------------------


def test_load_none_is_the_defaults() -> None:
    assert load(None) == Config()


def test_load_reads_a_file(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text("[static]\ncount = 3\n", encoding="utf-8")
    assert load(path) == Config().with_values(static={"count": 3})
    assert load(str(path)) == load(path)


def test_load_missing_file_names_it(tmp_path: Path) -> None:
    path = tmp_path / "absent.toml"
    with pytest.raises(ConfigError) as exc:
        load(path)
    assert_one_line_naming(exc, str(path))
    with pytest.raises(ConfigError) as exc:
        load(tmp_path)  # a folder, not a file
    assert_one_line_naming(exc, str(tmp_path))


@pytest.mark.parametrize(
    "text",
    ["[area\nsize = [4.0, 4.0]\n", "[area]\nsize = \n", "[area]\nsize = [4.0, 4.0]\nsize = 1\n"],
)
def test_load_invalid_toml_names_the_file(tmp_path: Path, text: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as exc:
        load(path)
    assert_one_line_naming(exc, str(path), "TOML")


def test_load_non_utf8_file_names_it(tmp_path: Path) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes("[field]\nmodel = 'gaußian'\n".encode("latin-1"))  # 0xDF: not UTF-8
    with pytest.raises(ConfigError) as exc:
        load(path)
    assert_one_line_naming(exc, str(path))


def test_load_bad_value_names_the_key(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text("[sensor]\nfov_deg = 180.0\n", encoding="utf-8")
    with pytest.raises(ConfigError) as exc:
        load(path)
    assert_one_line_naming(exc, "[sensor].fov_deg")


# --- with_values -----------------------------------------------------------------------


def test_with_values_returns_a_validated_copy() -> None:
    cfg = Config()
    changed = cfg.with_values(static={"count": 2}, sensor={"fov_deg": 20.0})
    assert (changed.static.count, changed.sensor.fov_deg) == (2, 20.0)
    assert cfg == Config()  # the original is not modified
    assert changed == from_mapping({"static": {"count": 2}, "sensor": {"fov_deg": 20.0}})


# with_values re-validates the table's unchanged keys from their stored tuples, which the
# list-only kinds of [study] (planners, static_counts) refuse.


@pytest.mark.parametrize(
    ("table", "key"),
    KEYS,
    ids=[f"{t}.{k}" for t, k in KEYS],
)
def test_with_values_accepts_each_default(table: str, key: str) -> None:
    value = _as_lists(default_value(table, key))
    assert Config().with_values(**{table: {key: value}}) == Config()


@pytest.mark.parametrize(("table", "key", "value"), BAD_VALUES)
def test_with_values_refuses_like_a_file(table: str, key: str, value: Any) -> None:
    with pytest.raises(ConfigError) as exc:
        Config().with_values(**{table: {key: value}})
    assert_one_line_naming(exc, f"[{table}].{key}", "must be")


def test_with_values_applies_cross_key_rules() -> None:
    with pytest.raises(ConfigError) as exc:
        Config().with_values(platform={"start": [4.2, 2.0]})  # outside the default region
    assert_one_line_naming(exc, "[platform].start")
    with pytest.raises(ConfigError) as exc:
        Config().with_values(area={"resolution": 0.3})  # 4 m / 0.3 m is not whole
    assert_one_line_naming(exc, "[area].resolution")


def test_with_values_refuses_unknown_key() -> None:
    with pytest.raises(ConfigError) as exc:
        Config().with_values(static={"counts": 2})
    assert_one_line_naming(exc, "[static]", "'counts'")


def test_with_values_refuses_unknown_table() -> None:
    with pytest.raises(ConfigError) as exc:
        Config().with_values(areas={"size": [4.0, 4.0]})
    assert_one_line_naming(exc, "[areas]")
