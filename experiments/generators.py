"""TRUTH models of the small-scale rig's unmodelled effects, and a synthetic IMU recorder.

These are the *generating* implementations used to make synthetic recordings
(`experiments/make_reference_data.py`). They are written as physical models in their
own functional forms, independent of the candidate effect models that the package may
fit to data, so that a fit of a candidate model to these recordings is a real test of
model mismatch, not an identity.

Conventions (SI throughout): time s, angles rad, torques N m; the payload torque is a
body-frame vector ``(roll, pitch, yaw)`` as in `flighttrain.torque`, the pitch torque is
positive at motor start (the package's sign). The nominal drive of one move is the
package's: ``+tau`` for 0.5 s at motor-on, ``-tau`` for 0.5 s at motor-off, with ``tau``
= torque_factor x Table 4.3 torque, i.e. a nominal angular impulse ``H = 0.5 tau``
(N m s) given to the telescope at start and taken from it at stop. Every drive effect
below reshapes that impulse in time and keeps its total exactly (momentum is conserved:
the telescope ends up at its running speed and, after the stop, at rest).

Effect names (the keys of the ``effects`` dict given to `record_run`):

- ``backlash``         start only: dead zone, contact impact and rebound (`Backlash`)
- ``torque_ramp``      start and stop: finite rise/fall time (`TorqueRamp`)
- ``gradual_stop``     stop only: smooth run-down of the gear reducer (`GradualStop`)
- ``coulomb_friction`` joint friction, smooth sign (`CoulombFriction`)
- ``quadratic_drag``   aerodynamic drag on the pitch rate (`QuadraticDrag`)
- ``sensor_lowpass``   recorder's causal 2nd-order Butterworth (`SensorLowpass`)
- ``gyro_drift``       bias + random walk of the fused pitch (`GyroDrift`)
- ``com_shift``        telescope COM offset -> gravity torque growing with the
                       telescope angle (`ComShift`)
- ``imbalance_offset`` the same physics, linearised, parametrised by its torque
                       gradient (`ImbalanceOffset`)

Drive precedence: at the start ``backlash`` > ``torque_ramp`` > nominal rectangle; at the
stop ``gradual_stop`` > ``torque_ramp`` > nominal rectangle.

Only numpy (and the package's own JAX stack for the rigid-body solve) is used.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
from dataclasses import dataclass
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np

import flighttrain  # noqa: F401  (float64)
from flighttrain.lagrangian import jacobians, mass_matrix
from flighttrain.linear import dominant_pitch_mode, dominant_pitch_period, linearise, undamped_modes
from flighttrain.metrics import window_pp  # the P-P window (gen.window_pp for callers)
from flighttrain.simulate import check_result, solve
from flighttrain.torque import smallscale_scenario

GENERATOR_VERSION = "1.0.0"

# Tables 4.2 / 4.3 (params.toml [small_scale.motors]), by advertised rpm.
LOAD_RPM = {4: 3.65, 10: 9.35, 20: 18.99}
TELESCOPE_DEG_S = {4: 0.72, 10: 1.86, 20: 3.78}
MOTOR_ON_S = {4: 20.0, 10: 20.0, 20: 20.0}
MOTOR_OFF_S = {4: 125.0, 10: 61.0, 20: 41.0}
TABLE_TORQUE_NM = {4: 0.286, 10: 0.734, 20: 1.49}
NOMINAL_PULSE_S = 0.5  # Table 4.3 / Listing A.3: torque applied for 0.5 s
TELESCOPE_MASS_KG = 16.33  # Table 4.1
TELESCOPE_TRAVEL_DEG = 84.0  # section 4.2
G = 9.8  # Listing A.3

SAMPLE_RATE_HZ = 100.0
JITTER_S = 0.001  # uniform +/- 1 ms
TIME_DECIMALS = 5  # time rounded to 1e-5 s
RESOLUTION_DEG = 0.001  # Sensor Kinetics resolution
MOTOR_TIME_ERROR_S = 0.3  # hand-noted motor times: true = noted + U(-0.3, 0.3) s
INIT_AMP_MAX_FRACTION = 0.3  # initial free oscillation: pitch amplitude U(0, 0.3) noise_rms
FILTER_PREROLL = 300  # samples of recorder pre-roll before t = 0 (low-pass stationary)
PAD_SAMPLES = 19000  # >= the longest Table 4.3 run (125 s + 60 s at 100 Hz: 18501 samples)


# --------------------------------------------------------------------------- drive effects


@dataclass(frozen=True)
class Backlash:
    """Gear backlash at motor start: free crossing of a dead zone, impact, rebound.

    Physics (thesis 4.4, Discussion: "the single rope experimental data start peak
    magnitude is consistently greater than the stop peak. This is believed to be from
    the gearbox's first engagement being on the acceleration scale of the motor's load
    rpm before the 1:30 gear reducer"; and the CCW bounce "when the motor caught back
    up with the rotation"). The motor side (speed-controlled, at its load speed
    ``omega_m = 2 pi load_rpm / 60`` rad/s) crosses a dead zone of ``gap_rad`` (rad,
    motor-side) unloaded, so the payload feels nothing for ``t_gap = gap_rad / omega_m``
    s. It then strikes the driven side (effective inertia ``J = H / omega_m`` kg m^2, the
    inertia implied by the nominal impulse) through a contact of stiffness
    ``contact_stiffness`` (N m/rad, motor side): each impact is a half-sine force pulse of
    duration ``t_c = pi sqrt(J / k_c)``. The impact reverses the relative velocity with
    restitution ``restitution`` (0..1); the driven side then runs ahead and is brought
    back to the drive flank by its load (gravity of the telescope and worm friction,
    deceleration ``load_decel`` rad/s^2 at the motor side, i.e. a load torque
    ``J load_decel`` that the payload stops feeling while the flanks are apart). This is
    a bouncing contact: after impact ``n`` the relative speed is ``e^(n+1) omega_m``, the
    flight lasts ``2 e^(n+1) omega_m / load_decel`` s and the next impulse is
    ``J (1 + e) e^(n+1) omega_m``. The ``n_impacts``-th impact is plastic. The sum of the
    impulses minus the load impulse missed during the flights is exactly ``H``.
    """

    gap_rad: float = 0.1
    contact_stiffness: float = 600.0  # N m / rad
    restitution: float = 0.5
    load_decel: float = 3.0  # rad / s^2
    n_impacts: int = 10

    def events(self, t_on: float, impulse: float, omega_m: float):
        """``(pulses, boxes)``: half-sine pulses ``(t0, width, impulse)`` (s, s, N m s)
        and load-loss boxes ``(t0, t1, level)`` (s, s, N m) of one start."""
        e = self.restitution
        j_eff = impulse / omega_m
        t_c = math.pi * math.sqrt(j_eff / self.contact_stiffness)
        load = j_eff * self.load_decel
        t = t_on + self.gap_rad / omega_m
        pulses, boxes = [], []
        for n in range(self.n_impacts):
            last = n == self.n_impacts - 1
            rel_in = e**n * omega_m  # relative approach speed of impact n
            p = j_eff * rel_in * (1.0 if last else 1.0 + e)
            pulses.append((t, t_c, p))
            t += t_c
            if last:
                break
            flight = 2.0 * e ** (n + 1) * omega_m / self.load_decel
            boxes.append((t, t + flight, -load))
            t += flight
        return pulses, boxes


@dataclass(frozen=True)
class TorqueRamp:
    """Finite rise and fall time of the drive torque, at start AND stop.

    Physics: a DC motor's current (and so its torque) cannot step; the motor's electrical
    and mechanical time constants round each nominal 0.5 s pulse. Functional form: the
    rectangle of height ``tau`` and length 0.5 s convolved with a raised-cosine kernel of
    width ``rise_s`` (s), i.e. each edge becomes ``s/r - sin(2 pi s/r)/(2 pi)`` over
    ``r = rise_s``; the impulse ``0.5 tau`` is unchanged and the torque is C1.
    Motivation: thesis 4.4 (the model's "perfect conditions"; Listing A.3's 0.5 s
    step pulses).
    """

    rise_s: float = 0.3


@dataclass(frozen=True)
class GradualStop:
    """Gradual slow-down of the gear reducer at motor stop (stop only).

    Physics (thesis 4.4: "the lower deceleration peak (motor off) is believed to be a
    combination of gradual slow down of the gear reducer and the flex of the components
    due to the weight of the telescope"). When the power is cut the drive is not stopped
    in 0.5 s by the motor; it coasts down, braked by the worm gear's friction, whose
    braking torque is limited to ``peak_brake_torque_nm`` (N m, as felt by the payload).
    The drive speed follows a smooth cosine run-down, so the braking torque on the payload
    is a half-sine, ``-T_pk sin(pi t'/T)`` on ``[0, T]`` from the (true) motor-off, with
    the same total impulse ``-H`` as the nominal ``-tau`` over 0.5 s. A friction-limited
    coast-down lasts ``T_f = pi H / (2 T_pk)`` (proportional to the running speed); it is
    combined with the motor's own release time ``min_rundown_s`` (s) as
    ``T = sqrt(T_min^2 + T_f^2)``, so the stop is never more abrupt than the nominal
    0.5 s pulse and is longer the faster the motor ran.
    """

    peak_brake_torque_nm: float = 0.6
    min_rundown_s: float = 0.5

    def duration(self, impulse: float) -> float:
        """Run-down time T (s) for a stop impulse ``impulse`` (N m s)."""
        t_f = math.pi * abs(impulse) / (2.0 * self.peak_brake_torque_nm)
        return math.hypot(self.min_rundown_s, t_f)


# --------------------------------------------------------------------------- gravity effects


@dataclass(frozen=True)
class ComShift:
    """Telescope COM offset from its elevation axis: a gravity torque on the payload that
    grows with the telescope angle, leaving a static end offset.

    Physics (thesis 4.4: "The payload's non-symmetrical construction results in being
    unbalanced. This can be seen in Figure 4.18 where the trials starts at an angle of
    zero and ends with a constant displacement of -0.05 degrees"). The telescope (mass
    ``telescope_mass`` kg) has its COM ``offset_along_m`` (m) along its boresight and
    ``offset_perp_m`` (m) perpendicular to it, from the elevation axis. It starts at
    elevation ``elevation0_deg`` (84 deg, section 4.2 step 1) and moves down at the
    Table 4.2 telescope speed while the motor runs (``alpha = alpha0 - w_t (t - t_on)``,
    frozen at motor-off). The horizontal COM shift
    ``dx = a (cos alpha - cos alpha0) - p (sin alpha - sin alpha0)`` (m) gives the
    payload pitch torque ``-m_t g dx`` (N m). Quasi-static: the telescope moves ~80 deg in
    20-105 s, far slower than any pendulum mode.
    """

    offset_along_m: float = 0.0017
    offset_perp_m: float = 0.0
    elevation0_deg: float = TELESCOPE_TRAVEL_DEG
    telescope_mass: float = TELESCOPE_MASS_KG


@dataclass(frozen=True)
class ImbalanceOffset:
    """The same imbalance physics as `ComShift`, linearised in the telescope travel.

    Physics: a lumped imbalance whose gravity torque on the payload pitch grows linearly
    with the telescope's travel ``beta = w_t (t - t_on)`` (frozen at motor-off):
    ``tau = -torque_per_rad * beta`` (``torque_per_rad`` in N m/rad). Thesis 4.4,
    Figure 4.18's -0.05 deg end offset.
    """

    torque_per_rad: float = 0.2


# --------------------------------------------------------------------------- dissipation


#: the largest slope (N m s/rad) of a smoothed dry-friction sign at zero rate, both
#: families: at 0.03 N m (the physical range's top) 0.03 / 2000 = 1.5e-5 rad/s lies below
#: both smoothing scales, so it binds only on beyond-physical torques
FRICTION_MAX_SLOPE_NM_S = 2000.0


def friction_smoothing(scale_rad_s: float, torque_nm: float) -> float:
    """The smoothing rate (rad/s) of a dry-friction sign: ``scale_rad_s``, widened so
    that the torque's slope at rest stays within `FRICTION_MAX_SLOPE_NM_S`."""
    return max(scale_rad_s, abs(torque_nm) / FRICTION_MAX_SLOPE_NM_S)


@dataclass(frozen=True)
class CoulombFriction:
    """Dry friction at the joints (pulley / rope attachment), smooth sign.

    Physics: a rope over the rescue pulley and the rope's knot at the attachment rub;
    each joint coordinate ``q_i`` feels ``-torque_nm * tanh(qdot_i / rate_scale)`` (N m;
    ``rate_scale`` in rad/s sets the smoothing of the sign). Thesis 4.4: "Rayleigh
    resistance was simply made a low value to estimate the observed dissipation"; the
    quad's "greater resistance to motion".

    The smoothing widens above ``FRICTION_MAX_SLOPE_NM_S`` torque per unit rate: the
    solve uses ``effective_rate_scale = max(rate_scale, torque_nm / FRICTION_MAX_SLOPE_NM_S)``
    (unchanged in the registered physical range, T <= 0.03 N m; a detection curve's
    beyond-physical torques would otherwise be stiff past the truth solve's step limit).
    """

    torque_nm: float = 0.01
    rate_scale: float = 1e-4  # rad/s

    @property
    def effective_rate_scale(self) -> float:
        return friction_smoothing(self.rate_scale, self.torque_nm)


@dataclass(frozen=True)
class QuadraticDrag:
    """Aerodynamic drag on the payload's pitch rate.

    Physics: a flat box of width ``w`` and height ``h`` rotating at ``omega`` about its
    centre meets a drag torque ``rho C_d w h^4 / 64 omega |omega|``; the coefficient
    ``coefficient`` (N m s^2) lumps that (about 0.05 N m s^2 for the 1.02 x 1.22 m face).
    Applied as the body pitch torque ``-c omega_y |omega_y|`` through the angular-velocity
    Jacobian. Thesis 4.4: "Resistance increases as angular velocity increases".
    """

    coefficient: float = 0.05  # N m s^2


# --------------------------------------------------------------------------- sensor effects


@dataclass(frozen=True)
class SensorLowpass:
    """The recorder's low-pass filter: causal 2nd-order Butterworth (one biquad).

    Physics/processing (thesis 4.3: "A low pass filter at 3 Hz was used for the quad rope
    data collection"). Designed by the bilinear transform with pre-warping for the
    nominal sample rate, run sample by sample on the recorded stream (sensor noise
    included, so the recorded background rms is that of Table 4.4), started in its DC
    steady state at the first sample.
    """

    cutoff_hz: float = 3.0

    def coefficients(self, fs: float = SAMPLE_RATE_HZ):
        """``(b0, b1, b2, a1, a2)`` of ``y = b0 x + b1 x1 + b2 x2 - a1 y1 - a2 y2``."""
        if not 0 < self.cutoff_hz < fs / 2:
            raise ValueError(f"cutoff {self.cutoff_hz} Hz must lie in (0, {fs / 2}) Hz")
        k = math.tan(math.pi * self.cutoff_hz / fs)
        norm = 1.0 / (1.0 + math.sqrt(2.0) * k + k * k)
        b0 = k * k * norm
        return b0, 2 * b0, b0, 2.0 * (k * k - 1.0) * norm, (1.0 - math.sqrt(2.0) * k + k * k) * norm

    def apply(self, x: np.ndarray, fs: float = SAMPLE_RATE_HZ) -> np.ndarray:
        """Filter ``x`` (direct form II transposed), initial state = DC steady state."""
        b0, b1, b2, a1, a2 = self.coefficients(fs)
        x = np.asarray(x, dtype=float)
        y = np.empty_like(x)
        if x.size == 0:
            return y
        z2 = (b2 - a2) * x[0]
        z1 = (b1 - a1) * x[0] + z2
        for i, xi in enumerate(x.tolist()):
            yi = b0 * xi + z1
            z1 = b1 * xi - a1 * yi + z2
            z2 = b2 * xi - a2 * yi
            y[i] = yi
        return y

    def noise_gain(self, fs: float = SAMPLE_RATE_HZ, n: int = 4000) -> float:
        """rms of the output for unit-rms white input: ``sqrt(sum h_k^2)``."""
        imp = np.zeros(n)
        imp[0] = 1.0
        b0, b1, b2, a1, a2 = self.coefficients(fs)
        h = np.empty(n)
        z1 = z2 = 0.0
        for i, xi in enumerate(imp.tolist()):
            yi = b0 * xi + z1
            z1 = b1 * xi - a1 * yi + z2
            z2 = b2 * xi - a2 * yi
            h[i] = yi
        return float(np.sqrt(np.sum(h * h)))


@dataclass(frozen=True)
class GyroDrift:
    """Gyroscope drift of the phone's fused pitch: a bias rate plus a random walk.

    Physics (thesis 4.4: "Figure 4.12 exhibits gyroscope drift error as shown in Figure
    4.7"). The fused pitch error is ``d(t) = bias_deg_s * t + W(t)`` with ``W`` a seeded
    random walk of ``random_walk_deg_sqrt_s`` deg/sqrt(s) (angle random walk; increments
    ``N(0, sigma^2 dt)`` per sample). Units: deg/s and deg/sqrt(s) (the IMU's own units).
    """

    bias_deg_s: float = 2e-5
    random_walk_deg_sqrt_s: float = 2e-4

    def sample(self, t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        dt = np.diff(t, prepend=t[0])
        steps = rng.standard_normal(t.size) * self.random_walk_deg_sqrt_s * np.sqrt(dt)
        return self.bias_deg_s * t + np.cumsum(steps)


EFFECT_TYPES = {
    "backlash": Backlash,
    "torque_ramp": TorqueRamp,
    "gradual_stop": GradualStop,
    "coulomb_friction": CoulombFriction,
    "quadratic_drag": QuadraticDrag,
    "sensor_lowpass": SensorLowpass,
    "gyro_drift": GyroDrift,
    "com_shift": ComShift,
    "imbalance_offset": ImbalanceOffset,
}


def make_effects(spec: dict) -> dict:
    """``{name: params dict or effect instance}`` -> ``{name: effect instance}``."""
    out = {}
    for name, params in spec.items():
        if name not in EFFECT_TYPES:
            raise ValueError(f"unknown effect {name!r}; known: {sorted(EFFECT_TYPES)}")
        cls = EFFECT_TYPES[name]
        out[name] = params if isinstance(params, cls) else cls(**(params or {}))
    return out


def effect_params(effects: dict) -> dict:
    """The effects as plain ``{name: {field: value}}`` (for the truth file)."""
    return {name: dataclasses.asdict(eff) for name, eff in effects.items()}


# --------------------------------------------------------------------------- the drive profile


def drive_profile(rpm: int, torque_factor: float, t_on: float, t_off: float, effects: dict) -> dict:
    """The payload pitch torque of one run as numeric primitives (numpy arrays).

    ``sine``: half-sine pulses ``(t0, width, impulse)``; ``box``: smoothed boxcars
    ``(t0, t1, level, rise)`` (rise 0 = hard edges); ``tilt``: the imbalance torque parameters
    ``(t_on, t_off, w_t, m g a, m g p, alpha0, kappa)``.
    """
    tau = torque_factor * TABLE_TORQUE_NM[rpm]
    impulse = tau * NOMINAL_PULSE_S
    omega_m = 2 * math.pi * LOAD_RPM[rpm] / 60.0
    sine, box = [], []
    ramp = effects.get("torque_ramp")
    rise = ramp.rise_s if ramp is not None else 0.0
    if "backlash" in effects:
        pulses, boxes = effects["backlash"].events(t_on, impulse, omega_m)
        sine += pulses
        box += [(a, b, lvl, 0.0) for a, b, lvl in boxes]
    else:
        box.append((t_on, t_on + NOMINAL_PULSE_S, tau, rise))
    if "gradual_stop" in effects:
        sine.append((t_off, effects["gradual_stop"].duration(impulse), -impulse))
    else:
        box.append((t_off, t_off + NOMINAL_PULSE_S, -tau, rise))
    w_t = math.radians(TELESCOPE_DEG_S[rpm])
    mga = mgp = kappa = 0.0
    alpha0 = math.radians(TELESCOPE_TRAVEL_DEG)
    if "com_shift" in effects:
        cs = effects["com_shift"]
        mga = cs.telescope_mass * G * cs.offset_along_m
        mgp = cs.telescope_mass * G * cs.offset_perp_m
        alpha0 = math.radians(cs.elevation0_deg)
    if "imbalance_offset" in effects:
        kappa = effects["imbalance_offset"].torque_per_rad

    def arr(rows, width):
        return np.asarray(rows, dtype=float).reshape(-1, width)

    return dict(
        sine=arr(sine, 3),
        box=arr(box, 4),
        tilt=np.array([t_on, t_off, w_t, mga, mgp, alpha0, kappa], dtype=float),
    )


def _ramp_step(s, r):
    """0 -> 1 step at s = 0: hard (r = 0) or raised-cosine-integrated over [0, r]."""
    r_safe = jnp.where(r > 0, r, 1.0)
    x = jnp.clip(s / r_safe, 0.0, 1.0)
    smooth = x - jnp.sin(2 * jnp.pi * x) / (2 * jnp.pi)
    return jnp.where(r > 0, smooth, jnp.where(s >= 0, 1.0, 0.0))


def pitch_torque(t, prof):
    """Payload pitch torque (N m) of `drive_profile` primitives at time ``t`` (s); jnp."""
    sine, box, tilt = prof["sine"], prof["box"], prof["tilt"]
    tau = jnp.zeros_like(jnp.asarray(t, dtype=float))
    if sine.shape[0]:
        s = (t - sine[:, 0]) / sine[:, 1]
        inside = (s >= 0) & (s <= 1)
        amp = jnp.pi * sine[:, 2] / (2 * sine[:, 1])
        tau = tau + jnp.sum(jnp.where(inside, amp * jnp.sin(jnp.pi * jnp.clip(s, 0, 1)), 0.0))
    if box.shape[0]:
        up = _ramp_step(t - box[:, 0], box[:, 3])
        down = _ramp_step(t - box[:, 1], box[:, 3])
        tau = tau + jnp.sum(box[:, 2] * (up - down))
    t_on, t_off, w_t, mga, mgp, alpha0, kappa = (tilt[i] for i in range(7))
    travel = w_t * (jnp.clip(t, t_on, t_off) - t_on)
    alpha = alpha0 - travel
    dx = mga * (jnp.cos(alpha) - jnp.cos(alpha0)) - mgp * (jnp.sin(alpha) - jnp.sin(alpha0))
    return tau - dx - kappa * travel


def _truth_torque_fn(i, t_local, torques, edges, extra):
    t = edges[i] + t_local
    tau = pitch_torque(t, extra["drive"])
    return jnp.stack([jnp.zeros_like(tau), tau, jnp.zeros_like(tau)])


def _make_force_fn(effects: dict):
    """The joint friction / drag hook for `solve`, or None."""
    fric = effects.get("coulomb_friction")
    drag = effects.get("quadratic_drag")
    if fric is None and drag is None:
        return None

    def force_fn(system, q, qdot, extra, mode):
        gen = jnp.zeros_like(q)
        if fric is not None:
            gen = gen - extra["fric"][0] * jnp.tanh(qdot / extra["fric"][1])
        if drag is not None:
            _, j_w = jacobians(system, q, mode)
            w_y = (j_w @ qdot)[1]
            tau = jnp.stack([0.0, -extra["drag"] * w_y * jnp.abs(w_y), 0.0])
            gen = gen + j_w.T @ tau
        return jnp.linalg.solve(mass_matrix(system, q, mode), gen)

    return force_fn


_SOLVERS: dict = {}
# jitted (compiled once per system structure; op-by-op autodiff is slower than compiling)
_linearise_jit = eqx.filter_jit(linearise)
_period_jit = eqx.filter_jit(dominant_pitch_period)


def _solver(effects: dict):
    key = ("coulomb_friction" in effects, "quadratic_drag" in effects)
    if key not in _SOLVERS:
        force_fn = _make_force_fn(effects)

        @eqx.filter_jit
        def run(system, scenario, ts, y0, extra):
            return solve(
                system, scenario, ts, y0, mode="exact", torque_fn=_truth_torque_fn,
                force_fn=force_fn, extra=extra,
            )

        _SOLVERS[key] = run
    return _SOLVERS[key]


# --------------------------------------------------------------------------- recording


def dominant_mode_state(system, amplitude_rad: float, phase_rad: float):
    """Initial ``(q, qdot)`` of a free oscillation in the dominant pitch mode with pitch
    amplitude ``amplitude_rad`` and phase ``phase_rad``: ``q = A phi cos(ph)``,
    ``qdot = -A omega phi sin(ph)``, ``phi`` scaled to unit pitch."""
    lin = _linearise_jit(system)
    idx, omega = dominant_pitch_mode(system, "exact", lin)
    _, shapes = undamped_modes(lin)
    phi = np.asarray(shapes[:, int(idx)])
    phi = phi / phi[system.pitch_index]
    omega = float(omega)
    q0 = amplitude_rad * phi * math.cos(phase_rad)
    qd0 = -amplitude_rad * omega * phi * math.sin(phase_rad)
    return q0, qd0


def sample_times(t_end_nominal: float, rng: np.random.Generator) -> np.ndarray:
    """100 Hz sample times with +/-1 ms uniform jitter, rounded to 1e-5 s, from 0 to
    ``t_end_nominal`` (the first sample's jitter is folded to be >= 0)."""
    n = int(round(t_end_nominal * SAMPLE_RATE_HZ)) + 1
    jitter = rng.uniform(-JITTER_S, JITTER_S, n)
    jitter[0] = abs(jitter[0])
    t = np.arange(n) / SAMPLE_RATE_HZ + jitter
    return np.round(t, TIME_DECIMALS)


def quantise(x: np.ndarray, step: float = RESOLUTION_DEG) -> np.ndarray:
    q = np.round(np.asarray(x) / step) * step
    return np.where(q == 0, 0.0, q)  # no "-0.000"


def draw_run(system, rpm: int, seed: int, *, t_on: float, t_off: float, after_off_s: float,
             noise_rms_deg: float, motor_time_error_s: float = MOTOR_TIME_ERROR_S) -> dict:
    """The random draws of one run, in their fixed order (shared by `record_run` and the
    tuner): the motor clock offset (U(-e, e), e = ``motor_time_error_s``), the initial
    free oscillation, the sample times. Returns them with the generator ``rng`` (which
    then draws drift and noise)."""
    rng = np.random.default_rng(seed)
    # 1. the true motor times (one clock offset for on and off)
    offset = float(rng.uniform(-motor_time_error_s, motor_time_error_s))
    # 2. the initial free oscillation in the dominant pitch mode
    amp_deg = float(rng.uniform(0.0, INIT_AMP_MAX_FRACTION)) * noise_rms_deg
    phase = float(rng.uniform(0.0, 2 * math.pi))
    q0, qd0 = dominant_mode_state(system, math.radians(amp_deg), phase)
    # 3. sample times
    t = sample_times(t_off + after_off_s, rng)
    return dict(rng=rng, offset=offset, on_true=t_on + offset, off_true=t_off + offset,
                amp_deg=amp_deg, phase=phase, q0=q0, qd0=qd0, t=t)


def record_run(
    system,
    rpm: int,
    trial: int,
    *,
    rayleigh_k: float,
    torque_factor: float,
    effects: dict,
    seed: int,
    t_on: float = 20.0,
    t_off: float | None = None,
    after_off_s: float = 60.0,
    noise_rms_deg: float,
    lowpass_hz: float | None = None,
    noise_after_filter: bool = False,
    motor_time_error_s: float = MOTOR_TIME_ERROR_S,
):
    """One synthetic clockwise run of the small-scale rig, as the phone would record it.

    Truth chain: the package's ``exact`` rigid-body model (``rayleigh_k`` N m s) from a
    free oscillation in the dominant pitch mode (pitch amplitude U(0, 0.3) noise_rms,
    random phase), driven by the nominal Table 4.3 impulse x ``torque_factor`` reshaped by
    the drive ``effects`` at the TRUE motor times (the noted ``t_on``/``t_off`` shifted by
    one clock offset U(-e, e) s, e = ``motor_time_error_s``, 0.3 s by default: hand-noted
    times), plus the gravity and dissipation effects; sampled at 100 Hz with +/-1 ms
    jitter (times rounded to 1e-5 s). Recorder:
    + gyro drift + white sensor noise, then the low-pass (``lowpass_hz``, or the
    ``sensor_lowpass`` effect; run from a 3 s pre-roll so its noise is stationary at the
    first sample), then quantisation to 0.001 deg. With a low-pass the
    pre-filter noise is scaled so the recorded background rms is ``noise_rms_deg``
    (Table 4.4 is an rms of recorded data). ``noise_after_filter``: the white noise is
    added after the low-pass instead (a recorder whose noise enters downstream of its
    filter: the noise spectrum then carries no trace of the filter).

    **Returns:** ``(t, pitch_deg_recorded, pitch_deg_noise_free, info)``: sample times
    (s), the recorded pitch (deg, quantised), the noise-free recorded pitch (deg: the
    physical pitch through the recorder's low-pass, without drift, noise or
    quantisation), and ``info`` (true motor times, initial state, P-P values, ...).
    """
    effects = _with_lowpass(make_effects(effects), lowpass_hz)
    t_off = MOTOR_OFF_S[rpm] if t_off is None else float(t_off)
    system = system.replace(rayleigh_k=float(rayleigh_k))
    draw = draw_run(system, rpm, seed, t_on=t_on, t_off=t_off, after_off_s=after_off_s,
                    noise_rms_deg=noise_rms_deg, motor_time_error_s=motor_time_error_s)
    physical, traj = _truth_pitch_deg(system, rpm, trial, torque_factor, effects, draw)
    rec = _record(physical, draw["t"], draw["rng"], effects, noise_rms_deg, noise_after_filter)
    info = dict(
        suspension=system.name,
        rpm=rpm,
        trial=trial,
        seed=int(seed),
        rayleigh_k=float(rayleigh_k),
        torque_factor=float(torque_factor),
        **_run_info(system, rpm, torque_factor, t_on, t_off, effects, draw, rec, noise_rms_deg),
        solver_steps=int(traj.num_steps),
        n_samples=int(draw["t"].size),
    )
    return draw["t"], rec["recorded"], rec["noise_free"], info


def _with_lowpass(effects: dict, lowpass_hz: float | None) -> dict:
    """``effects`` with the recorder's low-pass ``lowpass_hz`` (Hz) as ``sensor_lowpass``
    (which, if given too, must agree)."""
    if lowpass_hz is not None:
        if "sensor_lowpass" in effects and effects["sensor_lowpass"].cutoff_hz != lowpass_hz:
            raise ValueError("lowpass_hz and effects['sensor_lowpass'] disagree")
        effects["sensor_lowpass"] = SensorLowpass(cutoff_hz=float(lowpass_hz))
    return effects


def _truth_pitch_deg(system, rpm: int, trial: int, torque_factor: float, effects: dict,
                     draw: dict):
    """``(pitch_deg, traj)``: the rigid-body response (step 4 of `record_run`) at the
    sample times ``draw["t"]``, from the drawn initial state, driven at the true motor
    times; ``pitch_deg`` is the physical pitch (deg) at those times."""
    t = draw["t"]
    on_true, off_true = draw["on_true"], draw["off_true"]
    scenario = smallscale_scenario(
        rpm, torque_factor=torque_factor, t_on=on_true, t_off=off_true,
        after_off_s=float(t[-1] - off_true) + 0.05,
    )
    scenario = dataclasses.replace(scenario, name="truth")  # static name: one compile for all rpm
    prof = drive_profile(rpm, torque_factor, on_true, off_true, effects)
    extra = dict(drive={k: jnp.asarray(v) for k, v in prof.items()})
    if "coulomb_friction" in effects:
        cf = effects["coulomb_friction"]
        extra["fric"] = jnp.asarray([cf.torque_nm, cf.effective_rate_scale])
    if "quadratic_drag" in effects:
        extra["drag"] = jnp.asarray(effects["quadratic_drag"].coefficient)
    # one padded length for every run, so a suspension compiles once (repeated save
    # times are legal and do not change the solution)
    n_pad = max(PAD_SAMPLES, -(-t.size // 1000) * 1000)
    ts = np.concatenate([t, np.full(n_pad - t.size, t[-1])])
    y0 = (jnp.asarray(draw["q0"]), jnp.asarray(draw["qd0"]))
    traj = _solver(effects)(system, scenario, jnp.asarray(ts), y0, extra)
    check_result(traj, f"truth solve {system.name} {rpm} rpm trial {trial}")
    return np.rad2deg(np.asarray(traj.q[: t.size, system.pitch_index])), traj


def _record(physical: np.ndarray, t: np.ndarray, rng: np.random.Generator, effects: dict,
            noise_rms_deg: float, noise_after_filter: bool) -> dict:
    """The recorder (step 5 of `record_run`) on the physical pitch (deg): drift, white
    noise, the low-pass, quantisation; drift then noise are drawn from ``rng``.

    **Returns:** ``recorded`` (deg, quantised), ``noise_free`` (deg: through the
    low-pass only), ``drift`` (deg) and ``noise_pre`` (the white-noise rms before the
    low-pass, deg)."""
    lp = effects.get("sensor_lowpass")
    drift = effects["gyro_drift"].sample(t, rng) if "gyro_drift" in effects else np.zeros_like(t)
    noise_pre = noise_rms_deg / (lp.noise_gain() if lp is not None else 1.0)
    if lp is not None and noise_after_filter:
        noise = rng.standard_normal(FILTER_PREROLL + t.size)[FILTER_PREROLL:] * noise_rms_deg
        pre = np.full(FILTER_PREROLL, physical[0])
        noise_free = lp.apply(physical)
        filtered = lp.apply(np.concatenate([pre, physical + drift]))[FILTER_PREROLL:]
        recorded_analog = filtered + noise
        noise_pre = noise_rms_deg
    elif lp is not None:
        # the recorder ran before the first sample: a pre-roll of FILTER_PREROLL samples
        # of the (resting) signal plus noise puts the filter in its stationary state
        noise = rng.standard_normal(FILTER_PREROLL + t.size) * noise_pre
        pre = np.full(FILTER_PREROLL, physical[0])
        noise_free = lp.apply(physical)
        recorded_analog = lp.apply(np.concatenate([pre, physical + drift]) + noise)
        recorded_analog = recorded_analog[FILTER_PREROLL:]
    else:
        noise = rng.standard_normal(t.size) * noise_pre
        noise_free = physical
        recorded_analog = physical + drift + noise
    return dict(recorded=quantise(recorded_analog), noise_free=noise_free, drift=drift,
                noise_pre=noise_pre)


def _run_info(system, rpm: int, torque_factor: float, t_on: float, t_off: float,
              effects: dict, draw: dict, rec: dict, noise_rms_deg: float) -> dict:
    """The part of `record_run`'s ``info`` that describes the drive, the draws, the
    recorder and the P-P values (noted ``t_on``/``t_off``, s)."""
    t, noise_free, recorded = draw["t"], rec["noise_free"], rec["recorded"]
    on_true, off_true = draw["on_true"], draw["off_true"]
    period = float(_period_jit(system))
    impulse = torque_factor * TABLE_TORQUE_NM[rpm] * NOMINAL_PULSE_S
    omega_m = 2 * math.pi * LOAD_RPM[rpm] / 60.0
    bl, gs = effects.get("backlash"), effects.get("gradual_stop")
    lp = effects.get("sensor_lowpass")
    return dict(
        torque_nm=float(torque_factor * TABLE_TORQUE_NM[rpm]),
        motor_on_noted_s=float(t_on),
        motor_off_noted_s=float(t_off),
        motor_clock_offset_s=draw["offset"],
        motor_on_true_s=on_true,
        motor_off_true_s=off_true,
        drive_impulse_nms=float(impulse),
        backlash_gap_s=None if bl is None else bl.gap_rad / omega_m,
        backlash_contact_s=(
            None if bl is None else math.pi * math.sqrt(impulse / omega_m / bl.contact_stiffness)
        ),
        stop_rundown_s=None if gs is None else gs.duration(impulse),
        init_pitch_amp_deg=draw["amp_deg"],
        init_phase_rad=draw["phase"],
        init_q_rad=[float(v) for v in draw["q0"]],
        init_qdot_rad_s=[float(v) for v in draw["qd0"]],
        noise_rms_deg=float(noise_rms_deg),
        noise_rms_prefilter_deg=float(rec["noise_pre"]),
        lowpass_hz=None if lp is None else float(lp.cutoff_hz),
        pp_window_s=period,
        start_pp_deg=window_pp(t, noise_free, t_on, period),
        stop_pp_deg=window_pp(t, noise_free, t_off, period),
        start_pp_true_times_deg=window_pp(t, noise_free, on_true, period),
        stop_pp_true_times_deg=window_pp(t, noise_free, off_true, period),
        start_pp_recorded_deg=window_pp(t, recorded, t_on, period),
        stop_pp_recorded_deg=window_pp(t, recorded, t_off, period),
        end_offset_deg=float(np.mean(noise_free[t >= t[-1] - 10.0])),
        drift_end_deg=float(rec["drift"][-1]),
    )


# --------------------------------------------------------------------------- writing


MANIFEST_COLUMNS = (
    "run_id", "file", "suspension", "advertised_rpm", "load_rpm", "direction", "trial",
    "motor_on_s", "motor_off_s", "lowpass_hz", "sample_rate_hz", "notes",
)
RUN_HEADER_COMMENT = "# SYNTHETIC data (not a recording): see README.md of this folder"


def run_csv_text(t: np.ndarray, pitch_deg: np.ndarray) -> str:
    """The text of one run file: a comment line, the header, ``time_s,pitch_deg`` rows
    (time to 1e-5 s, pitch to 0.001 deg)."""
    lines = [RUN_HEADER_COMMENT, "time_s,pitch_deg"]
    pairs = zip(np.asarray(t).tolist(), quantise(pitch_deg).tolist())
    lines += [f"{a:.5f},{b:.3f}" for a, b in pairs]
    return "\n".join(lines) + "\n"


def manifest_text(rows: list[dict]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=MANIFEST_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in MANIFEST_COLUMNS})
    return buf.getvalue()


def write_folder(path, runs: dict, manifest_rows: list[dict], readme_text: str) -> None:
    """Write a data folder in the `imu-format.md` layout.

    ``runs``: ``{file name: (t, pitch_deg)}`` or ``{file name: csv text}`` (from
    `run_csv_text`); ``manifest_rows``: dicts with the
    `MANIFEST_COLUMNS`; ``readme_text``: the folder's README.md. Stale run CSVs in the
    folder are removed first, so the folder holds exactly what is written.
    """
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    for old in path.glob("*.csv"):
        old.unlink()
    for name, data in runs.items():
        text = data if isinstance(data, str) else run_csv_text(*data)
        (path / name).write_text(text, encoding="utf-8")
    (path / "manifest.csv").write_text(manifest_text(manifest_rows), encoding="utf-8")
    (path / "README.md").write_text(readme_text, encoding="utf-8")
