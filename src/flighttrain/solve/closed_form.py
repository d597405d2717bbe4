r"""The exact response of the linearised flight train, in closed form (no ODE solver).

About rest, $\dot x = A x + G \tau$ with $x = (q, \dot q)$ (`flighttrain.linear`). For
a piecewise-*linear* torque, $\tau(t) = u_s + \dot u_s\,(t - e_s)$ on segment
$[e_s, e_{s+1})$, the response is exact: with $A = V\Lambda V^{-1}$ and $z = V^{-1}x$,
$$z(e_s + \delta) = e^{\Lambda\delta} z_s + \varphi_1(\Lambda,\delta)\,V^{-1}G u_s
+ \varphi_2(\Lambda,\delta)\,V^{-1}G \dot u_s,$$
$\varphi_1 = (e^{\Lambda\delta}-1)/\Lambda$,
$\varphi_2 = (e^{\Lambda\delta}-1-\Lambda\delta)/\Lambda^2$ (`exp_phi`: the one modal
kernel; a piecewise-constant torque is the case $\dot u = 0$). `segment_starts` carries
$z$ from edge to edge, `modal_states` evaluates it at any times.

Responses of ~1e-4 rad make this almost exact for the nonlinear system too (the tests
check it against the diffrax solve: ~1e-5 deg at the rig's amplitudes).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..drive import Input, Scenario
from ..linear import LinearModel, dominant_pitch_period, linearise, modal_decomposition
from ..systems import FlightTrain
from ..trajectory import Trajectory, window_times
from .response import Response


def exp_phi(lam, dt):
    r"""``(E, phi1, phi2)``: $E = e^x$, $\varphi_1 = (E - 1)/\lambda$,
    $\varphi_2 = (E - 1 - x)/\lambda^2$ with $x = \lambda\,\delta t$ (broadcast).

    One complex exponential per element. The divisions are safe per mode: an eigenvalue
    of exactly zero (the free yaw without damping) takes the limits dt and dt^2/2.
    Cancellation for small x costs relative error ~1e-16/|x| in phi1 and ~1e-16/|x|^2 in
    phi2 (absolute ~1e-16/|lam|, ~1e-16/|lam|^2), far below anything measured. (The
    constant-torque copy this replaces took phi1's Taylor series below |x| = 1e-3: the
    reports' numbers moved by < 1e-12 relative; the fit's, which this form computed, did
    not move.)
    """
    x = lam * dt
    e = jnp.exp(x)
    zero = jnp.abs(lam) < 1e-12
    safe = jnp.where(zero, 1.0, lam)
    phi1 = jnp.where(zero, dt, (e - 1) / safe)
    phi2 = jnp.where(zero, 0.5 * dt**2, (e - 1 - x) / safe**2)
    return e, phi1, phi2


def segment_starts(lam, g_modal, inp: Input, z0):
    """Modal states at every segment start of ``inp`` from ``z0`` at its first edge.

    **Returns:** ``(z_starts, f_val, f_slope)``, each (S, 2m): the states and the modal
    forcing (value and slope) per segment.
    """
    f_val = inp.value.astype(lam.dtype) @ g_modal.T
    f_slope = inp.slope.astype(lam.dtype) @ g_modal.T

    def advance(z, xs):
        dt, fv, fs = xs
        e, p1, p2 = exp_phi(lam, dt)
        return e * z + p1 * fv + p2 * fs, z

    _, z_starts = jax.lax.scan(advance, z0, (jnp.diff(inp.edges), f_val, f_slope))
    return z_starts, f_val, f_slope


def segment_index(edges, ts):
    """Index of the segment of ``edges`` that holds each time of ``ts`` (clipped to the
    first and last segment)."""
    seg = jnp.searchsorted(edges, ts, side="right", method="compare_all") - 1
    return jnp.clip(seg, 0, edges.shape[0] - 2)


def modal_states(lam, starts, edges, ts):
    """Modal states ``z`` (N, 2m) at times ``ts`` (s, any order), ``starts`` the
    ``(z_starts, f_val, f_slope)`` of `segment_starts`."""
    z_starts, f_val, f_slope = starts
    seg = segment_index(edges, ts)
    e, p1, p2 = exp_phi(lam, (ts - edges[seg])[:, None])
    return e * z_starts[seg] + p1 * f_val[seg] + p2 * f_slope[seg]


def _as_input(drive: Scenario | Input) -> Input:
    return drive if isinstance(drive, Input) else Input.from_scenario(drive)


def flat_state(n: int, y0) -> Float[Array, " 2n"]:
    """``x = (q, qdot)`` from ``y0`` (rest if None)."""
    if y0 is None:
        return jnp.zeros(2 * n)
    return jnp.concatenate([jnp.asarray(y0[0]), jnp.asarray(y0[1])])


def _modal_setup(lin, drive: Scenario | Input, y0):
    """``(lam, vecs, starts, edges)``: the decomposition and `segment_starts` of
    ``drive`` from ``y0`` (full coordinates of ``lin``)."""
    inp = _as_input(drive)
    lam, vecs, vecs_inv, g_modal = modal_decomposition(lin)
    z0 = vecs_inv @ flat_state(lin.n_dof, y0).astype(vecs.dtype)
    return lam, vecs, segment_starts(lam, g_modal, inp, z0), inp.edges


def linear_response(
    system: FlightTrain,
    scenario: Scenario | Input,
    ts: Float[Array, " N"],
    y0: tuple[Float[Array, " n"], Float[Array, " n"]] | None = None,
    mode: str = "exact",
    lin: LinearModel | None = None,
):
    """Exact response of the linearised system at times ``ts`` (s, any order) to a
    scenario's torque (or any piecewise-linear `Input`).

    **Returns:** ``(q, qdot)`` of shape ``(N, n)`` (rad, rad/s).
    """
    lin = linearise(system, mode) if lin is None else lin
    n = lin.n_dof
    lam, vecs, starts, edges = _modal_setup(lin, scenario, y0)
    z = modal_states(lam, starts, edges, jnp.asarray(ts, dtype=float))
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
    lam, vecs, starts, edges = _modal_setup(lin, scenario, y0)
    x = jnp.real(modal_states(lam, starts, edges, ts) @ vecs.T)
    # the windows need the pitch only: the real-arithmetic closed form
    window_pitch = real_outputs(lam, vecs[system.pitch_index], starts, edges, win_t.reshape(-1))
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


# ----------------------------------------------------------------------------- pitch only


def pitch_subspace(system: FlightTrain, mode: str = "exact") -> tuple[int, ...]:
    """Coordinates coupled to the payload pitch at rest (static, from the linearisation).

    The connected component of the pitch coordinate in the coupling graph of ``M0``,
    ``K`` and ``C``. For a payload with a diagonal inertia and its COM on the link axis
    (the small-scale rig) it is the pitch plane, ``(tht1, ..., tht_n)``; a full inertia
    tensor (SPB2) couples everything. Pitch depends on no state outside this set.
    """
    lin = linearise(system, mode)
    mats = [np.asarray(m) for m in (lin.mass, lin.stiffness, lin.damping)]
    scale = max(float(np.max(np.abs(m))) for m in mats)
    coupled = sum(np.abs(m) for m in mats) > 1e-12 * scale
    todo, seen = [system.pitch_index], {system.pitch_index}
    while todo:
        i = todo.pop()
        for j in np.nonzero(coupled[i])[0]:
            if int(j) not in seen:
                seen.add(int(j))
                todo.append(int(j))
    return tuple(sorted(seen))


class LinearModelView(eqx.Module):
    """A `LinearModel` restricted to the coordinates ``idx`` (same interface)."""

    full: object
    idx: jax.Array

    @property
    def n_dof(self):
        return self.idx.shape[0]

    def state_matrices(self):
        sub = lambda m: m[self.idx][:, self.idx]  # noqa: E731
        n = self.n_dof
        m_inv = lambda x: jnp.linalg.solve(sub(self.full.mass), x)  # noqa: E731
        a = jnp.block(
            [
                [jnp.zeros((n, n)), jnp.eye(n)],
                [-m_inv(sub(self.full.stiffness)), -m_inv(sub(self.full.damping))],
            ]
        )
        g = jnp.concatenate([jnp.zeros((n, 3)), m_inv(self.full.torque_map[self.idx])], axis=0)
        return a, g


def restrict(system: FlightTrain, lin: LinearModel, x0, coords: tuple[int, ...] | None):
    """``(model, x0, pitch)``: ``lin`` and the flat state ``x0`` restricted to ``coords``
    (static; all coordinates if None) and the index of the pitch among them."""
    if coords is None:
        return lin, x0, system.pitch_index
    n = lin.n_dof
    idx = jnp.asarray(coords)
    x0 = jnp.concatenate([x0[:n][idx], x0[n:][idx]])
    return LinearModelView(lin, idx), x0, coords.index(system.pitch_index)


def linear_pitch(
    system: FlightTrain,
    inp: Input,
    ts: Float[Array, " N"],
    y0: tuple[Float[Array, " n"], Float[Array, " n"]] | None = None,
    mode: str = "exact",
    coords: tuple[int, ...] | None = None,
    fold_conjugates: bool = False,
) -> Float[Array, " N"]:
    """Payload pitch (rad) of the linearised system at ``ts`` (s, any order).

    ``coords`` (static, from `pitch_subspace`) restricts the solve to the coordinates
    coupled to pitch. Per sample the closed form reduces to
    ``sum_i e^{a_i dt} (cos(b_i dt) K_ri - sin(b_i dt) K_ii) + P0 + P1 dt + P2 dt^2`` with
    per-segment constants, in real arithmetic (complex exponentials are slow on CPUs).
    ``fold_conjugates`` (static) sums each conjugate pair of modes once (`_folded_sum`):
    half the per-sample work when every eigenvalue is complex, the same numbers to
    roundoff; worth it where the eigenvalues are not batched (the fits' programs), not
    under a vmap over the system's parameters (both branches would run).
    """
    lin = linearise(system, mode)
    view, x0, pitch = restrict(system, lin, flat_state(lin.n_dof, y0), coords)
    lam, vecs, vecs_inv, g_modal = modal_decomposition(view)
    z0 = vecs_inv @ x0.astype(vecs.dtype)
    starts = segment_starts(lam, g_modal, inp, z0)  # (S, 2m) each
    return real_outputs(lam, vecs[pitch], starts, inp.edges, ts, fold_conjugates)


def real_outputs(lam, rows, starts, edges, ts, fold_conjugates: bool = False):
    """``Re(rows @ z)`` at ``ts`` for the modal states of `segment_starts`'s ``starts``,
    in real arithmetic: ``rows`` (2m,) gives (N,), ``rows`` (R, 2m) gives (N, R) (e.g.
    the eigenvectors: every state coordinate). Per sample
    ``sum_i e^{a_i dt} (cos(b_i dt) K_ri - sin(b_i dt) K_ii) + P0 + P1 dt + P2 dt^2``
    with per-segment constants; the exponentials are computed once for every row.
    ``fold_conjugates`` as in `linear_pitch`."""
    z_starts, f_val, f_slope = starts
    c = rows if rows.ndim == 1 else rows[None]  # broadcast against (S, [R,] 2m)
    if rows.ndim == 2:
        z_starts, f_val, f_slope = (a[:, None, :] for a in (z_starts, f_val, f_slope))
    zero = jnp.abs(lam) < 1e-12
    inv = jnp.where(zero, 0.0, 1.0 / jnp.where(zero, 1.0, lam))
    alpha = c * z_starts
    beta = c * f_val * inv
    gamma = c * f_slope * inv**2
    k_coef = jnp.where(zero, alpha, alpha + beta + gamma)  # (S, [R,] 2m)
    p0 = jnp.sum(jnp.where(zero, 0.0, -jnp.real(beta + gamma)), axis=-1)
    p1 = jnp.sum(jnp.where(zero, jnp.real(c * f_val), -jnp.real(lam * gamma)), axis=-1)
    p2 = jnp.sum(jnp.where(zero, 0.5 * jnp.real(c * f_slope), 0.0), axis=-1)
    seg = segment_index(edges, ts)
    dt = ts - edges[seg]
    osc = (_folded_sum if fold_conjugates else _modal_sum)(lam, k_coef, seg, dt)
    dt_r = dt if rows.ndim == 1 else dt[:, None]
    return osc + p0[seg] + dt_r * (p1[seg] + dt_r * p2[seg])


def _modal_sum(lam, k_coef, seg, dt):
    """``sum_i Re(K_i e^{lam_i dt})`` per sample, ``K = k_coef[seg]`` ((S, 2m) or
    (S, R, 2m): one sum per row), in real arithmetic."""
    lead = (slice(None),) + (None,) * (k_coef.ndim - 2)  # dt's axis, then the rows'
    arg_r, arg_i = jnp.real(lam) * dt[:, None], jnp.imag(lam) * dt[:, None]
    kc = k_coef[seg]
    osc = jnp.exp(arg_r)[lead] * (
        jnp.cos(arg_i)[lead] * jnp.real(kc) - jnp.sin(arg_i)[lead] * jnp.imag(kc)
    )
    if k_coef.ndim == 2:
        return jnp.sum(osc, axis=-1)
    # rows: the few modes added one by one (a sum over that axis became a matrix
    # product of inner dimension 2-4, slower than the arithmetic around it)
    return sum(osc[..., i] for i in range(osc.shape[-1]))


def _folded_sum(lam, k_coef, seg, dt):
    """`_modal_sum` with each conjugate pair summed once: the pitch is real, so a pair's
    two terms are conjugates and their sum is twice the real part of the upper one's
    (``Im lam > 0``). When every eigenvalue is in a pair (the upper ones are exactly
    half) the sum runs over those; otherwise (a real eigenvalue: a mode past critical
    damping, a direction without stiffness) over all of them (`jax.lax.cond`: one branch
    runs where ``lam`` is not batched)."""
    upper = jnp.imag(lam) > 0
    half = lam.shape[0] // 2
    keep = jnp.argsort(~upper, stable=True)[:half]  # the upper members, in order

    def folded(_):
        return 2.0 * _modal_sum(lam[keep], k_coef[..., keep], seg, dt)

    def every(_):
        return _modal_sum(lam, k_coef, seg, dt)

    return jax.lax.cond(2 * jnp.sum(upper) == lam.shape[0], folded, every, None)


# ----------------------------------------------------------------------------- engine


class ClosedForm(eqx.Module):
    """Engine: the exact linear response (`linear_response`), all coordinates; with
    ``pitch_only`` the faster real-arithmetic pitch of `linear_pitch` on ``coords``
    (``fold_conjugates``: each conjugate pair of modes summed once)."""

    mode: str = eqx.field(static=True, default="exact")
    pitch_only: bool = eqx.field(static=True, default=False)
    coords: tuple[int, ...] | None = eqx.field(static=True, default=None)
    fold_conjugates: bool = eqx.field(static=True, default=False)

    def __call__(self, system: FlightTrain, drive, ts, y0=None):
        ts = jnp.asarray(ts, dtype=float)
        if self.pitch_only:
            pitch = linear_pitch(system, _as_input(drive), ts, y0, self.mode, self.coords,
                                 self.fold_conjugates)
            return Response(t=ts, pitch=pitch)
        q, qdot = linear_response(system, drive, ts, y0, mode=self.mode)
        return Response(t=ts, pitch=q[:, system.pitch_index], q=q, qdot=qdot)
