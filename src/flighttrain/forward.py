r"""Forward models of one recorded run: payload pitch (deg) at the recording's sample times.

A run is driven by a piecewise-*linear* body torque: on segment $s$,
$\tau(t) = u_s + \dot u_s\,(t - e_s)$ for $t \in [e_s, e_{s+1})$. The base model's
segments are the telescope move's (rest, accel, constant, decel, free) with zero slopes;
model extensions (`flighttrain.effects`) reshape the input (ramps, engagement pulses,
COM-shift torques), add forces (friction, drag; nonlinear), or act on the recorded output
(sensor filters, drift).

Two engines compute the dynamics:

- ``"linear"``: the exact response of the linearised flight train (`flighttrain.linear`)
  in closed form. With $A = V\Lambda V^{-1}$ and $z = V^{-1}x$, over a segment
  $$z(e_s + \delta) = e^{\Lambda\delta} z_s + \varphi_1(\Lambda,\delta)\,g(u_s)
  + \varphi_2(\Lambda,\delta)\,g(\dot u_s),$$
  $\varphi_1 = (e^{\Lambda\delta}-1)/\Lambda$,
  $\varphi_2 = (e^{\Lambda\delta}-1-\Lambda\delta)/\Lambda^2$.
  Milliseconds per run; differentiable in every parameter and segment edge. At the rig's
  amplitudes (< 1 deg) it differs from the nonlinear solve by ~1e-5 deg (tested), three
  orders below the IMU noise.
- ``"diffrax"``: the nonlinear solve of `flighttrain.simulate.solve` with the same input
  (its ``torque_fn`` hook) and extra forces (``force_fn``); forward-mode derivatives.

The engines live in `flighttrain.solve` (``closed_form``, ``forced``, ``ode``), the input
in `flighttrain.drive`; this module re-exports the names its callers use.
"""

from __future__ import annotations

from .drive import Input
from .solve.closed_form import (
    LinearModelView,
    exp_phi,
    linear_pitch,
    pitch_subspace,
    segment_starts,
)
from .solve.forced import linear_pitch_forced
from .solve.ode import diffrax_pitch

__all__ = [
    "ENGINES",
    "Input",
    "LinearModelView",
    "diffrax_pitch",
    "exp_phi",
    "linear_pitch",
    "linear_pitch_forced",
    "pitch_subspace",
    "segment_starts",
]

ENGINES = ("linear", "diffrax")
