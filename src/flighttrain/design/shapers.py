r"""Baseline profiles: the thesis trapezoid, ZV / ZVD / EI input shapers applied to it, and
a jerk-limited S-curve.

An input shaper is a sequence of impulses $(A_i, t_i)$, $\sum A_i = 1$, convolved with
the command (here the trapezoid's 0.5 s acceleration pulse). Its residual vibration on a
mode of angular frequency $\omega$ and damping ratio $\zeta$, relative to the unshaped
command, is (Singer and Seering 1990; Singhose et al. 1994)
$$V(\omega,\zeta) = e^{-\zeta\omega t_n}\sqrt{C^2 + S^2},\quad
C = \sum_i A_i e^{\zeta\omega t_i}\cos(\omega_d t_i),\;
S = \sum_i A_i e^{\zeta\omega t_i}\sin(\omega_d t_i),$$
$\omega_d = \omega\sqrt{1-\zeta^2}$. With $K = e^{-\zeta\pi/\sqrt{1-\zeta^2}}$ and the
damped period $T_d = 2\pi/\omega_d$:

- ZV: $A = (1, K)/(1+K)$ at $(0, T_d/2)$: $V = 0$ at the design frequency;
- ZVD: $A = (1, 2K, K^2)/(1+K)^2$ at $(0, T_d/2, T_d)$: also $\partial V/\partial\omega=0$;
- EI (extra-insensitive, Singhose et al. 1994; undamped amplitudes, used at $T_d$):
  $A = ((1+V_\mathrm{tol})/4, (1-V_\mathrm{tol})/2, (1+V_\mathrm{tol})/4)$ at
  $(0, T_d/2, T_d)$: $V = V_\mathrm{tol}$ (5 %) at the design frequency and zero at two
  frequencies either side, a wider band below $V_\mathrm{tol}$ than ZVD's.
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from .move import TRAPEZOID_RAMP_S, Move
from .profile import Phase, Profile, constant_phase

EI_TOLERANCE = 0.05


@dataclasses.dataclass(frozen=True)
class Shaper:
    """Impulse amplitudes (sum 1) and times (s, from 0) of an input shaper."""

    name: str
    amplitudes: tuple[float, ...]
    times_s: tuple[float, ...]

    def __post_init__(self):
        if abs(sum(self.amplitudes) - 1.0) > 1e-12 or len(self.amplitudes) != len(self.times_s):
            raise ValueError(f"shaper {self.name}: amplitudes must sum to 1, one per time")

    @property
    def duration_s(self) -> float:
        return self.times_s[-1]


def _k_td(omega: float, zeta: float) -> tuple[float, float]:
    root = math.sqrt(1.0 - zeta**2)
    return math.exp(-zeta * math.pi / root), 2 * math.pi / (omega * root)


def zv(omega: float, zeta: float = 0.0) -> Shaper:
    """Zero-vibration shaper for angular frequency ``omega`` (rad/s), damping ratio ``zeta``."""
    k, td = _k_td(omega, zeta)
    return Shaper("zv", (1 / (1 + k), k / (1 + k)), (0.0, td / 2))


def zvd(omega: float, zeta: float = 0.0) -> Shaper:
    """Zero-vibration-and-derivative shaper."""
    k, td = _k_td(omega, zeta)
    d = (1 + k) ** 2
    return Shaper("zvd", (1 / d, 2 * k / d, k**2 / d), (0.0, td / 2, td))


def ei(omega: float, zeta: float = 0.0, tolerance: float = EI_TOLERANCE) -> Shaper:
    """Extra-insensitive shaper (residual ``tolerance`` at the design frequency)."""
    _, td = _k_td(omega, zeta)
    v = tolerance
    return Shaper("ei", ((1 + v) / 4, (1 - v) / 2, (1 + v) / 4), (0.0, td / 2, td))


def residual_vibration(shaper: Shaper, omega, zeta=0.0):
    """$V(\\omega, \\zeta)$ of the module docstring (array ``omega`` in rad/s)."""
    a = jnp.asarray(shaper.amplitudes)
    t = jnp.asarray(shaper.times_s)
    omega = jnp.asarray(omega, float)[..., None]
    wd = omega * jnp.sqrt(1.0 - zeta**2)
    grow = a * jnp.exp(zeta * omega * t)
    c = jnp.sum(grow * jnp.cos(wd * t), axis=-1)
    s = jnp.sum(grow * jnp.sin(wd * t), axis=-1)
    return jnp.exp(-zeta * omega[..., 0] * t[-1]) * jnp.sqrt(c**2 + s**2)


def shaped_pulse(shaper: Shaper, pulse_s: float, alpha: float) -> Phase:
    """A rectangular acceleration pulse (``alpha`` rad/s^2 for ``pulse_s`` s) convolved with
    ``shaper``: piecewise constant on the sorted pulse edges."""
    starts = np.asarray(shaper.times_s)
    amps = np.asarray(shaper.amplitudes)
    edges = np.unique(np.concatenate([starts, starts + pulse_s]))
    mid = 0.5 * (edges[:-1] + edges[1:])
    on = (mid[:, None] >= starts[None]) & (mid[:, None] < starts[None] + pulse_s)
    value = alpha * (on * amps[None]).sum(axis=1)
    return Phase(jnp.asarray(edges), jnp.asarray(value), jnp.zeros(len(value)))


def trapezoid(move: Move) -> Profile:
    """The thesis's move: 0.5 s of constant acceleration at each end."""
    a = move.rate_rad_s / TRAPEZOID_RAMP_S
    ph = constant_phase(TRAPEZOID_RAMP_S, a)
    return Profile(name="trapezoid", move=move, start=ph, stop=ph.negated())


def shaped_trapezoid(move: Move, shaper: Shaper) -> Profile:
    """The trapezoid with both ramps convolved with ``shaper``."""
    ph = shaped_pulse(shaper, TRAPEZOID_RAMP_S, move.rate_rad_s / TRAPEZOID_RAMP_S)
    return Profile(name=shaper.name, move=move, start=ph, stop=ph.negated())


def scurve(move: Move, ramp_s: float) -> Profile:
    """Jerk-limited S-curve: each ramp of ``ramp_s`` s rises linearly in acceleration for a
    third, holds for a third, falls for a third (peak 1.5 x the mean acceleration)."""
    h = ramp_s / 3
    peak = 1.5 * move.rate_rad_s / ramp_s
    edges = jnp.asarray([0.0, h, 2 * h, ramp_s])
    ph = Phase(edges, jnp.asarray([0.0, peak, peak]), jnp.asarray([peak / h, 0.0, -peak / h]))
    return Profile(name="scurve", move=move, start=ph, stop=ph.negated())
