"""The model of one run: the telescope move (`run_scenario`), the initial free
oscillation (`initial_modes`), and `Model`, the base model composed with the effects
through their chain (`flighttrain.effects.Chain`), mapping (globals, nuisance, run) to
pitch. `EffectContext` and `recorder_lowpass` live in `flighttrain.effects` and are
re-exported here."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..drive import SMALLSCALE_RAMP_S, Input, Scenario
from ..effects import (
    Chain,
    EffectContext,
    ManifestLowpass,
    Offset,
    recorder_lowpass,  # noqa: F401  (re-exported: calibrate, fit)
)
from ..linear import linearise, undamped_modes
from ..solve.ode import SolverConfig
from ..systems import FlightTrain
from .batch import RunInputs
from .params import Layout
from .recipe import Recipe


def run_scenario(run: RunInputs, torque_factor, shift_on=0.0, shift_off=0.0) -> Scenario:
    """The run's telescope move (traced): Table 4.3 torque x factor about body y for 0.5 s
    from motor-on, reversed for 0.5 s from motor-off; free motion to the last sample."""
    on = run.t_on + shift_on
    off = run.t_off + shift_off
    tau = torque_factor * run.torque
    accel = jnp.stack([jnp.zeros_like(tau), tau, jnp.zeros_like(tau)])[None]
    t_end = jnp.maximum(run.t[-1], off + SMALLSCALE_RAMP_S) + 1e-3
    return Scenario(
        name="run",
        t_on=on[None],
        accel_s=jnp.full((1,), SMALLSCALE_RAMP_S),
        accel_torque=accel,
        constant_s=(off - on - SMALLSCALE_RAMP_S)[None],
        constant_torque=jnp.zeros((1, 3)),
        decel_s=jnp.full((1,), SMALLSCALE_RAMP_S),
        motor_off=off[None],
        t_end=t_end,
    )


class Model(eqx.Module):
    r"""Base model + effects for one suspension: maps (globals, nuisance, run) to pitch.

    ``effects`` (static) are the candidates; ``active`` ((E,) 0/1, traced; ``None``: all
    on) switches them (`with_active`) without a new compilation, an inactive one
    contributing exactly nothing (`flighttrain.effects.Chain`); ``fold_conjugates``
    (static) the chain's (`Chain.fold_conjugates`)."""

    system: FlightTrain
    layout: Layout = eqx.field(static=True)
    suspension: str = eqx.field(static=True)
    effects: tuple = eqx.field(static=True)
    init_shapes: jax.Array  # (n, J) mode shapes normalised to unit pitch
    init_omegas: jax.Array  # (J,)
    recipe: Recipe = eqx.field(static=True)
    recorder_filter: bool = eqx.field(static=True, default=False)
    coords: tuple[int, ...] | None = eqx.field(static=True, default=None)
    active: jax.Array | None = None
    fold_conjugates: bool = eqx.field(static=True, default=False)

    def globals_external(self, g):
        return {
            spec.name: spec.to_external(g[i]) for i, spec in enumerate(self.layout.global_specs)
        }

    @property
    def chain(self) -> Chain:
        """The candidates (masked by ``active``) and the base model's output steps: the
        manifest's recorder filter (when a run names one) and the per-run offset."""
        active = jnp.ones(len(self.effects)) if self.active is None else self.active
        base = (ManifestLowpass(),) if self.recorder_filter else ()
        return Chain(effects=self.effects, active=active, base=(*base, Offset()),
                     fold_conjugates=self.fold_conjugates)

    def with_active(self, names: Iterable[str]) -> Model:
        """The model with the candidates ``names`` on and the others off (a traced mask:
        a jitted function taking the model compiles once for every subset)."""
        return dataclasses.replace(self, active=self.chain.with_active(names).active)

    def motor_shifts(self, val: dict):
        """The motor-on and motor-off shifts (s) of the nuisance ``val``, each bounded by
        the recipe's ``shift_bound_s`` (tanh); 0 where the recipe fits none."""
        bound = self.recipe.shift_bound_s
        on = bound * jnp.tanh(val["shift_on_s"]) if "shift_on_s" in val else 0.0
        off = bound * jnp.tanh(val["shift_off_s"]) if "shift_off_s" in val else 0.0
        return on, off

    def initial_state(self, val: dict):
        """``(q0, qdot0)`` of the initial free oscillation: the modes' cosine and sine
        amplitudes (deg of pitch) of the nuisance ``val`` (0 where absent)."""
        n_modes = self.init_omegas.shape[0]
        a = jnp.asarray([val.get(f"init_cos{j}_deg", 0.0) for j in range(n_modes)], dtype=float)
        b = jnp.asarray([val.get(f"init_sin{j}_deg", 0.0) for j in range(n_modes)], dtype=float)
        q0 = self.init_shapes @ jnp.deg2rad(a)
        qd0 = self.init_shapes @ (jnp.deg2rad(b) * self.init_omegas)
        return q0, qd0

    def predict(self, g, nu, run: RunInputs, engine: str):
        """Model pitch (deg) at ``run.t`` for internal globals ``g`` and nuisance ``nu``,
        on the ``"linear"`` family of engines or the ``"diffrax"`` solve.

        The base model's steps, in order (the only place they are stated): the Rayleigh
        ``k`` into the system; the nominal pulses moved by the motor-time shifts
        (`motor_shifts`, `run_scenario`); the initial free oscillation
        (`initial_state`); then the chain (`chain`): drive effects, forces on the engine
        the chain needs (`Chain.engine_for`), output effects, the manifest's recorder
        filter and the offset.
        """
        ext = self.globals_external(g)
        lay, susp, rec = self.layout, self.suspension, self.recipe
        k = ext[lay.physical_name("rayleigh_k", susp)]
        f = ext[lay.physical_name("torque_factor", susp)]
        val = {nm: nu[i] for i, nm in enumerate(lay.nuisance_names[susp])}
        system = self.system.replace(rayleigh_k=k)
        scenario = run_scenario(run, f, *self.motor_shifts(val))
        ctx = EffectContext(run=run, scenario=scenario, torque_factor=f, suspension=susp)
        chain = self.chain
        return chain.respond(
            system,
            Input.from_scenario(scenario),
            self.initial_state(val),
            chain.params(ext, susp, val),
            ctx,
            engine,
            coords=self.coords,
            config=SolverConfig(rtol=rec.rtol, atol=rec.atol, max_steps=200_000),
        )


def initial_modes(system: FlightTrain, how: str):
    """Pitch-plane modes for the initial free oscillation: shapes scaled to unit pitch."""
    lin = linearise(system)
    omega, shapes = undamped_modes(lin)
    omega, shapes = np.asarray(omega), np.asarray(shapes)
    p = system.pitch_index
    osc = omega > 1e-6 * omega.max()
    share = np.abs(shapes[p]) / np.max(np.abs(shapes), axis=0)
    pick = np.where(osc & (share > 0.05))[0]
    if how == "none":
        pick = pick[:0]
    elif how == "dominant":
        from ..linear import dominant_pitch_mode

        pick = np.array([int(dominant_pitch_mode(system)[0])])
    shp = shapes[:, pick] / shapes[p, pick]
    return jnp.asarray(shp), jnp.asarray(omega[pick])
