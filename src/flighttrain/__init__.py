"""flighttrain: a differentiable JAX simulator of scientific-balloon flight trains.

Importing the package turns on float64 in JAX (`jax_enable_x64`): the responses of
interest are ~1e-4 rad and need double precision. The package itself does not import
JAX (so that ``flighttrain --help`` stays fast): when JAX is already imported its
configuration is updated here; otherwise ``JAX_ENABLE_X64=1`` is set in the environment,
which JAX reads when it is first imported (by any flighttrain module or by the caller).
`FlightTrain` and `load_system` are imported on first use.

It also makes equinox's runtime checks return NaN instead of raising through a host
callback (``EQX_ON_ERROR=nan``, unless the environment sets it or equinox was imported
first): JAX never writes a program with a host callback to its persistent compilation
cache, so with them every solve recompiled in every process. The only such checks in
flighttrain's programs are diffrax's checks of the ``SaveAt`` times, which
`flighttrain.simulate.solve` builds sorted and within range itself; solver failures are
reported through ``Trajectory.result``, not raised.
"""

import os as _os
import sys as _sys

if "equinox" not in _sys.modules:
    _os.environ.setdefault("EQX_ON_ERROR", "nan")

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
