"""A fit's outcome in memory: `FitState` (what the solver leaves: internal vector,
layout, problem, batches, covariances; never serialised) and `FitResult` (the state and
what it says: estimates by `ParamKey`, run fits, identifiability, convergence), built by
`summarise` from the final normal equations; `FitResult.calibration` and
`calibration_dict` give ``calibration.json``."""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np

from ..data.imu import Dataset
from .covariance import (
    Identifiability,
    _acf,
    gn_inverse,
    hac_covariance,
    identifiability,
    residual_autocorrelation,
)
from .nonlinear import NonlinearCheck
from .optimise import GN_TOL
from .params import Layout, ParamKey
from .problem import Problem, residuals_jit
from .recipe import Recipe, shift_sd
from .result import Calibration, Convergence, Covariance, DataRef, Estimate, RunFit, versions


@dataclasses.dataclass(frozen=True, eq=False)
class FitState:
    """The solver's state at the end of a fit (never serialised): the ``recipe``, the
    ``layout``, the internal vector ``theta``, the ``problem`` and ``batches``, the
    ``effects``, the ``free`` mask and ``excluded`` runs, the final ``engine``, the
    Gauss-Newton and HAC covariances in internal units, and ``final_residuals``:
    ``(engine, problem, theta, residuals per suspension)`` of the last Jacobian pass
    (predictions at the fitted theta without compiling the engine's residuals again)."""

    recipe: Recipe
    layout: Layout
    theta: np.ndarray
    problem: Problem = dataclasses.field(repr=False)
    batches: dict = dataclasses.field(repr=False)
    effects: tuple
    free: np.ndarray
    excluded: tuple
    engine: str
    cov_internal: np.ndarray
    cov_internal_hac: np.ndarray
    final_residuals: tuple | None = dataclasses.field(default=None, repr=False)


@dataclasses.dataclass(frozen=True, eq=False)
class FitResult:
    """A fit: its `FitState` and what it says (`Estimate` by `ParamKey`, correlation of
    the globals, `RunFit` per fitted run, residual autocorrelation, `Identifiability`,
    `Convergence`, the `NonlinearCheck` or None, messages, wall time). The dict views
    (``parameters``, ``runs``, ``identifiability``) and the state's fields (``theta``,
    ``layout``, ``problem``, ...) are read as attributes."""

    state: FitState
    estimates: dict[ParamKey, Estimate]
    correlation: dict
    run_fits: tuple[RunFit, ...]
    residual_acf: dict
    identification: Identifiability
    convergence: Convergence
    messages: tuple[str, ...]
    nonlinear_check: NonlinearCheck | None = None
    wall_s: float = 0.0

    def __getattr__(self, name: str):  # the state's fields: theta, layout, problem, ...
        if name in _STATE_FIELDS:
            return getattr(self.state, name)
        raise AttributeError(f"'FitResult' object has no attribute {name!r}")

    @functools.cached_property
    def parameters(self) -> dict[str, dict]:
        """``name -> {value, stderr, stderr_white, lower, upper, unit, at_bound, fixed}``."""
        return {str(k): e.record() for k, e in self.estimates.items()}

    @functools.cached_property
    def runs(self) -> list[dict]:
        return [r.to_json() for r in self.run_fits]

    @functools.cached_property
    def identifiability(self) -> dict:
        return self.identification.to_json()

    @property
    def converged(self) -> bool:
        return self.convergence.converged

    @property
    def loss(self) -> float:
        return self.convergence.loss

    @property
    def grad_norm(self) -> float:
        return self.convergence.gradient_norm_internal

    @property
    def iterations(self) -> dict:
        return self.convergence.iterations

    @property
    def _final_residuals(self):
        return self.state.final_residuals

    def value(self, name: str) -> float:
        return self.parameters[name]["value"]

    def global_covariance(self, hac: bool = True) -> tuple[list[str], np.ndarray]:
        """Covariance of the global parameters in external units (delta method)."""
        lay, theta = self.layout, self.theta
        ng = lay.n_global
        cov = (self.cov_internal_hac if hac else self.cov_internal)[:ng, :ng]
        d = np.array([float(spec.d_external(theta[i])) for i, spec in enumerate(lay.global_specs)])
        return list(lay.global_names), cov * np.outer(d, d)

    def predictions(self, engine: str | None = None) -> dict[str, np.ndarray]:
        """Model pitch (deg) per suspension at the data's times, (R, N)."""
        eng = engine or self.engine
        final, problem = self.state.final_residuals, self.problem
        if (final is not None and eng == final[0] and final[1] is problem
                and np.array_equal(final[2], self.theta)):
            res = final[3]  # the residuals of the fit's last Jacobian pass, at this theta
        else:
            res = residuals_jit(problem, jnp.asarray(self.theta), eng)
        return {
            s: np.asarray(res[s])
            / np.where(np.asarray(problem.w[s]) > 0, np.asarray(problem.w[s]), np.inf)
            + np.asarray(problem.y[s])
            for s in res
        }

    def calibration(self, dataset: Dataset) -> Calibration:
        """The `Calibration` of this fit to ``dataset`` (calibration.json's content is
        its `Calibration.to_json`)."""
        recipe, lay = self.recipe, self.layout
        return Calibration(
            estimates=dict(self.estimates),
            correlation=self.correlation,
            covariance=Covariance.of(*self.global_covariance(hac=True)),
            runs=self.run_fits,
            residual_autocorrelation=self.residual_acf,
            identifiability=self.identification,
            convergence=self.convergence,
            nonlinear_check=self.nonlinear_check,
            recipe=dict(
                name=recipe.name,
                source=recipe.source,
                share=recipe.share,
                initial_state=recipe.initial_state,
                motor_shift=list(recipe.motor_shift),
                shift_bound_s=recipe.shift_bound_s,
                shift_sd_s=shift_sd(recipe),
            ),
            effects=tuple(e.name for e in self.effects),
            data=DataRef(str(Path(dataset.folder).resolve()), dataset.fingerprint(),
                         len(self.run_fits)),
            messages=(*dataset.messages, *self.messages),
            versions=versions(),
            wall_time_s=self.wall_s,
            internal_theta=tuple(float(x) for x in self.theta),
            layout=dict(
                global_names=list(lay.global_names),
                nuisance_names={s: list(v) for s, v in lay.nuisance_names.items()},
                run_ids={s: [r.run_id for r in self.batches[s].runs] for s in lay.suspensions},
            ),
        )


_STATE_FIELDS = frozenset(f.name for f in dataclasses.fields(FitState))


def calibration_dict(result: FitResult, dataset: Dataset) -> dict[str, Any]:
    """The content of ``calibration.json``."""
    return result.calibration(dataset).to_json()


def parameter_names(layout: Layout, batches: dict) -> list[str]:
    """Every parameter's name in theta's order: the globals, then ``run_id.name`` of each
    run's nuisance parameters."""
    names = list(layout.global_names)
    for s in layout.suspensions:
        for r in batches[s].runs:
            names += [f"{r.run_id}.{n}" for n in layout.nuisance_names[s]]
    return names


def estimates(layout: Layout, theta, free, jtj_inv, cov_hac) -> dict[ParamKey, Estimate]:
    """Each global parameter's `Estimate`: the delta method on the internal covariances;
    at a bound when within 1e-3 of it in the logistic coordinate (free parameters)."""
    out = {}
    for i, (key, spec) in enumerate(zip(layout.global_keys, layout.global_specs)):
        out[key] = Estimate(
            value=float(spec.to_external(theta[i])),
            stderr=spec.external_stderr(theta[i], cov_hac[i, i]),
            stderr_white=spec.external_stderr(theta[i], jtj_inv[i, i]),
            unit=spec.unit,
            bounds=(spec.lower, spec.upper),
            at_bound=bool(free[i]) and spec.at_bound(theta[i]),
            fixed=not bool(free[i]),
        )
    return out


def global_correlation(jtj_inv: np.ndarray, names: Sequence[str], n_global: int) -> dict:
    """``a -> {b -> correlation}`` of the global parameters (Gauss-Newton)."""
    sd = np.sqrt(np.maximum(np.diag(jtj_inv), 1e-300))
    corr = jtj_inv / np.outer(sd, sd)
    return {
        names[i]: {names[j]: float(corr[i, j]) for j in range(n_global)}
        for i in range(n_global)
    }


def shifts_at_bound(names: Sequence[str], theta, free, n_global: int) -> list[str]:
    """Free motor-time shifts within 1 % of their bound (|tanh| > 0.99)."""
    return [
        names[i] for i in range(n_global, len(names))
        if free[i] and names[i].endswith(("shift_on_s", "shift_off_s"))
        and abs(np.tanh(theta[i])) > 0.99
    ]


def run_fits(layout: Layout, batches: dict, blocks: dict, theta, recipe: Recipe,
             excluded=()) -> tuple[RunFit, ...]:
    """The `RunFit` of every fitted run (``excluded`` runs left out), motor shifts in s."""
    out = []
    _, nus = layout.split(theta)
    for s in layout.suspensions:
        r, b = blocks[s][0], batches[s]
        for i, run in enumerate(b.runs):
            if run.run_id in set(excluded):
                continue
            m = b.mask[i]
            rr = r[i][m]
            nu = {n: float(v) for n, v in zip(layout.nuisance_names[s], nus[s][i])}
            for key in ("shift_on_s", "shift_off_s"):
                if key in nu:
                    nu[key] = float(recipe.shift_bound_s * np.tanh(nu[key]))
            out.append(RunFit(
                run_id=run.run_id,
                suspension=s,
                rpm=float(run.advertised_rpm),
                trial=run.trial,
                noise_deg=float(b.sigma[i]),
                residual_rms_deg=float(np.sqrt(np.mean((rr * b.sigma[i]) ** 2))),
                chi2_per_sample=float(np.mean(rr**2)),
                n_samples=int(m.sum()),
                nuisance=nu,
                lag1_autocorrelation=float(_acf(rr, 1)[1]),
            ))
    return tuple(out)


def fit_messages(at_bound: Sequence[str], convergence: Convergence) -> list[str]:
    """What a reader must be told: parameters at a bound, an optimiser that stopped."""
    out = []
    if at_bound:
        out.append(
            f"{', '.join(at_bound)} ended at a bound: not identified by the data "
            "(identified: false); a standard error at a bound is not an uncertainty"
        )
    info = convergence.iterations
    if not convergence.converged:
        out.append(
            f"Levenberg-Marquardt stopped after {info.get('lm_iterations')} iterations with a "
            f"Gauss-Newton predicted decrease of {info.get('gn_predicted_decrease'):.3g} "
            f"(> {GN_TOL:g}); |gradient| {convergence.gradient_norm_internal:.3g}"
        )
    return out


def summarise(state: FitState, loss: float, jtj, jtr, blocks: dict, info: dict) -> FitResult:
    """The `FitResult` of a fit ending at ``state.theta`` with the normal equations
    ``jtj``, ``jtr`` and per-run ``blocks`` there: Gauss-Newton and HAC errors,
    identifiability, per-run numbers. ``state``'s covariances are filled in here.

    Held (not free) parameters get zero variance and are left out of identifiability.
    """
    lay, batches, theta, free = state.layout, state.batches, state.theta, state.free
    names = parameter_names(lay, batches)
    jtj_inv = gn_inverse(jtj, free)
    acf, lags = residual_autocorrelation(blocks, batches, lay, state.excluded)
    cov_hac = hac_covariance(blocks, lay, jtj_inv, lags)
    est = estimates(lay, theta, free, jtj_inv, cov_hac)
    at_bound = [str(k) for k, e in est.items() if e.at_bound]
    stuck = at_bound + shifts_at_bound(names, theta, free, lay.n_global)
    convergence = Convergence(
        converged=bool(info.get("lm_converged", False)),
        identified=not at_bound,
        loss=float(loss),
        gradient_norm_internal=float(np.linalg.norm(jtr)),
        engine=state.engine,
        iterations=info,
    )
    return FitResult(
        state=dataclasses.replace(state, cov_internal=jtj_inv, cov_internal_hac=cov_hac),
        estimates=est,
        correlation=global_correlation(jtj_inv, names, lay.n_global),
        run_fits=run_fits(lay, batches, blocks, theta, state.recipe, state.excluded),
        residual_acf=acf,
        identification=identifiability(jtj, jtj_inv, free, names, lay.n_global, stuck, lags),
        convergence=convergence,
        messages=tuple(fit_messages(at_bound, convergence)),
    )
