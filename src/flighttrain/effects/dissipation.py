"""Dissipation effects: generalised forces at the joints (dry friction, quadratic drag)."""

from __future__ import annotations

import math
from typing import ClassVar

import jax.numpy as jnp

from .base import Effect, _spec


class CoulombFriction(Effect):
    r"""Dry (Coulomb) friction at the joints.

    Physics (thesis 4.4: "Rayleigh resistance was simply made a low value to estimate
    the observed dissipation"; the quad rig's "greater resistance to motion"; section
    3.5: the Euler-Lagrange package can add "joint friction"): the ropes rub over the
    pulley and at their knots. Each joint coordinate in the pitch plane feels
    $Q_i = -F\,\tfrac{2}{\pi}\arctan(\dot q_i / v_s)$, $F$ = ``friction_nm`` (N m), the
    sign smoothed over $v_s$ = 2e-4 rad/s (slower than any swing the IMU resolves). The
    free decay's envelope then falls linearly, not exponentially, and stops in a dead
    band. Per suspension. Parameter: ``friction_nm`` in [1e-5, 0.05] N m (log); off at
    1e-5. Integrated by the exact-linear engine with the force
    (`flighttrain.forward.linear_pitch_forced`).
    """

    name: ClassVar[str] = "coulomb_friction"
    stage: ClassVar[str] = "force"
    shared: ClassVar[bool] = False
    has_force: ClassVar[bool] = True
    linear_force: ClassVar[bool] = True
    summary: ClassVar[str] = "dry friction at the joints: linear decay envelope"
    rate_scale: ClassVar[float] = 2e-4

    def param_specs(self):
        return (_spec("friction_nm", 1e-3, 1e-5, 0.05, "log", "N m"),)

    def off(self):
        return {"friction_nm": 1e-5}

    def generalised_force(self, system, q, qdot, p):
        return -p["friction_nm"] * (2 / math.pi) * jnp.arctan(qdot / self.rate_scale)


class QuadraticDrag(Effect):
    r"""Aerodynamic (quadratic) drag on the swinging and rotating payload.

    Physics (thesis 4.4: "Resistance increases as angular velocity increases. This is
    obvious in the single rope figures where extreme motion subsides to slow-dissipating
    small-oscillations"): drag grows with the square of the speed, so large swings die
    faster than small ones, unlike the Rayleigh (linear) resistance. Form: each joint
    coordinate in the pitch plane feels $Q_i = -c\,\dot q_i|\dot q_i|$, $c$ =
    ``drag_nm_s2`` (N m s^2), a lumped coefficient of the payload's face moving through
    air. Per suspension (the lever arms differ). Parameter: ``drag_nm_s2`` in
    [1e-2, 1e4] (log); off at 1e-2.
    """

    name: ClassVar[str] = "quadratic_drag"
    stage: ClassVar[str] = "force"
    shared: ClassVar[bool] = False
    has_force: ClassVar[bool] = True
    linear_force: ClassVar[bool] = True
    summary: ClassVar[str] = "drag ~ rate^2: large swings decay faster than small ones"

    def param_specs(self):
        return (_spec("drag_nm_s2", 10.0, 1e-2, 1e4, "log", "N m s^2"),)

    def off(self):
        return {"drag_nm_s2": 1e-2}

    def generalised_force(self, system, q, qdot, p):
        return -p["drag_nm_s2"] * qdot * jnp.abs(qdot)
