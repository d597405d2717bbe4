"""Rotations, joint coordinates and the forward kinematics of a hanging chain.

Conventions (thesis section 3.2.1, Listing A.1):

- Euler angles in Y-X-Z order: ``R(phi, theta, psi) = Ry(theta) @ Rx(phi) @ Rz(psi)``,
  roll ``phi`` about x, pitch ``theta`` about y, yaw ``psi`` about z.
- Joint angles are *absolute*: each link's orientation is measured from the inertial
  frame, as in Listing A.1 (``I_r_BC = R(phi2, tht2, 0) K2_r_BC + I_r_AB``).
- Only the top joint may be spherical; its yaw ``psi`` is shared by every link and by
  the payload below it (thesis section 3.1: "the azimuth orientation of the ball joint
  is shared throughout the flight train joints below").
- Inertial z points up; arms hang along -z of their link frame.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

JOINT_TYPES = ("spherical", "universal")


def rot_x(a: Float[Array, ""]) -> Float[Array, "3 3"]:
    """Rotation by ``a`` (rad) about x."""
    c, s = jnp.cos(a), jnp.sin(a)
    one, zero = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.array([[one, zero, zero], [zero, c, -s], [zero, s, c]])


def rot_y(a: Float[Array, ""]) -> Float[Array, "3 3"]:
    """Rotation by ``a`` (rad) about y."""
    c, s = jnp.cos(a), jnp.sin(a)
    one, zero = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.array([[c, zero, s], [zero, one, zero], [-s, zero, c]])


def rot_z(a: Float[Array, ""]) -> Float[Array, "3 3"]:
    """Rotation by ``a`` (rad) about z."""
    c, s = jnp.cos(a), jnp.sin(a)
    one, zero = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.array([[c, -s, zero], [s, c, zero], [zero, zero, one]])


def euler_yxz(phi, theta, psi) -> Float[Array, "3 3"]:
    """``Ry(theta) Rx(phi) Rz(psi)``: the thesis's rotation matrix (its eq. in 3.2.1).

    Written out entry by entry (one stack instead of three matrix products): the
    kinematics sit inside every right-hand-side evaluation, under `jax.jacfwd`.
    """
    cf, sf = jnp.cos(phi), jnp.sin(phi)
    ct, st = jnp.cos(theta), jnp.sin(theta)
    cp, sp = jnp.cos(psi), jnp.sin(psi)
    return jnp.stack(
        [
            ct * cp + st * sf * sp,
            -ct * sp + st * sf * cp,
            st * cf,
            cf * sp,
            cf * cp,
            -sf,
            -st * cp + ct * sf * sp,
            st * sp + ct * sf * cp,
            ct * cf,
        ]
    ).reshape(3, 3)


def vee(w_hat: Float[Array, "3 3"]) -> Float[Array, "3"]:
    """The vector of a skew-symmetric matrix: ``vee(hat(w)) = w``."""
    return jnp.array([w_hat[2, 1], w_hat[0, 2], w_hat[1, 0]])


def coordinate_names(joint_types: tuple[str, ...]) -> tuple[str, ...]:
    """Names of the generalised coordinates, joint by joint (1-based as in the thesis).

    A spherical joint contributes ``(phi, tht, psi)``, a universal joint ``(phi, tht)``.
    """
    names: list[str] = []
    for i, kind in enumerate(joint_types, start=1):
        names += [f"phi{i}", f"tht{i}"]
        if kind == "spherical":
            names.append(f"psi{i}")
    return tuple(names)


def split_coordinates(joint_types: tuple[str, ...], q: Float[Array, " n"]):
    """Per-joint ``(phi, theta)`` pairs and the shared yaw from the flat vector ``q``.

    **Returns:** ``(angles, psi)`` with ``angles`` a list of ``(phi, theta)`` scalars, one
    per joint, and ``psi`` the shared yaw (zero when no joint is spherical).
    """
    angles = []
    psi = jnp.zeros((), dtype=q.dtype)
    i = 0
    for kind in joint_types:
        angles.append((q[i], q[i + 1]))
        if kind == "spherical":
            psi = q[i + 2]
            i += 3
        else:
            i += 2
    return angles, psi


def index_of(joint_types: tuple[str, ...], name: str) -> int:
    """Position of coordinate ``name`` (e.g. ``"tht2"``) in ``q``."""
    names = coordinate_names(joint_types)
    if name not in names:
        raise KeyError(f"no coordinate {name!r}; the coordinates are {names}")
    return names.index(name)


def chain_positions(
    joint_types: tuple[str, ...],
    arm_lengths: Float[Array, " n_arms"],
    com_offset: Float[Array, "3"],
    q: Float[Array, " n"],
) -> tuple[Float[Array, "n_pts 3"], Float[Array, "3 3"]]:
    """Forward kinematics of the chain.

    **Arguments:**

    - `joint_types`: one entry per joint, top first.
    - `arm_lengths`: length (m) of the massless arm below each joint but the last.
    - `com_offset`: payload COM relative to the last joint, payload body frame (m).
    - `q`: generalised coordinates (rad), see `coordinate_names`.

    **Returns:** ``(points, R)``: the inertial positions (m) of the point masses at the
    bottom of each arm followed by the payload COM, shape ``(n_joints, 3)``, and the
    payload's orientation ``R`` (body to inertial).
    """
    angles, psi = split_coordinates(joint_types, q)
    pos = jnp.zeros(3, dtype=q.dtype)
    points = []
    for (phi, theta), length in zip(angles[:-1], arm_lengths):
        # the arm hangs along the link's -z: minus the third column of R (no psi in it)
        cf, sf, ct, st = jnp.cos(phi), jnp.sin(phi), jnp.cos(theta), jnp.sin(theta)
        pos = pos - length * jnp.stack([st * cf, -sf, ct * cf])
        points.append(pos)
    phi, theta = angles[-1]
    rot = euler_yxz(phi, theta, psi)
    points.append(pos + rot @ com_offset)
    return jnp.stack(points), rot
