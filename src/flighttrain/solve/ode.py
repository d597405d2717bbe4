r"""The nonlinear solve: diffrax over a whole torque profile in one jitted call.

The profile's segments ``[t_i, t_{i+1}]`` are mapped onto unit intervals of a phase time
``s``: $t = t_i + (s - i)(t_{i+1} - t_i)$ for $s \in [i, i+1]$, and the ODE is solved in
$s$ with $dy/ds = (t_{i+1} - t_i)\, f(t, y)$. The torque is constant on each unit
interval, so the discontinuities sit at the static integers (``jump_ts``), while the
segment edges stay traced: derivatives with respect to the motor-on time (or any other
edge) are exact, and runs with different motor times batch under `jax.vmap` without
recompiling. Requested sample times map to ``s`` by the same piecewise-linear map.

Default tolerances (rtol 1e-10, atol 1e-12 rad) keep P-P converged to < 1e-6 relative
(tested); Dopri8 with a PI step controller.
"""

from __future__ import annotations

from collections.abc import Callable

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, Float

from ..drive import Input, Scenario
from ..errors import FlightTrainError
from ..lagrangian import accelerations
from ..linear import dominant_pitch_period
from ..systems import FlightTrain
from ..trajectory import Trajectory, window_times
from .response import Response

# diffrax's failure codes, in the order of `Trajectory.result` (0 = success); the
# public comparison of `diffrax.RESULTS` items replaces reading their private value.
_FAILURES = tuple(
    name
    for name in ("max_steps_reached", "singular", "breakdown", "dt_min_reached", "event_occurred")
    if hasattr(diffrax.RESULTS, name)
)


def _result_code(result) -> Array:
    """``Trajectory.result`` of a diffrax result: 0 on success, else 1 + the index of the
    failure in `_FAILURES` (-1 for one not listed there)."""
    code = jnp.where(result == diffrax.RESULTS.successful, 0, -1)
    for i, name in enumerate(_FAILURES):
        code = jnp.where(result == getattr(diffrax.RESULTS, name), i + 1, code)
    return code.astype(jnp.int32)


def check_result(traj: Trajectory, what: str = "solve") -> Trajectory:
    """Raise `FlightTrainError` if the diffrax solve did not succeed."""
    codes = np.atleast_1d(np.asarray(traj.result))
    if np.any(codes != 0):
        bad = int(codes[codes != 0][0])
        if 1 <= bad <= len(_FAILURES):
            msg = diffrax.RESULTS[getattr(diffrax.RESULTS, _FAILURES[bad - 1])]
        else:
            msg = f"diffrax result code {bad}"
        raise FlightTrainError(
            f"{what}: the ODE solver failed ({msg}); try a larger --max-steps or looser "
            "tolerances, or check the system for unphysical values"
        )
    return traj


@jax.custom_batching.custom_vmap
def _any_in_batch(pred):
    """``any(pred)``, and under `jax.vmap` the any over the whole batch (unbatched), so a
    `lax.cond` on it stays a branch instead of becoming a select of both sides."""
    return jnp.any(pred)


@_any_in_batch.def_vmap
def _any_in_batch_vmap(axis_size, in_batched, pred):
    del axis_size, in_batched
    return jnp.any(pred), False


class SolverConfig(eqx.Module):
    """Tolerances and limits of the nonlinear solve."""

    rtol: float = eqx.field(static=True, default=1e-10)
    atol: float = eqx.field(static=True, default=1e-12)
    max_steps: int = eqx.field(static=True, default=400_000)
    pcoeff: float = eqx.field(static=True, default=0.3)
    icoeff: float = eqx.field(static=True, default=0.4)


def _phase_time(edges, t):
    """Map times ``t`` (s) to phase time ``s`` (segment i occupies [i, i+1])."""
    return jnp.interp(t, edges, jnp.arange(edges.shape[0], dtype=edges.dtype))


def _vector_field(system: FlightTrain, mode: str, torque_fn, force_fn):
    """``dy/ds`` for the flat state ``y = [q, qdot]`` (one array: half the kernels per
    Runge-Kutta stage of a ``(q, qdot)`` tuple)."""
    n = system.n_dof

    def field(s, y, args):
        edges, torques, extra = args
        n_seg = torques.shape[0]
        i = jnp.clip(jnp.floor(s).astype(jnp.int32), 0, n_seg - 1)
        h = edges[i + 1] - edges[i]
        t_local = (s - i) * h
        q, qdot = y[:n], y[n:]
        tau = torques[i] if torque_fn is None else torque_fn(i, t_local, torques, edges, extra)
        qddot = accelerations(system, q, qdot, tau, mode)
        if force_fn is not None:
            qddot = qddot + force_fn(system, q, qdot, extra, mode)
        return jnp.concatenate([qdot, qddot]) * h

    return field


def _lower_tableau(tab, dtype):
    """Dopri8's lower-triangular ``a`` as one (stages - 1, stages) array and its ``c``."""
    n_st = tab.num_stages
    a_low = np.zeros((n_st - 1, n_st))
    for i, a_i in enumerate(tab.a_lower):
        a_low[i, : a_i.shape[0]] = a_i
    return jnp.asarray(a_low, dtype=dtype), jnp.asarray(tab.c, dtype=dtype)


class Dopri8Lean(diffrax.Dopri8):
    """diffrax's Dopri8 (same tableau, FSAL, error estimate and dense output) with a
    leaner stage loop: a plain ``fori_loop`` over the 13 stages of a flat state, each
    stage input ``y0 + sum_j a_ij k_j`` one reduction over the ``(14, 2n)`` stage
    buffer. (Unrolling the stages runs ~5% faster but doubles the compile time.)"""

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        tab = self.tableau
        first_step, f0 = solver_state
        control = terms.contr(t0, t1)
        dt = t1 - t0
        stale = first_step | made_jump  # FSAL value missing (first step) or invalid
        f0 = lax.cond(
            _any_in_batch(stale),
            lambda: jnp.where(stale, terms.vf(t0, y0, args), f0),
            lambda: f0,
        )
        a_low, c = _lower_tableau(tab, y0.dtype)
        ks = jnp.zeros((tab.num_stages,) + y0.shape, y0.dtype).at[0].set(terms.prod(f0, control))

        def stage(i, carry):
            ks, _, _ = carry
            y_i = y0 + jnp.sum(a_low[i][:, None] * ks, axis=0)
            f_i = terms.vf(t0 + c[i] * dt, y_i, args)
            return ks.at[i + 1].set(terms.prod(f_i, control)), y_i, f_i

        ks, y1, f1 = lax.fori_loop(0, tab.num_stages - 1, stage, (ks, y0, f0))
        # y1 is the last stage's input (SSAL); f1 = f(t1, y1) is the next step's f0
        y_error = jnp.sum(jnp.asarray(tab.b_error, dtype=y0.dtype)[:, None] * ks, axis=0)
        dense_info = dict(y0=y0, y1=y1, k=ks)
        return y1, y_error, dense_info, (jnp.array(False), f1), diffrax.RESULTS.successful


def _controller(config: SolverConfig, n_seg: int):
    """PI step control, with a step ending at every segment edge (the integers)."""
    return diffrax.ClipStepSizeController(
        diffrax.PIDController(
            rtol=config.rtol, atol=config.atol, pcoeff=config.pcoeff, icoeff=config.icoeff
        ),
        jump_ts=jnp.arange(1, n_seg, dtype=float),
    )


def _flat_y0(n: int, y0) -> Float[Array, " 2n"]:
    if y0 is None:
        y0 = (jnp.zeros(n), jnp.zeros(n))
    return jnp.concatenate([jnp.asarray(y0[0], dtype=float), jnp.asarray(y0[1], dtype=float)])


def _trajectory(system, sol, ts, window_t, order) -> Trajectory:
    """The `Trajectory` of a solve saved on the sorted union of ``ts`` and the windows."""
    n = system.n_dof
    y_all = sol.ys[jnp.argsort(order)]
    n_t = ts.shape[0]
    return Trajectory(
        t=ts,
        q=y_all[:n_t, :n],
        qdot=y_all[:n_t, n:],
        window_t=window_t,
        window_pitch=y_all[n_t:, system.pitch_index].reshape(window_t.shape),
        num_steps=sol.stats["num_accepted_steps"],
        num_rejected=sol.stats["num_rejected_steps"],
        result=_result_code(sol.result),
        pitch_index=system.pitch_index,
        roll_index=system.roll_index,
        yaw_index=system.yaw_index,
    )


def solve(
    system: FlightTrain,
    scenario: Scenario,
    ts: Float[Array, " N"],
    y0: tuple[Float[Array, " n"], Float[Array, " n"]] | None = None,
    *,
    mode: str = "exact",
    config: SolverConfig = SolverConfig(),
    window_s: Float[Array, ""] | None = None,
    torque_fn=None,
    force_fn=None,
    extra=None,
    adjoint: diffrax.AbstractAdjoint | None = None,
) -> Trajectory:
    """Solve the nonlinear equations of motion over the whole scenario.

    **Arguments:**

    - `system`, `scenario`: what to solve; ``mode`` ``"exact"`` or ``"thesis"``.
    - `ts`: increasing sample times (s), within ``[0, scenario.t_end]``.
    - `y0`: initial ``(q, qdot)`` (rad, rad/s) at t = 0; rest by default.
    - `window_s`: P-P window length (s); the dominant pitch period by default.
    - `torque_fn(i, t_local, torques, edges, extra)`, `force_fn(system, q, qdot, extra,
      mode)`: hooks for model extensions (`flighttrain.effects`): the torque on segment
      ``i`` at ``t_local`` s into it, and an extra acceleration (rad/s^2).
    - `adjoint`: diffrax adjoint; `diffrax.ForwardMode()` for `jax.jacfwd`.

    Pure and jittable: wrap in `eqx.filter_jit` / `eqx.filter_vmap`. Failures are
    reported in ``result`` (see `check_result`), not raised.
    """
    edges = scenario.edges()
    torques = scenario.torques()
    n_seg = torques.shape[0]
    if window_s is None:
        window_s = dominant_pitch_period(system, mode)
    window_t = window_times(scenario, window_s)
    ts = jnp.asarray(ts, dtype=float)
    # One save grid, the sorted union of ts and the P-P windows: one dense-output pass per
    # step instead of three.
    t_all = jnp.concatenate([ts, window_t.reshape(-1)])
    order = jnp.argsort(t_all)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(_vector_field(system, mode, torque_fn, force_fn)),
        Dopri8Lean(),
        t0=0.0,
        t1=float(n_seg),
        dt0=None,
        y0=_flat_y0(system.n_dof, y0),
        args=(edges, torques, extra),
        saveat=diffrax.SaveAt(ts=_phase_time(edges, t_all[order])),
        stepsize_controller=_controller(config, n_seg),
        max_steps=config.max_steps,
        throw=False,
        adjoint=diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint,
    )
    return _trajectory(system, sol, ts, window_t, order)


# ----------------------------------------------------------------------------- an Input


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
    traj = _solve_input(system, inp, ts, y0, mode, force_fn, extra, config, adjoint)
    return traj.q[:, system.pitch_index], traj.result


def _solve_input(system, inp: Input, ts, y0, mode, force_fn, extra, config, adjoint):
    """`solve` driven by the piecewise-linear ``inp`` (through its ``torque_fn`` hook)."""
    # a Scenario-shaped carrier of the edges: solve() maps segments onto unit phase time
    scenario = _EdgesScenario(inp.edges, inp.value)

    def torque_fn(i, t_local, torques, edges, extra_):
        return inp.value[i] + inp.slope[i] * t_local

    return solve(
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


class ODE(eqx.Module):
    """Engine: the nonlinear solve (`solve`) of a scenario, or of an `Input` (forward-mode
    derivatives by default, as `diffrax_pitch`); every coordinate."""

    mode: str = eqx.field(static=True, default="exact")
    config: SolverConfig = SolverConfig()
    force_fn: Callable | None = eqx.field(static=True, default=None)
    extra: object = None
    adjoint: diffrax.AbstractAdjoint | None = None

    def __call__(self, system: FlightTrain, drive, ts, y0=None) -> Response:
        ts = jnp.asarray(ts, dtype=float)
        if isinstance(drive, Input):
            traj = _solve_input(
                system,
                drive,
                ts,
                y0,
                self.mode,
                self.force_fn,
                self.extra,
                self.config,
                self.adjoint,
            )
        else:
            traj = solve(
                system,
                drive,
                ts,
                y0,
                mode=self.mode,
                config=self.config,
                force_fn=self.force_fn,
                extra=self.extra,
                adjoint=self.adjoint,
            )
        return Response(
            t=ts, pitch=traj.q[:, system.pitch_index], q=traj.q, qdot=traj.qdot, result=traj.result
        )
