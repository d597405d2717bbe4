"""A fit's result: `FitResult` (parameters, covariances, identifiability, per-run
numbers), `summarise` (which builds it from the final normal equations) and the content
of ``calibration.json`` (`calibration_dict`)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..imu import Dataset
from .covariance import _acf, _describe_direction, _same_run, andrews_bandwidth, hac_covariance
from .nonlinear import NonlinearCheck
from .optimise import GN_TOL
from .params import Layout
from .problem import Problem, residuals_jit
from .recipe import Recipe, shift_sd


@dataclasses.dataclass
class FitResult:
    """A converged fit: parameters, covariance, diagnostics, per-run summaries."""

    recipe: Recipe
    layout: Layout
    theta: np.ndarray
    loss: float
    grad_norm: float
    converged: bool
    iterations: dict
    cov_internal: np.ndarray
    cov_internal_hac: np.ndarray
    parameters: dict
    correlation: dict
    identifiability: dict
    runs: list
    residual_acf: dict
    engine: str
    wall_s: float
    messages: list
    problem: Problem = dataclasses.field(repr=False)
    batches: dict = dataclasses.field(repr=False)
    effects: tuple = ()
    free: np.ndarray | None = None
    excluded: tuple = ()
    nonlinear_check: NonlinearCheck | None = None
    # (engine, problem, theta, residuals per suspension) of the last Levenberg-Marquardt pass: the
    # predictions at the fitted theta without compiling the engine's residuals again
    _final_residuals: tuple | None = dataclasses.field(default=None, repr=False)

    def value(self, name: str) -> float:
        return self.parameters[name]["value"]

    def global_covariance(self, hac: bool = True) -> tuple[list[str], np.ndarray]:
        """Covariance of the global parameters in external units (delta method)."""
        ng = self.layout.n_global
        cov = (self.cov_internal_hac if hac else self.cov_internal)[:ng, :ng]
        d = np.array(
            [
                float(spec.d_external(self.theta[i]))
                for i, spec in enumerate(self.layout.global_specs)
            ]
        )
        return list(self.layout.global_names), cov * np.outer(d, d)

    def predictions(self, engine: str | None = None) -> dict[str, np.ndarray]:
        """Model pitch (deg) per suspension at the data's times, (R, N)."""
        eng = engine or self.engine
        final = self._final_residuals
        if (final is not None and eng == final[0] and final[1] is self.problem
                and np.array_equal(final[2], self.theta)):
            res = final[3]  # the residuals of the fit's last Jacobian pass, at this theta
        else:
            res = residuals_jit(self.problem, jnp.asarray(self.theta), eng)
        return {
            s: np.asarray(res[s])
            / np.where(np.asarray(self.problem.w[s]) > 0, np.asarray(self.problem.w[s]), np.inf)
            + np.asarray(self.problem.y[s])
            for s in res
        }


def summarise(
    problem,
    batches,
    layout,
    recipe,
    theta,
    loss,
    jtj,
    jtr,
    blocks,
    engine,
    info,
    messages,
    effects=(),
    free=None,
    excluded=(),
) -> FitResult:
    """Parameters with Gauss-Newton and HAC errors, identifiability, per-run numbers.

    Held (not free) parameters get zero variance and are left out of identifiability.
    """
    all_names = list(layout.global_names)
    for s in layout.suspensions:
        for r in batches[s].runs:
            all_names += [f"{r.run_id}.{n}" for n in layout.nuisance_names[s]]
    free = np.ones(layout.size, bool) if free is None else np.asarray(free, bool)
    f_idx = np.where(free)[0]
    names = [all_names[i] for i in f_idx]
    sub = jtj[np.ix_(f_idx, f_idx)]
    scale = np.sqrt(np.maximum(np.diag(sub), 1e-300))
    scaled = sub / np.outer(scale, scale)
    evals, evecs = np.linalg.eigh(scaled)
    flat = evals < 1e-10 * max(evals.max(), 1e-300)
    jtj_inv = np.zeros_like(jtj)
    jtj_inv[np.ix_(f_idx, f_idx)] = np.linalg.pinv(sub, rcond=1e-13, hermitian=True)
    # residual autocorrelation and the HAC bandwidth per suspension
    acf, lags = {}, {}
    for s in layout.suspensions:
        r, _ = blocks[s]
        mask = batches[s].mask
        per_run = [
            _acf(r[i][mask[i]], 200)
            for i in range(len(mask))
            if batches[s].runs[i].run_id not in set(excluded)
        ] or [np.zeros(201)]
        mean = np.mean(per_run, axis=0)
        acf[s] = dict(
            lag_s=[float(k * np.median(batches[s].dt)) for k in (1, 10, 50, 100, 200)],
            acf=[float(mean[k]) for k in (1, 10, 50, 100, 200)],
        )
        n_valid = [
            int(mask[i].sum())
            for i in range(len(mask))
            if batches[s].runs[i].run_id not in set(excluded)
        ] or [1]
        lags[s] = andrews_bandwidth(mean[1], int(np.median(n_valid)))
    cov_hac = hac_covariance(blocks, layout, jtj_inv, lags)
    gn_se = np.sqrt(np.maximum(np.diag(jtj_inv), 0))
    hac_se = np.sqrt(np.maximum(np.diag(cov_hac), 0))
    params = {}
    ng = layout.n_global
    for i, spec in enumerate(layout.global_specs):
        val = float(spec.to_external(theta[i]))
        d = float(spec.d_external(theta[i]))
        frac = float(jax.nn.sigmoid(theta[i]))
        params[spec.name] = dict(
            value=val,
            stderr=abs(d) * float(hac_se[i]),
            stderr_white=abs(d) * float(gn_se[i]),
            lower=spec.lower,
            upper=spec.upper,
            unit=spec.unit,
            at_bound=bool(free[i] and (frac < 1e-3 or frac > 1 - 1e-3)),
            fixed=not bool(free[i]),
        )
    sd = np.sqrt(np.maximum(np.diag(jtj_inv), 1e-300))
    corr_all = jtj_inv / np.outer(sd, sd)
    correlation = {
        all_names[i]: {all_names[j]: float(corr_all[i, j]) for j in range(ng)} for i in range(ng)
    }
    corr_full = corr_all[np.ix_(f_idx, f_idx)]
    n_glob_free = int(np.sum(free[:ng]))
    # identifiability (free parameters only)
    col_norm = np.sqrt(np.maximum(np.diag(sub), 0))
    no_effect = [names[i] for i in range(len(names)) if col_norm[i] <= 1e-9 * col_norm.max()]
    high_corr = []
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            glob = i < n_glob_free or j < n_glob_free
            if (glob or _same_run(names[i], names[j])) and abs(corr_full[i, j]) > 0.95:
                high_corr.append(dict(a=names[i], b=names[j], correlation=float(corr_full[i, j])))
    flat_dirs = [_describe_direction(evecs[:, k], names) for k in np.where(flat)[0]]
    stuck = [n for n, p in params.items() if p["at_bound"]]
    for i in range(ng, len(all_names)):
        if free[i] and (
            all_names[i].endswith("shift_on_s") or all_names[i].endswith("shift_off_s")
        ):
            if abs(np.tanh(theta[i])) > 0.99:
                stuck.append(all_names[i])
    ident = dict(
        no_effect=no_effect,
        flat_directions=flat_dirs,
        correlated_pairs=high_corr,
        at_bound=stuck,
        min_scaled_hessian_eigenvalue=float(evals.min()),
        hac_lag_samples=lags,
    )
    # per-run numbers
    runs = []
    _, nus = layout.split(theta)
    for s in layout.suspensions:
        r, _ = blocks[s]
        b = batches[s]
        for i, run in enumerate(b.runs):
            if run.run_id in set(excluded):
                continue
            m = b.mask[i]
            rr = r[i][m]
            nu = {n: float(v) for n, v in zip(layout.nuisance_names[s], nus[s][i])}
            for key in ("shift_on_s", "shift_off_s"):
                if key in nu:
                    nu[key] = float(recipe.shift_bound_s * np.tanh(nu[key]))
            runs.append(
                dict(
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
                )
            )
    grad_norm = float(np.linalg.norm(jtr))
    at_bound = [n for n, p in params.items() if p["at_bound"]]
    if at_bound:
        messages.append(
            f"{', '.join(at_bound)} ended at a bound: not identified by the data "
            "(identified: false); a standard error at a bound is not an uncertainty"
        )
    converged = bool(info.get("lm_converged", False))
    if not converged:
        messages.append(
            f"Levenberg-Marquardt stopped after {info.get('lm_iterations')} iterations with a "
            f"Gauss-Newton predicted decrease of {info.get('gn_predicted_decrease'):.3g} "
            f"(> {GN_TOL:g}); |gradient| {grad_norm:.3g}"
        )
    return FitResult(
        recipe=recipe,
        layout=layout,
        theta=np.asarray(theta),
        loss=float(loss),
        grad_norm=grad_norm,
        converged=converged,
        iterations=info,
        cov_internal=jtj_inv,
        cov_internal_hac=cov_hac,
        parameters=params,
        correlation=correlation,
        identifiability=ident,
        runs=runs,
        residual_acf=acf,
        engine=engine,
        wall_s=0.0,
        messages=messages,
        problem=problem,
        batches=batches,
        effects=tuple(effects),
        free=free,
        excluded=tuple(excluded),
    )


def versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {}
    for pkg in ("flighttrain", "jax", "jaxlib", "diffrax", "equinox", "optax", "numpy"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:  # pragma: no cover
            out[pkg] = "unknown"
    return out


def calibration_dict(result: FitResult, dataset: Dataset) -> dict[str, Any]:
    """The content of ``calibration.json``."""
    return dict(
        parameters={
            n: dict(
                value=p["value"],
                stderr=p["stderr"],
                stderr_white=p["stderr_white"],
                unit=p["unit"],
                bounds=[p["lower"], p["upper"]],
                at_bound=p["at_bound"],
                identified=not p["at_bound"],
            )
            for n, p in result.parameters.items()
        },
        correlation=result.correlation,
        covariance=dict(
            zip(
                ("names", "matrix"),
                (lambda n, c: (n, c.tolist()))(*result.global_covariance(hac=True)),
            )
        ),
        stderr_method="Newey-West (HAC) sandwich on the Gauss-Newton Hessian, Bartlett weights, "
        "bandwidth by Andrews' (1991) AR(1) plug-in rule on the residuals' lag-1 "
        "autocorrelation; "
        "stderr_white assumes white noise",
        runs=result.runs,
        residual_autocorrelation=result.residual_acf,
        identifiability=result.identifiability,
        convergence=dict(
            converged=result.converged,
            identified=not any(p["at_bound"] for p in result.parameters.values()),
            loss=result.loss,
            gradient_norm_internal=result.grad_norm,
            engine=result.engine,
            **{k: v for k, v in result.iterations.items()},
        ),
        nonlinear_check=(
            None if result.nonlinear_check is None
            else dataclasses.asdict(result.nonlinear_check)
        ),
        recipe=dict(
            name=result.recipe.name,
            source=result.recipe.source,
            share=result.recipe.share,
            initial_state=result.recipe.initial_state,
            motor_shift=list(result.recipe.motor_shift),
            shift_bound_s=result.recipe.shift_bound_s,
            shift_sd_s=shift_sd(result.recipe),
        ),
        effects=[e.name for e in result.effects],
        data=dict(
            folder=str(Path(dataset.folder).resolve()),
            sha256=dataset.fingerprint(),
            n_runs=len(result.runs),
        ),
        messages=[*dataset.messages, *result.messages],
        versions=versions(),
        wall_time_s=result.wall_s,
        internal_theta=[float(x) for x in result.theta],
        layout=dict(
            global_names=list(result.layout.global_names),
            nuisance_names={s: list(v) for s, v in result.layout.nuisance_names.items()},
            run_ids={
                s: [r.run_id for r in result.batches[s].runs] for s in result.layout.suspensions
            },
        ),
    )
