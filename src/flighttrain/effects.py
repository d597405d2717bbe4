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

import math
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp

from .filters import second_order_gain, second_order_lowpass
from .forward import Input

#: Table 4.1: telescope mass (kg); section 4.2: the telescope starts at 84 deg elevation.
TELESCOPE_MASS_KG = 16.33
TELESCOPE_START_DEG = 84.0
G = 9.81


def _spec(*args, **kw):
    from .fit import ParamSpec  # fit imports this module's users lazily: no cycle at import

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
            from .lagrangian import mass_matrix

            return jnp.linalg.solve(
                mass_matrix(system, q), self.generalised_force(system, q, qdot, p)
            )
        raise NotImplementedError(f"{self.name} has no force")

    def generalised_force(self, system, q, qdot, p):
        raise NotImplementedError(f"{self.name} has no generalised force")


# ----------------------------------------------------------------------------- helpers


def add_torque(inp: Input, edges, value, slope) -> Input:
    """``inp`` plus a piecewise-linear body torque given on its own ``edges`` (K+1,)
    (zero outside them; ``value``/``slope`` (K, 3), N m and N m/s at each segment start).

    The edges are merged (sorted, traced): the result is exact and differentiable in
    every edge time. Zero-length segments (coinciding edges) are harmless.
    """
    merged = jnp.sort(jnp.concatenate([inp.edges, edges]))
    starts = merged[:-1]

    def at(e, v, d):
        i = jnp.searchsorted(e, starts, side="right", method="compare_all") - 1
        inside = (i >= 0) & (i < e.shape[0] - 1)
        ic = jnp.clip(i, 0, e.shape[0] - 2)
        val = v[ic] + d[ic] * (starts - e[ic])[:, None]
        return jnp.where(inside[:, None], val, 0.0), jnp.where(inside[:, None], d[ic], 0.0)

    v0, d0 = at(inp.edges, inp.value, inp.slope)
    v1, d1 = at(edges, value, slope)
    return Input(edges=merged, value=v0 + v1, slope=d0 + d1)


def _pulses(ctx):
    """The nominal motor pulses of the run: ``(start, length, torque vector)`` at motor-on
    and motor-off (the fitted, shifted times; torque = factor x Table 4.3)."""
    sc = ctx.scenario
    tau = sc.accel_torque[0]
    on, off = sc.t_on[0], sc.t_on[0] + sc.accel_s[0] + sc.constant_s[0]
    return (on, sc.accel_s[0], tau), (off, sc.decel_s[0], -tau)


def _motor_rad_s(ctx):
    """Motor speed under load (rad/s): load rpm = telescope speed x 30 (1:30 reducer)."""
    return ctx.run.telescope_deg_s * 30.0 * 2 * math.pi / 360.0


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

    def modify_input(self, inp, p, ctx):
        r = p["rise_s"]
        cdf = ramp_edge_cdf(p["edge_shape"])
        knots = r * jnp.linspace(0.0, 1.0, RAMP_BINS + 1)
        rate = jnp.diff(cdf) / (r / RAMP_BINS)  # (K,) 1/s
        for e0, length, v in _pulses(ctx):
            # the rise's deficit -v (1 - F) on [e0, e0 + r] and the fall's tail
            # +v (1 - F) on [e0 + L, e0 + L + r]: v (F(s) - F(s - L)) in all
            value = -(1.0 - cdf[:-1])[:, None] * v[None, :]
            slope = rate[:, None] * v[None, :]
            inp = add_torque(inp, e0 + knots, value, slope)
            inp = add_torque(inp, e0 + length + knots, -value, -slope)
        return inp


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

    def modify_input(self, inp, p, ctx):
        (on, length, v), _ = _pulses(ctx)
        w = p["contact_s"]
        delay = p["dead_deg"] / ctx.run.telescope_deg_s
        inp = add_torque(inp, jnp.stack([on, on + length]), -v[None], jnp.zeros((1, 3)))
        hit = on + delay
        return add_torque(
            inp, jnp.stack([hit, hit + w]), (v * length / w)[None], jnp.zeros((1, 3))
        )


class GradualStop(Effect):
    r"""Gradual slow-down of the gear reducer at motor stop (stop only).

    Physics (thesis 4.4: "The lower deceleration peak (motor off) is believed to be a
    combination of gradual slow down of the gear reducer and the flex of the components
    due to the weight of the telescope"): when the power is cut the drive coasts down,
    braked by the worm gear's friction, instead of stopping within the nominal 0.5 s.
    Form: the stop impulse $-H$ ($H$ = 0.5 s x torque, proportional to the running
    speed) taken out at a constant braking torque ``brake_nm`` (N m) over
    $T = 0.5\,\mathrm{s} + H/$``brake_nm``: the faster the motor ran, the longer the
    run-down. Parameter: ``brake_nm`` in [0.01, 1000] N m (log); off at 1000 N m
    (T within 1 ms of the nominal 0.5 s).
    """

    name: ClassVar[str] = "gradual_stop"
    summary: ClassVar[str] = "stop impulse spread over a friction-limited run-down (stop only)"

    def param_specs(self):
        return (_spec("brake_nm", 0.5, 0.01, 1000.0, "log", "N m"),)

    def off(self):
        return {"brake_nm": 1000.0}

    def modify_input(self, inp, p, ctx):
        _, (off, length, v) = _pulses(ctx)
        impulse = jnp.abs(v[1]) * length
        dur = length + impulse / p["brake_nm"]
        edges = jnp.stack([off, off + length, off + dur])
        value = jnp.stack([v * (length / dur - 1.0), v * length / dur])
        return add_torque(inp, edges, value, jnp.zeros((2, 3)))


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
    summary: ClassVar[str] = (
        "gravity torque growing with the telescope travel: tilt drifts while it turns"
    )

    def param_specs(self):
        return (_spec("com_offset_m", 0.0, -0.02, 0.02, "linear", "m"),)

    def off(self):
        return {"com_offset_m": 0.0}

    def modify_input(self, inp, p, ctx):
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
        return add_torque(inp, edges, value, slope)


# ----------------------------------------------------------------------------- dissipation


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


# ----------------------------------------------------------------------------- recorder


class SensorLowpass(Effect):
    r"""A low-pass filter in the recording chain that the manifest does not name.

    Physics/processing (thesis 4.3: "A low pass filter at 3 Hz was used for the quad
    rope data collection"; a phone app may filter or fuse its orientation output without
    saying so): the recorded pitch lags and the faster pitch mode is attenuated, and the
    sensor noise is filtered with it (`recorder_gain`: the diagnosis scores the
    spectrum of the quiet seconds before motor-on). Form: a continuous second-order
    low-pass on the model output, $\tau^2\ddot y_f + 2\zeta\tau\dot y_f + y_f = y$
    (`flighttrain.filters.second_order_lowpass`, exact for a signal linear between
    samples), applied on top of any recorder filter the manifest names: $\zeta$ of
    $1/\sqrt2$ is a Butterworth response, a large $\zeta$ a first-order RC of time
    constant $2\zeta\tau$, so one family covers the recorders' usual filters; the knee's
    shape is what tells a filter from a ramped torque, whose lag and attenuation are
    alike at the pendulum's periods. Parameters: ``tau_s`` ($1/(2\pi f_n)$) in
    [0.1 ms, 1 s] (log), off at 0.1 ms; ``zeta`` in [0.5, 3] (log; a recorder's filter has no
    resonance to speak of: 0.5 is a 1 dB Chebyshev's), off at $1/\sqrt2$.
    """

    name: ClassVar[str] = "sensor_lowpass"
    summary: ClassVar[str] = "second-order low-pass in the recording chain: lag and attenuation"

    def param_specs(self):
        return (
            _spec("tau_s", 0.05, 1e-4, 1.0, "log", "s"),
            _spec("zeta", 0.8, 0.5, 3.0, "log", ""),
        )

    def off(self):
        return {"tau_s": 1e-4, "zeta": 1 / math.sqrt(2)}

    def extra_starts(self):
        # a damped knee is a local optimum apart from a first-order-like one
        return ({"tau_s": 0.2, "zeta": 1.0}, {"tau_s": 0.1, "zeta": 0.55})

    def modify_output(self, out, p, ctx):
        return second_order_lowpass(out, ctx.run.dt, p["tau_s"], p["zeta"])

    def recorder_gain(self, p, freqs_hz):
        return second_order_gain(freqs_hz, float(p["tau_s"]), float(p["zeta"]))


class GyroDrift(Effect):
    r"""Slow drift of the phone's orientation estimate (gyroscope bias).

    Physics (thesis 4.4: "Figure 4.12 exhibits gyroscope drift error as shown in Figure
    4.7"): the fused pitch integrates a gyro bias, so the recorded pitch walks away from
    the true one at a rate of its own in each recording. Form: a per-run linear drift,
    $y \mathrel{+}= b_r\,t$ with the rate $b_r = B\tanh(u_r/B)$ bounded by
    $B$ = 2e-3 deg/s; $u_r$ = ``drift_deg_s`` is a per-run nuisance parameter. Off: all
    rates zero (hold the per-run parameters at 0).
    """

    name: ClassVar[str] = "gyro_drift"
    summary: ClassVar[str] = "a drift rate of its own in every run"
    max_rate_deg_s: ClassVar[float] = 2e-3

    def run_param_names(self):
        return ("drift_deg_s",)

    def rate(self, u):
        """The drift rate (deg/s) of the internal per-run parameter ``u``."""
        b = self.max_rate_deg_s
        return b * jnp.tanh(u / b)

    def modify_output(self, out, p, ctx):
        return out + self.rate(p["drift_deg_s"]) * ctx.run.t


#: the candidate effects, by name (the order is the diagnosis's)
LIBRARY: dict[str, type[Effect]] = {
    cls.name: cls
    for cls in (
        TorqueRamp,
        Backlash,
        GradualStop,
        ComShift,
        SensorLowpass,
        GyroDrift,
        CoulombFriction,
        QuadraticDrag,
    )
}


def make_effect(name: str) -> Effect:
    """The library's effect called ``name``."""
    from .errors import FlightTrainError

    if name not in LIBRARY:
        raise FlightTrainError(f"unknown effect {name!r}; known: {', '.join(LIBRARY)}")
    return LIBRARY[name]()
