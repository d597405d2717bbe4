r"""The diagnosis's workspace: one model holding several effects, and its fast fits.

A `Workspace` wraps `flighttrain.fit`'s problem for a data set and a tuple of effects;
any subset of them is fitted with the others inactive: the model's mask
(`flighttrain.calibrate.run_model.Model.active`, a traced (E,) 0/1 array of the
problem, `Workspace.problem_for`) switches them off, an inactive effect contributing
exactly nothing (`flighttrain.effects.Chain`) while its parameters stay fixed at any
value, and one compilation serves every candidate, fold and pair. Its fits
(`Workspace.solve`: the package's one Levenberg-Marquardt,
`flighttrain.calibrate.optimise.minimise_lm`, with the workspace's options
`WORKSPACE_LM`) run on the exact-linear engine.
The parameter books live in `flighttrain.diagnose.books`, the compiled programs in
`flighttrain.diagnose.programs`.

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
import time
from collections.abc import Sequence
from concurrent.futures import Future

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .. import calibrate as calib
from ..calibrate.optimise import LMOptions, minimise_lm
from ..data.imu import Dataset
from ..effects import Effect
from ..runtime import CompilePool
from .books import BASE_PARAMS, ParameterBooks
from .programs import (
    PAD_SAMPLES,
    _directional_jacobians,
    _folded,
    _masked,
    _pad_problem,
    _prior_jac_jit,
    _prior_jit,
    _residuals_jit,
)

__all__ = ["BASE_PARAMS", "PAD_SAMPLES", "WORKSPACE_LM", "CompilePool", "Solution", "Workspace"]

#: the workspace's Levenberg-Marquardt: damping from 1e-3, /5 on an accepted step, x6 on a
#: rejected one (x10 on a singular system), 10 tries per iteration, stop when an accepted
#: step lowers chi^2 by less than ``tol`` (`Workspace.solve` sets max_iter and tol)
WORKSPACE_LM = LMOptions(
    max_iter=25,
    lam_decrease=5.0,
    lam_increase=6.0,
    tries=10,
    singular_increase=10.0,
    stop="chi2_gain",
    tol=0.05,
)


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
    #: ``J^T J`` over the free parameters at ``theta`` with every run weighted (the
    #: Levenberg-Marquardt's last normal equations); None when fitted on some runs only
    gn_info: np.ndarray | None = None



class Workspace(ParameterBooks):
    """One compiled model holding several effects; any subset is fitted with the others
    inactive (the models' traced mask, `problem_for`). Wraps `flighttrain.fit`'s problem
    (padded, ``problem``) and keeps its parameter books (`ParameterBooks`).
    """

    def __init__(self, dataset: Dataset, effects: Sequence[Effect], recipe: calib.Recipe):
        batches, layout, problem, theta0 = calib.prepare(dataset, recipe, "all", tuple(effects))
        super().__init__(dataset, effects, recipe, batches, layout, theta0)
        lay = self.layout
        self.n_real = {s: self.batches[s].t.shape[1] for s in lay.suspensions}
        padded = _pad_problem(
            problem, {s: -(-n // PAD_SAMPLES) * PAD_SAMPLES for s, n in self.n_real.items()}
        )
        #: the padded problem, every effect inactive (a mask array, not ``None``: every
        #: subset's problem has the same structure, `problem_for`), conjugate pairs of
        #: modes summed once (`_folded`)
        self.problem = _masked(_folded(padded), ())
        self.w = dict(self.problem.w)
        # the fixed number of global directions per suspension (the module doc)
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

    # -- evaluation

    def problem_for(self, runs: Sequence[str] | None = None, active: Sequence[str] = ()):
        """The problem with only ``runs`` weighted (all by default) and the effects
        ``active`` on, the others inactive (same structure: same compilation)."""
        problem = _masked(self.problem, active)
        if runs is None:
            return problem
        keep = set(runs)
        w = {
            s: self.w[s]
            * jnp.asarray(np.array([r.run_id in keep for r in self.batches[s].runs], float))[
                :, None
            ]
            for s in self.layout.suspensions
        }
        return eqx.tree_at(lambda p: p.w, problem, w)

    def loss(self, problem, theta) -> float:
        """Half the chi^2 of ``problem``'s weighted runs, shift prior included."""
        res = _residuals_jit(problem, jnp.asarray(theta))
        prior = np.asarray(_prior_jit(problem, jnp.asarray(theta)))
        return 0.5 * sum(float(np.sum(np.asarray(r) ** 2)) for r in res.values()) + 0.5 * float(
            np.sum(prior**2)
        )

    def predictions_at(self, theta, active: Sequence[str] = ()) -> dict[str, np.ndarray]:
        """Model pitch (deg) per suspension (R, N) at ``theta`` with the effects
        ``active`` on, on the samples of the runs (the data on the padding)."""
        self._ready()
        res = _residuals_jit(self.problem_for(None, active), jnp.asarray(theta))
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
            self._accumulate(jtj, jtr, s, sl, cols, r, jac)
        prior, j_prior = (np.asarray(x) for x in _prior_jac_jit(problem, jnp.asarray(theta)))
        if prior.size:
            loss += 0.5 * float(np.sum(prior**2))
            jtj += j_prior.T @ j_prior
            jtr += j_prior.T @ prior
        return loss, jtj, jtr, blocks

    def _accumulate(self, jtj, jtr, s: str, sl: slice, cols, r, jac) -> None:
        """Add suspension ``s``'s compact block (global columns ``cols``, residuals ``r``,
        Jacobian ``jac``) to ``J^T J`` and ``J^T r`` (in place); ``sl``: its nuisance."""
        lay = self.layout
        p = lay.n_nuisance(s)
        valid = np.where(cols >= 0)[0]
        gk = cols[valid]
        a = np.matmul(jac.transpose(0, 2, 1), jac)  # (R, K + P, K + P)
        b = np.matmul(jac.transpose(0, 2, 1), r[:, :, None])[:, :, 0]
        k = len(cols)
        nk = k + np.arange(p)
        jtj[np.ix_(gk, gk)] += a[:, valid][:, :, valid].sum(axis=0)
        jtr[gk] += b[:, valid].sum(axis=0)
        # each run's own nuisance rows (disjoint between runs: one indexed add for all)
        idx = sl.start + np.arange(lay.n_runs[s] * p).reshape(-1, p)  # (R, P)
        cross = a[:, valid][:, :, nk]  # (R, K', P)
        jtj[gk[None, :, None], idx[:, None, :]] += cross
        jtj[idx[:, :, None], gk[None, None, :]] += cross.transpose(0, 2, 1)
        jtj[idx[:, :, None], idx[:, None, :]] += a[:, nk][:, :, nk]
        jtr[idx] += b[:, nk]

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
        """Levenberg-Marquardt on the selected runs from ``theta``
        (`flighttrain.calibrate.optimise.minimise_lm` with `WORKSPACE_LM`).

        Stops when an accepted step lowers chi^2 by less than ``tol`` (chi^2 units: far
        below any decision threshold), when no damped trial lowers it, or after
        ``max_iter`` iterations.
        """
        t0 = time.perf_counter()
        problem = self.problem_for(runs, active)
        free = self.free_mask(active, runs, globals_free)
        theta = self.with_active(theta, active)
        sol = minimise_lm(
            lambda th: self.normal_equations(problem, th, free),
            lambda th: self.loss(problem, th),
            theta,
            free,
            dataclasses.replace(WORKSPACE_LM, max_iter=max_iter, tol=tol),
        )
        f_idx = np.where(free)[0]
        return Solution(
            active=tuple(active),
            theta=sol.theta,
            chi2=2 * float(sol.loss),
            blocks=self.full_blocks(sol.aux),
            free=free,
            iterations=sol.iterations,
            wall_s=time.perf_counter() - t0,
            gn_info=sol.jtj[np.ix_(f_idx, f_idx)] if runs is None else None,
        )

    def gn_covariance(self, sol: Solution) -> np.ndarray:
        """``J^T J`` at a solution over its free parameters (all runs weighted): the
        fit's own (`Solution.gn_info`) when it weighted every run, else computed."""
        if sol.gn_info is not None:
            return sol.gn_info
        problem = self.problem_for(None, sol.active)
        _, jtj, _, _ = self.normal_equations(problem, sol.theta, sol.free)
        f_idx = np.where(sol.free)[0]
        return jtj[np.ix_(f_idx, f_idx)]

    def blocks_at(self, theta) -> dict:
        """Per-run weighted residuals and Jacobians at ``theta`` on all runs, every effect
        inactive (columns of the base globals and the nuisance; the effects' globals
        zero)."""
        _, _, _, blocks = self.normal_equations(self.problem, theta, self.free_mask(()))
        return self.full_blocks(blocks)

    def predictions(self, sol: Solution) -> dict[str, np.ndarray]:
        """Model pitch (deg) per suspension (R, N) from a solution's residuals (exact on
        the samples of the runs it weighted; the data elsewhere)."""
        return {
            s: self.batches[s].y + sol.blocks[s][0] * self.batches[s].sigma[:, None]
            for s in self.layout.suspensions
        }
