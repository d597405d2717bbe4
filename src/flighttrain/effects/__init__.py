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
- ``force(system, q, qdot, p)`` -> qddot contribution (rad/s^2), when ``has_force``;
- ``generalised_force(system, q, qdot, p)`` -> generalised force (N m per coordinate),
  when ``linear_force`` as well: the exact-linear engine can then integrate the force
  (`flighttrain.forward.linear_pitch_forced`) instead of switching to diffrax.

``p`` is a dict of the effect's parameter values by their base names; ``ctx`` an
`flighttrain.fit.EffectContext` (the run's times, its scenario, the torque factor).

The library (`LIBRARY`, by name) holds the candidates that `flighttrain.diagnose` tries.
Every candidate has an *off* value of its parameters (`Effect.off`) at which it leaves
the base model unchanged (exactly, or to far below the IMU resolution), so one model
holding several effects can stand for any subset of them with the others held off.
Drive effects are written as a *change* of the nominal input (an added piecewise-linear
torque, `add_torque`), so that they compose additively.

Where the candidates come from: thesis section 4.4 (Discussion) names the effects the
rigid model lacks; section 3.5 (MATLAB set-up) the idealised drive it assumes (torque
switched on and off by step logic for 0.5 s, Listing A.3; Rayleigh resistance only).
"""

from __future__ import annotations

from .base import Effect
from .dissipation import CoulombFriction, QuadraticDrag
from .drive import (
    RAMP_BINS,
    RAMP_LAG_SPAN,
    TELESCOPE_MASS_KG,
    TELESCOPE_START_DEG,
    Backlash,
    ComShift,
    G,
    GradualStop,
    TorqueRamp,
    add_torque,
    ramp_edge_cdf,
)
from .library import LIBRARY, make_effect
from .recorder import GyroDrift, SensorLowpass

__all__ = [
    "G",
    "LIBRARY",
    "RAMP_BINS",
    "RAMP_LAG_SPAN",
    "TELESCOPE_MASS_KG",
    "TELESCOPE_START_DEG",
    "Backlash",
    "ComShift",
    "CoulombFriction",
    "Effect",
    "GradualStop",
    "GyroDrift",
    "QuadraticDrag",
    "SensorLowpass",
    "TorqueRamp",
    "add_torque",
    "make_effect",
    "ramp_edge_cdf",
]
