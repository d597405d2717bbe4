r"""The linearised flight train plus a nonlinear generalised force (friction, drag).

The response is the closed form of `flighttrain.solve.closed_form.linear_pitch` for the
input plus a perturbation $\delta x$ that the force drives, integrated on a uniform
grid by second-order exponential time differencing (ETD2RK: exact for the linear part,
the force interpolated linearly over each step from a predictor step),
$$\delta x_{k+1} = \Phi \delta x_k + \Gamma_1 Q_k + \Gamma_2 (Q^*_{k+1} - Q_k)/H,$$
$\Phi = e^{AH}$, $\Gamma_j = V\varphi_j(\Lambda, H)V^{-1}B$ (real arithmetic).
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..drive import Input
from ..linear import linearise, modal_decomposition
from ..systems import FlightTrain
from .closed_form import (
    LinearModelView,
    exp_phi,
    flat_state,
    linear_pitch,
    real_outputs,
    segment_starts,
)
from .response import Response


def _etd2_matrices(lam, vecs, vecs_inv, b_force, step_h):
    """``(Phi, Gamma1, Gamma2 / H)`` of one ETD2RK step of ``step_h`` s (real)."""
    e_h, p1_h, p2_h = exp_phi(lam, step_h)
    phi = jnp.real((vecs * e_h) @ vecs_inv)
    gam1 = jnp.real((vecs * p1_h) @ b_force)
    gam2 = jnp.real((vecs * p2_h) @ b_force) / step_h
    return phi, gam1, gam2


def _matvec(a, v):
    """``a @ v`` as a broadcast product and a sum: fused with the step's other arithmetic
    (a separate dot per product cost a CPU more than the products themselves)."""
    return jnp.sum(a * v[None, :], axis=-1)


def _perturbation_pitch(x_lin, force, mats, m: int, pitch: int):
    """Pitch (rad) of the perturbation ``dx`` on the grid of ``x_lin`` (G, 2m): the
    ETD2RK steps, the force ``force(x)`` evaluated at the linear state plus ``dx``."""
    phi, gam1, gam2 = mats

    def step(dx, xs):
        xl, xl_next = xs
        f0 = force(xl + dx)
        pred = _matvec(phi, dx) + _matvec(gam1, f0)
        f1 = force(xl_next + pred)
        dx_next = pred + _matvec(gam2, f1 - f0)
        return dx_next, dx_next[pitch]

    _, dpitch = jax.lax.scan(step, jnp.zeros(2 * m), (x_lin[:-1], x_lin[1:]), unroll=8)
    return jnp.concatenate([jnp.zeros((1,)), dpitch])


def linear_pitch_forced(
    system: FlightTrain,
    inp: Input,
    ts: Float[Array, " N"],
    y0: tuple[Float[Array, " n"], Float[Array, " n"]] | None,
    gen_force: Callable,
    mode: str = "exact",
    coords: tuple[int, ...] | None = None,
    n_grid: int | None = None,
    fold_conjugates: bool = False,
) -> Float[Array, " N"]:
    r"""Payload pitch (rad) of the linearised flight train plus a nonlinear generalised force.

    ``gen_force(q, qdot)`` (full coordinate vectors, rad and rad/s) returns a generalised
    force (N m per coordinate), e.g. joint friction or drag; like every term of the
    linearisation it acts through the mass matrix at rest, $\ddot q \mathrel{+}= M_0^{-1}Q$.
    The perturbation it drives (module docstring) is integrated on a uniform grid of
    ``n_grid`` points from 0 to ``ts[-1]`` (static; default half the samples plus two)
    and interpolated linearly to ``ts`` (increasing, repeats allowed). Error: a fraction
    $(\omega H)^2/12$ of the force's effect (1 % for the 0.67 Hz mode at H = 0.08 s).
    ``coords`` and ``fold_conjugates`` as in `linear_pitch`; the force sees the other
    coordinates at rest.
    """
    lin = linearise(system, mode)
    n = lin.n_dof
    x0 = flat_state(n, y0)
    sub = tuple(range(n)) if coords is None else tuple(coords)
    idx = jnp.asarray(sub)
    view = LinearModelView(lin, idx)
    m = view.n_dof
    # static: the full vector from the sub-vector (zeros elsewhere), by a gather
    where = np.full(n, m)
    where[list(sub)] = np.arange(m)
    x0 = jnp.concatenate([x0[:n][idx], x0[n:][idx]])
    lam, vecs, vecs_inv, g_modal = modal_decomposition(view)
    mass_inv = jnp.linalg.inv(lin.mass[idx][:, idx])
    b_force = vecs_inv @ jnp.concatenate([jnp.zeros((m, m)), mass_inv], axis=0).astype(vecs.dtype)
    starts = segment_starts(lam, g_modal, inp, vecs_inv @ x0.astype(vecs.dtype))
    n_grid = ts.shape[0] // 2 + 2 if n_grid is None else n_grid
    grid = jnp.linspace(0.0, ts[-1], n_grid)
    x_lin = real_outputs(lam, vecs, starts, inp.edges, grid, fold_conjugates)  # (G, 2m)
    mats = _etd2_matrices(lam, vecs, vecs_inv, b_force, grid[1] - grid[0])

    def full(v):
        return jnp.concatenate([v, jnp.zeros((1,), v.dtype)])[where]

    def force(x):
        return gen_force(full(x[:m]), full(x[m:]))[np.asarray(sub)]

    dpitch = _perturbation_pitch(x_lin, force, mats, m, sub.index(system.pitch_index))
    base = linear_pitch(system, inp, ts, y0, mode=mode, coords=coords,
                        fold_conjugates=fold_conjugates)
    return base + jnp.interp(ts, grid, dpitch)


class Forced(eqx.Module):
    """Engine: `linear_pitch_forced` (the pitch only) with the generalised force
    ``gen_force(q, qdot)``."""

    gen_force: Callable
    mode: str = eqx.field(static=True, default="exact")
    coords: tuple[int, ...] | None = eqx.field(static=True, default=None)
    n_grid: int | None = eqx.field(static=True, default=None)
    fold_conjugates: bool = eqx.field(static=True, default=False)

    def __call__(self, system: FlightTrain, drive: Input, ts, y0=None) -> Response:
        ts = jnp.asarray(ts, dtype=float)
        pitch = linear_pitch_forced(
            system, drive, ts, y0, self.gen_force, self.mode, self.coords, self.n_grid,
            self.fold_conjugates,
        )
        return Response(t=ts, pitch=pitch)
