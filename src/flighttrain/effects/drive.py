"""Drive effects: changes of the nominal motor torque, written as added piecewise-linear
torques (`Effect.torque_delta`, summed into the input by `flighttrain.effects.add_torque`)
so that they compose additively and a chain can weigh each by its entry of the active mask."""

from __future__ import annotations

import math
from typing import ClassVar

import jax.numpy as jnp

from .base import Effect, _spec
from .delta import TorqueDelta

#: Table 4.1: telescope mass (kg); section 4.2: the telescope starts at 84 deg elevation.
TELESCOPE_MASS_KG = 16.33
TELESCOPE_START_DEG = 84.0
G = 9.81

# ----------------------------------------------------------------------------- helpers


def _pulses(ctx):
    """The nominal motor pulses of the run: ``(start, length, torque vector)`` at motor-on
    and motor-off (the fitted, shifted times; torque = factor x Table 4.3)."""
    sc = ctx.scenario
    tau = sc.accel_torque[0]
    on, off = sc.t_on[0], sc.t_on[0] + sc.accel_s[0] + sc.constant_s[0]
    return (on, sc.accel_s[0], tau), (off, sc.decel_s[0], -tau)


# ----------------------------------------------------------------------------- drive


#: bins of the torque-ramp edge's rate profile (piecewise-constant: the edge is piecewise
#: linear, which the exact-linear engine integrates exactly)
RAMP_BINS = 8
#: a first-order lag's edge is truncated at this many time constants (0.7 % of its
#: impulse moves into the last bin)
RAMP_LAG_SPAN = 5.0


def ramp_edge_cdf(shape):
    r"""The torque ramp's edge (fraction of the step reached) at the ``RAMP_BINS + 1``
    knots ``x = k / RAMP_BINS`` of the edge's width, for the shape parameter ``shape``
    in [-1, 1]: -1 the quintic S-curve $x^3(10 - 15x + 6x^2)$ (jerk-limited, C2),
    0 the linear ramp $x$ (a current slew-rate limit), +1 a first-order lag
    $(1 - e^{-5x}) / (1 - e^{-5})$ (the winding's L/R, truncated at 5 time constants);
    between them the quadratic (Lagrange) interpolation through the three, weights
    $s(s-1)/2$, $1 - s^2$, $s(s+1)/2$: smooth in $s$ (no kink at the linear ramp for the
    fit to stall on), every bin's rate positive (the least, 0.047 of the linear ramp's,
    near $s = -0.7$). The rate profile's variance / mean^2 runs from 0.15 ($s=-1$) over
    1/3 ($s = 0$) to 0.83 ($s = 1$)."""
    x = jnp.linspace(0.0, 1.0, RAMP_BINS + 1)
    bell = x**3 * (10.0 - 15.0 * x + 6.0 * x * x)
    lag = -jnp.expm1(-RAMP_LAG_SPAN * x) / -math.expm1(-RAMP_LAG_SPAN)
    s = jnp.clip(shape, -1.0, 1.0)
    return x + 0.5 * s * (1.0 + s) * (lag - x) + 0.5 * s * (s - 1.0) * (bell - x)


class TorqueRamp(Effect):
    r"""Finite rise and fall of the motor torque (start and stop).

    Physics: a DC motor's current, and so its torque, cannot step; the winding's L/R,
    the driver's current slew limit or soft-start, and the drive's compliance round every
    edge. The base model switches the torque on and off by step logic (thesis 3.5,
    Listing A.3: 0.5 s rectangles), section 4.4 calls the simulation's conditions
    "perfect". Form: each 0.5 s rectangle convolved with a rate profile of width $r$ =
    ``rise_s`` (s) and shape ``edge_shape`` $s$ (`ramp_edge_cdf`): $s = 0$ a linear ramp
    over $r$ (a trapezoid), $s = +1$ a first-order lag of time constant $r/5$ (the
    electrical L/R), $s = -1$ a jerk-limited quintic S-curve of width $r$; the impulse is
    the nominal one. At the pendulum's periods (1.5 to 4 s) the forms differ through the
    ratio of the edge's spread to its delay (variance / mean^2 of the rate profile: 0.15
    S-curve, 1/3 linear, 0.83 the truncated lag), which the shape spans. The profile is piecewise
    constant on `RAMP_BINS` bins (the edge piecewise linear: exact in the linear
    engine). Parameters: ``rise_s`` in [1 ms, 2 s] (log), off at 1 ms; ``edge_shape`` in
    [-1, 1] (linear), start and off at 0 (at 1 ms the shape does nothing).
    """

    name: ClassVar[str] = "torque_ramp"
    stage: ClassVar[str] = "drive"
    summary: ClassVar[str] = (
        "motor torque rises and falls over rise_s (start and stop): linear, lag or S-curve"
    )

    def param_specs(self):
        return (
            _spec("rise_s", 0.15, 1e-3, 2.0, "log", "s"),
            _spec("edge_shape", 0.0, -1.0, 1.0, "linear", ""),
        )

    def off(self):
        return {"rise_s": 1e-3, "edge_shape": 0.0}

    def extra_starts(self):
        # a first-order lag (tau 0.1 s) is a local optimum apart from a short linear edge
        return ({"rise_s": 0.5, "edge_shape": 0.9},)

    def torque_delta(self, p, ctx):
        r = p["rise_s"]
        cdf = ramp_edge_cdf(p["edge_shape"])
        knots = r * jnp.linspace(0.0, 1.0, RAMP_BINS + 1)
        rate = jnp.diff(cdf) / (r / RAMP_BINS)  # (K,) 1/s
        out = []
        for e0, length, v in _pulses(ctx):
            # the rise's deficit -v (1 - F) on [e0, e0 + r] and the fall's tail
            # +v (1 - F) on [e0 + L, e0 + L + r]: v (F(s) - F(s - L)) in all
            value = -(1.0 - cdf[:-1])[:, None] * v[None, :]
            slope = rate[:, None] * v[None, :]
            out += [
                TorqueDelta(e0 + knots, value, slope),
                TorqueDelta(e0 + length + knots, -value, -slope),
            ]
        return tuple(out)


class Backlash(Effect):
    r"""Gear backlash at motor start: delayed engagement with an impact, and rebound.

    Physics (thesis 4.4: the single rope's start peaks exceed its stop peaks, "believed
    to be from the gearbox's first engagement being on the acceleration scale of the
    motor's load rpm before the 1:30 gear reducer"; the "bounce when the motor caught
    back up"). The motor crosses the dead zone unloaded, so the payload feels nothing
    until the flanks meet; they then strike and rebound, and the bounce train hands the
    payload its start impulse $H$ (0.5 s x torque) within a few contact times. Form: the
    start rectangle replaced by one short engagement pulse of the same impulse $H$
    lasting ``contact_s`` (s), delayed by the dead zone's crossing, ``dead_deg`` / the
    telescope's speed (deg/s): at the pendulum's periods (1.5 to 4 s) the impact and its
    rebounds are one concentrated pulse, and their split (restitution) is not
    identifiable from the pitch. The delay is what tells a dead zone from an error of
    the hand-noted motor-on time: it is the same in every run of one speed, start only,
    and inversely proportional to the speed (the diagnosis scores the motor-time shifts
    against their prior, so a candidate that explains them gains). Start only: at the
    stop the flanks are already in contact. Parameters: ``contact_s`` in [5 ms, 0.5 s]
    (log), off at 0.5 s: the nominal rectangle; ``dead_deg`` (telescope-side dead
    angle) in [1e-7, 30] deg (log), off at 1e-7 deg (a delay below 1e-8 s).
    """

    name: ClassVar[str] = "backlash"
    stage: ClassVar[str] = "drive"
    summary: ClassVar[str] = (
        "start impulse delivered as one short engagement impact after a dead-zone delay "
        "(start only)"
    )

    def param_specs(self):
        return (
            _spec("contact_s", 0.08, 5e-3, 0.5, "log", "s"),
            _spec("dead_deg", 1.0, 1e-7, 30.0, "log", "deg"),
        )

    def off(self):
        return {"contact_s": 0.5, "dead_deg": 1e-7}

    def extra_starts(self):
        # a dead zone of 6 deg at the motor is 0.2 deg at the telescope after the 1:30
        # reducer (params.toml gear_ratio): 0.2 / 0.72 deg/s = a quarter second at 4 rpm
        return ({"contact_s": 0.08, "dead_deg": 0.2},)

    def torque_delta(self, p, ctx):
        (on, length, v), _ = _pulses(ctx)
        w = p["contact_s"]
        delay = p["dead_deg"] / ctx.run.telescope_deg_s
        hit = on + delay
        return (
            TorqueDelta(jnp.stack([on, on + length]), -v[None], jnp.zeros((1, 3))),
            TorqueDelta(jnp.stack([hit, hit + w]), (v * length / w)[None], jnp.zeros((1, 3))),
        )


class GradualStop(Effect):
    r"""Gradual slow-down of the gear reducer at motor stop (stop only).

    Physics (thesis 4.4: "The lower deceleration peak (motor off) is believed to be a
    combination of gradual slow down of the gear reducer and the flex of the components
    due to the weight of the telescope"): when the power is cut the drive coasts down,
    braked by the worm gear's friction, instead of stopping within the nominal 0.5 s.
    Form: the stop impulse $-H$ ($H$ = 0.5 s x torque, proportional to the running
    speed) taken out over $T = 0.5\,\mathrm{s} + H/$``brake_nm`` (a brake of
    ``brake_nm`` N m after the nominal stop: the faster the motor ran, the longer the
    run-down), with the braking torque's time profile of shape ``stop_shape`` $s$, the
    rate profile of `ramp_edge_cdf` (the torque ramp's, one form for both: $s = 0$ a
    constant brake (Coulomb friction, the form before this shape), $s = +1$ one that
    decays as $e^{-5t/T}$ (viscous friction: the torque falls with the speed), $s = -1$
    a bell (a smooth, jerk-limited run-down), between them the ramp's interpolation),
    piecewise constant on `RAMP_BINS` bins (exact in the linear engine, the impulse
    exactly $H$). Parameters: ``brake_nm`` in [0.01, 1000] N m (log), off at 1000 N m
    (T within 1 ms of the nominal 0.5 s); ``stop_shape`` in [-1, 1] (linear), start and
    off at 0.
    """

    name: ClassVar[str] = "gradual_stop"
    stage: ClassVar[str] = "drive"
    summary: ClassVar[str] = (
        "stop impulse spread over a friction-limited run-down (stop only): constant, "
        "decaying or bell"
    )

    def param_specs(self):
        return (
            _spec("brake_nm", 0.5, 0.01, 1000.0, "log", "N m"),
            _spec("stop_shape", 0.0, -1.0, 1.0, "linear", ""),
        )

    def off(self):
        return {"brake_nm": 1000.0, "stop_shape": 0.0}

    def torque_delta(self, p, ctx):
        _, (off, length, v) = _pulses(ctx)
        dur = length + jnp.abs(v[1]) * length / p["brake_nm"]
        knots = off + dur * jnp.linspace(0.0, 1.0, RAMP_BINS + 1)
        level = jnp.diff(ramp_edge_cdf(p["stop_shape"])) * RAMP_BINS  # bin mean / mean
        return (
            TorqueDelta(jnp.stack([off, off + length]), -v[None], jnp.zeros((1, 3))),
            TorqueDelta(
                knots, level[:, None] * (v * length / dur)[None, :], jnp.zeros((RAMP_BINS, 3))
            ),
        )


class ComShift(Effect):
    r"""Telescope COM off its elevation axis: the payload's tilt changes as it turns.

    Physics (thesis 4.4: "The payload's non-symmetrical construction results in being
    unbalanced ... the trials starts at an angle of zero and ends with a constant
    displacement of -0.05 degrees", Figure 4.18). A COM offset $a$ = ``com_offset_m``
    (m, along the boresight) of the telescope (mass 16.33 kg, Table 4.1) puts a gravity
    torque on the payload that changes as the telescope turns down from 84 deg (section
    4.2) at the run's telescope speed $w_t$ while the motor runs. Form: the torque to
    first order in the travel $\beta = w_t (t - t_{on})$:
    $\tau_y = -m_t g a \sin(84^\circ)\,\beta$, frozen at motor-off: a torque ramp, and a
    static end offset. Parameter: ``com_offset_m`` in [-0.02, 0.02] m; off at 0.
    """

    name: ClassVar[str] = "com_shift"
    stage: ClassVar[str] = "drive"
    summary: ClassVar[str] = (
        "gravity torque growing with the telescope travel: tilt drifts while it turns"
    )

    def param_specs(self):
        return (_spec("com_offset_m", 0.0, -0.02, 0.02, "linear", "m"),)

    def off(self):
        return {"com_offset_m": 0.0}

    def torque_delta(self, p, ctx):
        (on, _, _), (off, _, _) = _pulses(ctx)
        w_t = jnp.deg2rad(ctx.run.telescope_deg_s)
        rate = (
            -TELESCOPE_MASS_KG
            * G
            * p["com_offset_m"]
            * math.sin(math.radians(TELESCOPE_START_DEG))
            * w_t
        )
        unit = jnp.array([0.0, 1.0, 0.0])
        edges = jnp.stack([on, off, ctx.scenario.t_end])
        value = jnp.stack([0.0 * unit, rate * (off - on) * unit])
        slope = jnp.stack([rate * unit, 0.0 * unit])
        return (TorqueDelta(edges, value, slope),)
