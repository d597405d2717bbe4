"""Flight-train systems described as data: a TOML description -> a `FlightTrain` pytree.

A description lists the joints from the top (balloon or pulley) down. Every joint but the
last has a massless arm (``length``, m) ending in a point mass (``mass``, kg) at the next
joint; the last joint carries the rigid payload (``[payload]``: ``mass``, ``inertia_com``
about its COM in body axes, ``com_offset`` from the joint to the COM in body axes).
``rayleigh_k`` (N m s) is the Rayleigh dissipation constant, ``R = k/2 sum(qdot_i^2)``.
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .errors import FlightTrainError
from .kinematics import JOINT_TYPES, coordinate_names, index_of

BUILTIN_SYSTEMS = ("quad", "single", "spb2")
TORQUE_ORDERS = ("axis", "listing")


class FlightTrain(eqx.Module):
    """A flight train: the static chain structure plus its numbers as array leaves.

    Array fields can be fitted, swept and vmapped; the structure (joint types, names)
    is static.
    """

    name: str = eqx.field(static=True)
    joint_types: tuple[str, ...] = eqx.field(static=True)
    #: thesis mode only: how the (pitch, roll, yaw) torque triple meets (phi, tht, psi)
    thesis_torque_order: str = eqx.field(static=True)
    arm_lengths: Float[Array, " n_arms"]  # m
    point_masses: Float[Array, " n_arms"]  # kg, at the lower end of each arm
    payload_mass: Float[Array, ""]  # kg
    inertia_com: Float[Array, "3 3"]  # kg m^2, about the payload COM, body axes
    com_offset: Float[Array, "3"]  # m, last joint -> payload COM, body frame
    thesis_pat_vector: Float[Array, "3"]  # m, payload COM -> pivot (Listing A.1's R_G)
    rayleigh_k: Float[Array, ""]  # N m s
    g: Float[Array, ""]  # m/s^2

    @property
    def coordinate_names(self) -> tuple[str, ...]:
        return coordinate_names(self.joint_types)

    @property
    def n_dof(self) -> int:
        return len(self.coordinate_names)

    @property
    def pitch_index(self) -> int:
        """Index in ``q`` of the payload pitch (the last joint's theta)."""
        return index_of(self.joint_types, f"tht{len(self.joint_types)}")

    @property
    def roll_index(self) -> int:
        return index_of(self.joint_types, f"phi{len(self.joint_types)}")

    @property
    def yaw_index(self) -> int | None:
        """Index of the shared yaw, or ``None`` when no joint is spherical."""
        return 2 if self.joint_types[0] == "spherical" else None

    @property
    def masses(self) -> Float[Array, " n_pts"]:
        """Point masses followed by the payload mass (kg)."""
        return jnp.concatenate([self.point_masses, self.payload_mass[None]])

    def replace(self, **changes) -> FlightTrain:
        """A copy with some array fields replaced (values in SI units)."""
        names = [k for k in changes]
        return eqx.tree_at(
            lambda s: [getattr(s, n) for n in names],
            self,
            [jnp.asarray(changes[n], dtype=jnp.float64) for n in names],
        )


def _f64(x) -> jnp.ndarray:
    """A strongly typed float64 array (weak types from Python floats change jit signatures)."""
    return jnp.asarray(np.asarray(x, dtype=np.float64))


def _fail(source: str, field: str, problem: str, fix: str = "") -> FlightTrainError:
    msg = f"{source}: {field}: {problem}"
    if fix:
        msg += f"; {fix}"
    return FlightTrainError(msg)


def _get(table: Mapping, key: str, source: str, where: str) -> Any:
    if key not in table:
        raise _fail(source, f"{where}{key}", "missing field", f"add `{key} = ...`")
    return table[key]


def _number(value: Any, source: str, field: str, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _fail(source, field, f"expected a number, got {value!r}")
    value = float(value)
    if not np.isfinite(value):
        raise _fail(source, field, f"must be finite, got {value}")
    if positive and value <= 0:
        raise _fail(source, field, f"must be positive, got {value}")
    if not positive and value < 0:
        raise _fail(source, field, f"must not be negative, got {value}")
    return value


def _vector(value: Any, source: str, field: str, shape: tuple[int, ...]) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise _fail(source, field, f"expected numbers of shape {shape}, got {value!r}") from None
    if arr.shape != shape:
        raise _fail(source, field, f"expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise _fail(source, field, "must be finite")
    return arr


def check_inertia(inertia: np.ndarray, source: str = "system", field: str = "payload.inertia_com"):
    """Raise unless ``inertia`` (kg m^2) is a physical inertia tensor.

    Physical means symmetric, positive definite, and with principal moments obeying the
    triangle inequality ``I_a <= I_b + I_c`` (a mass distribution in 3D).
    """
    inertia = np.asarray(inertia, dtype=float)
    if not np.allclose(inertia, inertia.T, rtol=1e-10, atol=1e-12):
        raise _fail(source, field, "inertia tensor is not symmetric", "make I[i][j] == I[j][i]")
    eig = np.linalg.eigvalsh(inertia)
    if eig[0] <= 0:
        raise _fail(
            source, field, f"inertia tensor is not positive definite (principal moments {eig})"
        )
    tol = 1e-9 * eig[-1]
    if eig[2] > eig[0] + eig[1] + tol:
        raise _fail(
            source,
            field,
            f"principal moments {eig.round(6).tolist()} violate the triangle inequality "
            "I_a <= I_b + I_c, which every real mass distribution obeys",
        )


def system_from_dict(desc: Mapping, source: str = "system") -> FlightTrain:
    """Build and validate a `FlightTrain` from a parsed TOML description.

    Raises `FlightTrainError` naming ``source`` and the offending field.
    """
    name = str(desc.get("name", Path(source).stem))
    joints = _get(desc, "joints", source, "")
    if not isinstance(joints, list) or not joints:
        raise _fail(source, "joints", "expected a non-empty list of [[joints]] tables")
    joint_types, lengths, masses = [], [], []
    for i, joint in enumerate(joints):
        where = f"joints[{i}]."
        kind = _get(joint, "type", source, where)
        if kind not in JOINT_TYPES:
            raise _fail(
                source, where + "type", f"unknown joint type {kind!r}", f"use one of {JOINT_TYPES}"
            )
        if kind == "spherical" and i > 0:
            raise _fail(
                source,
                where + "type",
                "only the top joint can be spherical",
                "the top joint's yaw is shared down the chain (thesis 3.1); use 'universal'",
            )
        joint_types.append(kind)
        if i < len(joints) - 1:
            lengths.append(_number(_get(joint, "length", source, where), source, where + "length"))
            masses.append(_number(_get(joint, "mass", source, where), source, where + "mass"))
        else:
            for extra in ("length", "mass"):
                if extra in joint:
                    raise _fail(
                        source,
                        where + extra,
                        "the last joint carries the payload and has no arm of its own",
                        "give the payload's com_offset and mass under [payload]",
                    )
    payload = _get(desc, "payload", source, "")
    p_mass = _number(_get(payload, "mass", source, "payload."), source, "payload.mass")
    inertia = _vector(
        _get(payload, "inertia_com", source, "payload."), source, "payload.inertia_com", (3, 3)
    )
    check_inertia(inertia, source)
    offset = _vector(
        _get(payload, "com_offset", source, "payload."), source, "payload.com_offset", (3,)
    )
    if np.linalg.norm(offset) <= 0:
        raise _fail(source, "payload.com_offset", "must not be zero (the payload would not swing)")
    thesis = desc.get("thesis", {})
    pat = _vector(thesis.get("pat_vector", (-offset).tolist()), source, "thesis.pat_vector", (3,))
    order = thesis.get("torque_order", "axis")
    if order not in TORQUE_ORDERS:
        raise _fail(
            source, "thesis.torque_order", f"unknown value {order!r}", f"use {TORQUE_ORDERS}"
        )
    k = _number(_get(desc, "rayleigh_k", source, ""), source, "rayleigh_k", positive=False)
    g = _number(desc.get("g", 9.8), source, "g")
    system = FlightTrain(
        name=name,
        joint_types=tuple(joint_types),
        thesis_torque_order=order,
        arm_lengths=_f64(lengths).reshape(-1),
        point_masses=_f64(masses).reshape(-1),
        payload_mass=_f64(p_mass),
        inertia_com=_f64(inertia),
        com_offset=_f64(offset),
        thesis_pat_vector=_f64(pat),
        rayleigh_k=_f64(k),
        g=_f64(g),
    )
    ring = desc.get("second_ring", {})
    if ring.get("enabled", False):
        system = with_second_ring(
            system,
            depth=_number(_get(ring, "depth", source, "second_ring."), source, "second_ring.depth"),
            mass=_number(_get(ring, "mass", source, "second_ring."), source, "second_ring.mass"),
        )
    return system


def with_second_ring(system: FlightTrain, depth: float, mass: float) -> FlightTrain:
    """Split the top arm at ``depth`` (m below the top joint) with a ring of ``mass`` (kg).

    Thesis section 3.1: a second termination ring below the parachute has its own pitch
    and roll. Its yaw is the chain's shared yaw (a separate yaw of a point mass on a
    massless arm would carry no inertia and make the mass matrix singular).
    """
    lengths = np.asarray(system.arm_lengths)
    if len(lengths) == 0 or not 0 < depth < lengths[0]:
        raise FlightTrainError(
            "second_ring.depth: must lie inside the top arm "
            f"(0, {lengths[0] if len(lengths) else 0}) m"
        )
    if mass <= 0:
        raise FlightTrainError(f"second_ring.mass: must be positive, got {mass}")
    new_lengths = np.concatenate([[depth, lengths[0] - depth], lengths[1:]])
    new_masses = np.concatenate([[mass], np.asarray(system.point_masses)])
    types = (system.joint_types[0], "universal") + system.joint_types[1:]
    return dataclasses.replace(
        system,
        name=system.name + "+ring",
        joint_types=types,
        arm_lengths=_f64(new_lengths),
        point_masses=_f64(new_masses),
    )


def load_system_toml(path: str | Path, second_ring: bool | None = None) -> FlightTrain:
    """Read a system description from a TOML file (see the module docstring)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise FlightTrainError(f"{path}: cannot read system description ({exc.strerror})") from None
    try:
        desc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise FlightTrainError(f"{path}: not valid TOML ({exc})") from None
    if second_ring is not None:
        desc.setdefault("second_ring", {})
        if second_ring and "depth" not in desc["second_ring"]:
            raise FlightTrainError(
                f"{path}: second_ring: this system defines no ring (add depth and mass)"
            )
        desc["second_ring"]["enabled"] = second_ring
    return system_from_dict(desc, source=str(path))


def builtin_path(name: str) -> Path:
    return Path(str(resources.files("flighttrain") / "systems" / f"{name}.toml"))


def load_system(name_or_path: str | Path, second_ring: bool | None = None) -> FlightTrain:
    """A built-in system by name (``quad``, ``single``, ``spb2``) or a TOML file."""
    if str(name_or_path) in BUILTIN_SYSTEMS:
        return load_system_toml(builtin_path(str(name_or_path)), second_ring=second_ring)
    path = Path(name_or_path)
    if path.suffix.lower() != ".toml" and not path.exists():
        raise FlightTrainError(
            f"unknown system {str(name_or_path)!r}: use one of {BUILTIN_SYSTEMS} or a .toml file"
        )
    return load_system_toml(path, second_ring=second_ring)
