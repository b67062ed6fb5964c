"""fieldsense: environmental field estimation with hybrid-mobility sensor networks.

A drone-mounted single-pixel infrared thermometer and static sensor nodes measure a
surface-temperature field; fieldsense plans where to measure and fuses every reading by
Gaussian-process regression into a map with its uncertainty (Evans, Dias, Roelofsen and
Martinoli, *Environmental Field Estimation with Hybrid-Mobility Sensor Networks*).

The names below are the public API, in the order of the data flow: configuration and
geometry, the field model, sensors and readings, posteriors, planning, scoring. They are
loaded on first use, so ``import fieldsense`` stays light; the submodules they come from
are listed in ``docs/design.md``.

>>> import fieldsense as fs
>>> cfg = fs.Config()
>>> fs.area_from_config(cfg).shape
(80, 80)
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from fieldsense._version import __version__
    from fieldsense.config import Config
    from fieldsense.config import load as load_config
    from fieldsense.errors import InputError
    from fieldsense.evaluation.metrics import rmse
    from fieldsense.geometry.area import Area
    from fieldsense.geometry.poses import Poses
    from fieldsense.gp.covariance import CovarianceModel, make_model
    from fieldsense.gp.fields import sample_fields
    from fieldsense.gp.posterior import Estimate, Posterior
    from fieldsense.gp.prior import area_from_config, make_prior, prior_from_config
    from fieldsense.planning.mission import Mission, place_static, plan_mission
    from fieldsense.planning.placement import Placement, place
    from fieldsense.sensing.readings import Readings, observe
    from fieldsense.sensing.readings import simulate as simulate_readings
    from fieldsense.sensing.sensors import InfraredSensor, PointSensor

_WHERE: dict[str, tuple[str, str]] = {
    "__version__": ("fieldsense._version", "__version__"),
    "Config": ("fieldsense.config", "Config"),
    "load_config": ("fieldsense.config", "load"),
    "InputError": ("fieldsense.errors", "InputError"),
    "Area": ("fieldsense.geometry.area", "Area"),
    "Poses": ("fieldsense.geometry.poses", "Poses"),
    "CovarianceModel": ("fieldsense.gp.covariance", "CovarianceModel"),
    "make_model": ("fieldsense.gp.covariance", "make_model"),
    "sample_fields": ("fieldsense.gp.fields", "sample_fields"),
    "InfraredSensor": ("fieldsense.sensing.sensors", "InfraredSensor"),
    "PointSensor": ("fieldsense.sensing.sensors", "PointSensor"),
    "Readings": ("fieldsense.sensing.readings", "Readings"),
    "observe": ("fieldsense.sensing.readings", "observe"),
    "simulate_readings": ("fieldsense.sensing.readings", "simulate"),
    "Posterior": ("fieldsense.gp.posterior", "Posterior"),
    "Estimate": ("fieldsense.gp.posterior", "Estimate"),
    "make_prior": ("fieldsense.gp.prior", "make_prior"),
    "prior_from_config": ("fieldsense.gp.prior", "prior_from_config"),
    "area_from_config": ("fieldsense.gp.prior", "area_from_config"),
    "Placement": ("fieldsense.planning.placement", "Placement"),
    "place": ("fieldsense.planning.placement", "place"),
    "place_static": ("fieldsense.planning.mission", "place_static"),
    "Mission": ("fieldsense.planning.mission", "Mission"),
    "plan_mission": ("fieldsense.planning.mission", "plan_mission"),
    "rmse": ("fieldsense.evaluation.metrics", "rmse"),
}

__all__ = [
    "Area",
    "Config",
    "CovarianceModel",
    "Estimate",
    "InfraredSensor",
    "InputError",
    "Mission",
    "Placement",
    "PointSensor",
    "Poses",
    "Posterior",
    "Readings",
    "__version__",
    "area_from_config",
    "load_config",
    "make_model",
    "make_prior",
    "observe",
    "place",
    "place_static",
    "plan_mission",
    "prior_from_config",
    "rmse",
    "sample_fields",
    "simulate_readings",
]


def __getattr__(name: str) -> Any:
    """Load a public name from its submodule on first use (PEP 562)."""
    try:
        module, attr = _WHERE[name]
    except KeyError:
        raise AttributeError(f"module 'fieldsense' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
