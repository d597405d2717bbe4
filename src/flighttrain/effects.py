"""Unmodelled effects: small, composable extensions of the base flight-train model.

Each effect is an `Effect` with bounded, physically meaningful parameters
(`flighttrain.fit.ParamSpec`) that the fit estimates with the base model's. An effect
can reshape the torque input (`modify_input`, on the piecewise-linear `forward.Input`),
add a generalised force (`force`, nonlinear: the fit then uses the diffrax engine), or
act on the recorded signal (`modify_output`). Effects compose: base + any subset, applied
in order.

Hooks (all pure JAX, traced):

- ``param_specs()``: global parameters (shared by both suspensions when ``shared``,
  else one per suspension, suffixed ``_quad`` / ``_single``);
- ``run_param_names()``: per-run nuisance parameters (unbounded, start 0);
- ``modify_input(inp, p, ctx)`` -> `Input`; ``modify_output(pitch_deg, p, ctx)`` -> array;
- ``force(system, q, qdot, p)`` -> qddot contribution (rad/s^2), when ``has_force``.

``p`` is a dict of the effect's parameter values by their base names; ``ctx`` an
`flighttrain.fit.EffectContext` (the run's times, its scenario, the torque factor).
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx


class Effect(eqx.Module):
    """Base class: the identity extension."""

    name: ClassVar[str] = "none"
    shared: ClassVar[bool] = True
    has_force: ClassVar[bool] = False

    def param_specs(self) -> tuple:
        return ()

    def run_param_names(self) -> tuple[str, ...]:
        return ()

    def params(self, ext: dict, susp: str, run_values: dict | None = None) -> dict:
        out = {}
        for spec in self.param_specs():
            per = f"{spec.name}_{susp}"
            out[spec.name] = ext[per] if per in ext else ext[spec.name]
        for name in self.run_param_names():
            out[name] = (run_values or {}).get(name, 0.0)
        return out

    def modify_input(self, inp, p, ctx):
        return inp

    def modify_output(self, out, p, ctx):
        return out

    def force(self, system, q, qdot, p):
        raise NotImplementedError(f"{self.name} has no force")
