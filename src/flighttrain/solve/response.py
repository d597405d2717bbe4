"""What every engine of `flighttrain.solve` returns."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float


class Response(eqx.Module):
    """A response at the sample times ``t`` (N,) s: the payload ``pitch`` (N,) rad,
    and where the engine computes every coordinate, ``q`` and ``qdot`` (N, n) rad,
    rad/s (None otherwise); ``result`` 0 on success, else the solver's failure code
    (`flighttrain.solve.ode.check_result`)."""

    t: Float[Array, " N"]
    pitch: Float[Array, " N"]
    q: Float[Array, "N n"] | None = None
    qdot: Float[Array, "N n"] | None = None
    result: Array = eqx.field(default_factory=lambda: jnp.zeros((), dtype=jnp.int32))
