"""A solved run and its metrics: peak-to-peak, max |pitch|, settle time (definitions in
`flighttrain.metrics`).

Shared by the nonlinear solve (`flighttrain.simulate`) and the exact linear response
(`flighttrain.linear`), so every metric is computed the same way for both.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from . import metrics
from .drive import Scenario
from .metrics import N_WINDOW  # noqa: F401  (re-exported: design and tests read it here)


def window_times(scenario: Scenario, window_s) -> Float[Array, "W K"]:
    """Sample times (s) of the P-P windows: ``window_s`` after each motor-on and each
    motor-off, rows alternating (on, off) per move, clipped to the run's end."""
    starts = jnp.stack([scenario.t_on, scenario.motor_off], axis=-1).reshape(-1)
    return metrics.window_times(starts, window_s, scenario.t_end)


class Trajectory(eqx.Module):
    """A solved run.

    ``t`` (N,) s; ``q``, ``qdot`` (N, n) rad, rad/s; ``window_t``/``window_pitch``
    (2 n_moves, N_WINDOW): one dominant pitch period after each motor-on and each
    motor-off (rows alternate on/off), for the P-P metrics; ``num_steps`` accepted
    solver steps; ``result`` 0 on success, else a failure code (named by
    `flighttrain.simulate.check_result`).
    """

    t: Float[Array, " N"]
    q: Float[Array, "N n"]
    qdot: Float[Array, "N n"]
    window_t: Float[Array, "W K"]
    window_pitch: Float[Array, "W K"]
    num_steps: Array
    num_rejected: Array
    result: Array
    pitch_index: int = eqx.field(static=True)
    roll_index: int = eqx.field(static=True)
    yaw_index: int | None = eqx.field(static=True)

    @property
    def pitch_deg(self):
        """Payload pitch (deg): the last joint's theta (absolute angles, Y-X-Z Euler)."""
        return jnp.rad2deg(self.q[..., self.pitch_index])

    @property
    def roll_deg(self):
        return jnp.rad2deg(self.q[..., self.roll_index])

    @property
    def yaw_deg(self):
        if self.yaw_index is None:
            return jnp.zeros_like(self.q[..., 0])
        return jnp.rad2deg(self.q[..., self.yaw_index])


#: P-P of uniformly sampled windows (`flighttrain.metrics.refined_pp`)
window_pp = metrics.refined_pp


def start_stop_pp_deg(
    traj: Trajectory,
) -> tuple[Float[Array, " n_moves"], Float[Array, " n_moves"]]:
    """Start and stop peak-to-peak pitch (deg) of every move.

    Start P-P: max minus min of the payload pitch over one period of the dominant pitch
    mode after motor-on. Stop P-P: the same after motor-off (the recorded motor stop).
    """
    pp = jnp.rad2deg(window_pp(traj.window_pitch))
    return pp[..., 0::2], pp[..., 1::2]


#: the sampled settle time (`flighttrain.metrics.settle_time_s`)
settle_time = metrics.settle_time_s


@eqx.filter_jit
def _summary_values(traj: Trajectory, scenario: Scenario, threshold_deg):
    """The arrays of `summary`, in one compiled program (run eagerly, op by op, they cost
    a second of small compilations)."""
    start, stop = start_stop_pp_deg(traj)
    pitch = traj.pitch_deg
    max_abs = jnp.maximum(jnp.max(jnp.abs(pitch)), jnp.rad2deg(jnp.max(jnp.abs(traj.window_pitch))))
    t_off = scenario.motor_off[-1]
    settle = settle_time(traj.t, pitch, t_off, threshold_deg)
    settle_10 = settle_time(traj.t, pitch, t_off, metrics.relative_threshold(max_abs, 0.1))
    return start, stop, max_abs, settle, settle_10


def summary(traj: Trajectory, scenario: Scenario, threshold_deg: float = 0.1) -> dict:
    """Run metrics (deg, s) as plain floats.

    ``start_pp_deg`` / ``stop_pp_deg`` (first move's start, last move's stop),
    ``max_abs_pitch_deg``, ``settle_time_s`` (|pitch| below ``threshold_deg`` after
    the last motor-off) and ``settle_time_10pct_s`` (below 10% of the max |pitch|).
    """
    start, stop, max_abs, settle, settle_10 = _summary_values(
        traj, scenario, jnp.asarray(threshold_deg, dtype=float)
    )
    return dict(
        start_pp_deg=float(start[0]),
        stop_pp_deg=float(stop[-1]),
        start_pp_deg_per_move=[float(x) for x in start],
        stop_pp_deg_per_move=[float(x) for x in stop],
        max_abs_pitch_deg=float(max_abs),
        settle_threshold_deg=float(threshold_deg),
        settle_time_s=float(settle),
        settle_time_10pct_s=float(settle_10),
        solver_steps=int(traj.num_steps),
        solver_rejected_steps=int(traj.num_rejected),
    )
