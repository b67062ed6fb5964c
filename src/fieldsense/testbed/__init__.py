"""The testbed in software: heater fields, a quadrotor flying a plan, a real sensor's errors.

``heaters`` draws floors warmed by electric radiant heaters (paper Section V), ``flight``
flies a plan with a position controller and the vehicle's limits, ``nonideal`` takes the
readings with the non-idealities the paper names (Section VI-C). The study that uses them
is :mod:`fieldsense.study.testbed`; the physics and every parameter are in docs/testbed.md.
"""

from fieldsense.testbed.flight import Trajectory, Vehicle, fly
from fieldsense.testbed.heaters import Heater, HeaterModel, draw_field, draw_fields
from fieldsense.testbed.nonideal import NAMES, FlightLog, Nonidealities, fly_and_read

__all__ = [
    "NAMES",
    "FlightLog",
    "Heater",
    "HeaterModel",
    "Nonidealities",
    "Trajectory",
    "Vehicle",
    "draw_field",
    "draw_fields",
    "fly",
    "fly_and_read",
]
