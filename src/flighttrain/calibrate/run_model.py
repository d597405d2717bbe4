"""The model of one run: the telescope move (`run_scenario`), the initial free
oscillation (`initial_modes`), and `Model`, the base model composed with the effects
(`flighttrain.effects`) and the recorder's low-pass, mapping (globals, nuisance, run)
to pitch. The composition (`Model.predict`, `EffectContext`, `_combined_force`,
`_combined_generalised_force`) is the effects chain's to own."""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..filters import butterworth2_recurrence
from ..forward import Input, diffrax_pitch, linear_pitch, linear_pitch_forced
from ..linear import linearise, undamped_modes
from ..simulate import SolverConfig
from ..systems import FlightTrain
from ..torque import SMALLSCALE_RAMP_S, Scenario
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
    """Base model + effects for one suspension: maps (globals, nuisance, run) to pitch."""

    system: FlightTrain
    layout: Layout = eqx.field(static=True)
    suspension: str = eqx.field(static=True)
    effects: tuple = eqx.field(static=True)
    init_shapes: jax.Array  # (n, J) mode shapes normalised to unit pitch
    init_omegas: jax.Array  # (J,)
    recipe: Recipe = eqx.field(static=True)
    recorder_filter: bool = eqx.field(static=True, default=False)
    coords: tuple[int, ...] | None = eqx.field(static=True, default=None)

    def globals_external(self, g):
        return {
            spec.name: spec.to_external(g[i]) for i, spec in enumerate(self.layout.global_specs)
        }

    def predict(self, g, nu, run: RunInputs, engine: str):
        """Model pitch (deg) at ``run.t`` for internal globals ``g`` and nuisance ``nu``."""
        ext = self.globals_external(g)
        lay, susp, rec = self.layout, self.suspension, self.recipe
        k = ext[lay.physical_name("rayleigh_k", susp)]
        f = ext[lay.physical_name("torque_factor", susp)]
        names = lay.nuisance_names[susp]
        val = {nm: nu[i] for i, nm in enumerate(names)}
        bound = rec.shift_bound_s
        shift_on = bound * jnp.tanh(val["shift_on_s"]) if "shift_on_s" in val else 0.0
        shift_off = bound * jnp.tanh(val["shift_off_s"]) if "shift_off_s" in val else 0.0
        system = self.system.replace(rayleigh_k=k)
        scenario = run_scenario(run, f, shift_on, shift_off)
        inp = Input.from_scenario(scenario)
        ctx = EffectContext(run=run, scenario=scenario, torque_factor=f, suspension=susp)
        effect_params = [eff.params(ext, susp, val) for eff in self.effects]
        for eff, p in zip(self.effects, effect_params):
            inp = eff.modify_input(inp, p, ctx)
        n_modes = self.init_omegas.shape[0]
        a = jnp.asarray([val.get(f"init_cos{j}_deg", 0.0) for j in range(n_modes)], dtype=float)
        b = jnp.asarray([val.get(f"init_sin{j}_deg", 0.0) for j in range(n_modes)], dtype=float)
        q0 = self.init_shapes @ jnp.deg2rad(a)
        qd0 = self.init_shapes @ (jnp.deg2rad(b) * self.init_omegas)
        force_fn = _combined_force(self.effects, effect_params)
        gen_force = _combined_generalised_force(system, self.effects, effect_params)
        if engine == "linear" and gen_force is not None:  # forces the linear engine integrates
            pitch = linear_pitch_forced(system, inp, run.t, (q0, qd0), gen_force, coords=self.coords)
        elif engine == "linear":
            pitch = linear_pitch(system, inp, run.t, (q0, qd0), coords=self.coords)
        else:
            pitch, _ = diffrax_pitch(
                system,
                inp,
                run.t,
                (q0, qd0),
                force_fn=force_fn,
                extra=None,
                config=SolverConfig(rtol=rec.rtol, atol=rec.atol, max_steps=200_000),
            )
        out = jnp.rad2deg(pitch)
        for eff, p in zip(self.effects, effect_params):
            out = eff.modify_output(out, p, ctx)
        if self.recorder_filter:  # the manifest's lowpass_hz: model the recorder's filter
            cutoff = jnp.where(run.lowpass_hz > 0, run.lowpass_hz, 1.0)
            out = jnp.where(run.lowpass_hz > 0, recorder_lowpass(out, run.dt, cutoff), out)
        return out + (val["offset_deg"] if "offset_deg" in val else 0.0)


def recorder_lowpass(y, dt, cutoff_hz):
    """The recorder's low-pass on model pitch (deg), ``y`` (N,), ``dt`` s, ``cutoff_hz``:
    the recurrence of `flighttrain.filters.butterworth2` (its coefficients, transposed
    direct form II, steady state at ``y[0]``) as a sequential `jax.lax.scan`.

    Equal to `butterworth2` to roundoff (tested). Its parallel prefix scan compiles in
    ~6 s per program on a CPU at the rig's ~20k samples (~12 s under `jax.grad`), and a
    fit compiles it into every program it runs; the sequential scan compiles in a
    fraction of a second and runs in milliseconds.
    """
    b0, mat, vec_x, state = butterworth2_recurrence(y[0], dt, cutoff_hz)

    def step(s, x):
        return mat @ s + vec_x * x, b0 * x + s[0]

    _, out = jax.lax.scan(step, state, y, unroll=8)
    return out


class EffectContext(eqx.Module):
    """What an effect may read about the run it modifies."""

    run: RunInputs
    scenario: Scenario
    torque_factor: jax.Array
    suspension: str = eqx.field(static=True)


def _combined_generalised_force(system, effects, effect_params) -> Callable | None:
    """``Q(q, qdot)`` of the effects whose force the exact-linear engine can integrate."""
    forces = [(e, p) for e, p in zip(effects, effect_params) if e.has_force and e.linear_force]
    if not forces:
        return None
    return lambda q, qdot: sum(e.generalised_force(system, q, qdot, p) for e, p in forces)


def _combined_force(effects, effect_params) -> Callable | None:
    forces = [(e, p) for e, p in zip(effects, effect_params) if e.has_force]
    if not forces:
        return None

    def force_fn(system, q, qdot, extra, mode):
        total = jnp.zeros_like(q)
        for e, p in forces:
            total = total + e.force(system, q, qdot, p)
        return total

    return force_fn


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
