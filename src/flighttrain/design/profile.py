r"""Telescope slew profiles: piecewise-linear angular acceleration in the start and stop
phases, a constant-speed phase between them, and the body torque they put on the payload.

A `Phase` is the telescope's angular acceleration $\alpha$ (rad/s^2) over ``[0, T]``,
piecewise linear on segments ``edges`` (steps allowed at the edges):
$\alpha = a_s + \dot a_s (t - e_s)$. Its speed change and rotation are exact polynomial
integrals. A `Profile` is a start phase (speed 0 to $\omega$), a constant-speed phase
whose length makes the total rotation exactly the commanded angle, and a stop phase
($\omega$ to 0). The torque on the payload is $I_{:,y}\alpha$ (`flighttrain.design.move`),
so the linear engine (`flighttrain.forward.linear_pitch`) solves it exactly.

The designed shape (`design_phase`): a symmetric acceleration pulse on ``n_knots``
uniform knots, $\alpha(t_j) = (\omega/T)\,s_j$ with $s_j = \mathrm{softplus}(\sum_m
\beta_m \cos(2\pi m t_j/T))$ normalised to mean 1 (trapezoid rule, exact for a
piecewise-linear $\alpha$): the speed change is exactly $\omega$, the rotation exactly
$\omega T/2$ (symmetry), the speed monotone (peak speed = commanded speed), and the extra
time over the trapezoid exactly $T - 0.5$ s. The torque limit $|I|\max\alpha \le
\tau_\max$ holds exactly by blending with the uniform pulse where the shape peaks too high.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..drive import Input
from ..errors import FlightTrainError
from .move import TRAPEZOID_RAMP_S, Move


class Phase(eqx.Module):
    """Angular acceleration (rad/s^2) on segments: ``edges`` (K+1,) s from 0 to T,
    ``value`` (K,) at each segment start, ``slope`` (K,) rad/s^3."""

    edges: Float[Array, " K1"]
    value: Float[Array, " K"]
    slope: Float[Array, " K"]

    @property
    def duration_s(self):
        return self.edges[-1]

    def _seg(self):
        h = jnp.diff(self.edges)
        dw = self.value * h + 0.5 * self.slope * h**2
        return h, dw

    def delta_rate(self):
        """Speed change over the phase (rad/s)."""
        return jnp.sum(self._seg()[1])

    def rotation(self, rate0):
        """Rotation over the phase (rad) starting at speed ``rate0`` (rad/s)."""
        h, dw = self._seg()
        w_start = rate0 + jnp.concatenate([jnp.zeros(1), jnp.cumsum(dw)[:-1]])
        return jnp.sum(w_start * h + self.value * h**2 / 2 + self.slope * h**3 / 6)

    def padded(self, n_segments: int) -> Phase:
        """The same acceleration on ``n_segments`` segments (the last one split evenly)."""
        k = self.value.shape[0]
        if n_segments <= k:
            return self
        extra = n_segments - k + 1
        e0, e1 = self.edges[-2], self.edges[-1]
        cut = e0 + (e1 - e0) * jnp.linspace(0.0, 1.0, extra + 1)
        v = self.value[-1] + self.slope[-1] * (cut[:-1] - e0)
        return Phase(
            jnp.concatenate([self.edges[:-2], cut]),
            jnp.concatenate([self.value[:-1], v]),
            jnp.concatenate([self.slope[:-1], jnp.full(extra, self.slope[-1])]),
        )

    def negated(self) -> Phase:
        return Phase(self.edges, -self.value, -self.slope)

    def peak_abs(self):
        """max |alpha| (rad/s^2): at segment ends (linear pieces)."""
        h = jnp.diff(self.edges)
        return jnp.max(jnp.abs(jnp.concatenate([self.value, self.value + self.slope * h])))


def constant_phase(duration_s: float, alpha: float) -> Phase:
    """One segment of constant acceleration (the thesis's ramp)."""
    return Phase(jnp.asarray([0.0, duration_s]), jnp.asarray([alpha]), jnp.zeros(1))


class Profile(eqx.Module):
    """A rest-to-rest move: start phase, constant speed, stop phase (stop given as the
    deceleration, alpha <= 0). ``name`` labels it in files and plots."""

    name: str = eqx.field(static=True)
    move: Move = eqx.field(static=True)
    start: Phase
    stop: Phase

    @property
    def rate(self):
        return self.move.rate_rad_s

    def constant_s(self):
        """Length (s) of the constant-speed phase that makes the rotation exact."""
        w = self.rate
        rest = self.move.angle_rad - self.start.rotation(0.0) - self.stop.rotation(w)
        return rest / w

    def times(self):
        """``(t_on, start_end, motor_off, stop_end, t_end)`` in s."""
        t_on = self.move.t_on_s
        a_end = t_on + self.start.duration_s
        off = a_end + self.constant_s()
        d_end = off + self.stop.duration_s
        return t_on, a_end, off, d_end, d_end + self.move.free_s

    def duration_s(self):
        """Motor-on to rest (s)."""
        return self.start.duration_s + self.constant_s() + self.stop.duration_s

    def to_input(self) -> Input:
        """The body torque as a piecewise-linear `flighttrain.forward.Input`: rest, the
        start segments, constant speed, the stop segments, free motion."""
        t_on, a_end, off, d_end, t_end = self.times()
        col = jnp.asarray(self.move.inertia_col)
        const = jnp.asarray(self.move.constant_torque)
        edges = jnp.concatenate([
            jnp.zeros(1), t_on + self.start.edges, off + self.stop.edges, jnp.reshape(t_end, (1,))
        ])
        z = jnp.zeros((1, 3))
        value = jnp.concatenate([
            z, self.start.value[:, None] * col, const[None], self.stop.value[:, None] * col, z
        ])
        slope = jnp.concatenate([
            z, self.start.slope[:, None] * col, z, self.stop.slope[:, None] * col, z
        ])
        return Input(edges=edges, value=value, slope=slope)

    def end_indices(self) -> tuple[int, int]:
        """Segment index (static) starting right after the start and after the stop phase."""
        k_a = self.start.value.shape[0]
        k_d = self.stop.value.shape[0]
        return 1 + k_a, 2 + k_a + k_d

    def padded(self, n_start: int, n_stop: int) -> Profile:
        """The same profile on more segments (`Phase.padded`): one compilation serves
        profiles of different segment counts."""
        return Profile(self.name, self.move, self.start.padded(n_start), self.stop.padded(n_stop))

    def kinematics(self, ts):
        """Telescope ``(angle rad, rate rad/s, alpha rad/s^2)`` at times ``ts`` (s),
        integrated exactly from the piecewise-linear acceleration."""
        return kinematics(self, jnp.asarray(ts, float))

    def peak_torque_nm(self):
        return self.move.inertia_norm * jnp.maximum(self.start.peak_abs(), self.stop.peak_abs())

    def extra_s(self):
        """Move time over the thesis trapezoid's (s)."""
        return self.duration_s() - self.move.trapezoid_duration_s


def kinematics(profile: Profile, ts):
    """`Profile.kinematics` for output (files, figures): the acceleration segments from a
    small program compiled per phase shapes, the integration in NumPy (the whole
    integration compiled ~1 s for every profile and time grid: 8 compilations per
    design run)."""
    edges, value, slope = (np.asarray(a) for a in _alpha_input_jit(profile.move, profile.start,
                                                                    profile.stop))
    return _integrate(np, edges, value, slope, np.asarray(ts, float))


def _integrate(xp, e, v, s, ts):
    """``(angle rad, rate rad/s, alpha rad/s^2)`` at ``ts`` of the acceleration segments
    ``(edges, value, slope)``, integrated exactly; ``xp`` is `numpy` or `jax.numpy`."""
    h = xp.diff(e)
    dw = v * h + 0.5 * s * h**2
    w0 = xp.concatenate([xp.zeros(1), xp.cumsum(dw)[:-1]])
    dth = w0 * h + v * h**2 / 2 + s * h**3 / 6
    th0 = xp.concatenate([xp.zeros(1), xp.cumsum(dth)[:-1]])
    seg = xp.clip(xp.searchsorted(e, ts, side="right") - 1, 0, h.shape[0] - 1)
    dt = xp.clip(ts - e[seg], 0.0, None)
    alpha = v[seg] + s[seg] * dt
    rate = w0[seg] + v[seg] * dt + s[seg] * dt**2 / 2
    angle = th0[seg] + w0[seg] * dt + v[seg] * dt**2 / 2 + s[seg] * dt**3 / 6
    return angle, rate, alpha


@eqx.filter_jit
def _alpha_input_jit(move, start, stop):
    return _alpha_input(Profile("p", move, start, stop))


def _alpha_input(profile: Profile):
    """Acceleration segments of the whole run: edges, value, slope (rad/s^2, rad/s^3)."""
    t_on, a_end, off, d_end, t_end = profile.times()
    z = jnp.zeros(1)
    edges = jnp.concatenate([
        z, t_on + profile.start.edges, off + profile.stop.edges, jnp.reshape(t_end, (1,))
    ])
    value = jnp.concatenate([z, profile.start.value, z, profile.stop.value, z])
    slope = jnp.concatenate([z, profile.start.slope, z, profile.stop.slope, z])
    return edges, value, slope


# ----------------------------------------------------------------------------- design shape


class ShapeSpec(eqx.Module):
    """The designed phase's discretisation: ramp ``duration_s`` (s), ``n_knots`` uniform
    segments, ``n_basis`` cosine terms, the torque-limit ratio ``peak_ratio`` (largest
    allowed peak over mean acceleration, >= 1)."""

    duration_s: Float[Array, ""]
    n_knots: int = eqx.field(static=True)
    n_basis: int = eqx.field(static=True)
    peak_ratio: Float[Array, ""]



def shape_spec(move: Move, extra_s: float, knot_s: float, n_basis: int = 24,
               n_knots: int | None = None) -> ShapeSpec:
    """Spec of a symmetric ramp pair using ``extra_s`` of extra time: T = 0.5 s + extra,
    knots ``knot_s`` apart (or ``n_knots`` of them)."""
    if extra_s < 0:
        raise FlightTrainError(f"--max-extra-s must be >= 0, got {extra_s:g}")
    duration = TRAPEZOID_RAMP_S + extra_s
    n = max(8, int(np.ceil(duration / knot_s))) if n_knots is None else n_knots
    budget = move.angle_rad - move.rate_rad_s * duration  # rotation left at constant speed
    if budget < 0:
        raise FlightTrainError(
            f"--max-extra-s {extra_s:g}: two {duration:.4g} s ramps turn the telescope "
            f"{np.degrees(move.rate_rad_s * duration):.4g} deg, more than the move's "
            f"{np.degrees(move.angle_rad):.4g} deg (angle budget {np.degrees(budget):.4g} deg "
            "< 0); allow less extra time or a longer move"
        )
    ratio = duration / move.min_ramp_s()
    if ratio < 1.0:
        raise FlightTrainError(
            f"a {duration:.4g} s ramp cannot reach {np.degrees(move.rate_rad_s):.4g} deg/s "
            f"under the {move.max_torque_nm:.4g} N m torque limit (needs {1 / ratio:.4g}x "
            "the limit); allow more time or raise --max-torque"
        )
    return ShapeSpec(duration_s=jnp.asarray(duration), n_knots=n, n_basis=min(n_basis, n // 2),
                     peak_ratio=jnp.asarray(ratio))


def _trap_mean(y):
    return (0.5 * (y[0] + y[-1]) + jnp.sum(y[1:-1])) / (y.shape[0] - 1)


def shape_values(spec: ShapeSpec, beta: Float[Array, " M"]) -> Float[Array, " N1"]:
    """Knot values (mean 1, symmetric, positive, peak <= ``peak_ratio``) from ``beta``."""
    tj = jnp.linspace(0.0, 1.0, spec.n_knots + 1)
    m = jnp.arange(spec.n_basis)
    u = jnp.cos(2 * jnp.pi * m[None, :] * tj[:, None]) @ beta
    s = jax.nn.softplus(u)
    s = s / _trap_mean(s)
    peak = jnp.max(s)
    over = peak > spec.peak_ratio
    gamma = jnp.where(over, (peak - spec.peak_ratio) / jnp.where(over, peak - 1.0, 1.0), 0.0)
    return (1.0 - gamma) * s + gamma


def design_phase(spec: ShapeSpec, beta, rate_rad_s: float) -> Phase:
    """The start phase of the designed shape (alpha >= 0, speed change exactly ``rate``)."""
    a = shape_values(spec, beta) * (rate_rad_s / spec.duration_s)
    edges = jnp.linspace(0.0, spec.duration_s, spec.n_knots + 1)
    h = spec.duration_s / spec.n_knots
    return Phase(edges, a[:-1], jnp.diff(a) / h)


def designed_profile(name: str, move: Move, spec: ShapeSpec, beta) -> Profile:
    """Start and stop with the same designed shape (stop = its deceleration)."""
    ph = design_phase(spec, beta, move.rate_rad_s)
    return Profile(name=name, move=move, start=ph, stop=ph.negated())


def initial_beta(spec: ShapeSpec) -> Float[Array, " M"]:
    """A smooth start: the cosine weights whose shape fits a raised-cosine (Hann) pulse,
    ``1 - 0.95 cos(2 pi t / T)``, by least squares in the softplus argument (its spectrum
    falls as 1/omega^3, where the uniform pulse's falls as 1/omega)."""
    tj = jnp.linspace(0.0, 1.0, spec.n_knots + 1)
    target = 1.0 - 0.95 * jnp.cos(2 * jnp.pi * tj)
    u = jnp.log(jnp.expm1(target))  # softplus^-1
    basis = jnp.cos(2 * jnp.pi * jnp.arange(spec.n_basis)[None, :] * tj[:, None])
    return jnp.linalg.lstsq(basis, u)[0]


@eqx.filter_jit
def _constraint_values(move, start, stop):
    profile = Profile("p", move, start, stop)
    t_on, a_end, off, d_end, _ = profile.times()
    angle, rate, _ = _integrate(jnp, *_alpha_input(profile), jnp.stack([a_end, d_end]))
    return angle, rate, profile.constant_s(), profile.peak_torque_nm()


def check_constraints(profile: Profile) -> dict:
    """Residuals of the move's constraints (SI units), and the limits' margins."""
    angle, rate, const, peak = _constraint_values(profile.move, profile.start, profile.stop)
    if float(const) < 0:
        raise FlightTrainError(
            f"{profile.name}: the ramps turn the telescope further than the move's "
            f"{np.degrees(profile.move.angle_rad):.4g} deg (angle budget "
            f"{np.degrees(float(const) * profile.rate):.4g} deg < 0); shorten --max-extra-s"
        )
    return dict(
        final_angle_error_rad=float(angle[1] - profile.move.angle_rad),
        final_rate_rad_s=float(rate[1]),
        start_rate_error_rad_s=float(rate[0] - profile.rate),
        peak_torque_nm=float(peak),
        max_torque_nm=profile.move.max_torque_nm,
        constant_s=float(const),
    )
