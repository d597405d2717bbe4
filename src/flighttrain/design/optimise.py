"""The search, through the exact linear engine: optax (Adam, cosine-decayed step) on the log
objective (reverse-mode gradients through `flighttrain.forward.linear_pitch` and the modal
residual energy), then optimistix's Levenberg-Marquardt on the residual vector
(`flighttrain.design.objective.residuals`) to converge the near-zero minimum that a
first-order step only approaches. Every function is compiled once per problem shape: a
`Problem` carries the data as leaves, so the Pareto front's designs share compilations."""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import optimistix as optx

from ..errors import FlightTrainError
from ..systems import FlightTrain
from .evaluate import LinearMetrics
from .move import Move
from .objective import (
    POWER,
    Spread,
    batched_metrics,
    batched_metrics_jit,
    log_objective,
    log_power_mean,
    objective_terms,
    residuals,
)
from .profile import ShapeSpec, designed_profile, initial_beta
from .shapers import trapezoid

DEFAULT_STEPS = 100
DEFAULT_LEARNING_RATE = 0.08
DEFAULT_LM_STEPS = 60


class Problem(eqx.Module):
    """A design problem: the system, the model draws, the shape's spec, the trapezoid's
    metrics on the same draws (the normaliser); static: the move, the pitch coordinates
    and the P-P window (s)."""

    system: FlightTrain
    spread: Spread
    spec: ShapeSpec
    reference: LinearMetrics
    move: Move = eqx.field(static=True)
    coords: tuple[int, ...] = eqx.field(static=True)
    window_s: float = eqx.field(static=True)


def problem(system, move, spec, spread, coords, window_s) -> Problem:
    coords, window_s = tuple(coords), float(window_s)
    ref = batched_metrics_jit(system, spread, trapezoid(move), coords, window_s)
    return Problem(system, spread, spec, ref, move, coords, window_s)


def _metrics(beta, pb: Problem):
    prof = designed_profile("designed", pb.move, pb.spec, beta)
    return batched_metrics(pb.system, pb.spread, prof, pb.coords, pb.window_s)


def log_j(beta, pb: Problem):
    """log of the mean objective J over the problem's draws."""
    return log_objective(_metrics(beta, pb), pb.reference)


def flat_residuals(beta, args):
    """The residual vector (flat), each draw's weighted by ``sqrt(w_d)``:
    ``sum r^2 = sum_d w_d J_d / N``."""
    pb, weights = args
    r = residuals(_metrics(beta, pb), pb.reference) * jnp.sqrt(weights)[:, None]
    return r.reshape(-1) / np.sqrt(r.shape[0])


@eqx.filter_jit
def _draw_objective(beta, pb: Problem):
    return objective_terms(_metrics(beta, pb), pb.reference)


def _log_j_value(beta, pb: Problem) -> float:
    """`log_j` at ``beta`` as a number, from the per-draw terms (`_draw_objective`, which
    the polish compiles anyway: one compilation fewer than a jitted `log_j`)."""
    return float(log_power_mean(_draw_objective(beta, pb)))


@functools.lru_cache(maxsize=8)
def _adam(learning_rate: float, steps: int):
    return optax.adam(optax.cosine_decay_schedule(learning_rate, steps, alpha=0.02))


@eqx.filter_jit
def _adam_step(beta, state, pb: Problem, opt):
    value, grad = jax.value_and_grad(log_j)(beta, pb)
    updates, state = opt.update(grad, state, beta)
    return optax.apply_updates(beta, updates), state, value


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


def polish(pb: Problem, beta, max_steps: int = DEFAULT_LM_STEPS, rounds: int = 3):
    """Levenberg-Marquardt from ``beta``; returns ``(beta, steps)`` (no raise on max steps).

    With several draws, iteratively reweighted: round ``i`` weights draw d by
    ``J_d^{q-1}`` at the round's start (normalised), the least-squares form of the power
    mean's gradient (`POWER`), ``max_steps`` shared by the rounds; a single model gets one
    round of ``rounds * max_steps`` (it converges to ~0 where a long search pays off)."""
    solver = optx.LevenbergMarquardt(rtol=1e-10, atol=1e-14)
    n = int(pb.spread.k.shape[0])
    beta, total = jnp.asarray(beta), 0
    for _ in range(rounds if n > 1 else 1):
        j = _draw_objective(beta, pb)
        w = (j / jnp.max(j)) ** (POWER - 1) if n > 1 else jnp.ones(1)
        # robust: the steps shared by the rounds; nominal: one round of all of them
        steps = max_steps // rounds if n > 1 else max_steps * rounds
        sol = optx.least_squares(flat_residuals, solver, beta, args=(pb, w),
                                 max_steps=steps, throw=False)
        beta, total = sol.value, total + int(sol.stats["num_steps"])
    return beta, total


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
    pb = problem(system, move, spec, spread, coords, window_s)
    opt = _adam(float(learning_rate), int(steps))
    beta = initial_beta(spec) if beta0 is None else jnp.asarray(beta0)
    state = opt.init(beta)
    best, best_value, history = beta, _log_j_value(beta, pb), []
    first = best_value
    for i in range(steps):
        new, state, value = _adam_step(beta, state, pb, opt)
        v = float(value)
        if not np.isfinite(v):
            raise FlightTrainError(f"design: the objective became {v} at step {i}")
        if v < best_value:
            best, best_value = beta, v
        history.append(v)
        beta = new
        if progress is not None:
            progress(i + 1, v)
    final = _log_j_value(beta, pb)
    if final < best_value:
        best, best_value = beta, final
    adam_value, n_lm = best_value, 0
    if lm_steps > 0:
        polished, n_lm = polish(pb, best, lm_steps)
        v = _log_j_value(polished, pb)
        if np.isfinite(v) and v < best_value:
            best, best_value = polished, v
    return Search(np.asarray(best), first, adam_value, best_value, np.asarray(history),
                  steps, n_lm)


def loss_function(system, move, spec, spread, coords, window_s) -> Callable:
    """``beta -> log J`` for one problem (for tests and exploration)."""
    pb = problem(system, move, spec, spread, coords, window_s)
    return lambda beta: log_j(beta, pb)
