"""The `Effect` base class: the identity extension of the base model, and its hooks.

See `flighttrain.effects` for the hooks' contract.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp


def _spec(*args, **kw):
    from ..fit import ParamSpec  # fit imports this module's users lazily: no cycle at import

    return ParamSpec(*args, **kw)


class Effect(eqx.Module):
    """Base class: the identity extension."""

    name: ClassVar[str] = "none"
    shared: ClassVar[bool] = True
    has_force: ClassVar[bool] = False
    linear_force: ClassVar[bool] = False
    #: what the effect does to the signal, in one line (reports)
    summary: ClassVar[str] = ""

    def param_specs(self) -> tuple:
        return ()

    def run_param_names(self) -> tuple[str, ...]:
        return ()

    def off(self) -> dict[str, float]:
        """Parameter values (external units) at which the effect is absent."""
        return {}

    def extra_starts(self) -> tuple[dict[str, float], ...]:
        """Further start values (external units) for a fit whose parameters interact
        (several local optima); the first start is each spec's ``start``."""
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

    def recorder_gain(self, p, freqs_hz):
        """Power gain |H(f)|^2 (shape of ``freqs_hz``) that the effect applies to the sensor
        noise as well as to the signal: ``None`` when it leaves the noise alone."""
        return None

    def force(self, system, q, qdot, p):
        if self.linear_force:
            from ..lagrangian import mass_matrix

            return jnp.linalg.solve(
                mass_matrix(system, q), self.generalised_force(system, q, qdot, p)
            )
        raise NotImplementedError(f"{self.name} has no force")

    def generalised_force(self, system, q, qdot, p):
        raise NotImplementedError(f"{self.name} has no generalised force")
