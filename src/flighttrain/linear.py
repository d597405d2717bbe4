r"""Linearisation at rest: modes, damping ratios and the exact linear response.

About the hanging equilibrium ``q = 0`` the equations of motion are
$M_0 \ddot q + C \dot q + K q = B \tau$ with $M_0 = M(0)$, $K = \nabla^2 V(0)$,
$C = k\,\mathbb 1$ (Rayleigh) and $B = \partial Q/\partial\tau$ at rest. In first-order
form $\dot x = A x + G \tau$, $x = (q, \dot q)$. For a piecewise-constant torque the
response is exact in closed form: with $A = V \Lambda V^{-1}$ and modal state
$z = V^{-1} x$, over a segment starting at $t_i$

$$z(t) = e^{\Lambda (t - t_i)} z_i + \frac{e^{\Lambda (t-t_i)} - 1}{\Lambda}\, V^{-1} G \tau_i .$$

Responses of ~1e-4 rad make this almost exact for the nonlinear system too (the tests
check it against the diffrax solve).
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .errors import FlightTrainError
from .lagrangian import generalized_torque, mass_matrix, potential_energy
from .systems import FlightTrain
from .torque import Scenario
from .trajectory import Trajectory, window_times


class LinearModel(eqx.Module):
    """``M0 qddot + C qdot + K q = B tau`` about rest; shapes ``(n, n)`` and ``(n, 3)``."""

    mass: Float[Array, "n n"]  # kg m^2
    stiffness: Float[Array, "n n"]  # N m / rad
    damping: Float[Array, "n n"]  # N m s / rad
    torque_map: Float[Array, "n 3"]  # rad^-1: generalised force per unit body torque

    @property
    def n_dof(self) -> int:
        return self.mass.shape[0]

    def state_matrices(self) -> tuple[Float[Array, "2n 2n"], Float[Array, "2n 3"]]:
        """``(A, G)`` of ``xdot = A x + G tau`` with ``x = (q, qdot)``."""
        n = self.n_dof
        m_inv_k = jnp.linalg.solve(self.mass, self.stiffness)
        m_inv_c = jnp.linalg.solve(self.mass, self.damping)
        m_inv_b = jnp.linalg.solve(self.mass, self.torque_map)
        a = jnp.block([[jnp.zeros((n, n)), jnp.eye(n)], [-m_inv_k, -m_inv_c]])
        g = jnp.concatenate([jnp.zeros((n, 3)), m_inv_b], axis=0)
        return a, g


def linearise(system: FlightTrain, mode: str = "exact") -> LinearModel:
    """The linear model of ``system`` about rest, all matrices by autodiff.

    Jitted (one compiled program per system structure and ``mode``; inlined when called
    inside another trace): run eagerly it was ~250 separate XLA compilations. The
    arguments reach the jitted function positionally, so ``linearise(s)`` and
    ``linearise(s, "exact")`` share one program (jit keys on how arguments are passed)."""
    return _linearise_jit(system, mode)


@eqx.filter_jit
def _linearise_jit(system: FlightTrain, mode: str) -> LinearModel:
    q0 = jnp.zeros(system.n_dof)
    mass = mass_matrix(system, q0, mode)
    stiffness = jax.hessian(lambda q: potential_energy(system, q))(q0)
    torque_map = jax.jacfwd(lambda tau: generalized_torque(system, q0, tau, mode))(jnp.zeros(3))
    return LinearModel(
        mass=mass,
        stiffness=stiffness,
        damping=system.rayleigh_k * jnp.eye(system.n_dof),
        torque_map=torque_map,
    )


@eqx.filter_jit
def undamped_modes(lin: LinearModel):
    """Undamped modes: ``K phi = omega^2 M0 phi`` (jitted: one program per size; run
    eagerly its dozen ops compiled one by one, ~0.7 s per call).

    **Returns:** ``(omega, shapes)``: angular frequencies (rad/s, ascending; zero for a
    direction without restoring force, such as the shared yaw) and mass-normalised
    shapes as columns, ``shapes.T @ M0 @ shapes = 1``.
    """
    chol = jnp.linalg.cholesky(lin.mass)
    l_inv = jax.scipy.linalg.solve_triangular(chol, jnp.eye(lin.n_dof), lower=True)
    sym = l_inv @ lin.stiffness @ l_inv.T
    sym = 0.5 * (sym + sym.T)
    w2, vecs = jnp.linalg.eigh(sym)
    shapes = l_inv.T @ vecs
    return jnp.sqrt(jnp.clip(w2, 0.0)), shapes


def dominant_pitch_mode(system: FlightTrain, mode: str = "exact", lin: LinearModel | None = None):
    """The mode that dominates the payload pitch response to a pitch torque.

    Ranks the oscillating undamped modes by their share of the static pitch response to
    a unit body-y torque, ``|phi_pitch (phi . b_pitch)| / omega^2``, and returns
    ``(index, omega)`` of the largest (rad/s). Its period ``2 pi / omega`` is the window
    of the start and stop peak-to-peak metrics.
    """
    lin = linearise(system, mode) if lin is None else lin
    omega, shapes = undamped_modes(lin)
    b_pitch = lin.torque_map[:, 1]
    share = jnp.abs(shapes[system.pitch_index] * (shapes.T @ b_pitch))
    osc = omega > 1e-6 * jnp.max(omega)
    share = jnp.where(osc, share / jnp.where(osc, omega, 1.0) ** 2, -1.0)
    idx = jnp.argmax(share)
    return idx, omega[idx]


def dominant_pitch_period(system: FlightTrain, mode: str = "exact") -> Float[Array, ""]:
    """Damped period (s) of `dominant_pitch_mode`: ``2 pi / Im(lam)`` of the damped
    eigenvalue nearest to its undamped ``i omega``. (Computed by the compiled program of
    `mode_table`, so a command that needs both compiles once.)"""
    return _mode_data(system, mode).period_s


def modal_decomposition(lin: LinearModel):
    """Eigen-decomposition of the damped state matrix.

    **Returns:** ``(lam, vecs, vecs_inv, g_modal)``, complex, with ``A = V diag(lam) V^-1``
    and ``g_modal = V^-1 G``. Eigenvector derivatives are enabled (the damped eigenvalues
    of a flight train are distinct).
    """
    a, g = lin.state_matrices()
    lam, vecs = jax.lax.linalg.eig(
        a,
        compute_left_eigenvectors=False,
        compute_right_eigenvectors=True,
        enable_eigvec_derivs=True,
    )
    vecs_inv = jnp.linalg.inv(vecs)
    return lam, vecs, vecs_inv, vecs_inv @ g.astype(vecs.dtype)


def _phi1(lam, dt):
    """``(exp(lam dt) - 1) / lam``, stable as ``lam dt -> 0`` (series below 1e-3)."""
    x = lam * dt
    small = jnp.abs(x) < 1e-3
    safe_lam = jnp.where(small, 1.0, lam)
    direct = (jnp.exp(jnp.where(small, 0.0, x)) - 1.0) / safe_lam
    series = dt * (1.0 + x / 2 + x**2 / 6 + x**3 / 24)
    return jnp.where(small, series, direct)


def _modal_setup(lin: LinearModel, scenario: Scenario, y0):
    """Modal decomposition and the modal state at every segment start.

    **Returns:** ``(lam, vecs, z_starts, forcing, edges)`` with ``z_starts`` (n_seg, 2n)
    the modal state at each segment's start and ``forcing`` (n_seg, 2n) ``V^-1 G tau``.
    """
    n = lin.n_dof
    lam, vecs, vecs_inv, g_modal = modal_decomposition(lin)
    edges = scenario.edges()
    torques = scenario.torques()
    if y0 is None:
        x0 = jnp.zeros(2 * n)
    else:
        x0 = jnp.concatenate([jnp.asarray(y0[0]), jnp.asarray(y0[1])])
    z0 = vecs_inv @ x0.astype(vecs.dtype)
    forcing = torques.astype(vecs.dtype) @ g_modal.T  # (n_seg, 2n)
    durations = jnp.diff(edges)

    def advance(z, inputs):
        dt, f = inputs
        z_next = jnp.exp(lam * dt) * z + _phi1(lam, dt) * f
        return z_next, z

    _, z_starts = jax.lax.scan(advance, z0, (durations, forcing))
    return lam, vecs, z_starts, forcing, edges


def _modal_states(lam, z_starts, forcing, edges, ts):
    """Modal states ``z`` (N, 2n) at times ``ts`` (s): one complex exponential per time
    and mode (``exp(lam dt)`` is shared by the free response and `_phi1`)."""
    n_seg = z_starts.shape[0]
    seg = jnp.searchsorted(edges, ts, side="right", method="scan") - 1
    seg = jnp.clip(seg, 0, n_seg - 1)
    dt = (ts - edges[seg])[:, None]
    x = lam * dt
    e = jnp.exp(x)
    small = jnp.abs(x) < 1e-3
    # _phi1(lam, dt) with exp(lam dt) computed once (same values)
    phi1 = jnp.where(
        small, dt * (1.0 + x / 2 + x**2 / 6 + x**3 / 24), (e - 1.0) / jnp.where(small, 1.0, lam)
    )
    return e * z_starts[seg] + phi1 * forcing[seg]


def linear_response(
    system: FlightTrain,
    scenario: Scenario,
    ts: Float[Array, " N"],
    y0: tuple[Float[Array, " n"], Float[Array, " n"]] | None = None,
    mode: str = "exact",
    lin: LinearModel | None = None,
):
    """Exact response of the linearised system at times ``ts`` (s, any order).

    **Returns:** ``(q, qdot)`` of shape ``(N, n)`` (rad, rad/s).
    """
    lin = linearise(system, mode) if lin is None else lin
    n = lin.n_dof
    lam, vecs, z_starts, forcing, edges = _modal_setup(lin, scenario, y0)
    z = _modal_states(lam, z_starts, forcing, edges, jnp.asarray(ts, dtype=float))
    x = jnp.real(z @ vecs.T)
    return x[:, :n], x[:, n:]


def linear_trajectory(
    system: FlightTrain,
    scenario: Scenario,
    ts: Float[Array, " N"],
    y0=None,
    mode: str = "exact",
    window_s=None,
) -> Trajectory:
    """The exact linear response as a `Trajectory` (with the P-P windows), so the
    metrics of `flighttrain.trajectory` apply unchanged. Closed form, no ODE solver."""
    lin = linearise(system, mode)
    if window_s is None:
        window_s = dominant_pitch_period(system, mode)
    win_t = window_times(scenario, window_s)
    ts = jnp.asarray(ts, dtype=float)
    n = lin.n_dof
    lam, vecs, z_starts, forcing, edges = _modal_setup(lin, scenario, y0)
    x = jnp.real(_modal_states(lam, z_starts, forcing, edges, ts) @ vecs.T)
    # the windows need the pitch only
    z_win = _modal_states(lam, z_starts, forcing, edges, win_t.reshape(-1))
    window_pitch = jnp.real(z_win @ vecs[system.pitch_index])
    zero = jnp.zeros((), dtype=jnp.int32)
    return Trajectory(
        t=ts,
        q=x[:, :n],
        qdot=x[:, n:],
        window_t=win_t,
        window_pitch=window_pitch.reshape(win_t.shape),
        num_steps=zero,
        num_rejected=zero,
        result=zero,
        pitch_index=system.pitch_index,
        roll_index=system.roll_index,
        yaw_index=system.yaw_index,
    )


class _ModeData(NamedTuple):
    omega: Array  # (n,) rad/s, undamped, ascending
    shapes: Array  # (n, n) mass-normalised undamped shapes (columns)
    lam: Array  # (2n,) complex damped eigenvalues (of the modal decomposition), 1/s
    dominant: Array  # () index of the dominant pitch mode
    period_s: Array  # () damped period of the dominant pitch mode, s


@eqx.filter_jit
def _mode_data(system: FlightTrain, mode: str) -> _ModeData:
    """What `mode_table` and `dominant_pitch_period` need, in one compiled program (inside
    another trace the unused outputs are dropped)."""
    lin = linearise(system, mode)
    omega, shapes = undamped_modes(lin)
    lam, *_ = modal_decomposition(lin)
    dom_idx, dom_omega = dominant_pitch_mode(system, mode, lin)
    a, _ = lin.state_matrices()
    lam_all = jnp.linalg.eigvals(a)
    nearest = lam_all[jnp.argmin(jnp.abs(lam_all - 1j * dom_omega))]
    return _ModeData(omega, shapes, lam, dom_idx, 2 * jnp.pi / jnp.abs(jnp.imag(nearest)))


def mode_table(system: FlightTrain, mode: str = "exact") -> list[dict]:
    """One row per mode: frequency (Hz), period (s), damping ratio, shape and pitch share.

    Frequencies and shapes are the undamped ones; the damping ratio is that of the
    matching damped eigenvalue, ``-Re(lam)/|lam|``. A direction with no restoring force
    (the shared yaw) is reported with frequency 0 and its damping time constant.
    """
    data = _mode_data(system, mode)
    omega, shapes, lam, dom_idx = (np.asarray(x) for x in data[:4])
    names = system.coordinate_names
    rows = []
    zero = 1e-6 * omega.max()
    for i in range(len(omega)):
        shape = shapes[:, i] / np.max(np.abs(shapes[:, i]))
        if omega[i] > zero:
            cand = lam[lam.imag > 0]
            nearest = cand[np.argmin(np.abs(cand.imag - omega[i]))] if len(cand) else np.nan
            zeta = float(-nearest.real / abs(nearest))
            row = dict(
                mode=i + 1,
                frequency_hz=float(omega[i] / (2 * np.pi)),
                period_s=float(2 * np.pi / omega[i]),
                damping_ratio=zeta,
                time_constant_s=float(1 / (zeta * omega[i])) if zeta > 0 else float("inf"),
            )
        else:
            real = lam[np.abs(lam.imag) < 1e-12].real
            slow = real[real < -1e-12]
            tau = float(-1 / slow.max()) if len(slow) else float("inf")
            row = dict(
                mode=i + 1,
                frequency_hz=0.0,
                period_s=float("inf"),
                damping_ratio=1.0,
                time_constant_s=tau,
            )
        row["dominant_coordinate"] = names[int(np.argmax(np.abs(shape)))]
        row["shape"] = {nm: float(v) for nm, v in zip(names, shape)}
        row["dominant_pitch_mode"] = bool(i == int(dom_idx))
        rows.append(row)
    return rows


def check_linear_ok(system: FlightTrain) -> None:
    """Raise if the linear response is undefined: an undamped direction with no restoring
    force (k = 0 with a spherical top joint gives a defective eigenvalue 0)."""
    if float(system.rayleigh_k) <= 0 and system.yaw_index is not None:
        raise FlightTrainError(
            f"{system.name}: linear response needs rayleigh_k > 0 when the top joint is "
            "spherical (the undamped free yaw is not diagonalisable); use the nonlinear solve"
        )
