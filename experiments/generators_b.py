"""Generator family (b): TRUTH forms of the rig's effects outside every candidate's form.

Family (a) is `experiments/generators.py`; this module reuses its rig constants, random
draws (`generators.draw_run`), rigid-body solve and writer, and replaces the effect
forms (issue 13). Candidate forms are those of `flighttrain.effects`:

- backlash: a simulated Kelvin-Voigt contact train (motor at speed crosses the gap,
  spring-dashpot impacts of restitution e, flights against the load); candidate: one
  rectangle after a delay
- torque_ramp: a first-order lag of each 0.5 s rectangle, or quintic S-curve edges;
  candidate: linear edges
- gradual_stop: a Coulomb + viscous run-down, -T_pk exp(-t/tau) until the drive stops;
  candidate: a constant brake torque
- coulomb_friction: smooth sign x/sqrt(x^2+eps^2) on the RELATIVE joint rates;
  candidate: arctan on each (absolute) coordinate
- quadratic_drag: drag on the payload's body, COM velocity |v|v and body rate |w|w;
  candidate: c qdot|qdot| per coordinate
- sensor_lowpass: a 4th-order Butterworth, or moving average + decimation + hold;
  candidate: a 2nd-order low-pass
- gyro_drift: bias + angle random walk + rate random walk; candidate: a linear drift
- com_shift: exact geometry, offsets along AND across the boresight; candidate: a
  torque linear in the travel

Every drive and gravity torque is tabulated (`torque_table`, s and N m) and read by the
solve through `jnp.interp`; a drive effect keeps the nominal impulse ``H = 0.5 tau``
exactly (the backlash train to the discrete step of its own integration).
The data files carry no family label: the caller writes them with the same README and
manifest as family (a) (`blind_benchmark.make_set`).
"""

from __future__ import annotations

import dataclasses
import inspect
import math
from dataclasses import dataclass

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from experiments import generators as gen

from flighttrain.errors import FlightTrainError
from flighttrain.lagrangian import jacobians, mass_matrix
from flighttrain.simulate import check_result, solve
from flighttrain.torque import smallscale_scenario

FINE_DT_S = 1e-3  # the drive table's step near motor-on and -off
COARSE_DT_S = 0.01  # elsewhere (the slow gravity torque)
FINE_WINDOW_S = 12.0  # fine table after each motor time
TABLE_LEN = 64000  # padded table length (one compile)
DRAG_REF_LENGTH_M = 4.11  # the quad's pulley-to-COM length (Table 4.5): coefficient = k_t L^3
ROT_DRAG_RATIO = 1e-3  # rotational / swing drag coefficient (0.05 / 57 N m s^2, registry)


# --------------------------------------------------------------------------- drive forms


@dataclass(frozen=True)
class ContactBacklash:
    """Backlash as a simulated contact train (motor-side coordinates, rad and rad/s).

    The motor turns at ``omega_m`` from motor-on; the driven side (inertia
    ``J = H / omega_m``) rests until the gap ``gap_rad`` is closed, then meets a
    Kelvin-Voigt contact (stiffness ``contact_stiffness`` N m/rad, damping from the
    restitution ``e``: ``zeta = -ln e / sqrt(pi^2 + ln^2 e)``, ``c = 2 zeta sqrt(k J)``);
    apart, the load ``J load_decel`` brings it back. The payload feels the contact
    torque minus the steady load, ``J dv/dt``, so the impulse is ``J (v_end - 0) = H``
    once the driven side runs with the motor."""

    gap_rad: float = 0.1
    contact_stiffness: float = 600.0
    restitution: float = 0.5
    load_decel: float = 3.0
    max_s: float = 8.0

    def damping_ratio(self) -> float:
        le = math.log(self.restitution)
        return -le / math.sqrt(math.pi**2 + le * le)

    def simulate(self, impulse: float, omega_m: float):
        """``(t, tau, v)``: time from first contact (s), payload torque (N m), driven
        speed (rad/s), semi-implicit Euler at 1/200 of the contact time."""
        if not 0 < self.restitution < 1:
            raise ValueError(f"restitution {self.restitution} must lie in (0, 1)")
        j = impulse / omega_m
        k, load = self.contact_stiffness, j * self.load_decel
        c = 2 * self.damping_ratio() * math.sqrt(k * j)
        dt = math.pi * math.sqrt(j / k) / 200
        n = int(self.max_s / dt)
        v, x = 0.0, 0.0  # driven speed; compression (motor ahead of driven, past the gap)
        vs, taus = np.empty(n), np.empty(n)
        for i in range(n):
            force = k * x + c * (omega_m - v) if x > 0 else 0.0
            acc = (force - load) / j if (x > 0 or v > 0) else 0.0
            v_new = v + acc * dt
            taus[i] = j * (v_new - v) / dt
            v = v_new
            x = x + (omega_m - v) * dt
            vs[i] = v
        return np.arange(n) * dt, taus, vs


@dataclass(frozen=True)
class LagRamp:
    """Each 0.5 s drive rectangle through a first-order lag of ``tau_s`` (s): torque
    ``T (1 - exp(-s/tau))`` then an exponential release; impulse ``T L`` exactly."""

    tau_s: float = 0.1

    def torque(self, s: np.ndarray, level: float, length: float) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        rise = level * (1 - np.exp(-np.clip(s, 0, length) / self.tau_s))
        fall = rise * np.exp(-np.clip(s - length, 0, None) / self.tau_s)
        return np.where(s < 0, 0.0, np.where(s <= length, rise, fall))


@dataclass(frozen=True)
class SCurveRamp:
    """Each 0.5 s rectangle with quintic S-curve edges ``6x^5 - 15x^4 + 10x^3`` of width
    ``width_s`` (s; jerk-limited, C2); impulse ``T L`` exactly."""

    width_s: float = 0.2

    def torque(self, s: np.ndarray, level: float, length: float) -> np.ndarray:
        def edge(u):
            x = np.clip(u / self.width_s, 0.0, 1.0)
            return x**3 * (10 - 15 * x + 6 * x * x)

        s = np.asarray(s, dtype=float)
        return level * (edge(s) - edge(s - length))


@dataclass(frozen=True)
class ViscousStop:
    """Run-down braked by Coulomb plus viscous friction: ``-T_pk exp(-s/tau)`` for
    ``s < t_s``; ``viscous_fraction`` f of the peak is viscous, ``tau = H / (f T_pk)``,
    ``t_s = -tau ln(1 - f)``, impulse ``-H`` exactly."""

    peak_brake_torque_nm: float = 0.6
    viscous_fraction: float = 0.5

    def times(self, impulse: float):
        tau = impulse / (self.viscous_fraction * self.peak_brake_torque_nm)
        return tau, -tau * math.log1p(-self.viscous_fraction)

    def torque(self, s: np.ndarray, impulse: float) -> np.ndarray:
        tau, t_s = self.times(impulse)
        s = np.asarray(s, dtype=float)
        return np.where((s >= 0) & (s < t_s), -self.peak_brake_torque_nm * np.exp(-s / tau), 0.0)


@dataclass(frozen=True)
class ComShiftB:
    """Exact COM geometry of the tilting telescope, offsets ``offset_along_m`` and
    ``offset_perp_m`` (m), elevation ``elevation0_deg`` at motor-on, down at the
    telescope speed until motor-off: payload pitch torque ``-m g dx`` (N m)."""

    offset_along_m: float = 0.0017
    offset_perp_m: float = 0.0
    elevation0_deg: float = gen.TELESCOPE_TRAVEL_DEG
    telescope_mass: float = gen.TELESCOPE_MASS_KG

    def torque(self, t, t_on, t_off, w_t_rad_s):
        a0 = math.radians(self.elevation0_deg)
        al = a0 - w_t_rad_s * (np.clip(t, t_on, t_off) - t_on)
        dx = self.offset_along_m * (np.cos(al) - math.cos(a0)) - self.offset_perp_m * (
            np.sin(al) - math.sin(a0)
        )
        return -self.telescope_mass * gen.G * dx


# --------------------------------------------------------------------------- forces


@dataclass(frozen=True)
class RelativeFriction:
    """Dry friction in the joints on their RELATIVE rates: joint 1 against the frame,
    each lower joint against the link above; ``T r / sqrt(r^2 + eps^2)`` (N m), with
    ``eps = effective_eps_rad_s`` (``eps_rad_s``, widened above the slope bound
    `generators.FRICTION_MAX_SLOPE_NM_S` as family a's)."""

    torque_nm: float = 0.01
    eps_rad_s: float = 5e-5

    @property
    def effective_eps_rad_s(self) -> float:
        return gen.friction_smoothing(self.eps_rad_s, self.torque_nm)


@dataclass(frozen=True)
class BodyDrag:
    """Air drag on the payload's body: ``-k_t |v| v`` (N) at the COM, ``k_t =
    coefficient / L^3`` with L = `DRAG_REF_LENGTH_M`, and ``-c_r |w| w`` (N m) on the body
    rate, ``c_r = ROT_DRAG_RATIO coefficient``; ``coefficient`` in N m s^2."""

    coefficient: float = 1.0


def relative_rate_matrix(system) -> np.ndarray:
    """``B`` (n x n) with ``B qdot`` the relative joint rates: a lower joint's roll and
    pitch minus the roll and pitch of the joint above (angles are absolute)."""
    n = system.n_dof
    b = np.eye(n)
    idx, prev = 0, None
    for kind in system.joint_types:
        pair = (idx, idx + 1)
        if prev is not None:
            b[pair[0], prev[0]] = -1.0
            b[pair[1], prev[1]] = -1.0
        prev = pair
        idx += 3 if kind == "spherical" else 2
    return b


def _force_fn(system, effects: dict):
    fric, drag = effects.get("coulomb_friction"), effects.get("quadratic_drag")
    if fric is None and drag is None:
        return None
    bmat = jnp.asarray(relative_rate_matrix(system))

    def force_fn(system, q, qdot, extra, mode):
        gen_f = jnp.zeros_like(q)
        if fric is not None:
            r = bmat @ qdot
            t, eps = extra["fric"][0], extra["fric"][1]
            gen_f = gen_f - bmat.T @ (t * r / jnp.sqrt(r * r + eps * eps))
        if drag is not None:
            j_p, j_w = jacobians(system, q, mode)
            v = j_p[-1] @ qdot
            w = j_w @ qdot
            k_t = extra["drag"] / DRAG_REF_LENGTH_M**3
            gen_f = gen_f - j_p[-1].T @ (k_t * jnp.linalg.norm(v) * v)
            gen_f = gen_f - j_w.T @ (ROT_DRAG_RATIO * extra["drag"] * jnp.linalg.norm(w) * w)
        return jnp.linalg.solve(mass_matrix(system, q, mode), gen_f)

    return force_fn


# --------------------------------------------------------------------------- recorder forms


def _biquad(x: np.ndarray, coeffs) -> np.ndarray:
    """One biquad (direct form II transposed) from its DC steady state."""
    b0, b1, b2, a1, a2 = coeffs
    y = np.empty_like(x)
    z2 = (b2 - a2) * x[0] if x.size else 0.0
    z1 = ((b1 - a1) * x[0] + z2) if x.size else 0.0
    for i, xi in enumerate(x.tolist()):
        yi = b0 * xi + z1
        z1 = b1 * xi - a1 * yi + z2
        z2 = b2 * xi - a2 * yi
        y[i] = yi
    return y


@dataclass(frozen=True)
class Butterworth4:
    """Causal 4th-order Butterworth low-pass (two biquads, bilinear, pre-warped at
    ``cutoff_hz``): -3 dB at the cut-off, -80 dB/decade above."""

    cutoff_hz: float = 1.0

    def sections(self, fs: float = gen.SAMPLE_RATE_HZ):
        if not 0 < self.cutoff_hz < fs / 2:
            raise ValueError(f"cutoff {self.cutoff_hz} Hz must lie in (0, {fs / 2}) Hz")
        k = math.tan(math.pi * self.cutoff_hz / fs)
        out = []
        for q_inv in (2 * math.cos(math.pi / 8), 2 * math.cos(3 * math.pi / 8)):
            norm = 1.0 / (1.0 + q_inv * k + k * k)
            b0 = k * k * norm
            out.append((b0, 2 * b0, b0, 2 * (k * k - 1) * norm, (1 - q_inv * k + k * k) * norm))
        return out

    def apply(self, x: np.ndarray) -> np.ndarray:
        y = np.asarray(x, dtype=float)
        for sec in self.sections():
            y = _biquad(y, sec)
        return y


#: the longest moving average the recorder makes (1000 s at 100 Hz, longer than any
#: record): the detection curve's scaling drove one cut-off to ~1e-9 Hz, a window of
#: ~1e10 samples that took the worker's memory (registered set_466, level 16)
MAX_AVERAGE_SAMPLES = 100_000


@dataclass(frozen=True)
class MovingAverageChain:
    """A ``window``-sample causal moving average, kept every ``decimation``-th sample
    and held (zero-order) until the next: a recorder logging at 100 Hz a stream
    updated at 100/decimation Hz."""

    window: int = 10
    decimation: int = 2

    def __post_init__(self):
        if not (self.window >= 1 and 1 <= self.decimation <= self.window):
            raise ValueError(
                f"need 1 <= decimation <= window (got {self.decimation}, {self.window})"
            )

    def average(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        c = np.cumsum(np.concatenate([np.full(self.window, x[0]), x]))
        return (c[self.window :] - c[: -self.window]) / self.window

    def apply(self, x: np.ndarray) -> np.ndarray:
        m = self.average(x)
        idx = (np.arange(m.size) // self.decimation) * self.decimation
        return m[idx]


def recorder_noise_gain(rec, n: int = 4000) -> float:
    """rms of ``rec.apply`` for unit white input (stationary part, seeded)."""
    x = np.random.default_rng(0).standard_normal(n)
    return float(np.std(rec.apply(x)[n // 4 :]))


# --------------------------------------------------------------------------- drift


@dataclass(frozen=True)
class GyroDriftB:
    """Fused-pitch error ``bias t + ARW W1(t) + RRW int W2 dt`` (deg): bias (deg/s),
    angle random walk (deg/sqrt(s)), rate random walk (deg/s/sqrt(s))."""

    bias_deg_s: float = 2e-5
    random_walk_deg_sqrt_s: float = 2e-4
    rate_walk_deg_s_sqrt_s: float = 1e-5

    def sample(self, t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        dt = np.diff(t, prepend=t[0])
        arw = np.cumsum(rng.standard_normal(t.size) * self.random_walk_deg_sqrt_s * np.sqrt(dt))
        rate = np.cumsum(rng.standard_normal(t.size) * self.rate_walk_deg_s_sqrt_s * np.sqrt(dt))
        return self.bias_deg_s * (t - t[0]) + arw + np.cumsum(rate * dt)


# --------------------------------------------------------------------------- the table


def _fine_grid(t_end: float, t_on: float, t_off: float) -> np.ndarray:
    parts = [np.arange(0.0, t_end + COARSE_DT_S, COARSE_DT_S)]
    for t0 in (t_on, t_off):
        parts.append(t0 + np.arange(-0.05, FINE_WINDOW_S, FINE_DT_S))
    g = np.unique(np.round(np.concatenate(parts), 6))
    return g[(g >= 0) & (g <= t_end + COARSE_DT_S)]


def _binned(t_src, tau_src, t0, grid):
    """Torque ``tau_src`` at times ``t0 + t_src`` averaged onto ``grid`` cells (keeps
    the impulse of pulses shorter than the cell spacing)."""
    imp = np.concatenate([[0.0], np.cumsum(tau_src[:-1] * np.diff(t_src))])
    cum = np.interp(grid - t0, t_src, imp, left=0.0, right=imp[-1])
    mid = np.diff(cum) / np.diff(grid)
    return np.concatenate([mid, [0.0]])


def torque_table(rpm, torque_factor, on_true, off_true, t_end, effects):
    """``(t, tau)``: payload pitch torque (N m) of one run on a nonuniform grid (s)."""
    level = torque_factor * gen.TABLE_TORQUE_NM[rpm]
    impulse = level * gen.NOMINAL_PULSE_S
    omega_m = 2 * math.pi * gen.LOAD_RPM[rpm] / 60.0
    grid = _fine_grid(t_end, on_true, off_true)
    ramp = effects.get("torque_ramp")

    def pulse(t0, sign):
        if ramp is not None:
            return sign * ramp.torque(grid - t0, level, gen.NOMINAL_PULSE_S)
        s = grid - t0
        return np.where((s >= 0) & (s < gen.NOMINAL_PULSE_S), sign * level, 0.0)

    if "backlash" in effects:
        bl = effects["backlash"]
        ts, taus, _ = bl.simulate(impulse, omega_m)
        tau = _binned(ts, taus, on_true + bl.gap_rad / omega_m, grid)
    else:
        tau = pulse(on_true, 1.0)
    if "gradual_stop" in effects:
        tau = tau + effects["gradual_stop"].torque(grid - off_true, impulse)
    else:
        tau = tau + pulse(off_true, -1.0)
    if "com_shift" in effects:
        w_t = math.radians(gen.TELESCOPE_DEG_S[rpm])
        tau = tau + effects["com_shift"].torque(grid, on_true, off_true, w_t)
    return grid, tau


def _table_torque_fn(i, t_local, torques, edges, extra):
    tau = jnp.interp(edges[i] + t_local, extra["tab_t"], extra["tab_tau"])
    return jnp.stack([jnp.zeros_like(tau), tau, jnp.zeros_like(tau)])


_SOLVERS: dict = {}


def _solver(system, effects: dict):
    key = (system.name, "coulomb_friction" in effects, "quadratic_drag" in effects)
    if key not in _SOLVERS:
        force_fn = _force_fn(system, effects)

        @eqx.filter_jit
        def run(system, scenario, ts, y0, extra):
            return solve(
                system,
                scenario,
                ts,
                y0,
                mode="exact",
                torque_fn=_table_torque_fn,
                force_fn=force_fn,
                extra=extra,
            )

        _SOLVERS[key] = run
    return _SOLVERS[key]


def _padded(t, tau):
    if t.size > TABLE_LEN:
        raise ValueError(f"torque table of {t.size} points exceeds TABLE_LEN {TABLE_LEN}")
    extra_t = t[-1] + 1.0 + np.arange(TABLE_LEN - t.size)
    return np.concatenate([t, extra_t]), np.concatenate([tau, np.full(extra_t.size, tau[-1])])


def _record(physical, t, effects, rng, noise_rms_deg, declared_lp_hz):
    """The recorder: drift + noise, the hidden (or declared) filter, quantisation."""
    rec = effects.get("sensor_lowpass")
    if rec is None and declared_lp_hz is not None:
        rec = gen.SensorLowpass(cutoff_hz=float(declared_lp_hz))  # the manifest's own filter
    drift = effects["gyro_drift"].sample(t, rng) if "gyro_drift" in effects else np.zeros_like(t)
    if rec is None:
        noise_free = physical
        analog = physical + drift + rng.standard_normal(t.size) * noise_rms_deg
        return gen.quantise(analog), noise_free, drift
    gain = rec.noise_gain() if isinstance(rec, gen.SensorLowpass) else recorder_noise_gain(rec)
    noise = rng.standard_normal(gen.FILTER_PREROLL + t.size) * noise_rms_deg / gain
    pre = np.full(gen.FILTER_PREROLL, physical[0])
    analog = rec.apply(np.concatenate([pre, physical + drift]) + noise)[gen.FILTER_PREROLL :]
    noise_free = rec.apply(np.concatenate([pre, physical]))[gen.FILTER_PREROLL :]
    return gen.quantise(analog), noise_free, drift


def record_run(system, rpm: int, trial: int, **options):
    """One synthetic clockwise run with family (b) ``effects`` (instances of this
    module's forms, keyed by the effect names); the signature (one definition: the
    keyword ``options`` are bound to `generators.record_run`'s) and the returns
    ``(t, recorded_deg, noise_free_deg, info)`` are `generators.record_run`'s, the random
    draws (`generators.draw_run`) the same, so the two families differ only in the
    forms. ``noise_after_filter`` is not supported (family a's option)."""
    bound = inspect.signature(gen.record_run).bind(system, rpm, trial, **options)
    bound.apply_defaults()
    return _record_run(**bound.arguments)


def _record_run(
    system,
    rpm,
    trial,
    *,
    rayleigh_k,
    torque_factor,
    effects,
    seed,
    t_on,
    t_off,
    after_off_s,
    noise_rms_deg,
    lowpass_hz,
    noise_after_filter,
    motor_time_error_s,
):
    if noise_after_filter:
        raise ValueError("family b: noise_after_filter is not supported")
    t_off = gen.MOTOR_OFF_S[rpm] if t_off is None else float(t_off)
    system = system.replace(rayleigh_k=float(rayleigh_k))
    d = gen.draw_run(
        system,
        rpm,
        seed,
        t_on=t_on,
        t_off=t_off,
        after_off_s=after_off_s,
        noise_rms_deg=noise_rms_deg,
        motor_time_error_s=motor_time_error_s,
    )
    t = d["t"]
    scenario = smallscale_scenario(
        rpm,
        torque_factor=torque_factor,
        t_on=d["on_true"],
        t_off=d["off_true"],
        after_off_s=float(t[-1] - d["off_true"]) + 0.05,
    )
    scenario = dataclasses.replace(scenario, name="truth")
    tab_t, tab_tau = _padded(
        *torque_table(rpm, torque_factor, d["on_true"], d["off_true"], float(t[-1]) + 0.1, effects)
    )
    extra = dict(tab_t=jnp.asarray(tab_t), tab_tau=jnp.asarray(tab_tau))
    if "coulomb_friction" in effects:
        cf = effects["coulomb_friction"]
        extra["fric"] = jnp.asarray([cf.torque_nm, cf.effective_eps_rad_s])
    if "quadratic_drag" in effects:
        extra["drag"] = jnp.asarray(effects["quadratic_drag"].coefficient)
    n_pad = max(gen.PAD_SAMPLES, -(-t.size // 1000) * 1000)
    ts = np.concatenate([t, np.full(n_pad - t.size, t[-1])])
    traj = _solver(system, effects)(
        system, scenario, jnp.asarray(ts), (jnp.asarray(d["q0"]), jnp.asarray(d["qd0"])), extra
    )
    check_result(traj, f"family-b truth solve {system.name} {rpm} rpm trial {trial}")
    physical = np.rad2deg(np.asarray(traj.q[: t.size, system.pitch_index]))
    recorded, noise_free, drift = _record(physical, t, effects, d["rng"], noise_rms_deg, lowpass_hz)
    period = float(gen._period_jit(system))
    info = dict(
        suspension=system.name,
        rpm=rpm,
        trial=trial,
        seed=int(seed),
        motor_clock_offset_s=d["offset"],
        motor_on_true_s=d["on_true"],
        motor_off_true_s=d["off_true"],
        motor_time_error_s=float(motor_time_error_s),
        start_pp_deg=gen.window_pp(t, noise_free, t_on, period),
        stop_pp_deg=gen.window_pp(t, noise_free, t_off, period),
        end_offset_deg=float(np.mean(noise_free[t >= t[-1] - 10.0])),
        drift_max_deg=float(np.max(np.abs(drift))),
        n_samples=int(t.size),
    )
    return t, recorded, noise_free, info


# --------------------------------------------------------------------------- draws


def _logu(rng, lo, hi):
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def draw_params(name: str, rng: np.random.Generator) -> dict:
    """Family (b) parameters of ``name`` (plain dict for the truth file); the magnitude
    parameter gets a typical value the caller replaces with its registered draw."""
    sign = float(rng.choice([-1.0, 1.0]))
    table = {
        "backlash": lambda: dict(
            gap_rad=0.1,
            contact_stiffness=_logu(rng, 200, 2000),
            restitution=rng.uniform(0.2, 0.7),
            load_decel=_logu(rng, 3, 30),
        ),
        "torque_ramp": lambda: dict(form=str(rng.choice(["lag", "scurve"])), rise_s=0.2),
        "gradual_stop": lambda: dict(
            peak_brake_torque_nm=0.6, viscous_fraction=rng.uniform(0.3, 0.8)
        ),
        "coulomb_friction": lambda: dict(torque_nm=0.01, eps_rad_s=5e-5),
        "quadratic_drag": lambda: dict(coefficient=1.0),
        "sensor_lowpass": lambda: dict(
            form=str(rng.choice(["butterworth4", "moving_average"])),
            cutoff_hz=1.0,
            decimation=int(rng.integers(2, 6)),
        ),
        "gyro_drift": lambda: dict(
            bias_deg_s=sign * _logu(rng, 1e-5, 1e-3),
            random_walk_deg_sqrt_s=2e-4,
            rate_walk_deg_s_sqrt_s=_logu(rng, 1e-6, 1e-4),
        ),
        "com_shift": lambda: dict(
            offset_along_m=sign * 1.7e-3,
            offset_perp_m=rng.uniform(-5e-3, 5e-3),
            elevation0_deg=rng.uniform(80.0, 86.0),
        ),
    }
    if name == "none":
        return {}
    if name not in table:
        raise ValueError(f"family b has no effect {name!r}; known: {sorted(table)}")
    return table[name]()


def make_effect(name: str, params: dict):
    """The family (b) effect instance of ``params`` (from `draw_params`)."""
    p = dict(params)
    if name == "backlash":
        return ContactBacklash(**p)
    if name == "torque_ramp":
        form, rise = p.pop("form"), p.pop("rise_s")
        # rise_s: the 10-90 % rise time; a first-order lag's is 2.2 tau
        return LagRamp(tau_s=rise / 2.2) if form == "lag" else SCurveRamp(width_s=rise)
    if name == "gradual_stop":
        return ViscousStop(**p)
    if name == "coulomb_friction":
        return RelativeFriction(**p)
    if name == "quadratic_drag":
        return BodyDrag(**p)
    if name == "sensor_lowpass":
        if p["form"] == "butterworth4":
            return Butterworth4(cutoff_hz=p["cutoff_hz"])
        # a moving average's -3 dB point is 0.443 fs / N
        window = max(2, int(round(0.443 * gen.SAMPLE_RATE_HZ / p["cutoff_hz"])))
        if window > MAX_AVERAGE_SAMPLES:
            raise FlightTrainError(
                f"sensor_lowpass: a moving average of {window} samples (cut-off "
                f"{p['cutoff_hz']:.3g} Hz) is longer than any record ({MAX_AVERAGE_SAMPLES})"
            )
        return MovingAverageChain(window=window, decimation=min(p["decimation"], window))
    if name == "gyro_drift":
        return GyroDriftB(**p)
    if name == "com_shift":
        return ComShiftB(**p)
    raise ValueError(f"family b has no effect {name!r}")
