"""Torque changes: a drive effect's change of the nominal input, as pieces of an added
piecewise-linear body torque (`TorqueDelta`), and their sum with an input (`add_torque`)."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jaxtyping import Array, Float

from ..drive import Input


class TorqueDelta(NamedTuple):
    """An added piecewise-linear body torque on its own ``edges`` (K+1,) s, zero outside
    them: ``value`` and ``slope`` (K, 3), N m and N m/s at each segment start."""

    edges: Float[Array, " K1"]
    value: Float[Array, "K 3"]
    slope: Float[Array, "K 3"]


def add_torque(inp: Input, edges, value, slope) -> Input:
    """``inp`` plus a piecewise-linear body torque given on its own ``edges`` (K+1,)
    (zero outside them; ``value``/``slope`` (K, 3), N m and N m/s at each segment start).

    The edges are merged (sorted, traced): the result is exact and differentiable in
    every edge time. Zero-length segments (coinciding edges) are harmless.
    """
    merged = jnp.sort(jnp.concatenate([inp.edges, edges]))
    starts = merged[:-1]

    def at(e, v, d):
        i = jnp.searchsorted(e, starts, side="right", method="compare_all") - 1
        inside = (i >= 0) & (i < e.shape[0] - 1)
        ic = jnp.clip(i, 0, e.shape[0] - 2)
        val = v[ic] + d[ic] * (starts - e[ic])[:, None]
        return jnp.where(inside[:, None], val, 0.0), jnp.where(inside[:, None], d[ic], 0.0)

    v0, d0 = at(inp.edges, inp.value, inp.slope)
    v1, d1 = at(edges, value, slope)
    return Input(edges=merged, value=v0 + v1, slope=d0 + d1)
