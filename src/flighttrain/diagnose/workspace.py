r"""The diagnosis's workspace: one model holding several effects, and its fast fits.

A `Workspace` wraps `flighttrain.fit`'s problem for a data set and a tuple of effects;
any subset of them is fitted by holding the others at their *off* values
(`flighttrain.effects.Effect.off`), so one compilation serves every candidate, fold and
pair. Its Levenberg-Marquardt (`Workspace.solve`) runs on the exact-linear engine.

**Jacobian columns only where they are needed.** A fit of a subset frees the base
globals, the active effects' globals and the runs' nuisance. The normal equations take
forward-mode derivatives (`jax.jvp`) along ``K + P`` directions per run: the ``P`` own
nuisance parameters of the run, and ``K`` global directions given as a traced (K, G)
matrix of unit rows (zero rows pad it), holding only the free globals that the
suspension's model reads (a per-suspension global of the other suspension has a zero
column). ``K`` is fixed per workspace (the base globals plus the two largest effects'),
so every subset shares one compiled program; the globals enter un-batched over the
runs, so the linearisation's eigen-decomposition and its derivatives are computed once
per direction, not once per run and direction. The columns are the ones
`jax.jacfwd` gives (same derivatives; roundoff apart).

**Shapes that repeat.** The runs of a suspension are padded to a multiple of
``PAD_SAMPLES`` samples, so folders of one layout (the same runs, records of about the
same length) share the compiled programs of a worker process. The padded samples
weigh nothing; their times continue so that the force-integrating linear engine keeps
its own grid (`flighttrain.forward.linear_pitch_forced` steps ``ts[-1] / (N // 2 + 1)``):
each run's last padded time is ``t_last (N_pad // 2 + 1) / (N // 2 + 1)``, which leaves
every real sample's prediction as it was (roundoff apart; the input's last edge, the
record end, moves with it, and nothing before it depends on it). Residuals and
Jacobians are handed back trimmed to the unpadded batches (`Workspace.batches`).
"""

from __future__ import annotations

import dataclasses
import queue
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import fit as fitmod
from ..effects import Effect
from ..imu import Dataset

#: runs of a suspension are padded to a multiple of this many samples (see the module doc)
PAD_SAMPLES = 256
BASE_PARAMS = ("rayleigh_k", "torque_factor")


class CompilePool:
    """Background threads for compilations (XLA compiles without the GIL): ``submit``
    returns a `concurrent.futures.Future`; ``close`` lets the threads end once the queue
    is done. Daemon threads, so that compilations still running never hold up the
    process's exit (an error, Ctrl-C)."""

    def __init__(self, n_threads: int = 2):
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._n = n_threads
        for i in range(n_threads):
            name = f"flighttrain-compile-{i}"
            threading.Thread(target=self._work, name=name, daemon=True).start()

    def submit(self, fn: Callable, *args) -> Future:
        fut: Future = Future()
        self._queue.put((fut, fn, args))
        return fut

    def close(self) -> None:
        for _ in range(self._n):
            self._queue.put(None)

    def _work(self) -> None:
        while (item := self._queue.get()) is not None:
            fut, fn, args = item
            if fut.set_running_or_notify_cancel():
                try:
                    fut.set_result(fn(*args))
                except BaseException as exc:  # handed to the waiting fit
                    fut.set_exception(exc)


@dataclasses.dataclass
class Solution:
    """A converged (or stopped) fit in a workspace: internal vector, chi^2, per-run blocks."""

    active: tuple[str, ...]
    theta: np.ndarray
    chi2: float
    blocks: dict  # suspension -> (r (R, N), J (R, N, G + P)) at theta, weighted residuals
    free: np.ndarray
    iterations: int
    wall_s: float


@eqx.filter_jit
def _directional_jacobians(problem: fitmod.Problem, theta, tangents, susp: str):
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
def _prior_jit(problem: fitmod.Problem, theta):
    """The motor-time shift prior's residuals (shift / sd per shift parameter)."""
    return problem.prior_residuals(theta)


@eqx.filter_jit
def _prior_jac_jit(problem: fitmod.Problem, theta):
    """The motor-time shift prior's residuals and their Jacobian (all of theta)."""
    return problem.prior_residuals(theta), jax.jacfwd(problem.prior_residuals)(theta)


@eqx.filter_jit
def _residuals_jit(problem: fitmod.Problem, theta):
    """Weighted residuals per suspension, (R, N) each (the exact-linear engine)."""
    return problem.residuals(theta, "linear")


def _pad_problem(problem: fitmod.Problem, n_pad: dict[str, int]) -> fitmod.Problem:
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
        inputs[s] = eqx.tree_at(lambda r: r.t, inputs[s], jnp.asarray(np.concatenate([t, extra], 1)))
        pad = ((0, 0), (0, n_new - n))
        ys[s] = jnp.asarray(np.pad(np.asarray(problem.y[s]), pad))
        ws[s] = jnp.asarray(np.pad(np.asarray(problem.w[s]), pad))
    return eqx.tree_at(lambda p: (p.inputs, p.y, p.w), problem, (inputs, ys, ws))


class Workspace:
    """One compiled model holding several effects; any subset is fitted by holding the
    others at their *off* values. Wraps `flighttrain.fit`'s problem.
    """

    def __init__(self, dataset: Dataset, effects: Sequence[Effect], recipe: fitmod.Recipe):
        self.dataset = dataset
        self.effects = tuple(effects)
        self.recipe = recipe
        self.batches, self.layout, problem, self.theta0 = fitmod.prepare(
            dataset, recipe, "all", self.effects
        )
        lay = self.layout
        self.n_real = {s: self.batches[s].t.shape[1] for s in lay.suspensions}
        self.problem = _pad_problem(
            problem, {s: -(-n // PAD_SAMPLES) * PAD_SAMPLES for s, n in self.n_real.items()}
        )
        self.w = dict(self.problem.w)
        self.gidx = {n: i for i, n in enumerate(lay.global_names)}
        _, self.nus = lay.split(np.arange(lay.size))
        self.run_ids = [r.run_id for s in lay.suspensions for r in self.batches[s].runs]
        self.run_loc = {
            r.run_id: (s, i) for s in lay.suspensions for i, r in enumerate(self.batches[s].runs)
        }
        self.effect_globals = {
            e.name: [
                n
                for n in lay.global_names
                if any(
                    n == sp.name
                    or n.startswith(sp.name + "_")
                    and n[len(sp.name) + 1 :] in lay.suspensions
                    for sp in e.param_specs()
                )
            ]
            for e in self.effects
        }
        self.effect_runparams = {e.name: list(e.run_param_names()) for e in self.effects}
        self.base_globals = [
            n
            for n in lay.global_names
            if n.startswith("rayleigh_k") or n.startswith("torque_factor")
        ]
        self.n_samples = int(sum(np.sum(b.mask) for b in self.batches.values()))
        # the globals each suspension's model reads, and the fixed number of directions
        self.reads = {
            s: {
                self.gidx[lay.physical_name(n, s)]
                for n in BASE_PARAMS + tuple(sp.name for e in self.effects for sp in e.param_specs())
            }
            for s in lay.suspensions
        }
        self.n_directions = {}
        for s in lay.suspensions:
            sizes = sorted(
                (len([n for n in self.effect_globals[e.name] if self.gidx[n] in self.reads[s]])
                 for e in self.effects),
                reverse=True,
            )
            base = len([n for n in self.base_globals if self.gidx[n] in self.reads[s]])
            self.n_directions[s] = max(base + sum(sizes[:2]), 1)
        self._pending: list[Future] = []

    # -- compilation

    def warm_up(self, executor: CompilePool) -> list[Future]:
        """Compile this workspace's programs (Jacobians per suspension, the loss, the
        prior) on ``executor``'s threads; the first fit waits for them."""
        theta = self.with_active(self.theta0, ())
        free = self.free_mask(())
        futs = [
            executor.submit(self._jacobians, self.problem, theta, free, s)
            for s in self.layout.suspensions
        ]
        futs.append(executor.submit(self.loss, self.problem, theta))
        futs.append(executor.submit(_prior_jac_jit, self.problem, jnp.asarray(theta)))
        self._pending += futs
        return futs

    def _ready(self) -> None:
        while self._pending:
            self._pending.pop().result()

    # -- parameter bookkeeping

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(e.name for e in self.effects)

    def effect(self, name: str) -> Effect:
        return next(e for e in self.effects if e.name == name)

    def with_active(self, theta, active: Sequence[str], start: Sequence[str] = ()) -> np.ndarray:
        """``theta`` with the effects not in ``active`` switched off, and those in
        ``start`` moved to their start values (per-run parameters to 0)."""
        th = np.array(theta, dtype=float)
        for e in self.effects:
            on = e.name in active
            offs = e.off()
            if on and e.name not in start:
                continue
            for spec in e.param_specs():
                for n in self.effect_globals[e.name]:
                    if n == spec.name or n.startswith(spec.name + "_"):
                        i = self.gidx[n]
                        value = spec.start if on else offs[spec.name]
                        th[i] = self.layout.global_specs[i].to_internal(value)
            for s in self.layout.suspensions:
                for j, nm in enumerate(self.layout.nuisance_names[s]):
                    if nm in self.effect_runparams[e.name]:
                        th[self.nus[s][:, j]] = 0.0
        return th

    def free_mask(
        self, active: Sequence[str], runs: Sequence[str] | None = None, globals_free: bool = True
    ) -> np.ndarray:
        """Free parameters: base and active-effect globals, and the nuisance (base and
        active per-run effect parameters) of ``runs`` (all runs by default)."""
        lay = self.layout
        free = np.zeros(lay.size, bool)
        if globals_free:
            for n in self.base_globals:
                free[self.gidx[n]] = True
            for name in active:
                for n in self.effect_globals[name]:
                    free[self.gidx[n]] = True
        run_set = set(self.run_ids if runs is None else runs)
        off_params = {
            p for e in self.effects if e.name not in active for p in self.effect_runparams[e.name]
        }
        for s in lay.suspensions:
            for i, run in enumerate(self.batches[s].runs):
                if run.run_id not in run_set:
                    continue
                for j, nm in enumerate(lay.nuisance_names[s]):
                    if nm not in off_params:
                        free[self.nus[s][i, j]] = True
        return free

    def problem_for(self, runs: Sequence[str] | None):
        """The problem with only ``runs`` weighted (same structure: same compilation)."""
        if runs is None:
            return self.problem
        keep = set(runs)
        w = {
            s: self.w[s]
            * jnp.asarray(np.array([r.run_id in keep for r in self.batches[s].runs], float))[
                :, None
            ]
            for s in self.layout.suspensions
        }
        return eqx.tree_at(lambda p: p.w, self.problem, w)

    def globals_external(self, theta) -> dict[str, float]:
        return {
            spec.name: float(spec.to_external(theta[i]))
            for i, spec in enumerate(self.layout.global_specs)
        }

    def transfer(self, other: Workspace, theta) -> np.ndarray:
        """``theta`` of workspace ``other`` mapped onto this one (by parameter name;
        globals this one has and ``other`` lacks stay at this one's off values)."""
        th = self.with_active(self.theta0, ())
        for n, i in other.gidx.items():
            if n in self.gidx:
                th[self.gidx[n]] = theta[i]
        for s in self.layout.suspensions:
            names = self.layout.nuisance_names[s]
            for j, nm in enumerate(other.layout.nuisance_names[s]):
                if nm in names:
                    th[self.nus[s][:, names.index(nm)]] = theta[other.nus[s][:, j]]
        return th

    # -- evaluation

    def loss(self, problem, theta) -> float:
        """Half the chi^2 of ``problem``'s weighted runs, shift prior included."""
        res = _residuals_jit(problem, jnp.asarray(theta))
        prior = np.asarray(_prior_jit(problem, jnp.asarray(theta)))
        return 0.5 * sum(float(np.sum(np.asarray(r) ** 2)) for r in res.values()) + 0.5 * float(
            np.sum(prior**2)
        )

    def predictions_at(self, theta) -> dict[str, np.ndarray]:
        """Model pitch (deg) per suspension (R, N) at ``theta`` on the samples of the
        runs (the data on the padding)."""
        self._ready()
        res = _residuals_jit(self.problem, jnp.asarray(theta))
        return {
            s: self.batches[s].y
            + np.asarray(res[s])[:, : self.n_real[s]] * self.batches[s].sigma[:, None]
            for s in self.layout.suspensions
        }

    # -- normal equations

    def _directions(self, free: np.ndarray, s: str) -> tuple[np.ndarray, np.ndarray]:
        """The free globals suspension ``s`` reads (indices, padded with -1 to its fixed
        count) and their unit tangent rows (K, G)."""
        cols = [i for i in range(self.layout.n_global) if free[i] and i in self.reads[s]]
        k = self.n_directions[s]
        if len(cols) > k:  # more effects at once than the workspace was sized for
            self.n_directions[s] = k = len(cols)
        tangents = np.zeros((k, self.layout.n_global))
        tangents[np.arange(len(cols)), cols] = 1.0
        return np.array(cols + [-1] * (k - len(cols))), tangents

    def _jacobians(self, problem, theta, free, s: str):
        cols, tangents = self._directions(free, s)
        r, jac = _directional_jacobians(problem, jnp.asarray(theta), jnp.asarray(tangents), s)
        return cols, r, jac

    def normal_equations(self, problem, theta, free: np.ndarray):
        """``(loss, J^T J, J^T r, compact blocks)`` with the Jacobian's columns of the free
        globals and of every nuisance parameter (others zero); blocks: suspension ->
        ``(global columns (K,), r (R, N), J (R, N, K + P))`` on the unpadded samples."""
        self._ready()
        lay = self.layout
        jtj = np.zeros((lay.size, lay.size))
        jtr = np.zeros(lay.size)
        # dispatch every suspension before reading any back: they run concurrently
        out = {s: self._jacobians(problem, theta, free, s) for s in lay.suspensions}
        loss = 0.0
        blocks = {}
        for s, sl in lay.slices().items():
            cols, r, jac = out[s]
            n = self.n_real[s]
            r, jac = np.asarray(r)[:, :n], np.asarray(jac)[:, :n]
            blocks[s] = (cols, r, jac)
            loss += 0.5 * float(np.sum(r**2))
            p = lay.n_nuisance(s)
            valid = np.where(cols >= 0)[0]
            gk = cols[valid]
            a = np.matmul(jac.transpose(0, 2, 1), jac)  # (R, K + P, K + P)
            b = np.matmul(jac.transpose(0, 2, 1), r[:, :, None])[:, :, 0]
            k = len(cols)
            nk = k + np.arange(p)
            jtj[np.ix_(gk, gk)] += a[:, valid][:, :, valid].sum(axis=0)
            jtr[gk] += b[:, valid].sum(axis=0)
            for i in range(lay.n_runs[s]):
                idx = np.arange(sl.start + i * p, sl.start + (i + 1) * p)
                cross = a[i][np.ix_(valid, nk)]
                jtj[np.ix_(gk, idx)] += cross
                jtj[np.ix_(idx, gk)] += cross.T
                jtj[np.ix_(idx, idx)] += a[i][np.ix_(nk, nk)]
                jtr[idx] += b[i, nk]
        prior, j_prior = (np.asarray(x) for x in _prior_jac_jit(problem, jnp.asarray(theta)))
        if prior.size:
            loss += 0.5 * float(np.sum(prior**2))
            jtj += j_prior.T @ j_prior
            jtr += j_prior.T @ prior
        return loss, jtj, jtr, blocks

    def full_blocks(self, blocks: dict) -> dict:
        """Compact blocks as ``suspension -> (r (R, N), J (R, N, G + P))`` (the columns
        not computed are zero)."""
        lay = self.layout
        out = {}
        for s, (cols, r, jac) in blocks.items():
            k = len(cols)
            full = np.zeros(jac.shape[:2] + (lay.n_global + lay.n_nuisance(s),))
            valid = np.where(cols >= 0)[0]
            full[:, :, cols[valid]] = jac[:, :, valid]
            full[:, :, lay.n_global :] = jac[:, :, k:]
            out[s] = (r, full)
        return out

    # -- fitting

    def solve(
        self,
        active: Sequence[str],
        theta,
        runs: Sequence[str] | None = None,
        globals_free: bool = True,
        max_iter: int = 25,
        tol: float = 0.05,
    ) -> Solution:
        """Levenberg-Marquardt on the selected runs from ``theta``.

        Stops when an accepted step lowers chi^2 by less than ``tol`` (chi^2 units: far
        below any decision threshold) or after ``max_iter`` iterations.
        """
        t0 = time.perf_counter()
        problem = self.problem_for(runs)
        free = self.free_mask(active, runs, globals_free)
        theta = self.with_active(theta, active)
        f_idx = np.where(free)[0]
        loss, jtj, jtr, blocks = self.normal_equations(problem, theta, free)
        lam = 1e-3
        it = 0
        for it in range(1, max_iter + 1):
            a, b = jtj[np.ix_(f_idx, f_idx)], jtr[f_idx]
            diag = np.diag(a).copy()
            diag[diag <= 0] = 1.0
            accepted = False
            for _ in range(10):
                step = np.zeros_like(theta)
                try:
                    step[f_idx] = np.linalg.solve(a + lam * np.diag(diag), -b)
                except np.linalg.LinAlgError:
                    lam *= 10
                    continue
                trial = theta + step
                new = self.loss(problem, trial)
                if np.isfinite(new) and new <= loss:
                    lam = max(lam / 5, 1e-9)
                    accepted = True
                    break
                lam *= 6
            if not accepted:
                break
            theta = trial
            gain = loss - new
            loss, jtj, jtr, blocks = self.normal_equations(problem, theta, free)
            if 2 * gain < tol:
                break
        return Solution(
            active=tuple(active),
            theta=theta,
            chi2=2 * float(loss),
            blocks=self.full_blocks(blocks),
            free=free,
            iterations=it,
            wall_s=time.perf_counter() - t0,
        )

    def gn_covariance(self, sol: Solution) -> np.ndarray:
        """``J^T J`` at a solution over its free parameters (all runs weighted)."""
        _, jtj, _, _ = self.normal_equations(self.problem, sol.theta, sol.free)
        f_idx = np.where(sol.free)[0]
        return jtj[np.ix_(f_idx, f_idx)]

    def blocks_at(self, theta) -> dict:
        """Per-run weighted residuals and Jacobians at ``theta`` on all runs (columns of
        the base globals and the nuisance; the effects' globals zero)."""
        _, _, _, blocks = self.normal_equations(self.problem, theta, self.free_mask(()))
        return self.full_blocks(blocks)

    def predictions(self, sol: Solution) -> dict[str, np.ndarray]:
        """Model pitch (deg) per suspension (R, N) from a solution's residuals (exact on
        the samples of the runs it weighted; the data elsewhere)."""
        return {
            s: self.batches[s].y + sol.blocks[s][0] * self.batches[s].sigma[:, None]
            for s in self.layout.suspensions
        }
