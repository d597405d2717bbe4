"""Unmodelled effects: small, composable extensions of the base flight-train model.

Each effect is an `Effect` with bounded, physically meaningful parameters
(`flighttrain.calibrate.ParamSpec`) that the fit estimates with the base model's. By its
``stage`` an effect changes the torque input (``"drive"``: `Effect.torque_delta`, pieces
of an added piecewise-linear torque on the `forward.Input`), adds a generalised force
(``"force"``: nonlinear; the closed form integrates it when ``linear_force``, else the
fit uses the diffrax engine), or acts on the recorded signal (``"output"``:
`Effect.modify_output`). Effects compose as a `Chain` (`chain(*effects)`): the stages in
that order, each effect on or off by a traced ``active`` mask, so that one compilation
serves every subset and an inactive effect contributes exactly nothing.

Package: `base` (`Effect`), `delta` (`TorqueDelta`, `add_torque`), `compose` (`Chain`, `chain`),
`drive`, `dissipation`, `recorder` (the candidates, and the base model's recorder
filter and offset as base effects), `library` (`LIBRARY`, `make_effect`).

Hooks (all pure JAX, traced):

- ``param_specs()``: global parameters (shared by both suspensions when ``shared``,
  else one per suspension, suffixed ``_quad`` / ``_single``);
- ``run_param_names()``: per-run nuisance parameters (unbounded, start 0), and
  ``rate(u)`` their physical value;
- ``torque_delta(p, ctx)`` -> `TorqueDelta` pieces (``modify_input(inp, p, ctx)`` adds
  them to an `Input`); ``modify_output(pitch_deg, p, ctx)`` -> array;
- ``force(system, q, qdot, p)`` -> qddot contribution (rad/s^2), when ``has_force``;
- ``generalised_force(system, q, qdot, p)`` -> generalised force (N m per coordinate),
  when ``linear_force`` as well: the exact-linear engine can then integrate the force
  (`flighttrain.forward.linear_pitch_forced`) instead of switching to diffrax.

``p`` is a dict of the effect's parameter values by their base names; ``ctx`` an
`EffectContext` (the run's times, its scenario, the torque factor).

The library (`LIBRARY`, by name) holds the candidates that `flighttrain.diagnose` tries.
Every candidate also has an *off* value of its parameters (`Effect.off`) at which it
leaves the base model nearly unchanged (to far below the IMU resolution); an inactive
effect of a `Chain` leaves it unchanged exactly. Drive effects are written as a *change*
of the nominal input (an added piecewise-linear torque), so that they compose additively.

Where the candidates come from: thesis section 4.4 (Discussion) names the effects the
rigid model lacks; section 3.5 (MATLAB set-up) the idealised drive it assumes (torque
switched on and off by step logic for 0.5 s, Listing A.3; Rayleigh resistance only).
"""

from __future__ import annotations

from .base import STAGES, Effect, EffectContext
from .compose import ENGINES, Chain, chain
from .delta import TorqueDelta, add_torque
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
    ramp_edge_cdf,
)
from .library import LIBRARY, make_effect
from .recorder import GyroDrift, ManifestLowpass, Offset, SensorLowpass, recorder_lowpass

__all__ = [
    "add_torque",
    "Backlash",
    "Chain",
    "chain",
    "ComShift",
    "CoulombFriction",
    "Effect",
    "EffectContext",
    "ENGINES",
    "G",
    "GradualStop",
    "GyroDrift",
    "LIBRARY",
    "make_effect",
    "ManifestLowpass",
    "Offset",
    "QuadraticDrag",
    "RAMP_BINS",
    "ramp_edge_cdf",
    "recorder_lowpass",
    "RAMP_LAG_SPAN",
    "SensorLowpass",
    "STAGES",
    "TELESCOPE_MASS_KG",
    "TELESCOPE_START_DEG",
    "TorqueDelta",
    "TorqueRamp",
]
