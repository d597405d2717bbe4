"""The objective: `Problem` (models and data per suspension), its weighted residuals
and the shift prior, the normal equations from per-run Jacobian blocks, and `prepare`,
which builds a problem and its start from a data set and a recipe."""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..constants import SUSPENSIONS
from ..data.imu import Dataset
from ..errors import FlightTrainError
from ..solve.closed_form import pitch_subspace
from ..systems import load_system
from .batch import batch_inputs, make_batch
from .params import Layout, make_layout
from .recipe import Recipe, shift_prior_scale
from .run_model import Model, initial_modes


class Problem(eqx.Module):
    """Everything a fit evaluates: models and data per suspension."""

    models: dict
    inputs: dict
    y: dict
    w: dict  # mask / sigma, (R, N)
    layout: Layout = eqx.field(static=True)

    def residuals(self, theta, engine: str, one_by_one: bool = False):
        """Weighted residuals per suspension, (R, N) each (zero on padding); the runs
        `jax.vmap`-ed, or with ``one_by_one`` (static) mapped one after another
        (`jax.lax.map`: a diffrax solve unbatched, `nonlinear_residuals`)."""
        g, nus = self.layout.split(theta)
        out = {}
        for s in self.layout.suspensions:
            model = self.models[s]
            one = lambda args: model.predict(g, *args, engine)  # noqa: E731
            runs = (nus[s], self.inputs[s])
            pred = jax.lax.map(one, runs) if one_by_one else jax.vmap(one)(runs)
            out[s] = (pred - self.y[s]) * self.w[s]
        return out

    def prior_residuals(self, theta):
        """Gaussian prior on the motor-time shifts (hand-noted times), as residuals
        ``shift / sd``: ``(bound / sd) tanh(u)``; sd is the recipe's ``shift_sd_s``,
        by default half the bound (the bound read as 2 sigma)."""
        idx = self.layout.shift_indices
        if not idx:
            return jnp.zeros((0,))
        return shift_prior_scale(next(iter(self.models.values())).recipe) * jnp.tanh(
            theta[jnp.asarray(idx)]
        )

    def loss(self, theta, engine: str):
        res = self.residuals(theta, engine)
        prior = self.prior_residuals(theta)
        return 0.5 * sum(jnp.sum(r**2) for r in res.values()) + 0.5 * jnp.sum(prior**2)


def read_columns(layout: Layout, susp: str) -> tuple[int, ...]:
    """The indices of the globals that suspension ``susp``'s model reads (its own and
    the shared ones, `Layout.physical_name` of every parameter's base name): the other
    suspension's globals have zero columns in its Jacobian."""
    bases = dict.fromkeys(key.base for key in layout.global_keys)
    names = {layout.physical_name(b, susp) for b in bases}
    return tuple(i for i, n in enumerate(layout.global_names) if n in names)


def _run_jacobians(problem: Problem, theta, engine: str, susp: str):
    """Per-run residuals (R, N) and Jacobians w.r.t. (globals, own nuisance) (R, N, G+P);
    forward mode along the globals the suspension reads (`read_columns`) and the run's
    nuisance only, the other globals' columns zero."""
    lay = problem.layout
    g, nus = lay.split(theta)
    model = problem.models[susp]
    cols = jnp.asarray(read_columns(lay, susp), dtype=int)
    n_read = cols.shape[0]

    def one(nu, run, y, w):
        def res(params):
            gg, nn = g.at[cols].set(params[:n_read]), params[n_read:]
            return (model.predict(gg, nn, run, engine) - y) * w

        params = jnp.concatenate([g[cols], nu])
        # the residuals as the Jacobian pass's primal (has_aux): one solve per run, one
        # trace, instead of a second, separate forward solve
        jac, r = jax.jacfwd(lambda p: (lambda v: (v, v))(res(p)), has_aux=True)(params)
        full = jnp.zeros(jac.shape[:-1] + (lay.n_global + nu.shape[0],), jac.dtype)
        full = full.at[..., cols].set(jac[..., :n_read]).at[..., lay.n_global :].set(
            jac[..., n_read:]
        )
        return r, full

    return jax.vmap(one)(nus[susp], problem.inputs[susp], problem.y[susp], problem.w[susp])


@eqx.filter_jit
def _jac_jit(problem, theta, engine, susp):
    return _run_jacobians(problem, theta, engine, susp)


def normal_equations(problem: Problem, theta, engine: str, jac_fns: dict | None = None):
    """``(loss, J^T J, J^T r, per-run (r, J))`` assembled from the per-run blocks."""
    if jac_fns is None:
        jac_fns = {
            s: (lambda pr, th, s=s: _jac_jit(pr, th, engine, s)) for s in problem.layout.suspensions
        }
    lay = problem.layout
    ng = lay.n_global
    jtj = np.zeros((lay.size, lay.size))
    jtr = np.zeros(lay.size)
    loss = 0.0
    blocks = {}
    for s, sl in lay.slices().items():
        r, j = jac_fns[s](problem, theta)
        r, j = np.asarray(r), np.asarray(j)
        blocks[s] = (r, j)
        p = lay.n_nuisance(s)
        loss += 0.5 * float(np.sum(r**2))
        for i in range(lay.n_runs[s]):
            ji, ri = j[i], r[i]
            jg, jn = ji[:, :ng], ji[:, ng:]
            idx = slice(sl.start + i * p, sl.start + (i + 1) * p)
            jtj[:ng, :ng] += jg.T @ jg
            jtj[:ng, idx] += jg.T @ jn
            jtj[idx, :ng] += jn.T @ jg
            jtj[idx, idx] += jn.T @ jn
            jtr[:ng] += jg.T @ ri
            jtr[idx] += jn.T @ ri
    prior = np.asarray(_prior_jit(problem, jnp.asarray(theta)))
    if prior.size:
        j_prior = np.asarray(_prior_jac_jit(problem, jnp.asarray(theta)))
        loss += 0.5 * float(np.sum(prior**2))
        jtj += j_prior.T @ j_prior
        jtr += j_prior.T @ prior
    return loss, jtj, jtr, blocks


@eqx.filter_jit
def _prior_jit(problem, theta):
    return problem.prior_residuals(theta)


@eqx.filter_jit
def _prior_jac_jit(problem, theta):
    return jax.jacfwd(problem.prior_residuals)(theta)


@eqx.filter_jit
def residuals_jit(problem, theta, engine):
    return problem.residuals(theta, engine)


def problem_loss_jit(problem, theta, engine) -> float:
    """`Problem.loss` from the compiled residuals (`residuals_jit`) and the prior, so the
    loss, the predictions and the model P-P share one compilation per engine."""
    res = residuals_jit(problem, jnp.asarray(theta), engine)
    prior = np.asarray(_prior_jit(problem, jnp.asarray(theta)))
    return 0.5 * sum(float(np.sum(np.asarray(r) ** 2)) for r in res.values()) + 0.5 * float(
        np.sum(prior**2)
    )


def _jt_vector(layout: Layout, blocks: dict, vectors: dict) -> np.ndarray:
    """``J^T v`` from the per-run Jacobian blocks of `normal_equations` (globals, then each
    run's own nuisance block), ``v`` per suspension (R, N)."""
    ng = layout.n_global
    out = np.zeros(layout.size)
    for s, sl in layout.slices().items():
        j, v = blocks[s][1], vectors[s]
        p = layout.n_nuisance(s)
        for i in range(layout.n_runs[s]):
            jv = j[i].T @ v[i]
            out[:ng] += jv[:ng]
            out[sl.start + i * p : sl.start + (i + 1) * p] += jv[ng:]
    return out


def prepare(
    dataset: Dataset,
    recipe: Recipe,
    suspension: str = "all",
    effects=(),
    exclude_runs: Sequence[str] = (),
):
    """Batches, layout, models and the starting internal parameter vector.

    Runs named in ``exclude_runs`` stay in the (padded) batches with zero weight, so fits
    on different subsets of one data set share one compilation.
    """
    if suspension not in ("all", *SUSPENSIONS):
        raise FlightTrainError(f"--suspension must be quad, single or all, got {suspension!r}")
    wanted = SUSPENSIONS if suspension == "all" else (suspension,)
    batches, systems, inits = {}, {}, {}
    for s in wanted:
        runs = dataset.select(suspension=s)
        if not runs:
            continue
        system = load_system(s)
        systems[s] = system
        batches[s] = make_batch(runs, system, recipe.noise_guard_s)
        inits[s] = initial_modes(system, recipe.initial_state)
    if not batches:
        raise FlightTrainError(f"{dataset.folder}: no runs with suspension {suspension}")
    layout = make_layout(recipe, batches, effects, {s: int(inits[s][1].shape[0]) for s in batches})
    models = {
        s: Model(
            system=systems[s],
            layout=layout,
            suspension=s,
            effects=tuple(effects),
            init_shapes=inits[s][0],
            init_omegas=inits[s][1],
            recipe=recipe,
            recorder_filter=bool(np.any(batches[s].lowpass_hz > 0)),
            coords=pitch_subspace(systems[s]),
        )
        for s in batches
    }
    excluded = set(exclude_runs)
    unknown = excluded - {r.run_id for b in batches.values() for r in b.runs}
    if unknown:
        raise FlightTrainError(f"exclude_runs: no such runs {sorted(unknown)}")
    keep = {s: np.array([r.run_id not in excluded for r in b.runs]) for s, b in batches.items()}
    problem = Problem(
        models=models,
        inputs={s: batch_inputs(b) for s, b in batches.items()},
        y={s: jnp.asarray(b.y) for s, b in batches.items()},
        w={
            s: jnp.asarray(b.mask / b.sigma[:, None] * keep[s][:, None]) for s, b in batches.items()
        },
        layout=layout,
    )
    theta0 = np.zeros(layout.size)
    for i, spec in enumerate(layout.global_specs):
        theta0[i] = spec.to_internal(spec.start)
    _, nus = layout.split(np.arange(layout.size))
    for s, b in batches.items():
        names = layout.nuisance_names[s]
        if "offset_deg" in names:
            j = names.index("offset_deg")
            for r, run in enumerate(b.runs):
                pre = run.t < run.motor_on_s - recipe.noise_guard_s
                theta0[nus[s][r, j]] = float(np.median(run.pitch_deg[pre])) if pre.any() else 0.0
    return batches, layout, problem, theta0
