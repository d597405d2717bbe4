"""flighttrain: a differentiable JAX simulator of scientific-balloon flight trains.

Importing the package turns on float64 in JAX (`jax_enable_x64`): the responses of
interest are ~1e-4 rad and need double precision. The package itself does not import
JAX (so that ``flighttrain --help`` stays fast): when JAX is already imported its
configuration is updated here; otherwise ``JAX_ENABLE_X64=1`` is set in the environment,
which JAX reads when it is first imported (by any flighttrain module or by the caller).
`FlightTrain` and `load_system` are imported on first use.
"""

import os as _os
import sys as _sys

if "jax" in _sys.modules:
    _sys.modules["jax"].config.update("jax_enable_x64", True)
else:
    _os.environ["JAX_ENABLE_X64"] = "1"

from .errors import FlightTrainError  # noqa: E402

__all__ = ["FlightTrain", "FlightTrainError", "load_system"]
__version__ = "0.1.0"


def __getattr__(name: str):
    if name in ("FlightTrain", "load_system"):
        from . import systems

        return getattr(systems, name)
    raise AttributeError(f"module 'flighttrain' has no attribute {name!r}")
