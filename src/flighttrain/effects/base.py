"""The `Effect` base class: the identity extension of the base model, and its hooks.

See `flighttrain.effects` for the hooks' contract and `flighttrain.effects.Chain` for
how effects compose.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp

from .delta import TorqueDelta, add_torque

if TYPE_CHECKING:  # the calibration imports this package: no cycle at import
    from ..calibrate.batch import RunInputs
    from ..drive import Scenario

#: the stages of a chain, in the order it applies them (``"none"``: the identity)
STAGES = ("drive", "force", "output")


def _spec(*args, **kw):
    from ..calibrate.params import ParamSpec  # the calibration imports this package

    return ParamSpec(*args, **kw)


class EffectContext(eqx.Module):
    """What an effect may read about the run it modifies: the run's inputs (times,
    nominal motor times, manifest), its scenario (the shifted pulses), the torque
    factor, the suspension."""

    run: RunInputs
    scenario: Scenario
    torque_factor: jax.Array
    suspension: str = eqx.field(static=True)


class Effect(eqx.Module):
    """Base class: the identity extension.

    ``stage`` says which hook carries the effect: ``"drive"`` (`torque_delta`),
    ``"force"`` (`force`, `generalised_force`; ``has_force``) or ``"output"``
    (`modify_output`, applied by rank ``output_rank``, lowest first). A ``base`` effect
    is part of the base model (the manifest's recorder filter, the offset): a chain holds
    it beside the candidates, always on (`Chain`).
    """

    name: ClassVar[str] = "none"
    stage: ClassVar[str] = "none"
    shared: ClassVar[bool] = True
    has_force: ClassVar[bool] = False
    linear_force: ClassVar[bool] = False
    base: ClassVar[bool] = False
    #: where an output effect acts in the recording chain (lowest first; `Chain`)
    output_rank: ClassVar[int] = 0
    #: what the effect does to the signal, in one line (reports)
    summary: ClassVar[str] = ""

    def param_specs(self) -> tuple:
        return ()

    def run_param_names(self) -> tuple[str, ...]:
        return ()

    def off(self) -> dict[str, float]:
        """Parameter values (external units) at which the effect is absent, or nearly
        (an inactive effect in a `Chain` is absent exactly)."""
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

    def rate(self, u):
        """The physical value of the internal per-run parameter ``u`` (for `GyroDrift` the
        drift rate, deg/s); the identity unless an effect bounds it."""
        return u

    def torque_delta(self, p, ctx) -> tuple[TorqueDelta, ...]:
        """The change of the nominal torque input (a drive effect's), as added pieces."""
        return ()

    def modify_input(self, inp, p, ctx):
        """``inp`` plus the effect's `torque_delta`, piece by piece."""
        for d in self.torque_delta(p, ctx):
            inp = add_torque(inp, d.edges, d.value, d.slope)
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
