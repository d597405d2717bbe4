r"""Linearisation at rest: modes, damping ratios and the exact linear response.

About the hanging equilibrium ``q = 0`` the equations of motion are
$M_0 \ddot q + C \dot q + K q = B \tau$ with $M_0 = M(0)$, $K = \nabla^2 V(0)$,
$C = k\,\mathbb 1$ (Rayleigh) and $B = \partial Q/\partial\tau$ at rest. In first-order
form $\dot x = A x + G \tau$, $x = (q, \dot q)$; its modes (`undamped_modes`,
`modal_decomposition`, `mode_table`). The exact response to a piecewise-linear torque in
closed form is `flighttrain.solve.closed_form` (``linear_response`` and
``linear_trajectory`` are re-exported here).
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


def __getattr__(name: str):
    """The closed-form responses, re-exported from `flighttrain.solve.closed_form` (which
    imports this module, so they are looked up on first use)."""
    if name in ("linear_response", "linear_trajectory"):
        from .solve import closed_form

        return getattr(closed_form, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
