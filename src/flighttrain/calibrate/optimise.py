"""The optimisers: a robust start with optax (Adam on a Cauchy loss, `optax_start`)
on the fast exact-linear engine, then Levenberg-Marquardt (`levenberg_marquardt`)
to the Gauss-Newton stop rule ``GN_TOL``.

`minimise_lm` is the package's one Levenberg-Marquardt: a function of a
normal-equations callback, a start, the free mask and an `LMOptions` record (damping
factors, trials, stop rule); the fit calls it with `FIT_LM`, the diagnosis's workspace
with its own options."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from .problem import Problem, normal_equations, problem_loss_jit
from .recipe import Recipe


@eqx.filter_jit
def _vg_jit(problem: Problem, theta, engine: str, robust: bool):
    def loss(theta):
        res = problem.residuals(theta, engine)
        prior = 0.5 * jnp.sum(problem.prior_residuals(theta) ** 2)
        if robust:  # Cauchy loss: outliers and a far start do not dominate
            return sum(jnp.sum(jnp.log1p(r**2)) for r in res.values()) + prior
        return 0.5 * sum(jnp.sum(r**2) for r in res.values()) + prior

    return jax.value_and_grad(loss)(theta)


#: the robust start's optimiser (module level: one object, so the compiled step is reused)
ADAM = optax.adam(0.05)


@eqx.filter_jit
def _adam_step(problem: Problem, theta, state, mask):
    """One Adam step of `optax_start` (the Cauchy loss's value at ``theta`` and the
    moved ``theta`` and state) in one compiled program: the 150 steps dispatched the
    optimiser's arithmetic op by op before (~45 ms a step)."""
    value, grad = _vg_jit(problem, theta, "linear", True)
    updates, state = ADAM.update(grad * mask, state, theta)
    return value, optax.apply_updates(theta, updates * mask), state


def optax_start(
    problem: Problem,
    theta0,
    recipe: Recipe,
    progress=None,
    stride: int = 4,
    free: np.ndarray | None = None,
):
    """Robust start on the linear engine: optax Adam on a Cauchy loss over every
    ``stride``-th sample, so that a far start (k = 9, f = 1) and outliers do not
    dominate; Levenberg-Marquardt then converges on the full Gaussian likelihood.
    Parameters with ``free`` False stay where they are."""
    sub = _subsample(problem, stride)
    mask = jnp.ones(len(theta0)) if free is None else jnp.asarray(free, dtype=float)
    theta = jnp.asarray(theta0)
    state = ADAM.init(theta)
    value = jnp.inf
    for i in range(recipe.adam_steps):
        value, theta, state = _adam_step(sub, theta, state, mask)
        if progress:
            progress("adam", i + 1, recipe.adam_steps)
    # tanh-bounded shifts pushed to saturation would give Levenberg-Marquardt no gradient
    idx = jnp.asarray(problem.layout.shift_indices, dtype=int)
    if idx.size:
        theta = theta.at[idx].set(jnp.clip(theta[idx], -1.5, 1.5))
    return np.asarray(theta), dict(
        adam_steps=recipe.adam_steps, adam_stride=stride, adam_cauchy_loss=float(value)
    )


def _subsample(problem: Problem, stride: int) -> Problem:
    def sub(tree):
        return jax.tree.map(lambda a: a[:, ::stride] if a.ndim == 2 else a, tree)

    inputs = {
        s: eqx.tree_at(lambda r: (r.t, r.dt), ri, (ri.t[:, ::stride], ri.dt * stride))
        for s, ri in problem.inputs.items()
    }
    return Problem(
        models=problem.models,
        inputs=inputs,
        y=sub(problem.y),
        w=sub(problem.w),
        layout=problem.layout,
    )


GN_TOL = 1e-3


@dataclasses.dataclass(frozen=True)
class LMOptions:
    """How `minimise_lm` damps, retries and stops.

    **Arguments:** `max_iter` outer iterations (accepted steps at most); `lam0` the start
    damping; a step accepted divides the damping by `lam_decrease` (not below `lam_min`),
    one rejected multiplies it by `lam_increase`, at most `tries` trials per iteration (no
    accepted trial ends the run, not converged); `singular_increase`: a singular damped
    system multiplies the damping by it and counts as a trial (``None``: it raises
    `numpy.linalg.LinAlgError`). `stop`: ``"gauss_newton"`` stops (converged) before a
    step when the undamped Gauss-Newton step would lower the loss by less than `tol`
    (loss units, half the chi^2), also checked after the last iteration;
    ``"chi2_gain"`` stops (converged) after an accepted step that lowered the chi^2 by
    less than `tol` (chi^2 units).
    """

    max_iter: int = 20
    lam0: float = 1e-3
    lam_decrease: float = 3.0
    lam_increase: float = 4.0
    lam_min: float = 1e-9
    tries: int = 12
    singular_increase: float | None = None
    stop: str = "gauss_newton"
    tol: float = GN_TOL

    def __post_init__(self):
        if self.stop not in ("gauss_newton", "chi2_gain"):
            raise ValueError(f"stop: 'gauss_newton' or 'chi2_gain', got {self.stop!r}")
        if self.max_iter < 0 or self.tries < 1:
            raise ValueError("max_iter must be >= 0 and tries >= 1")
        if not (self.lam_decrease > 1 and self.lam_increase > 1):
            raise ValueError("lam_decrease and lam_increase must be > 1")


#: the fit's options: lambda/3 on success, x4 on failure, 12 tries, Gauss-Newton stop
FIT_LM = LMOptions()


@dataclasses.dataclass(frozen=True)
class LMSolution:
    """Where `minimise_lm` stopped: ``theta``, ``loss`` and the normal equations there
    (``jtj``, ``jtr``, the callback's ``aux``), ``iterations`` (accepted steps; with the
    chi2 stop or a failed iteration, the iteration it stopped in), ``history`` (the
    loss after each accepted step, the start first), ``converged`` and the Gauss-Newton
    ``predicted_decrease`` at the end (NaN with the chi2 stop: not computed)."""

    theta: np.ndarray
    loss: float
    jtj: np.ndarray
    jtr: np.ndarray
    aux: Any
    iterations: int
    history: list
    converged: bool
    predicted_decrease: float


def _damped_step(theta, a, b, f_idx, lam, loss, loss_fn, opts: LMOptions):
    """Up to ``opts.tries`` damped trials (Marquardt's diagonal scaling); returns
    ``(trial, its loss, new lambda)`` of the first that does not raise the loss, or
    ``(None, None, lambda)``."""
    diag = np.diag(a).copy()
    diag[diag <= 0] = 1.0
    for _ in range(opts.tries):
        step = np.zeros_like(theta)
        try:
            step[f_idx] = np.linalg.solve(a + lam * np.diag(diag), -b)
        except np.linalg.LinAlgError:
            if opts.singular_increase is None:
                raise
            lam *= opts.singular_increase
            continue
        trial = theta + step
        new_loss = loss_fn(trial)
        if np.isfinite(new_loss) and new_loss <= loss:
            return trial, new_loss, max(lam / opts.lam_decrease, opts.lam_min)
        lam *= opts.lam_increase
    return None, None, lam


def minimise_lm(
    normal_eq: Callable[[np.ndarray], tuple],
    loss_fn: Callable[[np.ndarray], float],
    theta,
    free: np.ndarray | None = None,
    options: LMOptions = FIT_LM,
    progress: Callable[[int, int], None] | None = None,
) -> LMSolution:
    """Levenberg-Marquardt on a sum of squares, given its normal equations.

    **Arguments:** `normal_eq(theta) -> (loss, J^T J, J^T r, aux)` (loss = half the chi^2;
    ``aux`` is passed through, e.g. per-run blocks); `loss_fn(theta) -> float` the loss of
    a trial; `theta` the start; `free` the parameters that move (default all); `options`
    an `LMOptions`; `progress(i, n)` after each accepted step (and ``(0, n)`` first).

    **Returns:** an `LMSolution`.
    """
    opts = options
    theta = np.asarray(theta, dtype=float)
    free = np.ones(len(theta), bool) if free is None else np.asarray(free, bool)
    f_idx = np.where(free)[0]
    gauss_newton = opts.stop == "gauss_newton"
    lam = opts.lam0
    if progress:
        progress(0, opts.max_iter)
    loss, jtj, jtr, aux = normal_eq(theta)
    history, converged, it, predicted = [loss], False, 0, np.inf if gauss_newton else np.nan
    for it in range(1, opts.max_iter + 1):
        if gauss_newton:
            predicted = _gn_step(jtj, jtr, f_idx)[1]
            if predicted < opts.tol:
                converged, it = True, it - 1
                break
        a, b = jtj[np.ix_(f_idx, f_idx)], jtr[f_idx]
        trial, new_loss, lam = _damped_step(theta, a, b, f_idx, lam, loss, loss_fn, opts)
        if trial is None:
            break
        theta, gain = trial, loss - new_loss
        loss, jtj, jtr, aux = normal_eq(theta)
        history.append(loss)
        if progress:
            progress(it, opts.max_iter)
        if not gauss_newton and 2 * gain < opts.tol:
            converged = True
            break
    else:
        if gauss_newton:
            predicted = _gn_step(jtj, jtr, f_idx)[1]
            converged = predicted < opts.tol
    return LMSolution(theta, loss, jtj, jtr, aux, it, history, converged, predicted)


def levenberg_marquardt(
    problem: Problem,
    theta,
    engine: str,
    recipe: Recipe,
    progress=None,
    jac_fns=None,
    max_iter: int | None = None,
    free: np.ndarray | None = None,
):
    """The fit's Levenberg-Marquardt (`minimise_lm` with `FIT_LM`) on the weighted
    residuals of ``problem``, Jacobians by `jax.jacfwd` (`normal_equations`).

    Converged when the undamped Gauss-Newton step would lower the loss (half the chi^2)
    by less than ``GN_TOL`` = 1e-3: statistically nothing is left to gain, and the
    criterion is immune to the ~1e-4 solver noise of an adaptive ODE solve.

    **Returns:** ``(theta, loss, jtj, jtr, blocks, info)``.
    """
    max_iter = recipe.lm_maxiter if max_iter is None else max_iter
    sol = minimise_lm(
        lambda th: normal_equations(problem, th, engine, jac_fns),
        lambda th: float(problem_loss_jit(problem, jnp.asarray(th), engine)),
        theta,
        free,
        dataclasses.replace(FIT_LM, max_iter=max_iter),
        progress and (lambda i, n: progress(f"lm_{engine}", i, n)),
    )
    info = dict(
        lm_iterations=sol.iterations,
        lm_history=sol.history,
        lm_converged=sol.converged,
        gn_predicted_decrease=sol.predicted_decrease,
    )
    return sol.theta, sol.loss, sol.jtj, sol.jtr, sol.aux, info


def _gn_step(jtj, jtr, f_idx):
    """Undamped Gauss-Newton step on the free parameters and its predicted decrease."""
    a, b = jtj[np.ix_(f_idx, f_idx)], jtr[f_idx]
    step = np.linalg.lstsq(a, -b, rcond=1e-14)[0]
    return step, -float(step @ b + 0.5 * step @ a @ step)
