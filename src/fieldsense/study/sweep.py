"""Sweeps: one study per point of a grid of configuration values, on the same seeds.

``fieldsense simulate --sweep platform.budget_s=60,120 --sweep platform.speed=0.3,1`` runs
the study of the configuration at every combination of the swept values (the product, in
the order given) and stacks them in one ``results.nc`` with one more dimension per swept
key, named by the key (``platform.budget_s``, ...). Every point uses the study's seed, so
its runs share their fields with every other point and a point's numbers equal those of a
separate study of its configuration (tested). Each point keeps its parts in
``DIR/points/<key=value,...>/``: an interrupted sweep resumes where it stopped, and the
points' tasks run on the same local workers or Dask cluster as a single study's. A sweep
point's decision times are its own; ``time`` is their union and a point's RMSE is NaN at
times past its budget. The ``[study]`` table defines the runs themselves and is not swept.
"""

from __future__ import annotations

import itertools
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fieldsense._typing import Array
from fieldsense.config import Config, ConfigError, toml_value
from fieldsense.errors import InputError
from fieldsense.io.tables import atomic_path
from fieldsense.study.report import Results, claims, collect, dataset, paired
from fieldsense.study.runner import run_tasks


@dataclass(frozen=True)
class Axis:
    """One swept key: ``table.key`` and its values (checked against the configuration)."""

    table: str
    key: str
    values: tuple[Any, ...]

    @property
    def name(self) -> str:
        return f"{self.table}.{self.key}"


def parse_sweep(specs: Sequence[str], cfg: Config) -> list[Axis]:
    """``KEY=V1,V2,...`` options into axes; each value is a TOML literal and is validated
    as the key's value in ``cfg`` (a bad one is refused naming the option and the key)."""
    axes: list[Axis] = []
    for spec in specs:
        name, sep, text = spec.partition("=")
        table, dot, key = name.strip().partition(".")
        if not sep or not dot or not key or not text.strip():
            raise InputError(
                f"--sweep {spec!r}: must be TABLE.KEY=V1,V2,... (e.g. platform.budget_s=60,120)"
            )
        if table == "study":
            raise InputError(
                f"--sweep {spec!r}: the [study] table defines the runs and cannot be swept"
            )
        if any(a.name == name.strip() for a in axes):
            raise InputError(f"--sweep {spec!r}: {name.strip()} is swept twice")
        values = tuple(_literal(spec, v) for v in _split(text))
        if len(set(map(toml_value, values))) != len(values):
            raise InputError(f"--sweep {spec!r}: a value is repeated")
        checked = []
        for v in values:
            try:
                checked.append(getattr(getattr(cfg.with_values(**{table: {key: v}}), table), key))
            except ConfigError as exc:
                raise InputError(f"--sweep {spec!r}: {exc}") from None
        axes.append(Axis(table, key, tuple(checked)))
    return axes


def _split(text: str) -> list[str]:
    """Split at the commas outside brackets (values may be TOML lists)."""
    parts, depth, cur = [], 0, ""
    for ch in text:
        depth += (ch == "[") - (ch == "]")
        if ch == "," and depth == 0:
            parts.append(cur)
            cur = ""
        else:
            cur += ch
    return [*parts, cur]


def _literal(spec: str, text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        try:  # a bare word: a string choice such as gaussian
            return tomllib.loads(f'v = "{text.strip()}"')["v"]
        except tomllib.TOMLDecodeError:
            raise InputError(f"--sweep {spec!r}: {text.strip()!r} is not a value") from None


def points(cfg: Config, axes: Sequence[Axis]) -> list[tuple[tuple[Any, ...], Config]]:
    """Every combination of the swept values (the first axis slowest) and its config."""
    out = []
    for combo in itertools.product(*(a.values for a in axes)):
        tables: dict[str, dict[str, Any]] = {}
        for a, v in zip(axes, combo, strict=True):
            tables.setdefault(a.table, {})[a.key] = v
        try:
            out.append((combo, cfg.with_values(**tables)))
        except ConfigError as exc:
            where = ", ".join(f"{a.name}={toml_value(v)}" for a, v in zip(axes, combo, strict=True))
            raise InputError(f"--sweep point {where}: {exc}") from None
    return out


def point_dir(out: Path, axes: Sequence[Axis], combo: tuple[Any, ...]) -> Path:
    """``DIR/points/<key=value,...>``: where a point's parts are kept."""
    name = ",".join(f"{a.name}={toml_value(v)}" for a, v in zip(axes, combo, strict=True))
    return out / "points" / name.replace("/", "_").replace(" ", "")


def run_sweep(
    cfg: Config,
    axes: Sequence[Axis],
    out: Path,
    runs: int,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Callable[[], Callable[[int, int], None]] | None = None,
    announce: Callable[[str], None] | None = None,
) -> list[tuple[tuple[Any, ...], Config, Results]]:
    """Run (or resume) every point's study; their results in the order of :func:`points`.
    ``progress`` makes each point's progress callback."""
    done = []
    todo = points(cfg, axes)
    for k, (combo, pcfg) in enumerate(todo):
        if announce:
            where = ", ".join(
                f"{a.name} = {toml_value(v)}" for a, v in zip(axes, combo, strict=True)
            )
            announce(f"sweep point {k + 1}/{len(todo)}: {where}")
        folder = point_dir(out, axes, combo)
        store = run_tasks(pcfg, folder, runs, workers, scheduler, progress() if progress else None)
        done.append((combo, pcfg, collect(pcfg, store, runs)))
    return done


def sweep_dataset(
    axes: Sequence[Axis], results: Sequence[tuple[tuple[Any, ...], Config, Results]]
) -> Any:
    """One dataset: each point's :func:`~fieldsense.study.report.dataset` stacked on one
    dimension per swept key, on the union of the points' decision times."""
    import xarray as xr

    parts = [dataset(pcfg, res) for _, pcfg, res in results]
    times = np.unique(np.concatenate([p["time"].values for p in parts]))
    parts = [p.drop_attrs().reindex(time=times) for p in parts]
    shape = [len(a.values) for a in axes]
    stacked = xr.concat(parts, dim="point", coords="minimal", compat="override", join="outer")
    index = {a.name: ("point", [combo[i] for combo, _, _ in results]) for i, a in enumerate(axes)}
    stacked = stacked.assign_coords(index)
    if len(axes) > 1:
        ds = stacked.set_index(point=[a.name for a in axes]).unstack("point")
    else:
        ds = stacked.swap_dims(point=axes[0].name)
    ds = ds.transpose(*[a.name for a in axes], ...)
    assert [ds.sizes[a.name] for a in axes] == shape
    first = results[0]
    ds.attrs = dict(dataset(first[1], first[2]).attrs)
    ds.attrs["swept"] = ", ".join(f"{a.name} = {list(a.values)}" for a in axes)
    ds.attrs["config"] = ds.attrs["config"] + "\n# swept: " + ds.attrs["swept"]
    return ds


def write_sweep_results(path: Path, ds: Any) -> None:
    """``results.nc`` of a sweep (atomic)."""
    with atomic_path(path) as tmp:
        ds.to_netcdf(tmp, engine="netcdf4")


def sweep_claims(
    axes: Sequence[Axis], results: Sequence[tuple[tuple[Any, ...], Config, Results]]
) -> list[dict[str, Any]]:
    """Every point's verdicts, with the point's swept values first."""
    rows = []
    for combo, _, res in results:
        where = {a.name: toml_value(v) for a, v in zip(axes, combo, strict=True)}
        rows += [where | row for row in claims(res)]
    return rows


def best_at_end(res: Results) -> tuple[list[str], Array, Array]:
    """Per static count: the planner with the lowest final mean RMSE, and the paired margin
    (runner-up minus best, degC) with its standard error over runs."""
    final = res.rmse[..., -1]  # (static, planner, run); each point's last step is its end
    names, margin, se = [], [], []
    for i in range(len(res.statics)):
        order = np.argsort(final[i].mean(axis=1))
        names.append(res.planners[order[0]])
        if len(order) < 2:
            margin.append(np.nan)
            se.append(np.nan)
            continue
        layouts = int(res.layout.max()) + 1
        m, s = paired(final[i, order[1]] - final[i, order[0]], res.layout, layouts > 1)
        margin.append(float(m))
        se.append(float(s))
    return names, np.array(margin), np.array(se)
