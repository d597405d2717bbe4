"""The library of candidate effects, by name."""

from __future__ import annotations

from .base import Effect
from .dissipation import CoulombFriction, QuadraticDrag
from .drive import Backlash, ComShift, GradualStop, TorqueRamp
from .recorder import GyroDrift, SensorLowpass

#: the candidate effects, by name (the order is the diagnosis's)
LIBRARY: dict[str, type[Effect]] = {
    cls.name: cls
    for cls in (
        TorqueRamp,
        Backlash,
        GradualStop,
        ComShift,
        SensorLowpass,
        GyroDrift,
        CoulombFriction,
        QuadraticDrag,
    )
}


def make_effect(name: str) -> Effect:
    """The library's effect called ``name``."""
    from ..errors import FlightTrainError

    if name not in LIBRARY:
        raise FlightTrainError(f"unknown effect {name!r}; known: {', '.join(LIBRARY)}")
    return LIBRARY[name]()
