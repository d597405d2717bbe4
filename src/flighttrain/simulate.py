"""The nonlinear solve of a scenario, raising on failure: `simulate` (jitted) on a uniform
output grid. The solve itself is `flighttrain.solve.ode` (``solve``, ``SolverConfig``,
``check_result`` are re-exported here).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .drive import Scenario
from .errors import FlightTrainError
from .solve.ode import SolverConfig, check_result, solve
from .systems import FlightTrain
from .trajectory import Trajectory

__all__ = ["SolverConfig", "check_result", "default_times", "simulate", "solve"]


def default_times(scenario: Scenario, dt: float | None = None) -> np.ndarray:
    """A uniform output grid over the whole scenario (0.01 s below 1000 s, else 0.05 s)."""
    t_end = float(scenario.t_end)
    if dt is None:
        dt = 0.01 if t_end < 1000 else 0.05
    n = int(np.floor(t_end / dt + 1e-9)) + 1
    return np.linspace(0.0, (n - 1) * dt, n)


@eqx.filter_jit
def _solve_jit(system, scenario, ts, y0, mode, config):
    return solve(system, scenario, ts, y0, mode=mode, config=config)


def simulate(
    system: FlightTrain,
    scenario: Scenario,
    *,
    mode: str = "exact",
    ts=None,
    dt: float | None = None,
    y0=None,
    config: SolverConfig = SolverConfig(),
) -> Trajectory:
    """Jitted `solve` on a uniform output grid (or ``ts``), raising if the solver fails."""
    if mode not in ("exact", "thesis"):
        raise FlightTrainError(f"--mode must be 'exact' or 'thesis', got {mode!r}")
    ts = default_times(scenario, dt) if ts is None else np.asarray(ts, dtype=float)
    if np.any(np.diff(ts) <= 0):
        raise FlightTrainError("sample times must be strictly increasing")
    traj = _solve_jit(system, scenario, jnp.asarray(ts), y0, mode, config)
    return check_result(traj, f"simulate {system.name}/{scenario.name}")
