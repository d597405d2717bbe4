"""The workspace's compiled programs and their compilation: directional Jacobians of one
suspension's weighted residuals, the residuals, the motor-time shift prior, the effects'
mask of a problem's models (a traced input of those programs), the padding
of a problem's runs to repeating shapes (see `flighttrain.diagnose.workspace`); the pool
of background threads that compiles them is `flighttrain.runtime.CompilePool`."""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import calibrate as calib

#: runs of a suspension are padded to a multiple of this many samples (see the module doc)
PAD_SAMPLES = 256


@eqx.filter_jit
def _directional_jacobians(problem: calib.Problem, theta, tangents, susp: str):
    """Weighted residuals (R, N) of suspension ``susp`` and their derivatives (R, N, K + P)
    along the global directions ``tangents`` (K, G) and each run's own P nuisance
    parameters (forward mode; the globals are not batched over the runs)."""
    lay = problem.layout
    g, nus = lay.split(theta)
    model = problem.models[susp]
    k, p = tangents.shape[0], lay.n_nuisance(susp)
    dg = jnp.concatenate([tangents, jnp.zeros((p, lay.n_global))])
    dn = jnp.concatenate([jnp.zeros((k, p)), jnp.eye(p)])

    def one(nu, run, y, w):
        def res(gg, nn):
            return (model.predict(gg, nn, run, "linear") - y) * w

        push = lambda a, b: jax.jvp(res, (g, nu), (a, b))  # noqa: E731
        return jax.vmap(push, out_axes=(None, 1))(dg, dn)

    return jax.vmap(one)(nus[susp], problem.inputs[susp], problem.y[susp], problem.w[susp])


@eqx.filter_jit
def _prior_jit(problem: calib.Problem, theta):
    """The motor-time shift prior's residuals (shift / sd per shift parameter)."""
    return problem.prior_residuals(theta)


@eqx.filter_jit
def _prior_jac_jit(problem: calib.Problem, theta):
    """The motor-time shift prior's residuals and their Jacobian (all of theta)."""
    return problem.prior_residuals(theta), jax.jacfwd(problem.prior_residuals)(theta)


@eqx.filter_jit
def _residuals_jit(problem: calib.Problem, theta):
    """Weighted residuals per suspension, (R, N) each (the exact-linear engine)."""
    return problem.residuals(theta, "linear")


def _masked(problem: calib.Problem, active) -> calib.Problem:
    """``problem`` with the effects ``active`` on in every suspension's model and the
    others inactive (`flighttrain.calibrate.run_model.Model.with_active`): the mask is
    an array leaf, traced by the programs above, so every subset shares their
    compilation."""
    models = {s: m.with_active(active) for s, m in problem.models.items()}
    return eqx.tree_at(lambda p: p.models, problem, models)


def _folded(problem: calib.Problem) -> calib.Problem:
    """``problem`` with its models' closed forms summing each conjugate pair of modes
    once (`flighttrain.calibrate.run_model.Model.fold_conjugates`): the workspace evaluates its
    programs hundreds of times, so half the per-sample work is worth the second branch
    each program compiles (measured on a blind set: the Jacobian program 145 -> 65-79
    ms)."""
    models = {s: dataclasses.replace(m, fold_conjugates=True) for s, m in problem.models.items()}
    return eqx.tree_at(lambda p: p.models, problem, models)


def _pad_problem(problem: calib.Problem, n_pad: dict[str, int]) -> calib.Problem:
    """``problem`` with each suspension's runs padded to ``n_pad[s]`` samples (zero weight),
    the times continued so that `linear_pitch_forced` keeps each run's grid step."""
    inputs, ys, ws = dict(problem.inputs), dict(problem.y), dict(problem.w)
    for s, n_new in n_pad.items():
        t = np.asarray(problem.inputs[s].t)
        n = t.shape[1]
        if n_new == n:
            continue
        t_end = t[:, -1] * (n_new // 2 + 1) / (n // 2 + 1)
        extra = np.repeat(t_end[:, None], n_new - n, axis=1)
        t_new = jnp.asarray(np.concatenate([t, extra], 1))
        inputs[s] = eqx.tree_at(lambda r: r.t, inputs[s], t_new)
        pad = ((0, 0), (0, n_new - n))
        ys[s] = jnp.asarray(np.pad(np.asarray(problem.y[s]), pad))
        ws[s] = jnp.asarray(np.pad(np.asarray(problem.w[s]), pad))
    return eqx.tree_at(lambda p: (p.inputs, p.y, p.w), problem, (inputs, ys, ws))
