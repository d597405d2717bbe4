r"""Forward models of one recorded run: payload pitch (deg) at the recording's sample times.

A run is driven by a piecewise-*linear* body torque: on segment $s$,
$\tau(t) = u_s + \dot u_s\,(t - e_s)$ for $t \in [e_s, e_{s+1})$. The base model's
segments are the telescope move's (rest, accel, constant, decel, free) with zero slopes;
model extensions (`flighttrain.effects`) reshape the input (ramps, engagement pulses,
COM-shift torques), add forces (friction, drag; nonlinear), or act on the recorded output
(sensor filters, drift).

Two engines compute the dynamics:

- ``"linear"``: the exact response of the linearised flight train (`flighttrain.linear`)
  in closed form. With $A = V\Lambda V^{-1}$ and $z = V^{-1}x$, over a segment
  $$z(e_s + \delta) = e^{\Lambda\delta} z_s + \varphi_1(\Lambda,\delta)\,g(u_s)
  + \varphi_2(\Lambda,\delta)\,g(\dot u_s),$$
  $\varphi_1 = (e^{\Lambda\delta}-1)/\Lambda$,
  $\varphi_2 = (e^{\Lambda\delta}-1-\Lambda\delta)/\Lambda^2$.
  Milliseconds per run; differentiable in every parameter and segment edge. At the rig's
  amplitudes (< 1 deg) it differs from the nonlinear solve by ~1e-5 deg (tested), three
  orders below the IMU noise.
- ``"diffrax"``: the nonlinear solve of `flighttrain.simulate.solve` with the same input
  (its ``torque_fn`` hook) and extra forces (``force_fn``); forward-mode derivatives.
"""

from __future__ import annotations

from collections.abc import Callable

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .linear import linearise, modal_decomposition
from .simulate import SolverConfig, solve
from .systems import FlightTrain
from .torque import Scenario

ENGINES = ("linear", "diffrax")


class Input(eqx.Module):
    """Piecewise-linear body torque: ``edges`` (S+1,) s, ``value`` and ``slope`` (S, 3)
    in N m and N m/s, ``tau = value[s] + slope[s] * (t - edges[s])`` on segment s."""

    edges: Float[Array, " S1"]
    value: Float[Array, "S 3"]
    slope: Float[Array, "S 3"]

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> Input:
        torques = scenario.torques()
        return cls(edges=scenario.edges(), value=torques, slope=jnp.zeros_like(torques))

    def split(self, index: int, at, value_after=None, slope_after=None) -> Input:
        """Insert an edge at time ``at`` inside segment ``index`` (static), continuing the
        same torque unless a new value/slope is given for the part after ``at``."""
        e, v, d = self.edges, self.value, self.slope
        cont_v = v[index] + d[index] * (at - e[index])
        new_v = cont_v if value_after is None else value_after
        new_d = d[index] if slope_after is None else slope_after
        edges = jnp.concatenate([e[: index + 1], jnp.reshape(at, (1,)), e[index + 1 :]])
        value = jnp.concatenate([v[: index + 1], new_v[None], v[index + 1 :]])
        slope = jnp.concatenate([d[: index + 1], new_d[None], d[index + 1 :]])
        return Input(edges=edges, value=value, slope=slope)


def _exp_phi(lam, dt):
    """``E = e^x``, ``phi1 = (E - 1)/lam``, ``phi2 = (E - 1 - x)/lam^2`` with x = lam dt.

    One complex exponential per element. The divisions are safe per mode: an eigenvalue
    of exactly zero (the free yaw without damping) takes the limits dt and dt^2/2.
    Cancellation for small x costs absolute error ~1e-16/|lam|^2, far below anything
    measured.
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
        e, p1, p2 = _exp_phi(lam, dt)
        return e * z + p1 * fv + p2 * fs, z

    _, z_starts = jax.lax.scan(advance, z0, (jnp.diff(inp.edges), f_val, f_slope))
    return z_starts, f_val, f_slope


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


def linear_pitch(
    system: FlightTrain,
    inp: Input,
    ts: Float[Array, " N"],
    y0: tuple[Float[Array, " n"], Float[Array, " n"]] | None = None,
    mode: str = "exact",
    coords: tuple[int, ...] | None = None,
) -> Float[Array, " N"]:
    """Payload pitch (rad) of the linearised system at ``ts`` (s, any order).

    ``coords`` (static, from `pitch_subspace`) restricts the solve to the coordinates
    coupled to pitch. Per sample the closed form reduces to
    ``sum_i e^{a_i dt} (cos(b_i dt) K_ri - sin(b_i dt) K_ii) + P0 + P1 dt + P2 dt^2`` with
    per-segment constants, in real arithmetic (complex exponentials are slow on CPUs).
    """
    lin = linearise(system, mode)
    n = lin.n_dof
    if y0 is None:
        x0 = jnp.zeros(2 * n)
    else:
        x0 = jnp.concatenate([y0[0], y0[1]])
    pitch = system.pitch_index
    if coords is not None:
        idx = jnp.asarray(coords)
        lin = LinearModelView(lin, idx)
        x0 = jnp.concatenate([x0[:n][idx], x0[n:][idx]])
        pitch = coords.index(system.pitch_index)
    lam, vecs, vecs_inv, g_modal = modal_decomposition(lin)
    z0 = vecs_inv @ x0.astype(vecs.dtype)
    z_starts, f_val, f_slope = segment_starts(lam, g_modal, inp, z0)  # (S, 2m) each
    c = vecs[pitch]  # pitch = Re(sum_i c_i z_i)
    zero = jnp.abs(lam) < 1e-12
    inv = jnp.where(zero, 0.0, 1.0 / jnp.where(zero, 1.0, lam))
    alpha = c * z_starts
    beta = c * f_val * inv
    gamma = c * f_slope * inv**2
    k_coef = jnp.where(zero, alpha, alpha + beta + gamma)  # (S, 2m)
    p0 = jnp.sum(jnp.where(zero, 0.0, -jnp.real(beta + gamma)), axis=-1)
    p1 = jnp.sum(jnp.where(zero, jnp.real(c * f_val), -jnp.real(lam * gamma)), axis=-1)
    p2 = jnp.sum(jnp.where(zero, 0.5 * jnp.real(c * f_slope), 0.0), axis=-1)
    seg = jnp.clip(
        jnp.searchsorted(inp.edges, ts, side="right", method="compare_all") - 1,
        0,
        inp.edges.shape[0] - 2,
    )
    dt = ts - inp.edges[seg]
    arg_r, arg_i = jnp.real(lam) * dt[:, None], jnp.imag(lam) * dt[:, None]
    kc = k_coef[seg]
    osc = jnp.exp(arg_r) * (jnp.cos(arg_i) * jnp.real(kc) - jnp.sin(arg_i) * jnp.imag(kc))
    return jnp.sum(osc, axis=-1) + p0[seg] + dt * (p1[seg] + dt * p2[seg])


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


def diffrax_pitch(
    system: FlightTrain,
    inp: Input,
    ts: Float[Array, " N"],
    y0=None,
    mode: str = "exact",
    force_fn: Callable | None = None,
    extra=None,
    config: SolverConfig = SolverConfig(rtol=1e-8, atol=1e-10),
    adjoint: diffrax.AbstractAdjoint | None = None,
):
    """Payload pitch (rad) of the nonlinear solve at increasing ``ts`` and the
    solver's result code. ``force_fn(system, q, qdot, extra, mode)`` adds qddot."""
    # a Scenario-shaped carrier of the edges: solve() maps segments onto unit phase time
    scenario = _EdgesScenario(inp.edges, inp.value)

    def torque_fn(i, t_local, torques, edges, extra_):
        return inp.value[i] + inp.slope[i] * t_local

    traj = solve(
        system,
        scenario,
        ts,
        y0,
        mode=mode,
        config=config,
        window_s=jnp.asarray(1.0),
        torque_fn=torque_fn,
        force_fn=force_fn,
        extra=extra,
        adjoint=diffrax.ForwardMode() if adjoint is None else adjoint,
    )
    return traj.q[:, system.pitch_index], traj.result


class _EdgesScenario(eqx.Module):
    """The minimum of the `Scenario` interface that `solve` needs, for a given input."""

    _edges: Float[Array, " S1"]
    _values: Float[Array, "S 3"]

    def edges(self):
        return self._edges

    def torques(self):
        return self._values

    @property
    def t_on(self):
        return self._edges[1:2]

    @property
    def motor_off(self):
        return self._edges[1:2]

    @property
    def t_end(self):
        return self._edges[-1]


def linear_pitch_forced(
    system: FlightTrain,
    inp: Input,
    ts: Float[Array, " N"],
    y0: tuple[Float[Array, " n"], Float[Array, " n"]] | None,
    gen_force: Callable,
    mode: str = "exact",
    coords: tuple[int, ...] | None = None,
    n_grid: int | None = None,
) -> Float[Array, " N"]:
    r"""Payload pitch (rad) of the linearised flight train plus a nonlinear generalised force.

    ``gen_force(q, qdot)`` (full coordinate vectors, rad and rad/s) returns a generalised
    force (N m per coordinate), e.g. joint friction or drag; like every term of the
    linearisation it acts through the mass matrix at rest, $\ddot q \mathrel{+}= M_0^{-1}Q$.
    The response is the closed form of `linear_pitch` for the input plus a perturbation
    $\delta x$ that the force drives, integrated on a uniform grid of ``n_grid`` points
    from 0 to ``ts[-1]`` (static; default half the samples plus two) by second-order
    exponential time differencing (ETD2RK: exact for the linear part, the force
    interpolated linearly over each step from a predictor step),
    $$\delta x_{k+1} = \Phi \delta x_k + \Gamma_1 Q_k + \Gamma_2 (Q^*_{k+1} - Q_k)/H,$$
    $\Phi = e^{AH}$, $\Gamma_j = V\varphi_j(\Lambda, H)V^{-1}B$ (real arithmetic), and
    interpolated linearly to ``ts`` (increasing, repeats allowed). Error: a fraction
    $(\omega H)^2/12$ of the force's effect (1 % for the 0.67 Hz mode at H = 0.08 s).
    ``coords`` as in `linear_pitch`; the force sees the other coordinates at rest.
    """
    lin = linearise(system, mode)
    n = lin.n_dof
    x0 = jnp.zeros(2 * n) if y0 is None else jnp.concatenate([y0[0], y0[1]])
    sub = tuple(range(n)) if coords is None else tuple(coords)
    idx = jnp.asarray(sub)
    pitch = sub.index(system.pitch_index)
    view = LinearModelView(lin, idx)
    m = view.n_dof
    embed = np.zeros((n, m))
    embed[list(sub), np.arange(m)] = 1.0  # static: full vector = embed @ sub-vector
    embed = jnp.asarray(embed)
    x0 = jnp.concatenate([x0[:n][idx], x0[n:][idx]])
    lam, vecs, vecs_inv, g_modal = modal_decomposition(view)
    mass_inv = jnp.linalg.inv(lin.mass[idx][:, idx])
    b_force = vecs_inv @ jnp.concatenate([jnp.zeros((m, m)), mass_inv], axis=0).astype(vecs.dtype)
    z0 = vecs_inv @ x0.astype(vecs.dtype)
    z_starts, f_val, f_slope = segment_starts(lam, g_modal, inp, z0)
    n_grid = ts.shape[0] // 2 + 2 if n_grid is None else n_grid
    grid = jnp.linspace(0.0, ts[-1], n_grid)
    seg = jnp.clip(
        jnp.searchsorted(inp.edges, grid, side="right", method="compare_all") - 1,
        0,
        inp.edges.shape[0] - 2,
    )
    e, p1, p2 = _exp_phi(lam, (grid - inp.edges[seg])[:, None])
    x_lin = jnp.real((e * z_starts[seg] + p1 * f_val[seg] + p2 * f_slope[seg]) @ vecs.T)
    step_h = grid[1] - grid[0]
    e_h, p1_h, p2_h = _exp_phi(lam, step_h)
    phi = jnp.real((vecs * e_h) @ vecs_inv)
    gam1 = jnp.real((vecs * p1_h) @ b_force)
    gam2 = jnp.real((vecs * p2_h) @ b_force) / step_h

    def force(x):
        return embed.T @ gen_force(embed @ x[:m], embed @ x[m:])

    def step(dx, xs):
        xl, xl_next = xs
        f0 = force(xl + dx)
        pred = phi @ dx + gam1 @ f0
        f1 = force(xl_next + pred)
        dx_next = pred + gam2 @ (f1 - f0)
        return dx_next, dx_next[pitch]

    _, dpitch = jax.lax.scan(step, jnp.zeros(2 * m), (x_lin[:-1], x_lin[1:]), unroll=8)
    dpitch = jnp.concatenate([jnp.zeros((1,)), dpitch])
    base = linear_pitch(system, inp, ts, y0, mode=mode, coords=coords)
    return base + jnp.interp(ts, grid, dpitch)
