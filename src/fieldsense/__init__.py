"""fieldsense: environmental field estimation with hybrid-mobility sensor networks.

A drone-mounted single-pixel infrared thermometer and static sensor nodes measure a
surface-temperature field; fieldsense plans where to measure and fuses every reading by
Gaussian-process regression into a map with its uncertainty (Evans, Dias, Roelofsen and
Martinoli, *Environmental Field Estimation with Hybrid-Mobility Sensor Networks*).
"""

__all__ = ["__version__"]


def __getattr__(name: str) -> str:
    """``fieldsense.__version__``, looked up on first use (the package imports nothing)."""
    if name == "__version__":
        from fieldsense._version import __version__

        return __version__
    raise AttributeError(f"module 'fieldsense' has no attribute {name!r}")
