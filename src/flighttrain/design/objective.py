r"""The design objective, nominal and robust.

For one model (system and torque factor) the objective is, summed over the start and stop
phases, relative to the thesis trapezoid on the same model,
$$J = \sum_{p\in\{\mathrm{start},\mathrm{stop}\}}
\Big(\frac{\widetilde{\mathrm{PP}}^\mathrm{ring}_p}
{\mathrm{PP}^\mathrm{ring}_{p,\mathrm{trap}}}\Big)^2
+ \frac{E_p}{E_{p,\mathrm{trap}}},$$
ring-down P-P (in the smooth form of `residuals`) and residual modal energy of
`flighttrain.design.evaluate` (the energy sees every pitch-coupled mode, the P-P what a
pointing budget sees). The robust objective is the mean of $J$ over draws of the model.

A `Spread` is that set of draws: Rayleigh k uniform in ``[k_lo, 3 k]`` (``k_lo`` = 0 where
the pitch subspace has no undamped free direction, else 1 % of k: with a spherical top
joint k = 0 leaves the free yaw defective, `flighttrain.linear.check_linear_ok`), the
torque factor from the calibration's Laplace draws (`flighttrain.uncertainty`) or 1, and
the pitch-mode frequency scaled by a factor uniform in ``[1 - s, 1 + s]`` through gravity
(every pendulum frequency scales with $\sqrt g$; the mass matrix and the torque map do
not change). Draws are seeded; the nominal model is always the first.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..systems import FlightTrain
from .evaluate import LinearMetrics, linear_metrics
from .profile import Profile

FREQ_SPREAD = 0.2
K_MAX_FACTOR = 3.0


class Spread(eqx.Module):
    """Model draws: ``k`` (N,) N m s, ``factor`` (N,) torque factor, ``freq_scale`` (N,)."""

    k: jax.Array
    factor: jax.Array
    freq_scale: jax.Array

    def __init__(self, k, factor, freq_scale):
        self.k = jnp.asarray(k, float)
        self.factor = jnp.asarray(factor, float)
        self.freq_scale = jnp.asarray(freq_scale, float)

    @property
    def n(self) -> int:
        return int(self.k.shape[0])

    def systems(self, system: FlightTrain) -> FlightTrain:
        """The draws as one batched `FlightTrain` (leading axis N)."""
        g0 = system.g
        return jax.vmap(lambda k, s: system.replace(rayleigh_k=k, g=g0 * s**2))(
            jnp.asarray(self.k), jnp.asarray(self.freq_scale)
        )

    def as_dict(self) -> dict:
        return dict(rayleigh_k=np.asarray(self.k).tolist(),
                    torque_factor=np.asarray(self.factor).tolist(),
                    freq_scale=np.asarray(self.freq_scale).tolist())


def k_floor(system: FlightTrain, coords) -> float:
    yaw = system.yaw_index
    return 0.01 * float(system.rayleigh_k) if (yaw is not None and yaw in coords) else 0.0


def nominal_spread(system: FlightTrain, factor: float = 1.0) -> Spread:
    return Spread(np.asarray([float(system.rayleigh_k)]), np.asarray([factor]), np.ones(1))


def random_spread(
    system: FlightTrain, coords, n: int, factors=None, freq_spread=FREQ_SPREAD, seed: int = 0
) -> Spread:
    """``n`` draws as in the module docstring: the first nominal; the frequency scales of
    the others stratified over the band, ends included (``1 + s linspace(-1, 1, n-1)``, in
    random order), k uniform; ``factors`` (n,) torque factors (default 1)."""
    rng = np.random.default_rng(seed)
    k0 = float(system.rayleigh_k)
    k = rng.uniform(k_floor(system, coords), K_MAX_FACTOR * k0, n)
    s = np.concatenate([[1.0], rng.permutation(1 + freq_spread * np.linspace(-1, 1, n - 1))])
    f = np.ones(n) if factors is None else np.asarray(factors, float)[:n]
    k[0] = k0
    return Spread(k, f, s)


GRID_FREQS = 41


def grid_spread(system: FlightTrain, coords, freq_spread=FREQ_SPREAD, factor=1.0) -> Spread:
    """Where the worst case is reported: 41 frequency scales across the band (1 % steps
    for +/-20 %: a ramp of T s has spectral lobes 1/(T f) apart, 3.6 % for SPB2's 34 s ramp
    and 0.81 Hz mode) x 5 values of k (floor, 0.5, 1, 2, 3 x)."""
    k0 = float(system.rayleigh_k)
    ks = np.asarray([k_floor(system, coords), 0.5 * k0, k0, 2 * k0, K_MAX_FACTOR * k0])
    ss = 1 + freq_spread * np.linspace(-1, 1, GRID_FREQS)
    kk, sss = np.meshgrid(ks, ss, indexing="ij")
    return Spread(kk.reshape(-1), np.full(kk.size, factor), sss.reshape(-1))


def batched_metrics(system, spread: Spread, profile: Profile, coords, window_s) -> LinearMetrics:
    """`linear_metrics` for every draw of ``spread`` (leading axis N); traceable."""
    systems = spread.systems(system)
    fn = lambda sy, f: linear_metrics(sy, profile, coords, window_s, f)  # noqa: E731
    return eqx.filter_vmap(fn)(systems, spread.factor)


@eqx.filter_jit
def _batched_phases(system, spread, move, start, stop, coords, window_s):
    return batched_metrics(system, spread, Profile("p", move, start, stop), coords, window_s)


def batched_metrics_jit(system, spread: Spread, profile: Profile, coords, window_s):
    """`batched_metrics`, compiled once per move and phase shapes (not per profile name)."""
    return _batched_phases(system, spread, profile.move, profile.start, profile.stop,
                           tuple(coords), float(window_s))


def residuals(metrics: LinearMetrics, reference: LinearMetrics):
    """The objective as a residual vector, (N, R) per draw, ``sum r^2 = J``.

    The ring-down term is the smooth form of the P-P ratio: the window's pitch about its
    mean over the trapezoid's P-P, scaled by sqrt(8 / N_WINDOW) (for a sinusoid filling the
    window, its sum of squares is (P-P / P-P_trap)^2). The energy term is the root of
    `flighttrain.design.evaluate.residual_energy` over sqrt(2 E_trap).
    """
    n_win = metrics.ring_pitch.shape[-1]
    centred = metrics.ring_pitch - jnp.mean(metrics.ring_pitch, axis=-1, keepdims=True)
    r_pp = centred * jnp.sqrt(8.0 / n_win) / reference.ring_pp[..., None]
    r_en = metrics.energy_root / jnp.sqrt(2 * reference.energy)[..., None]
    n = metrics.ring_pitch.shape[0]
    return jnp.concatenate([r_pp.reshape(n, -1), r_en.reshape(n, -1)], axis=-1)


def objective_terms(metrics: LinearMetrics, reference: LinearMetrics):
    """J per draw (N,)."""
    return jnp.sum(residuals(metrics, reference) ** 2, axis=-1)


#: the robust objective is the power mean (mean J^q)^(1/q) over draws: q = 1 is the plain
#: average; q = 2 leans on the worst draws (towards the minimax an EI shaper solves)
POWER = 2.0


def log_power_mean(j, power: float = POWER):
    """log of the power mean of the per-draw objectives ``j`` (N,)."""
    return jnp.log(jnp.mean(j**power)) / power


def log_objective(metrics: LinearMetrics, reference: LinearMetrics, power: float = POWER):
    """log of the power mean of J over draws (what the Adam stage minimises)."""
    return log_power_mean(objective_terms(metrics, reference), power)
