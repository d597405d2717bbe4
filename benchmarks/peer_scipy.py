r"""Peer baseline: an independent sympy derivation of the flight-train EOM + scipy DOP853.

This module derives the equations of motion of a `flighttrain` system from scratch with
sympy (it uses the package only to read the system's numbers and the torque profile),
lambdifies them to plain Python/``math`` code, and integrates them with
`scipy.integrate.solve_ivp` (DOP853) phase by phase, as the thesis's Listing A.3 does
with ``ode45``. It serves two purposes:

* a check of the package's autodiff EOM (``tests/test_sympy_eom.py``), and
* the "peer" baseline of the benchmarks: how a conventional symbolic-then-numeric
  workflow performs on the same problem.

Model (both modes)
------------------
Coordinates joint by joint from the top: a spherical joint gives ``(phi_i, tht_i, psi_i)``,
a universal joint ``(phi_i, tht_i)``; only the top joint may be spherical and its yaw
``psi`` is shared by every body below. Angles are absolute. Link ``i`` has orientation
``R_i = Ry(tht_i) Rx(phi_i) Rz(psi)``; z is up; ``p_{i+1} = p_i + R_i [0, 0, -l_i]``
carries point mass ``m_i``; the payload hangs from the last joint with orientation
``R_p = R(phi_n, tht_n, psi)`` and COM at ``p_n + R_p c`` (``c = com_offset``).

``V = g sum m z``; Rayleigh ``R = k/2 sum qdot^2``.

* ``exact``: ``T = sum 1/2 m |v|^2 + 1/2 w^T I_com w`` with the body angular velocity
  ``hat(w) = R_p^T dR_p/dt``; a body torque ``tau`` gives ``Q_k = tau . dw/dqdot_k``.
* ``thesis`` (Listing A.1): the rotational term is ``1/2 w_a^T I_pat w_a`` with
  ``w_a = (phi_n_dot, tht_n_dot, psi_dot)`` and ``I_pat = I_com + M_p(|r|^2 E - r r^T)``,
  ``r = thesis_pat_vector``; the torque goes straight onto ``(phi_n, tht_n, psi)`` in
  the system's ``thesis_torque_order``.

Lagrange: ``d/dt dL/dqdot - dL/dq = Q - k qdot``, i.e. with ``p = dT/dqdot = M qdot``::

    M(q) qddot = dT/dq - (dp/dq) qdot - dV/dq + Q - k qdot.

All parameters are substituted as numbers before differentiation, which keeps the
expressions small; ``sympy.cse`` then shares the common subexpressions of ``M`` and the
right-hand side, and ``lambdify(..., "math")`` turns them into one scalar function.

Run ``python -m benchmarks.peer_scipy`` for the SPB2 ``pm6`` timing.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import sympy as sp
from scipy.integrate import DOP853, solve_ivp

MODES = ("exact", "thesis")


# --------------------------------------------------------------------------- derivation


def _rot_x(a):
    c, s = sp.cos(a), sp.sin(a)
    return sp.Matrix([[1, 0, 0], [0, c, -s], [0, s, c]])


def _rot_y(a):
    c, s = sp.cos(a), sp.sin(a)
    return sp.Matrix([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rot_z(a):
    c, s = sp.cos(a), sp.sin(a)
    return sp.Matrix([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def rotation(phi, tht, psi):
    """``R(phi, tht, psi) = Ry(tht) Rx(phi) Rz(psi)`` (sympy matrix)."""
    return _rot_y(tht) * _rot_x(phi) * _rot_z(psi)


def _coordinate_names(joint_types) -> tuple[str, ...]:
    names = []
    for i, kind in enumerate(joint_types, start=1):
        if kind == "spherical":
            if i != 1:
                raise ValueError("only the top joint can be spherical")
            names += [f"phi{i}", f"tht{i}", f"psi{i}"]
        elif kind == "universal":
            names += [f"phi{i}", f"tht{i}"]
        else:
            raise ValueError(f"unknown joint type {kind!r}")
    return tuple(names)


def _num(x) -> np.ndarray:
    return np.asarray(x, dtype=float)


def _vee(S: sp.Matrix) -> sp.Matrix:
    """The vector of a skew-symmetric 3x3 matrix (antisymmetric part, to be safe)."""
    half = sp.Rational(1, 2)
    return sp.Matrix(
        [half * (S[2, 1] - S[1, 2]), half * (S[0, 2] - S[2, 0]), half * (S[1, 0] - S[0, 1])]
    )


@dataclass
class PeerModel:
    """Lambdified EOM of one system in one mode.

    ``accelerations(q, qdot, tau)`` solves ``M(q) qddot = f(q, qdot, tau)``;
    ``rhs(t, y, tau)`` is the first-order field for `solve_ivp` (``y = [q, qdot]``).
    """

    name: str
    mode: str
    coordinate_names: tuple[str, ...]
    derive_s: float
    n_ops: int  # operations in the lambdified code after cse (a size measure)
    _eval: Callable = field(repr=False)
    _iu: Any = field(repr=False)  # flat gather of M (n*n) from the upper-triangle outputs

    @property
    def n_dof(self) -> int:
        return len(self.coordinate_names)

    def mass_and_force(self, q, qdot, tau):
        """``(M, f)``: mass matrix (n, n) and right-hand side (n,) at one state."""
        n = self.n_dof
        out = np.array(self._eval(*q, *qdot, *tau), dtype=float)
        return out[self._iu].reshape(n, n), out[len(out) - n :]

    def accelerations(self, q, qdot, tau) -> np.ndarray:
        """``qddot`` (rad/s^2) at ``q`` (rad), ``qdot`` (rad/s), body torque ``tau`` (N m)."""
        q = np.asarray(q, dtype=float).tolist()
        qdot = np.asarray(qdot, dtype=float).tolist()
        tau = np.asarray(tau, dtype=float).reshape(3).tolist()
        mass, f = self.mass_and_force(q, qdot, tau)
        return np.linalg.solve(mass, f)

    def rhs(self, t, y, tau):
        """``dy/dt`` for ``y = [q, qdot]`` under constant body torque ``tau``."""
        n = self.n_dof
        yl = y.tolist()
        mass, f = self.mass_and_force(yl[:n], yl[n:], tau)
        out = np.empty(2 * n)
        out[:n] = y[n:]
        out[n:] = np.linalg.solve(mass, f)
        return out


@dataclass(frozen=True)
class _Coordinates:
    """The sympy symbols of one system: coordinates ``q`` (rad), rates ``qd`` (rad/s) and
    the body torque ``tau`` (N m), with the joint layout they came from."""

    names: tuple[str, ...]
    q: tuple
    qd: tuple
    tau: tuple
    joint_types: tuple[str, ...]

    @property
    def n(self) -> int:
        return len(self.names)

    @property
    def n_joints(self) -> int:
        return len(self.joint_types)

    @property
    def spherical(self) -> bool:
        return self.joint_types[0] == "spherical"

    @property
    def sym(self) -> dict:
        """Coordinate name -> its angle symbol."""
        return dict(zip(self.names, self.q))

    @property
    def symd(self) -> dict:
        """Coordinate name -> its rate symbol."""
        return dict(zip(self.names, self.qd))

    @property
    def psi(self):
        """The shared yaw (0 without a spherical top joint)."""
        return self.sym["psi1"] if self.spherical else sp.Integer(0)

    @property
    def psid(self):
        return self.symd["psi1"] if self.spherical else sp.Integer(0)

    @property
    def qv(self) -> sp.Matrix:
        return sp.Matrix(self.q)

    @property
    def qdv(self) -> sp.Matrix:
        return sp.Matrix(self.qd)


def _coordinates(system) -> _Coordinates:
    """The symbols of ``system``'s coordinates, checked against its own coordinate order."""
    joint_types = tuple(system.joint_types)
    names = _coordinate_names(joint_types)
    if tuple(system.coordinate_names) != names:
        raise ValueError(
            f"coordinate order {system.coordinate_names} differs from the derivation's {names}"
        )
    n = len(names)
    q = sp.symbols(" ".join(names), real=True)
    qd = sp.symbols(" ".join(f"{s}_d" for s in names), real=True)
    tau = sp.symbols("tau_x tau_y tau_z", real=True)
    q = tuple(q) if n > 1 else (q,)
    qd = tuple(qd) if n > 1 else (qd,)
    return _Coordinates(names=names, q=q, qd=qd, tau=tau, joint_types=joint_types)


def _forward_kinematics(system, c: _Coordinates):
    """``(R_p, bodies)``: the payload's rotation and the (mass kg, position m) of every
    point mass and of the payload COM, joint by joint from the top."""
    lengths = _num(system.arm_lengths).reshape(-1)
    pmasses = _num(system.point_masses).reshape(-1)
    m_pay = float(_num(system.payload_mass))
    c_off = _num(system.com_offset)
    sym, n_j = c.sym, c.n_joints
    bodies = []
    p = sp.zeros(3, 1)
    for i in range(n_j - 1):
        R_i = rotation(sym[f"phi{i + 1}"], sym[f"tht{i + 1}"], c.psi)
        p = p + R_i * sp.Matrix([0, 0, -float(lengths[i])])
        bodies.append((float(pmasses[i]), p))
    R_p = rotation(sym[f"phi{n_j}"], sym[f"tht{n_j}"], c.psi)
    com = p + R_p * sp.Matrix([float(x) for x in c_off])
    bodies.append((m_pay, com))
    return R_p, bodies


def _translational_and_potential(bodies, c: _Coordinates, g: float):
    """``(T, V)``: translational kinetic energy ``sum 1/2 m |v|^2`` and ``V = g sum m z``."""
    qv, qdv = c.qv, c.qdv
    T = sp.Integer(0)
    V = sp.Integer(0)
    for m, pos in bodies:
        v = pos.jacobian(qv) * qdv
        T += sp.Rational(1, 2) * m * (v.T * v)[0, 0]
        V += g * m * pos[2]
    return T, V


def _rotational_exact(system, c: _Coordinates, R_p):
    """``exact`` mode: ``(1/2 w^T I_com w, Q)`` with ``hat(w) = R_p^T dR_p/dt`` and
    ``Q_k = tau . dw/dqdot_k``."""
    # hat(w) = R^T dR/dt = sum_k R^T (dR/dq_k) qdot_k  ->  w = J_w qdot
    cols = []
    for qk in c.q:
        S = R_p.T * R_p.diff(qk)
        cols.append(_vee(S).applyfunc(lambda e: sp.trigsimp(sp.expand(e))))
    J_w = sp.Matrix.hstack(*cols)
    w = J_w * c.qdv
    I_rot = sp.Matrix(_num(system.inertia_com).tolist())
    T_rot = sp.Rational(1, 2) * (w.T * I_rot * w)[0, 0]
    Q = (sp.Matrix(c.tau).T * J_w).T  # Q_k = tau . dw/dqdot_k
    return T_rot, Q


def _rotational_thesis(system, c: _Coordinates):
    """``thesis`` mode (Listing A.1): ``(1/2 w_a^T I_pat w_a, Q)`` with the torque put
    straight onto ``(phi_n, tht_n, psi)`` in the system's ``thesis_torque_order``."""
    names, symd, n_j, tau = c.names, c.symd, c.n_joints, c.tau
    i_com = _num(system.inertia_com)
    r_pat = _num(system.thesis_pat_vector)
    m_pay = float(_num(system.payload_mass))
    w_a = sp.Matrix([symd[f"phi{n_j}"], symd[f"tht{n_j}"], c.psid])
    I_pat = i_com + m_pay * (r_pat @ r_pat * np.eye(3) - np.outer(r_pat, r_pat))
    T_rot = sp.Rational(1, 2) * (w_a.T * sp.Matrix(I_pat.tolist()) * w_a)[0, 0]
    Q = sp.zeros(c.n, 1)
    order = system.thesis_torque_order
    if order == "axis":
        on_phi, on_tht = tau[0], tau[1]
    elif order == "listing":
        on_phi, on_tht = tau[1], tau[0]
    else:
        raise ValueError(f"unknown thesis_torque_order {order!r}")
    Q[names.index(f"phi{n_j}")] = on_phi
    Q[names.index(f"tht{n_j}")] = on_tht
    if c.spherical:
        Q[names.index("psi1")] = tau[2]
    return T_rot, Q


def _lagrange(T, V, Q, c: _Coordinates, k: float):
    """``(M, f)`` of Lagrange's equations ``M qddot = dT/dq - (dp/dq) qdot - dV/dq + Q -
    k qdot`` (``k`` in N m s)."""
    q, qd = c.q, c.qd
    p_mom = sp.Matrix([T.diff(x) for x in qd])  # dT/dqdot = M qdot
    M = p_mom.jacobian(c.qdv)  # = hessian of T in qdot (T is quadratic in qdot)
    f = []
    for a in range(c.n):
        coriolis = sum((p_mom[a].diff(q[b]) * qd[b] for b in range(c.n)), sp.Integer(0))
        f.append(T.diff(q[a]) - coriolis - V.diff(q[a]) + Q[a] - k * qd[a])
    return M, f


def _compile(M, f, c: _Coordinates):
    """``(fn, gather, n_ops)``: one lambdified function of ``(q, qdot, tau)`` returning the
    upper triangle of ``M`` then ``f`` (cse'd), the flat gather of the full ``M`` from
    those outputs, and the operation count after cse."""
    iu = np.triu_indices(c.n)
    outputs = [M[i, j] for i, j in zip(*iu)] + f
    tri = {(i, j): pos for pos, (i, j) in enumerate(zip(*iu))}
    gather = np.array([tri[min(i, j), max(i, j)] for i in range(c.n) for j in range(c.n)])
    replacements, reduced = sp.cse(outputs, optimizations="basic")
    n_ops = sum(sp.count_ops(e) for _, e in replacements) + sum(sp.count_ops(e) for e in reduced)
    fn = _lambdify_cse(list(c.q) + list(c.qd) + list(c.tau), replacements, reduced)
    return fn, gather, int(n_ops)


def derive(system, mode: str = "exact") -> PeerModel:
    """Derive the EOM of ``system`` (a `flighttrain.FlightTrain`) in ``mode`` with sympy:
    coordinates, forward kinematics, energies, the mode's rotational term and generalised
    torque, Lagrange's equations, then cse + lambdify (all timed as ``derive_s``)."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    t0 = time.perf_counter()
    c = _coordinates(system)
    R_p, bodies = _forward_kinematics(system, c)
    T, V = _translational_and_potential(bodies, c, float(_num(system.g)))
    if mode == "exact":
        T_rot, Q = _rotational_exact(system, c, R_p)
    else:
        T_rot, Q = _rotational_thesis(system, c)
    T += T_rot
    M, f = _lagrange(T, V, Q, c, float(_num(system.rayleigh_k)))
    fn, gather, n_ops = _compile(M, f, c)
    derive_s = time.perf_counter() - t0
    return PeerModel(
        name=system.name,
        mode=mode,
        coordinate_names=c.names,
        derive_s=derive_s,
        n_ops=n_ops,
        _eval=fn,
        _iu=gather,
    )


def _lambdify_cse(args, replacements, reduced):
    """``sympy.lambdify`` (``math`` module) of the already cse'd outputs: one scalar
    Python function returning the tuple of outputs."""
    return sp.lambdify(
        args, tuple(reduced), modules="math", cse=lambda _exprs: (replacements, list(reduced))
    )


# --------------------------------------------------------------------------- integration


class _CountingDOP853(DOP853):
    """scipy's DOP853, unchanged, counting accepted steps (solve_ivp reports only nfev)."""

    n_accepted = 0

    def _step_impl(self):
        success, message = super()._step_impl()
        if success:
            type(self).n_accepted += 1
        return success, message


def _segment_solve(model, a, b, y, tau, t_eval, rtol, atol):
    """One segment: returns (samples at t_eval (k, 2n), end state (2n,), nfev, steps)."""
    t_req = np.append(t_eval, b) if (t_eval.size == 0 or t_eval[-1] != b) else t_eval
    _CountingDOP853.n_accepted = 0
    sol = solve_ivp(
        model.rhs,
        (a, b),
        y,
        method=_CountingDOP853,
        t_eval=t_req,
        args=(tau,),
        rtol=rtol,
        atol=atol,
    )
    if not sol.success:
        raise RuntimeError(f"solve_ivp failed on [{a}, {b}] s: {sol.message}")
    samples = sol.y.T[: t_eval.size]
    return samples, sol.y[:, -1].copy(), int(sol.nfev), int(_CountingDOP853.n_accepted)


def simulate_peer(model: PeerModel, scenario, ts, y0=None, rtol=1e-10, atol=1e-12) -> dict:
    """Integrate ``model`` over ``scenario``'s torque profile, one `solve_ivp` per segment.

    Like Listing A.3: each segment of the piecewise-constant profile is one DOP853 solve
    with its constant body torque (N m), starting from the previous segment's end state;
    outputs at ``ts`` (s) via ``t_eval`` within each segment (a sample on an edge belongs
    to the later segment; the state is continuous there). ``y0 = [q, qdot]`` defaults to
    rest. Returns ``t``, ``q``, ``qdot`` (rad, rad/s, shape (len(ts), n)), ``nfev``,
    ``n_steps`` (accepted DOP853 steps, all segments) and ``wall_s``.
    """
    n = model.n_dof
    edges = np.asarray(scenario.edges(), dtype=float)
    torques = np.asarray(scenario.torques(), dtype=float)
    ts = np.asarray(ts, dtype=float).reshape(-1)
    if np.any(np.diff(ts) <= 0):
        raise ValueError("ts must be strictly increasing")
    if ts.size and (ts[0] < edges[0] or ts[-1] > edges[-1]):
        raise ValueError(f"ts must lie within the scenario's [{edges[0]}, {edges[-1]}] s")
    y = np.zeros(2 * n) if y0 is None else np.array(y0, dtype=float).reshape(2 * n)
    out = np.full((ts.size, 2 * n), np.nan)
    nfev = 0
    n_steps = 0
    t_start = time.perf_counter()
    n_seg = len(torques)
    for s in range(n_seg):
        a, b = float(edges[s]), float(edges[s + 1])
        last = s == n_seg - 1
        sel = (ts >= a) & ((ts <= b) if last else (ts < b))
        if b <= a:
            continue
        samples, y, fe, st = _segment_solve(
            model, a, b, y, torques[s].tolist(), ts[sel], rtol, atol
        )
        out[sel] = samples
        nfev += fe
        n_steps += st
    wall_s = time.perf_counter() - t_start
    return dict(
        t=ts, q=out[:, :n], qdot=out[:, n:], nfev=int(nfev), n_steps=int(n_steps), wall_s=wall_s
    )


def main() -> None:
    import flighttrain
    from flighttrain.torque import spb2_scenario

    system = flighttrain.load_system("spb2")
    model = derive(system, "exact")
    scenario = spb2_scenario("pm6")
    t_end = float(scenario.t_end)
    ts = np.arange(0.0, t_end, 1.0)
    res = simulate_peer(model, scenario, ts)
    pitch = np.rad2deg(res["q"][:, system.pitch_index])
    print("peer (sympy + scipy DOP853, rtol 1e-10, atol 1e-12): spb2 exact, scenario pm6")
    print(f"  derivation + lambdify: {model.derive_s:.2f} s  ({model.n_ops} ops after cse)")
    print(f"  simulated {t_end:.2f} s at 1 s sampling ({ts.size} samples)")
    print(f"  wall: {res['wall_s']:.2f} s, steps: {res['n_steps']}, nfev: {res['nfev']}")
    print(f"  wall per step: {1e6 * res['wall_s'] / res['n_steps']:.1f} us")
    print(f"  pitch range: {pitch.min():.6f} .. {pitch.max():.6f} deg")


if __name__ == "__main__":
    main()
