"""The optimisers: a robust start with optax (Adam on a Cauchy loss, `optax_start`)
on the fast exact-linear engine, then Levenberg-Marquardt (`levenberg_marquardt`)
to the Gauss-Newton stop rule ``GN_TOL``."""

from __future__ import annotations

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
    adam = optax.adam(0.05)
    state = adam.init(theta)
    value = jnp.inf
    for i in range(recipe.adam_steps):
        value, grad = _vg_jit(sub, theta, "linear", True)
        updates, state = adam.update(grad * mask, state, theta)
        theta = optax.apply_updates(theta, updates * mask)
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
    """Levenberg-Marquardt on the weighted residuals, Jacobians by `jax.jacfwd`.

    Converged when the undamped Gauss-Newton step would lower the loss (half the chi^2)
    by less than ``GN_TOL`` = 1e-3: statistically nothing is left to gain, and the
    criterion is immune to the ~1e-4 solver noise of an adaptive ODE solve.
    """
    max_iter = recipe.lm_maxiter if max_iter is None else max_iter
    theta = np.asarray(theta, dtype=float)
    free = np.ones(len(theta), bool) if free is None else np.asarray(free, bool)
    f_idx = np.where(free)[0]
    lam = 1e-3
    if progress:
        progress(f"lm_{engine}", 0, max_iter)
    loss, jtj, jtr, blocks = normal_equations(problem, theta, engine, jac_fns)
    history = [loss]
    converged = False
    it = 0
    predicted = np.inf

    def gn_decrease(jtj, jtr):
        a, b = jtj[np.ix_(f_idx, f_idx)], jtr[f_idx]
        step = np.linalg.lstsq(a, -b, rcond=1e-14)[0]
        return -float(step @ b + 0.5 * step @ a @ step)

    for it in range(1, max_iter + 1):
        predicted = gn_decrease(jtj, jtr)
        if predicted < GN_TOL:
            converged = True
            it -= 1
            break
        a, b = jtj[np.ix_(f_idx, f_idx)], jtr[f_idx]
        diag = np.diag(a).copy()
        diag[diag <= 0] = 1.0
        for _ in range(12):
            step = np.zeros_like(theta)
            step[f_idx] = np.linalg.solve(a + lam * np.diag(diag), -b)
            trial = theta + step
            new_loss = float(problem_loss_jit(problem, jnp.asarray(trial), engine))
            if np.isfinite(new_loss) and new_loss <= loss:
                lam = max(lam / 3, 1e-9)
                break
            lam *= 4
        else:
            break
        theta = trial
        loss, jtj, jtr, blocks = normal_equations(problem, theta, engine, jac_fns)
        history.append(loss)
        if progress:
            progress(f"lm_{engine}", it, max_iter)
    else:
        predicted = gn_decrease(jtj, jtr)
        converged = predicted < GN_TOL
    return (
        theta,
        loss,
        jtj,
        jtr,
        blocks,
        dict(
            lm_iterations=it,
            lm_history=history,
            lm_converged=converged,
            gn_predicted_decrease=predicted,
        ),
    )


GN_TOL = 1e-3


def _gn_step(jtj, jtr, f_idx):
    """Undamped Gauss-Newton step on the free parameters and its predicted decrease."""
    a, b = jtj[np.ix_(f_idx, f_idx)], jtr[f_idx]
    step = np.linalg.lstsq(a, -b, rcond=1e-14)[0]
    return step, -float(step @ b + 0.5 * step @ a @ step)
