"""The search, through the exact linear engine: optax (Adam, cosine-decayed step) on the log
objective (reverse-mode gradients through `flighttrain.forward.linear_pitch` and the modal
residual energy), then optimistix's Levenberg-Marquardt on the residual vector
(`flighttrain.design.objective.residuals`; forward-mode Jacobian) to converge the
near-zero minimum that a first-order step only approaches."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import optimistix as optx

from ..errors import FlightTrainError
from ..systems import FlightTrain
from .move import Move
from .objective import Spread, batched_metrics, log_objective, residuals
from .profile import ShapeSpec, designed_profile, initial_beta
from .shapers import trapezoid

DEFAULT_STEPS = 100
DEFAULT_LEARNING_RATE = 0.08
DEFAULT_LM_STEPS = 60


@dataclasses.dataclass(frozen=True)
class Search:
    """The optimiser's outcome: cosine weights ``beta``, the log objective at the start,
    after Adam and at the end, Adam's history (one per step), the step counts."""

    beta: np.ndarray
    log_j_initial: float
    log_j_adam: float
    log_j_final: float
    history: np.ndarray
    steps: int
    lm_steps: int


def loss_function(system: FlightTrain, move: Move, spec: ShapeSpec, spread: Spread, coords,
                  window_s: float) -> Callable:
    """``beta -> log J`` (robust mean over ``spread``), jittable and differentiable."""
    reference = batched_metrics(system, spread, trapezoid(move), coords, window_s)

    def loss(beta):
        prof = designed_profile("designed", move, spec, beta)
        return log_objective(batched_metrics(system, spread, prof, coords, window_s), reference)

    return loss


def residual_function(system, move, spec, spread, coords, window_s) -> Callable:
    """``beta -> r`` (flat), ``sum r^2`` = the mean J over ``spread``."""
    reference = batched_metrics(system, spread, trapezoid(move), coords, window_s)

    def fn(beta, _args=None):
        prof = designed_profile("designed", move, spec, beta)
        r = residuals(batched_metrics(system, spread, prof, coords, window_s), reference)
        return r.reshape(-1) / np.sqrt(spread.n)

    return fn


def polish(fn: Callable, beta, max_steps: int = DEFAULT_LM_STEPS):
    """Levenberg-Marquardt from ``beta``; returns ``(beta, steps)`` (no raise on max steps)."""
    solver = optx.LevenbergMarquardt(rtol=1e-10, atol=1e-14)
    sol = optx.least_squares(fn, solver, jnp.asarray(beta), max_steps=max_steps, throw=False)
    return sol.value, int(sol.stats["num_steps"])


def optimise(
    system: FlightTrain,
    move: Move,
    spec: ShapeSpec,
    spread: Spread,
    coords,
    window_s: float,
    *,
    steps: int = DEFAULT_STEPS,
    learning_rate: float = DEFAULT_LEARNING_RATE,
    lm_steps: int = DEFAULT_LM_STEPS,
    beta0=None,
    progress: Callable[[int, float], None] | None = None,
) -> Search:
    """Minimise the objective over the cosine weights: Adam, then Levenberg-Marquardt;
    the best iterate is returned."""
    loss = loss_function(system, move, spec, spread, coords, window_s)
    value_and_grad = eqx.filter_jit(jax.value_and_grad(loss))
    opt = optax.adam(optax.cosine_decay_schedule(learning_rate, steps, alpha=0.02))

    @eqx.filter_jit
    def step(beta, state):
        value, grad = value_and_grad(beta)
        updates, state = opt.update(grad, state, beta)
        return optax.apply_updates(beta, updates), state, value

    beta = initial_beta(spec) if beta0 is None else jnp.asarray(beta0)
    state = opt.init(beta)
    best, best_value, history = beta, np.inf, []
    for i in range(steps):
        new, state, value = step(beta, state)
        v = float(value)
        if not np.isfinite(v):
            raise FlightTrainError(f"design: the objective became {v} at step {i}")
        if v < best_value:
            best, best_value = beta, v
        history.append(v)
        beta = new
        if progress is not None:
            progress(i + 1, v)
    final = float(loss(beta))
    if final < best_value:
        best, best_value = beta, final
    adam_value = best_value
    n_lm = 0
    if lm_steps > 0:
        fn = residual_function(system, move, spec, spread, coords, window_s)
        polished, n_lm = polish(fn, best, lm_steps)
        v = float(loss(polished))
        if np.isfinite(v) and v < best_value:
            best, best_value = polished, v
    return Search(
        beta=np.asarray(best),
        log_j_initial=history[0] if history else float(loss(beta)),
        log_j_adam=adam_value,
        log_j_final=best_value,
        history=np.asarray(history),
        steps=steps,
        lm_steps=n_lm,
    )
