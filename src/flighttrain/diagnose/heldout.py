"""Held-out scores: the hold-out folds, the held-out residuals of a fit (one
Gauss-Newton step per fold, or Levenberg-Marquardt refits), the per-run parameters'
noise inflation, and a candidate's held-out gain over a reference with its null."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from .. import calibrate as calib
from ..errors import FlightTrainError
from .noise import quad_form
from .workspace import Solution, Workspace

# ----------------------------------------------------------------------------- held-out scores


def folds(ws: Workspace) -> dict[str, list[tuple[str, list[str]]]]:
    """Leave-one-motor-speed-out and leave-one-trial-out folds (run ids held out)."""
    runs = [r for s in ws.layout.suspensions for r in ws.batches[s].runs]
    out = {}
    for scheme, key in (
        ("leave_rpm_out", lambda r: f"{r.advertised_rpm:g} rpm"),
        ("leave_trial_out", lambda r: f"trial {r.trial}"),
    ):
        groups: dict[str, list[str]] = {}
        for r in runs:
            groups.setdefault(key(r), []).append(r.run_id)
        if len(groups) < 2:
            raise FlightTrainError(
                f"{ws.dataset.folder}: {scheme} needs at least two groups, found "
                f"{sorted(groups)}; the diagnosis needs two motor speeds and two trials"
            )
        out[scheme] = list(groups.items())
    return out


@dataclasses.dataclass
class HeldOut:
    """Held-out residuals (noise units) of every run under one scheme: the samples, and
    the run's motor-time shift prior at its refitted shifts (``chi2`` holds both)."""

    residual: dict[str, np.ndarray]  # run_id -> (N,) masked samples only
    chi2: dict[str, float]
    globals_by_fold: dict[str, dict[str, float]]
    n_refit_folds: int = 0  # folds refitted by Levenberg-Marquardt
    flagged: list = dataclasses.field(default_factory=list)  # folds a linear step may miss
    prior: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)  # run_id -> (P,)


def shift_prior(ws: Workspace, theta, s: str, i: int) -> tuple[np.ndarray, np.ndarray, list]:
    """Run ``i`` of suspension ``s``: its shift-prior residuals ``shift / sd`` (P,), their
    derivatives by the internal shift parameters (P,), and those parameters' columns in
    the run's (globals, own nuisance) Jacobian."""
    names = ws.layout.nuisance_names[s]
    js = [j for j, n in enumerate(names) if n.startswith("shift_")]
    c = calib.shift_prior_scale(ws.recipe)
    u = np.asarray([theta[ws.nus[s][i, j]] for j in js], float)
    th = np.tanh(u)
    return c * th, c * (1.0 - th**2), [ws.layout.n_global + j for j in js]


def heldout_linear(ws: Workspace, sol: Solution, fold_list, trust: float = 0.5) -> HeldOut:
    """Held-out residuals by one Gauss-Newton step from the full fit ``sol``.

    Per run, the nuisance columns are projected out (Schur complement); each fold's
    global step solves the training runs' reduced normal equations, whose gradient at
    the full optimum is minus the held-out runs'; a held-out run's residual is then
    projected off its own nuisance columns: its nuisance refitted. A fold whose step
    moves a global by more than ``trust`` (internal, logit units) may have left the
    region where one step is exact: it is flagged (`refine` refits it).
    """
    lay = ws.layout
    per_run = {}
    full_free = ws.free_mask(sol.active)
    g_cols = [j for j in range(lay.n_global) if full_free[j]]
    for s in lay.suspensions:
        r_all, j_all = sol.blocks[s]
        b = ws.batches[s]
        for i, run in enumerate(b.runs):
            m = b.mask[i]
            # the run's samples, then its shift-prior rows (they are part of its score)
            p, dp, p_cols = shift_prior(ws, sol.theta, s, i)
            rows = np.zeros((len(p), j_all.shape[-1]))
            rows[np.arange(len(p)), p_cols] = dp
            r = np.concatenate([r_all[i][m], p])
            jac = np.concatenate([j_all[i][m], rows])
            n_cols = [
                lay.n_global + j for j in range(lay.n_nuisance(s)) if full_free[ws.nus[s][i, j]]
            ]
            jg, jn = jac[:, g_cols], jac[:, n_cols]
            q, sv, _ = np.linalg.svd(jn, full_matrices=False)
            q = q[:, sv > 1e-10 * max(sv.max(), 1e-300)]
            pg = jg - q @ (q.T @ jg)
            pr = r - q @ (q.T @ r)
            per_run[run.run_id] = dict(pg=pg, pr=pr, a=pg.T @ pg, b=pg.T @ pr, n=int(m.sum()))
    out_res, out_chi2, out_prior, gl, flagged = {}, {}, {}, {}, []
    for name, held in fold_list:
        train = [rid for rid in ws.run_ids if rid not in set(held)]
        a = sum(per_run[rid]["a"] for rid in train)
        bb = sum(per_run[rid]["b"] for rid in train)
        step = -np.linalg.lstsq(a, bb, rcond=1e-12)[0] if len(g_cols) else np.zeros(0)
        if step.size and np.max(np.abs(step)) > trust:
            flagged.append(name)
        th = np.array(sol.theta)
        th[g_cols] += step
        gl[name] = ws.globals_external(th)
        for rid in held:
            e = per_run[rid]["pr"] + per_run[rid]["pg"] @ step
            n = per_run[rid]["n"]
            out_res[rid], out_prior[rid] = e[:n], e[n:]
            out_chi2[rid] = float(e @ e)
    return HeldOut(out_res, out_chi2, gl, flagged=flagged, prior=out_prior)


def refine(ws: Workspace, sol: Solution, ho: HeldOut, fold_list) -> HeldOut:
    """``ho`` with its flagged folds refitted by Levenberg-Marquardt (`heldout_exact`)."""
    todo = [(n, h) for n, h in fold_list if n in ho.flagged]
    if not todo:
        return ho
    ex = heldout_exact(ws, sol, todo)
    return HeldOut(
        {**ho.residual, **ex.residual},
        {**ho.chi2, **ex.chi2},
        {**ho.globals_by_fold, **ex.globals_by_fold},
        n_refit_folds=ho.n_refit_folds + len(todo),
        flagged=[],
        prior={**ho.prior, **ex.prior},
    )


def heldout_exact(ws: Workspace, sol: Solution, fold_list, max_iter: int = 12) -> HeldOut:
    """Held-out residuals by real refits: Levenberg-Marquardt on the training runs from
    the full fit, then on the held-out runs' nuisance alone with the globals held."""
    out_res, out_chi2, out_prior, gl = {}, {}, {}, {}
    for name, held in fold_list:
        train = [rid for rid in ws.run_ids if rid not in set(held)]
        tr = ws.solve(sol.active, sol.theta, runs=train, max_iter=max_iter)
        sc = ws.solve(sol.active, tr.theta, runs=held, globals_free=False, max_iter=max_iter)
        gl[name] = ws.globals_external(tr.theta)
        for rid in held:
            s, i = ws.run_loc[rid]
            r, _ = sc.blocks[s]
            e = r[i][ws.batches[s].mask[i]]
            p = shift_prior(ws, sc.theta, s, i)[0]
            out_res[rid], out_prior[rid] = e, p
            out_chi2[rid] = float(e @ e + p @ p)
    return HeldOut(out_res, out_chi2, gl, n_refit_folds=len(fold_list), prior=out_prior)


def run_param_inflation(ws: Workspace, sol_ref: Solution, name: str, gam: dict) -> dict[str, float]:
    """Noise variance (noise units) along each run's per-run parameters of effect
    ``name`` after the reference model's nuisance is projected out: the expected
    chi^2 drop from fitting those parameters to noise alone."""
    eff = ws.effect(name)
    out = {}
    if not eff.run_param_names():
        return out
    full_ref = ws.free_mask(sol_ref.active)
    for s in ws.layout.suspensions:
        _, j_all = sol_ref.blocks[s]
        b = ws.batches[s]
        names = ws.layout.nuisance_names[s]
        for i, run in enumerate(b.runs):
            m = b.mask[i]
            jac = j_all[i][m]
            n_cols = [
                ws.layout.n_global + j for j in range(len(names)) if full_ref[ws.nus[s][i, j]]
            ]
            q, sv, _ = np.linalg.svd(jac[:, n_cols], full_matrices=False)
            q = q[:, sv > 1e-10 * max(sv.max(), 1e-300)]
            total = 0.0
            for pn in eff.run_param_names():
                d = jac[:, ws.layout.n_global + names.index(pn)]
                d = d - q @ (q.T @ d)
                dd = float(d @ d)
                if dd <= 0:
                    # the column is zero while the effect is off: use its shape (t) instead
                    d = ws.batches[s].t[i][m] - ws.batches[s].t[i][m].mean()
                    d = d - q @ (q.T @ d)
                    dd = float(d @ d)
                total += quad_form(d, gam[s]) / max(dd, 1e-300)
            out[run.run_id] = total
    return out


def compare(
    ws: Workspace,
    ref: dict[str, HeldOut],
    cand: dict[str, HeldOut],
    gam: dict,
    inflation: dict[str, float],
    noise: tuple[dict, dict] | None = None,
) -> dict[str, Any]:
    """Held-out chi^2 gain of a candidate over a reference, per scheme, with its null
    mean and standard deviation and the z statistic. ``noise``: the reference's and the
    candidate's `model_noise_evidence` (the pre-motor noise spectrum is data the
    mechanics fit does not predict: its deviance adds to every scheme's gain, with null
    mean 1/2 for the one-sided fraction the candidate adds)."""
    out = {}
    d_noise, mean_noise = 0.0, 0.0
    if noise is not None:
        d_noise = noise[1]["deviance"] - noise[0]["deviance"]
        mean_noise = 0.5 if noise[1]["tested"] and not noise[0]["tested"] else 0.0
    for scheme in ref:
        gain = d_noise
        var = 4 * abs(d_noise) + 2 * mean_noise
        mean0 = mean_noise
        for rid, e_ref in ref[scheme].residual.items():
            e_c = cand[scheme].residual[rid]
            s, _ = ws.run_loc[rid]
            gain += ref[scheme].chi2[rid] - cand[scheme].chi2[rid]
            var += 4 * quad_form(e_ref - e_c, gam[s])
            var += 4 * float(np.sum((ref[scheme].prior[rid] - cand[scheme].prior[rid]) ** 2))
            kap = inflation.get(rid, 0.0)
            mean0 += kap
            var += 2 * kap**2
        sd = math.sqrt(max(var, 1e-12))
        out[scheme] = dict(delta_chi2=gain, null_mean=mean0, null_sd=sd, z=(gain - mean0) / sd)
    return out
