"""flighttrain: a differentiable JAX simulator of scientific-balloon flight trains.

Importing the package turns on float64 in JAX (`jax_enable_x64`): the responses of
interest are ~1e-4 rad and need double precision.
"""

import jax

jax.config.update("jax_enable_x64", True)

from .errors import FlightTrainError  # noqa: E402
from .systems import FlightTrain, load_system  # noqa: E402

__all__ = ["FlightTrain", "FlightTrainError", "load_system"]
__version__ = "0.1.0"
