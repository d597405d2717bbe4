r"""The payload's response to a slew profile: P-P windows and residual modal energy, by the
exact linear engine (for the search) and the nonlinear diffrax solve (for the check).

Windows, each one damped period $P$ of the dominant pitch mode long (401 samples, the
P-P of `flighttrain.trajectory.window_pp`):

- *ring-down* P-P: the window right after a phase ends (start: after the speed is reached;
  stop: after the telescope is at rest). This is the swing the move leaves behind, the
  quantity an input shaper removes;
- *phase* P-P: from the phase's start to one period after its end (for the trapezoid this
  is the thesis's start/stop P-P window, stretched by the 0.5 s ramp). It also holds the
  quasi-static deflection while the drive pushes, which no profile can remove: it scales
  with the mean torque, i.e. with 1/ramp time.

Residual modal energy at a phase's end: the energy $\tfrac12\dot q^\top M_0\dot q +
\tfrac12 q^\top K q$ (J) of the oscillating modes of the pitch-coupled coordinates, about
the static deflection of the torque that follows (`flighttrain.forward.pitch_subspace`):
every pitch-coupled mode at once, roll modes included where the inertia couples them.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..drive import Input
from ..linear import linearise, modal_decomposition, mode_table
from ..solve.closed_form import LinearModelView, linear_pitch, pitch_subspace, segment_starts
from ..solve.ode import SolverConfig, diffrax_pitch
from ..systems import FlightTrain
from ..trajectory import N_WINDOW, window_pp
from .profile import Profile

#: the nonlinear check resolves residuals nine orders below the trapezoid's swing
CHECK_CONFIG = SolverConfig(rtol=1e-11, atol=1e-15)


@dataclasses.dataclass(frozen=True)
class Modes:
    """What the design needs of the linear modes: ``coords`` (static, pitch subspace),
    dominant pitch mode ``omega`` (rad/s, undamped), ``zeta``, damped ``period_s``; the
    slowest and fastest oscillating pitch-coupled periods (s)."""

    coords: tuple[int, ...]
    omega: float
    zeta: float
    period_s: float
    slowest_period_s: float
    fastest_period_s: float
    table: tuple[dict, ...]


def modes_of(system: FlightTrain) -> Modes:
    rows = mode_table(system)
    coords = pitch_subspace(system)
    dom = next(r for r in rows if r["dominant_pitch_mode"])
    osc = [r for r in rows if r["frequency_hz"] > 0]
    omega = 2 * np.pi * dom["frequency_hz"]
    zeta = dom["damping_ratio"]
    return Modes(
        coords=coords,
        omega=float(omega),
        zeta=float(zeta),
        period_s=float(2 * np.pi / (omega * np.sqrt(1 - zeta**2))),
        slowest_period_s=max(r["period_s"] for r in osc),
        fastest_period_s=min(r["period_s"] for r in osc),
        table=tuple(rows),
    )


def window_times(profile: Profile, window_s) -> tuple[jax.Array, jax.Array]:
    """``(ring, phase)`` sample times (2, N_WINDOW) s: rows start, stop."""
    t_on, a_end, off, d_end, _ = profile.times()
    frac = jnp.linspace(0.0, 1.0, N_WINDOW)
    ring = jnp.stack([a_end + window_s * frac, d_end + window_s * frac])
    phase = jnp.stack([
        t_on + (a_end - t_on + window_s) * frac, off + (d_end - off + window_s) * frac
    ])
    return ring, phase


def scaled(inp: Input, factor) -> Input:
    return Input(edges=inp.edges, value=inp.value * factor, slope=inp.slope * factor)


def _sqrt_psd(h):
    w, v = jnp.linalg.eigh(0.5 * (h + h.T))
    return (v * jnp.sqrt(jnp.clip(w, 0.0))) @ v.T


def residual_energy(system: FlightTrain, inp: Input, ends: tuple[int, ...], coords):
    """Residual modal energy at the start of the segments ``ends`` (static indices):
    ``(energy (E,) J, root (E, 2m))`` with ``|root|^2 = 2 energy``
    (``root = H^{1/2} dx``, ``H = diag(K, M0)``, ``dx`` the oscillating part of the state)."""
    lin = linearise(system)
    idx = jnp.asarray(coords)
    lam, vecs, vecs_inv, g_modal = modal_decomposition(LinearModelView(lin, idx))
    m = len(coords)
    z_starts, f_val, _ = segment_starts(lam, g_modal, inp, jnp.zeros(2 * m, vecs.dtype))
    osc = jnp.abs(jnp.imag(lam)) > 1e-9
    zero = jnp.zeros((m, m))
    h = jnp.block([[lin.stiffness[idx][:, idx], zero], [zero, lin.mass[idx][:, idx]]])
    h_root = _sqrt_psd(h)
    roots = []
    for j in ends:
        dz = jnp.where(osc, z_starts[j] + f_val[j] / jnp.where(osc, lam, 1.0), 0.0)
        roots.append(h_root @ jnp.real(vecs @ dz))
    root = jnp.stack(roots)
    return 0.5 * jnp.sum(root**2, axis=-1), root


class LinearMetrics(eqx.Module):
    """Linear-engine metrics, rows (start, stop): ``ring_pp``, ``phase_pp`` (2,) rad;
    ``ring_pitch`` (2, N_WINDOW) rad, the ring-down windows; ``energy`` (2,) J and its
    root (2, 2m) (`residual_energy`)."""

    ring_pp: jax.Array
    phase_pp: jax.Array
    ring_pitch: jax.Array
    energy: jax.Array
    energy_root: jax.Array


def linear_metrics(system, profile: Profile, coords, window_s, factor=1.0) -> LinearMetrics:
    """`LinearMetrics` of ``profile`` on ``system`` with the torque times ``factor``."""
    inp = scaled(profile.to_input(), factor)
    ring, phase = window_times(profile, window_s)
    ts = jnp.concatenate([ring.reshape(-1), phase.reshape(-1)])
    pitch = linear_pitch(system, inp, ts, coords=coords).reshape(4, N_WINDOW)
    pp = window_pp(pitch)
    energy, root = residual_energy(system, inp, profile.end_indices(), coords)
    return LinearMetrics(ring_pp=pp[:2], phase_pp=pp[2:], ring_pitch=pitch[:2], energy=energy,
                         energy_root=root)


def dense_times(profile: Profile, step_s: float, coarse_s: float = 1.0,
                span_s: float = 0.0) -> np.ndarray:
    """Output grid (s): ``step_s`` around both phases and their ring-down (at least
    ``span_s`` from each ramp's start), ``coarse_s`` through the constant-speed phase."""
    t_on, a_end, off, d_end, t_end = (float(x) for x in profile.times())
    pad = max(2.0, 0.02 * (t_end - d_end))
    near = lambda a, b: np.arange(max(a, 0.0), min(b, t_end), step_s)  # noqa: E731
    ts = np.concatenate([
        np.arange(0.0, t_end, coarse_s), near(t_on - pad, max(a_end + 10 * pad, t_on + span_s)),
        near(off - pad, t_end), [t_end],
    ])
    return np.unique(ts)


@dataclasses.dataclass(frozen=True)
class Response:
    """A profile's nonlinear response: ``t`` (N,) s and ``pitch_rad`` (N,), the ring-down
    and phase P-P (rad, (start, stop)), max |pitch| (rad), and the solver's result code."""

    t: np.ndarray
    pitch_rad: np.ndarray
    ring_pp: np.ndarray
    phase_pp: np.ndarray
    max_abs: float
    result: int


@eqx.filter_jit
def _nonlinear(system, inputs, ts, config):
    """`diffrax_pitch` of every input of the stacked ``inputs`` at its row of ``ts``."""
    return eqx.filter_vmap(lambda inp, t: diffrax_pitch(system, inp, t, config=config))(
        inputs, ts)


def _padded_times(ts: np.ndarray, size: int) -> np.ndarray:
    """``ts`` repeated at its end up to ``size`` samples (one compilation per size class)."""
    return np.concatenate([ts, np.full(size - ts.shape[0], ts[-1])])


def nonlinear_responses(
    system, profiles, window_s, step_s: float, factor=1.0, config=CHECK_CONFIG,
    span_s: float = 0.0,
) -> list[Response]:
    """The nonlinear diffrax solves (`flighttrain.forward.diffrax_pitch`) of ``profiles``
    (padded to one segment count, `Profile.padded`), in one vmapped batch: each solve
    keeps its own adaptive steps, and the batch runs the few-dof equations' small
    operations once per step for all of them (six SPB2 profiles: one call instead of
    six)."""
    dense = [dense_times(p, step_s, span_s=span_s) for p in profiles]
    size = int(2 ** np.ceil(np.log2(max(d.shape[0] for d in dense))))
    ts = []
    for p, d in zip(profiles, dense):
        ring, phase = window_times(p, window_s)
        ts.append(np.concatenate([_padded_times(d, size), np.asarray(ring).reshape(-1),
                                  np.asarray(phase).reshape(-1)]))
    inputs = [scaled(p.to_input(), factor) for p in profiles]
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *inputs)
    pitch, result = _nonlinear(system, stacked, jnp.asarray(np.stack(ts)), config)
    pitch, result = np.asarray(pitch), np.asarray(result)
    return [_response(d, np.concatenate([pitch[i, : d.shape[0]], pitch[i, size:]]), result[i])
            for i, d in enumerate(dense)]


def _response(dense: np.ndarray, pitch: np.ndarray, result) -> Response:
    """A `Response` from the pitch at the ``dense`` times followed by the four windows."""
    n = dense.shape[0]
    pp = np.asarray(window_pp(jnp.asarray(pitch[n:].reshape(4, N_WINDOW))))
    return Response(
        t=dense,
        pitch_rad=pitch[:n],
        ring_pp=pp[:2],
        phase_pp=pp[2:],
        max_abs=float(np.max(np.abs(pitch))),
        result=int(result),
    )
