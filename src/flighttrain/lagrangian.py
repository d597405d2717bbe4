r"""Energies and equations of motion of a `FlightTrain`, derived by autodiff.

Two kinetic energies are offered (``mode``):

- ``"exact"`` (default): the rigid-body energy
  $T = \sum_i \tfrac12 m_i |v_i|^2 + \tfrac12 \omega^\top I_{com}\, \omega$ with the
  payload's true body angular velocity $\omega = \mathrm{vee}(R^\top \dot R)$.
- ``"thesis"``: Listing A.1's energy, which approximates $\omega$ by
  $(\dot\phi_n, \dot\theta_n, \dot\psi_1)$ and uses the parallel-axis-shifted inertia
  $I_{com} + M (|r|^2 E - r r^\top)$ *while also* keeping the translational energy of
  the payload COM, so $M d^2$ is counted twice (eq. 3.18: $I + 2 L^2 m$).

$V = \sum_i m_i g z_i$, Rayleigh $\mathcal R = \tfrac k2 \sum_i \dot q_i^2$. The equations
of motion are

$$M(q)\ddot q = -c(q, \dot q) - \partial V/\partial q - k \dot q + Q,$$

with $M = \sum_i m_i J_i^\top J_i + J_\omega^\top I J_\omega$ from one `jax.jacfwd` of the
forward kinematics, $c$ the velocity-dependent (Coriolis and centrifugal) forces from the
derivatives of $M$, and $Q = J_\omega^\top \tau$ the generalised force of a torque
$\tau$ on the payload (body frame). `mass_matrix_reference` is the plain
``jax.hessian`` of $T$ in $\dot q$, kept to check the fast form.

Torques are body-frame vectors ``(tau_x, tau_y, tau_z) = (roll, pitch, yaw)`` in N m.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .kinematics import chain_positions, split_coordinates, vee
from .systems import FlightTrain

MODES = ("exact", "thesis")


def _check_mode(mode: str) -> None:
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")


def positions(system: FlightTrain, q: Float[Array, " n"]):
    """Point-mass and payload-COM positions (m, inertial) and the payload rotation."""
    return chain_positions(system.joint_types, system.arm_lengths, system.com_offset, q)


def _selection(system: FlightTrain) -> Float[Array, "3 n"]:
    """Thesis mode's omega ~ (phi_n_dot, tht_n_dot, psi_1_dot) as a constant matrix."""
    sel = jnp.zeros((3, system.n_dof))
    sel = sel.at[0, system.roll_index].set(1.0)
    sel = sel.at[1, system.pitch_index].set(1.0)
    if system.yaw_index is not None:
        sel = sel.at[2, system.yaw_index].set(1.0)
    return sel


def rotational_inertia(system: FlightTrain, mode: str = "exact") -> Float[Array, "3 3"]:
    """The inertia (kg m^2) in the payload's rotational kinetic energy.

    ``exact``: about the COM. ``thesis``: shifted by the parallel-axis theorem to the
    pivot (Listing A.1, eq. 3.16) with the system's ``thesis_pat_vector``.
    """
    _check_mode(mode)
    if mode == "exact":
        return system.inertia_com
    r = system.thesis_pat_vector
    return system.inertia_com + system.payload_mass * (jnp.dot(r, r) * jnp.eye(3) - jnp.outer(r, r))


def jacobians(system: FlightTrain, q: Float[Array, " n"], mode: str = "exact"):
    """Translational and angular-velocity Jacobians at ``q``.

    **Returns:** ``(J_p, J_w)`` with ``J_p`` of shape ``(n_pts, 3, n)`` (m/rad), the
    Jacobian of every point mass and the payload COM, and ``J_w`` of shape ``(3, n)``
    mapping ``qdot`` to the payload's body angular velocity (exact) or to thesis mode's
    approximation of it.
    """
    _check_mode(mode)

    def kin(q):
        out = positions(system, q)
        return out, out

    (j_pts, d_rot), (_, rot) = jax.jacfwd(kin, has_aux=True)(q)
    if mode == "exact":
        # omega = vee(R^T dR/dt) = sum_k vee(R^T dR/dq_k) qdot_k
        rt_dr = jnp.einsum("ji,jkl->ikl", rot, d_rot)
        j_w = jnp.stack([rt_dr[2, 1], rt_dr[0, 2], rt_dr[1, 0]])
    else:
        j_w = _selection(system)
    return j_pts, j_w


def mass_matrix(system: FlightTrain, q: Float[Array, " n"], mode: str = "exact"):
    """``M(q) = sum_i m_i J_i^T J_i + J_w^T I J_w`` (kg m^2), shape ``(n, n)``."""
    j_pts, j_w = jacobians(system, q, mode)
    inertia = rotational_inertia(system, mode)
    m_trans = jnp.einsum("p,pai,paj->ij", system.masses, j_pts, j_pts)
    return m_trans + j_w.T @ inertia @ j_w


def angular_velocity(system: FlightTrain, q, qdot, mode: str = "exact") -> Float[Array, "3"]:
    """Payload body angular velocity (rad/s); thesis mode returns its approximation."""
    _check_mode(mode)
    if mode == "thesis":
        return _selection(system) @ qdot
    _, rot = positions(system, q)
    _, rot_dot = jax.jvp(lambda q: positions(system, q)[1], (q,), (qdot,))
    return vee(rot.T @ rot_dot)


def kinetic_energy(system: FlightTrain, q, qdot, mode: str = "exact") -> Float[Array, ""]:
    """T (J), from the velocities of the forward kinematics (not from `mass_matrix`)."""
    _, v = jax.jvp(lambda q: positions(system, q)[0], (q,), (qdot,))
    t_trans = 0.5 * jnp.sum(system.masses * jnp.sum(v**2, axis=-1))
    w = angular_velocity(system, q, qdot, mode)
    return t_trans + 0.5 * w @ rotational_inertia(system, mode) @ w


def potential_energy(system: FlightTrain, q) -> Float[Array, ""]:
    """V = sum m g z (J), z up, zero at the top joint."""
    pts, _ = positions(system, q)
    return system.g * jnp.sum(system.masses * pts[:, 2])


def energy(system: FlightTrain, q, qdot, mode: str = "exact") -> Float[Array, ""]:
    """Total mechanical energy T + V (J)."""
    return kinetic_energy(system, q, qdot, mode) + potential_energy(system, q)


def mass_matrix_reference(system: FlightTrain, q, mode: str = "exact"):
    """``M = d^2 T / d qdot^2`` by `jax.hessian`: slow, the reference for `mass_matrix`."""
    zero = jnp.zeros_like(q)
    return jax.hessian(lambda qd: kinetic_energy(system, q, qd, mode))(zero)


def generalized_torque(system: FlightTrain, q, tau, mode: str = "exact") -> Float[Array, " n"]:
    """Generalised force ``Q`` (N m) of a body-frame torque ``tau = (roll, pitch, yaw)``.

    ``exact``: ``Q = J_w(q)^T tau``, the virtual work of a pure torque on the payload.
    ``thesis``: the triple is put straight onto ``(phi_n, tht_n, psi_1)`` (Listing A.2's
    ``Q_e``), in the order named by ``system.thesis_torque_order``: ``axis`` puts roll
    on phi and pitch on tht; ``listing`` puts Table 5.1's (pitch, roll, yaw) triple in
    listing order on (phi2, tht2, psi1), as Listing A.3 does for SPB2.
    """
    _check_mode(mode)
    if mode == "exact":
        _, j_w = jacobians(system, q, mode)
        return j_w.T @ tau
    if system.thesis_torque_order == "listing":
        tau = jnp.stack([tau[1], tau[0], tau[2]])
    return _selection(system).T @ tau


_E_X, _E_Y, _E_Z = np.eye(3)
# vee(R^T X)_a = sum_j R[j, _VEE_P[a]] X[j, _VEE_Q[a]]  (the (2,1), (0,2), (1,0) entries)
_VEE_P = np.array([2, 0, 1])
_VEE_Q = np.array([1, 2, 0])


def _fused_positions(system: FlightTrain, q):
    """`positions` (same formulas as `chain_positions`) laid out for XLA's CPU fusion.

    ``euler_yxz`` stacks nine scalars; XLA's CPU backend does not fuse a concatenate of
    more than eight operands, so under `jax.jacfwd` and a second-order `jax.jvp` every
    entry (and every derivative of it) became its own kernel, each recomputing the sines
    and cosines (~90 kernels and 80 sines per evaluation for SPB2). Here every vector is
    a sum of scalars times constant unit vectors (no stacks of scalars):
    ``R = [cp b + sp x1, cp x1 - sp b, x2]`` with ``b = Ry e_x``, ``a = Ry e_z``,
    ``x1 = Ry Rx e_y = sf a + cf e_y``, ``x2 = Ry Rx e_z = cf a - sf e_y``, which fuses
    into a few kernels. The tests check it against `positions` through
    `accelerations_reference` and the sympy derivation.
    """
    angles, psi = split_coordinates(system.joint_types, q)
    pos = None
    points = []
    for (phi, theta), length in zip(angles[:-1], system.arm_lengths):
        cf, sf, ct, st = jnp.cos(phi), jnp.sin(phi), jnp.cos(theta), jnp.sin(theta)
        # the arm hangs along the link's -z: -length (Ry Rx e_z)
        step = -length * (cf * (st * _E_X + ct * _E_Z) - sf * _E_Y)
        pos = step if pos is None else pos + step
        points.append(pos)
    phi, theta = angles[-1]
    cf, sf, ct, st = jnp.cos(phi), jnp.sin(phi), jnp.cos(theta), jnp.sin(theta)
    cp, sp = jnp.cos(psi), jnp.sin(psi)
    a = st * _E_X + ct * _E_Z
    b = ct * _E_X - st * _E_Z
    x1 = sf * a + cf * _E_Y
    x2 = cf * a - sf * _E_Y
    r0, r1 = cp * b + sp * x1, cp * x1 - sp * b
    off = system.com_offset
    com = r0 * off[0] + r1 * off[1] + x2 * off[2]
    points.append(com if pos is None else pos + com)
    return jnp.stack(points), jnp.stack([r0, r1, x2], axis=1)


def forces(system: FlightTrain, q, qdot, tau, mode: str = "exact"):
    """``(M, f)`` with ``M qddot = f``: the mass matrix and all generalised forces.

    ``f = -c(q, qdot) - dV/dq - k qdot + Q``. One `jax.jacfwd` of the forward kinematics
    gives the Jacobians (so ``M``, gravity ``g sum_i m_i (J_i)_z`` and ``Q``); one
    second-order `jax.jvp` along ``qdot`` gives the velocity-product accelerations
    ``a0_i = dJ_i/dt qdot`` and ``R, dR/dt, d2R/dt2`` at ``qddot = 0``. For
    ``T = sum 1/2 m_i |J_i qdot|^2 + 1/2 w^T I w`` Lagrange's equations reduce to

    ``c = sum_i m_i J_i^T a0_i + J_w^T (I dw0/dt + w x I w)``

    with the body angular velocity ``w = vee(R^T dR/dt)`` and
    ``dw0/dt = vee(skew(R^T d2R/dt2))`` (exact mode). In thesis mode ``J_w`` is the
    constant selection of ``(phi_n, tht_n, psi_1)``, its rotational energy has constant
    coefficients and contributes no velocity-dependent force. The tests check this
    against `accelerations_reference` (plain autodiff of L) and a sympy derivation.

    The contractions are written as broadcast products and sums rather than `einsum`
    (tiny dots are separate, unfusable kernels on CPU); see `_fused_positions`.
    """
    kin = lambda q: _fused_positions(system, q)  # noqa: E731
    j_pts, d_rot = jax.jacfwd(kin)(q)  # (n_pts, 3, n), (3, 3, n)
    ((_, rot), (_, rot_dot)), (_, (acc_pts, rot_ddot)) = jax.jvp(
        lambda q: jax.jvp(kin, (q,), (qdot,)), (q,), (qdot,)
    )
    inertia = rotational_inertia(system, mode)
    mj = system.masses[:, None, None] * j_pts
    mass = jnp.sum(mj[:, :, :, None] * j_pts[:, :, None, :], axis=(0, 1))
    coriolis = jnp.sum(mj * acc_pts[:, :, None], axis=(0, 1))
    gravity = system.g * jnp.sum(mj[:, 2, :], axis=0)
    if mode == "exact":
        j_w = jnp.sum(rot[:, _VEE_P, None] * d_rot[:, _VEE_Q, :], axis=0)  # (3, n)
        w = jnp.sum(rot[:, _VEE_P] * rot_dot[:, _VEE_Q], axis=0)
        # vee(skew(R^T d2R/dt2)) = 1/2 (vee part of R^T R'' minus that of its transpose)
        w_dot0 = 0.5 * jnp.sum(
            rot[:, _VEE_P] * rot_ddot[:, _VEE_Q] - rot[:, _VEE_Q] * rot_ddot[:, _VEE_P], axis=0
        )
        i_w = jnp.sum(inertia * w[None, :], axis=1)
        rot_force = jnp.sum(inertia * w_dot0[None, :], axis=1) + jnp.cross(w, i_w)
        coriolis = coriolis + jnp.sum(j_w * rot_force[:, None], axis=0)
        q_tau = jnp.sum(j_w * tau[:, None], axis=0)
    else:
        j_w = _selection(system)
        q_tau = generalized_torque(system, q, tau, mode)
    mass = mass + jnp.sum(
        j_w[:, None, :, None] * inertia[:, :, None, None] * j_w[None, :, None, :], axis=(0, 1)
    )
    return mass, q_tau - coriolis - gravity - system.rayleigh_k * qdot


def _solve_spd(mass, f):
    """``mass^-1 f`` for a small SPD matrix: Gauss-Jordan on the unit-diagonal scaling
    ``D M D`` (``D = diag(M)^-1/2``), unrolled into ``n`` fused kernels. No pivoting is
    needed for SPD matrices; on the flight trains it agrees with Cholesky to ~1e-15
    relative, at a fraction of the cost of LAPACK calls on 5x5 matrices."""
    n = f.shape[0]
    d = 1.0 / jnp.sqrt(jnp.diagonal(mass))
    a = jnp.concatenate([mass * (d[:, None] * d[None, :]), (f * d)[:, None]], axis=1)
    eye = jnp.eye(n, dtype=a.dtype)
    for k in range(n):
        row = a[k] / a[k, k]
        a = a - (a[:, k] - eye[:, k])[:, None] * row[None, :]
    return a[:, n] * d


def accelerations(system: FlightTrain, q, qdot, tau, mode: str = "exact") -> Float[Array, " n"]:
    """``qddot`` (rad/s^2) solving the Lagrange equations with Rayleigh damping."""
    mass, f = forces(system, q, qdot, tau, mode)
    return _solve_spd(mass, f)


def accelerations_reference(system: FlightTrain, q, qdot, tau, mode: str = "exact"):
    """``qddot`` from the textbook Euler-Lagrange form, all by autodiff of ``L = T - V``.

    ``M qddot = dL/dq - (d/dq dL/dqdot) qdot - k qdot + Q`` with ``M = jax.hessian``.
    Slow; used by the tests to check `accelerations`.
    """

    def lagrangian(q, qd):
        return kinetic_energy(system, q, qd, mode) - potential_energy(system, q)

    dl_dq = jax.grad(lagrangian, argnums=0)(q, qdot)
    mixed = jax.jacfwd(jax.grad(lagrangian, argnums=1), argnums=0)(q, qdot)
    mass = jax.hessian(lagrangian, argnums=1)(q, qdot)
    rhs = dl_dq - mixed @ qdot - system.rayleigh_k * qdot + generalized_torque(system, q, tau, mode)
    return jnp.linalg.solve(mass, rhs)
