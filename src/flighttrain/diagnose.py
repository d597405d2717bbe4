r"""Sim-to-real gap diagnosis: where the gap lies, which unmodelled effect causes it, how
far it shrinks.

**Where.** The calibrated base model's residual is broken down per run by phase
(before motor-on, acceleration, constant velocity, deceleration, free decay), by
frequency band (each pitch mode's band against the rest; the residual spectrum against
the noise floor measured before motor-on), by suspension and motor speed, and by feature
(start and stop P-P, free-decay envelope, phase lag, final offset). The measure of the
gap is the *excess* of the residual over the noise,
$$g = \sqrt{\max(\chi^2/N - 1,\, 0)}$$
in noise units ($\chi^2$ of residuals weighted by each run's noise rms): the raw rms of
a residual is dominated by the noise and hides the gap.

**Which.** Every candidate of `flighttrain.effects.LIBRARY` is added to the model in
turn and refitted; it is scored on data held out of the fit, twice: leave one motor
speed out (the fit never saw that rpm) and leave one trial out. The held-out score is
$\Delta\chi^2 = \chi^2_\text{ref} - \chi^2_\text{cand}$ summed over the held-out runs
(their per-run nuisance refitted with the globals held at the training values). Its
null distribution -- what the noise alone does when the candidate adds nothing --
has mean $\le 0$ (an extra parameter fitted to noise predicts new data worse) plus,
for per-run parameters refitted on the held-out runs themselves, $+\sum\kappa_j$, and
variance $4\sum_r \delta_r^\top C_r\delta_r + 2\sum\kappa_j^2$, with $\delta_r$ the
change of the held-out prediction (noise units), $C_r$ the noise autocovariance measured
before motor-on and $\kappa_j$ the noise's variance along the per-run parameter's
direction. The test: the candidate beats the reference when
$z = (\Delta\chi^2 - \sum\kappa_j)/\mathrm{sd} > z_\text{crit}$ (3, one-sided) in
*both* hold-out schemes and its in-sample $\Delta\mathrm{BIC} < 0$; else the verdict is
``none``. The winner has the largest mean held-out $\Delta\chi^2$; greedy forward
selection then adds a second effect with the same test against base + winner.

Parameter plausibility is part of the score in two places. (1) Motor-time shifts: the
base model takes up any delay the data carry (a ramped torque, a recorder filter, a
dead zone) in its per-run shifts of the hand-noted motor times; the diagnosis gives
them room (``SHIFT_BOUND_S``) and scores every held-out run's shifts against their
prior (sd ``SHIFT_SD_S``, the recipe's ``shift_sd_s``): each run's $\chi^2$ is its
samples' plus $(\text{shift}/\text{sd})^2$, so a candidate whose fitted physics explains
a delay common to all runs (learnt on the training runs) is rewarded where it predicts.
(2) The recorder's noise: an effect that filters the recorded signal filters the
sensor noise too (`Effect.recorder_gain`); the spectrum of the quiet seconds before
motor-on, which no mechanics can fit, is scored by a one-sided Whittle test
(`recorder_noise_evidence`), held out: each fold's held-out runs' spectra at the filter
fitted on its training runs; the deviance adds to the held-out gain with its null (mean
1/2, variance 5/4 per test; `flighttrain.noise_evidence`). Candidates the held-out data
cannot tell apart are named as a class (`flighttrain.verdict`).

Held-out refits are linearised by default: one Gauss-Newton step from the full-data fit
on the training runs' normal equations (the held-out runs' contributions removed), and
the held-out runs' nuisance refitted by projection, exact to second order in the
parameter change (the infinitesimal jackknife); ``cv="exact"`` refits every fold by
Levenberg-Marquardt instead (slower), to check.

**How far.** The gap before and after each effect, held out, per phase and overall, in
noise units; also as raw rms (deg) and as the start/stop P-P error (deg).

Speed: the data are averaged in bins of ``bin_samples`` samples (4: 25 Hz from 100 Hz;
the bin average and a point sample differ by 1e-3 of the fastest pitch mode), and one
model holding every candidate (each held *off* when not tried, `Effect.off`) serves all
fits, so one compilation serves every candidate, fold and pair. Friction and drag need
the force-integrating linear engine: a second compilation, made only when they are
tried. The library reports progress through a callback ``progress(stage, i, n)``; it
never prints.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import fit as fitmod
from . import noise_evidence as noise_mod
from . import verdict as verdict_mod
from .noise_evidence import (  # noqa: F401  (re-exported: the diagnosis's noise evidence)
    NOISE_BAND_HI_FRACTION,
    NOISE_BAND_LO_HZ,
    NOISE_SEGMENT_S,
    model_noise_evidence,
    noise_spectra,
    recorder_noise_evidence,
)
from .effects import LIBRARY
from .errors import FlightTrainError
from .imu import Dataset, Run
from .linear import dominant_pitch_period
from .workspace import CompilePool, Solution, Workspace


_period_jit = eqx.filter_jit(dominant_pitch_period)
PHASES = ("before_on", "acceleration", "constant", "deceleration", "free_decay")
Z_CRIT = 3.0
# the base model puts a delay the data carry (a ramp, a filter, a dead zone) into the
# motor-time shifts: give them room (+/-1.5 s) and score their plausibility against the
# hand-noted times' +/-0.5 s (2 sigma) in every held-out score
SHIFT_BOUND_S = 1.5
SHIFT_SD_S = 0.25


def diagnosis_recipe(**changes) -> fitmod.Recipe:
    """The base fit of the diagnosis: k and torque factor per suspension, motor-time
    shifts bounded at ``SHIFT_BOUND_S`` with prior sd ``SHIFT_SD_S``."""
    return fitmod.default_recipe(
        **{"name": "diagnose", "shift_bound_s": SHIFT_BOUND_S, "shift_sd_s": SHIFT_SD_S, **changes}
    )
FOLD_SCHEMES = ("leave_rpm_out", "leave_trial_out")


# ----------------------------------------------------------------------------- data


def bin_dataset(dataset: Dataset, factor: int) -> Dataset:
    """The runs averaged in consecutive bins of ``factor`` samples (time and pitch).

    For signals far below the new Nyquist frequency the bin average equals a point
    sample at the bin's mean time to ``(pi f T)^2 / 6`` (1e-3 for the single rope's
    0.67 Hz mode at T = 0.04 s); white noise drops by sqrt(factor), which the fit measures
    again before motor-on.
    """
    if factor <= 1:
        return dataset

    def one(run: Run) -> Run:
        n = (run.n_samples // factor) * factor
        t = run.t[:n].reshape(-1, factor).mean(axis=1)
        y = run.pitch_deg[:n].reshape(-1, factor).mean(axis=1)
        rate = None if run.sample_rate_hz is None else run.sample_rate_hz / factor
        return dataclasses.replace(
            run, t=t, pitch_deg=y, roll_deg=None, yaw_deg=None, gyro_dps=None, sample_rate_hz=rate
        )

    return dataclasses.replace(dataset, runs=tuple(one(r) for r in dataset.runs))


# ----------------------------------------------------------------------------- noise


def noise_autocovariance(ws: Workspace, blocks: dict, max_lag: int = 60) -> dict[str, np.ndarray]:
    """Autocovariance (noise units) of the residual before motor-on, pooled per
    suspension, Bartlett-tapered to the first lag where it falls below 0.05."""
    out = {}
    for s in ws.layout.suspensions:
        b = ws.batches[s]
        r, _ = blocks[s]
        acc, cnt = np.zeros(max_lag + 1), np.zeros(max_lag + 1)
        for i, run in enumerate(b.runs):
            sel = b.mask[i] & (b.t[i] < run.motor_on_s - ws.recipe.noise_guard_s)
            x = r[i][sel]
            x = x - x.mean()
            for k in range(min(max_lag + 1, len(x))):
                acc[k] += float(np.dot(x[: len(x) - k], x[k:]))
                cnt[k] += len(x) - k
        gam = acc / np.maximum(cnt, 1)
        rho = gam / gam[0]
        below = np.where(rho < 0.05)[0]
        cut = int(below[0]) if len(below) else max_lag
        taper = np.clip(1 - np.arange(max_lag + 1) / (cut + 1), 0, None)
        out[s] = gam * taper
    return out


def quad_form(x: np.ndarray, gam: np.ndarray) -> float:
    """``x^T C x`` for a stationary covariance with autocovariance ``gam``."""
    total = gam[0] * float(np.dot(x, x))
    for k in range(1, len(gam)):
        if gam[k] == 0:
            continue
        total += 2 * gam[k] * float(np.dot(x[:-k], x[k:]))
    return total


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
    c = fitmod.shift_prior_scale(ws.recipe)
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


# ----------------------------------------------------------------------------- gaps


@dataclasses.dataclass
class Phases:
    """Per suspension and run: a phase label per sample (index into `PHASES`, -1 on
    padding), the fitted motor-on/off times (s) and the dominant damped period (s)."""

    labels: dict[str, list[np.ndarray]]
    on: dict[str, np.ndarray]
    off: dict[str, np.ndarray]
    period: dict[str, float]


def phases(ws: Workspace, theta) -> Phases:
    """Phase labels from the fit ``theta``. Acceleration / deceleration: one damped
    dominant period from the fitted motor-on / motor-off (the thesis's P-P window; the
    pulse itself lasts 0.5 s, the payload's answer to it one period)."""
    ext = ws.globals_external(theta)
    lay = ws.layout
    labels, ons, offs, periods = {}, {}, {}, {}
    for s in lay.suspensions:
        b = ws.batches[s]
        k = ext[lay.physical_name("rayleigh_k", s)]
        period = float(_period_jit(ws.problem.models[s].system.replace(rayleigh_k=k)))
        names = lay.nuisance_names[s]
        out, on_l, off_l = [], [], []
        for i, run in enumerate(b.runs):
            nu = theta[ws.nus[s][i]]
            bound = ws.recipe.shift_bound_s
            sh_on = (
                bound * math.tanh(nu[names.index("shift_on_s")]) if "shift_on_s" in names else 0.0
            )
            sh_off = (
                bound * math.tanh(nu[names.index("shift_off_s")]) if "shift_off_s" in names else 0.0
            )
            on, off = run.motor_on_s + sh_on, run.motor_off_s + sh_off
            t = b.t[i]
            lab = np.full(t.shape, 2)
            lab[t < on] = 0
            lab[(t >= on) & (t < on + period)] = 1
            lab[(t >= off) & (t < off + period)] = 3
            lab[t >= off + period] = 4
            lab[~b.mask[i]] = -1
            out.append(lab)
            on_l.append(on)
            off_l.append(off)
        labels[s], ons[s], offs[s], periods[s] = out, np.array(on_l), np.array(off_l), period
    return Phases(labels, ons, offs, periods)


def gap(chi2: float, n: int) -> float:
    """Excess of the residual over the noise, in noise units: sqrt(max(chi2/N - 1, 0))."""
    return math.sqrt(max(chi2 / max(n, 1) - 1.0, 0.0))


def gap_table(ws: Workspace, residual, labels: dict) -> dict[str, Any]:
    """Gap overall and per phase from per-run residuals (noise units, masked samples;
    a dict by run id, or a list of such dicts pooled), with raw rms (deg)."""
    residuals = residual if isinstance(residual, list) else [residual]
    tot_chi2, tot_n, tot_sq = 0.0, 0, 0.0
    ph = {p: [0.0, 0, 0.0] for p in PHASES}
    for res in residuals:
        for rid, e in res.items():
            s, i = ws.run_loc[rid]
            b = ws.batches[s]
            lab = labels[s][i][b.mask[i]]
            sig = float(b.sigma[i])
            tot_chi2 += float(e @ e)
            tot_n += len(e)
            tot_sq += float(e @ e) * sig**2
            for k, p in enumerate(PHASES):
                sel = lab == k
                ph[p][0] += float(e[sel] @ e[sel])
                ph[p][1] += int(sel.sum())
                ph[p][2] += float(e[sel] @ e[sel]) * sig**2
    return dict(
        gap=gap(tot_chi2, tot_n),
        chi2_per_sample=tot_chi2 / max(tot_n, 1),
        rms_deg=math.sqrt(tot_sq / max(tot_n, 1)),
        n_samples=tot_n,
        phases={
            p: dict(
                gap=gap(c, n),
                chi2_per_sample=c / max(n, 1),
                rms_deg=math.sqrt(sq / max(n, 1)),
                n_samples=n,
                excess_chi2=c - n,
            )
            for p, (c, n, sq) in ph.items()
        },
    )


def _smooth(y: np.ndarray, width: int) -> np.ndarray:
    if width <= 1:
        return y
    k = np.ones(width) / width
    pad = width // 2
    yp = np.concatenate([np.full(pad, y[0]), y, np.full(width - 1 - pad, y[-1])])
    return np.convolve(yp, k, mode="valid")


def _pp(t, y, t0, length):
    sel = (t >= t0) & (t <= t0 + length)
    return float(np.ptp(y[sel])) if np.any(sel) else float("nan")


def pp_errors(
    ws: Workspace, residual: dict[str, np.ndarray], labels: dict, smooth_s: float = 0.2
) -> dict[str, dict[str, float]]:
    """Start and stop P-P of the model minus the data's (deg, both smoothed over
    ``smooth_s``), per run, in the acceleration and deceleration windows."""
    out = {}
    for rid, e in residual.items():
        s, i = ws.run_loc[rid]
        b = ws.batches[s]
        m = b.mask[i]
        y = b.y[i][m]
        pred = y + e * b.sigma[i]
        lab = labels[s][i][m]
        width = max(1, int(round(smooth_s / float(b.dt[i]))))
        ys, ps = _smooth(y, width), _smooth(pred, width)
        row = {}
        for key, k in (("start", 1), ("stop", 3)):
            sel = lab == k
            row[key] = float(np.ptp(ps[sel]) - np.ptp(ys[sel])) if sel.any() else float("nan")
        out[rid] = row
    return out


def _ls_feature(e, basis, gam):
    """Least-squares coefficient of ``e`` on ``basis`` and its noise standard error."""
    bb = float(basis @ basis)
    if bb <= 0:
        return float("nan"), float("nan")
    coef = float(basis @ e) / bb
    se = math.sqrt(max(quad_form(basis, gam), 1e-300)) / bb
    return coef, se


def features(ws: Workspace, sol: Solution, gam: dict, ph: Phases) -> dict[str, Any]:
    """Feature errors of the base fit per run and pooled per suspension.

    - ``start_pp_deg`` / ``stop_pp_deg``: model minus data P-P (deg), smoothed over 0.2 s;
    - ``decay_envelope_per_100s``: the data's envelope relative to the model's in the free
      decay, fitted as ``data - model = (a + b (t - t_mid)) (m - mean m)``: b < 0 when the
      data decays faster (per 100 s);
    - ``phase_lag_s``: ``data - model = -lag dm/dt`` over three periods after motor-on
      and after motor-off (s; > 0: the data lags the model);
    - ``final_offset_deg``: mean of data - model over the last 10 s minus before motor-on.

    Pooled: inverse-variance weighted means with z against the noise (the regression
    features) or the across-run t statistic (P-P).
    """
    lay = ws.layout
    per_run = {}
    resid = {}
    for s in lay.suspensions:
        r_all, _ = sol.blocks[s]
        b = ws.batches[s]
        for i, run in enumerate(b.runs):
            m = b.mask[i]
            resid[run.run_id] = r_all[i][m]
    labels = ph.labels
    pps = pp_errors(ws, resid, labels)
    preds = ws.predictions(sol)
    for s in lay.suspensions:
        b = ws.batches[s]
        g = gam[s]
        for i, run in enumerate(b.runs):
            m = b.mask[i]
            t = b.t[i][m]
            sig = float(b.sigma[i])
            d = -resid[run.run_id]  # data - model, noise units
            model = preds[s][i][m]
            lab = labels[s][i][m]
            row = dict(start_pp_deg=pps[run.run_id]["start"], stop_pp_deg=pps[run.run_id]["stop"])
            free = lab == 4
            if free.sum() > 20:
                mm = model[free] - model[free].mean()
                tt = t[free] - t[free].mean()
                basis = np.column_stack([mm, tt * mm])
                q, _ = np.linalg.qr(basis[:, :1])
                x = basis[:, 1] - q @ (q.T @ basis[:, 1])
                coef, se = _ls_feature(d[free] - q @ (q.T @ d[free]), x / sig, g)
                row["decay_envelope_per_100s"] = (coef * 100, se * 100)
            dm = np.gradient(model, t)
            on, off, per = ph.on[s][i], ph.off[s][i], ph.period[s]
            on_w = (t >= on) & (t < min(on + 3 * per, off))
            off_w = (t >= off) & (t < off + 3 * per)
            for key, w in (("phase_lag_on_s", on_w), ("phase_lag_off_s", off_w)):
                if w.sum() > 10:
                    coef, se = _ls_feature(d[w], -dm[w] / sig, g)
                    row[key] = (coef, se)
            last = t >= t[-1] - 10.0
            pre = lab == 0
            if last.sum() > 5 and pre.sum() > 5:
                infl = float(g[0] + 2 * g[1:].sum())
                diff = (d[last].mean() - d[pre].mean()) * sig
                se = sig * math.sqrt(max(infl, 1e-3) * (1 / last.sum() + 1 / pre.sum()))
                row["final_offset_deg"] = (diff, se)
            per_run[run.run_id] = row
    pooled = {}
    for s in lay.suspensions:
        ids = [r.run_id for r in ws.batches[s].runs]
        out = {}
        for key in ("start_pp_deg", "stop_pp_deg"):
            v = np.array([per_run[r][key] for r in ids], float)
            v = v[np.isfinite(v)]
            if len(v) > 1:
                sd = float(np.std(v, ddof=1))
                out[key] = dict(
                    mean=float(v.mean()),
                    t=float(v.mean() / (sd / math.sqrt(len(v)))) if sd > 0 else 0.0,
                    n=len(v),
                )
        for key in (
            "decay_envelope_per_100s",
            "phase_lag_on_s",
            "phase_lag_off_s",
            "final_offset_deg",
        ):
            vals = [
                per_run[r][key]
                for r in ids
                if key in per_run[r] and np.isfinite(per_run[r][key][1])
            ]
            if vals:
                est = np.array([v[0] for v in vals])
                se = np.array([v[1] for v in vals])
                wts = 1 / se**2
                mean = float(np.sum(wts * est) / np.sum(wts))
                out[key] = dict(
                    mean=mean,
                    z=float(mean * math.sqrt(np.sum(wts))),
                    n=len(vals),
                    chi2=float(np.sum(((est - mean) / se) ** 2)),
                )
        pooled[s] = out
    return dict(
        per_run={
            r: {
                k: (v if not isinstance(v, tuple) else dict(value=v[0], stderr=v[1]))
                for k, v in row.items()
            }
            for r, row in per_run.items()
        },
        pooled=pooled,
    )


def spectrum(ws: Workspace, sol: Solution, labels: dict) -> dict[str, Any]:
    """Residual power spectrum (noise units) after motor-on against the noise floor before
    it, per suspension, and the excess power per band: each pitch mode's band (+/-12 %)
    and the rest (below, between, above the modes)."""
    out = {}
    for s in ws.layout.suspensions:
        b = ws.batches[s]
        r_all, _ = sol.blocks[s]
        fs = 1.0 / float(np.median(b.dt))
        n_fft = 1 << int(math.ceil(math.log2(max(b.t.shape[1], 256))))
        freqs = np.fft.rfftfreq(n_fft, 1 / fs)
        p_res = np.zeros(len(freqs))
        seg = 128
        f_seg = np.fft.rfftfreq(seg, 1 / fs)
        p_noise = np.zeros(len(f_seg))
        n_seg = 0
        for i in range(b.n_runs):
            m = b.mask[i]
            e = r_all[i][m]
            lab = labels[s][i][m]
            x = e[lab >= 1]
            x = x - x.mean()
            w = np.hanning(len(x))
            p_res += np.abs(np.fft.rfft(x * w, n_fft)) ** 2 / np.sum(w**2) / fs * 2
            pre = e[lab == 0]
            for k in range(0, len(pre) - seg + 1, seg // 2):
                y = pre[k : k + seg] - pre[k : k + seg].mean()
                wn = np.hanning(seg)
                p_noise += np.abs(np.fft.rfft(y * wn)) ** 2 / np.sum(wn**2) / fs * 2
                n_seg += 1
        p_res /= b.n_runs
        p_noise /= max(n_seg, 1)
        floor = np.interp(freqs, f_seg, p_noise)
        modes = np.sort(np.asarray(ws.problem.models[s].init_omegas) / (2 * math.pi))
        bands = {}
        edges = [(f"mode {f:.3f} Hz", f * 0.88, f * 1.12) for f in modes]
        lo_all = edges[0][1] if edges else fs / 2
        hi_all = edges[-1][2] if edges else 0.0
        rest = [
            ("below the modes", 1.0 / (b.t[0, b.mask[0]][-1]), lo_all),
            ("above the modes", hi_all, fs / 2),
        ]
        for k in range(len(edges) - 1):
            if edges[k + 1][1] > edges[k][2]:
                rest.append(
                    (
                        f"between {modes[k]:.3f} and {modes[k + 1]:.3f} Hz",
                        edges[k][2],
                        edges[k + 1][1],
                    )
                )
        df = freqs[1] - freqs[0]
        for name, lo, hi in edges + rest:
            sel = (freqs >= lo) & (freqs < hi)
            if sel.sum() < 1:
                continue
            ratio = float(p_res[sel].sum() / max(floor[sel].sum(), 1e-300))
            n_eff = max(sel.sum() * df * (len(x) / fs) * b.n_runs / 1.5, 1.0)
            sd = math.sqrt(2.0 / n_eff + 1.0 / max(n_seg, 1))
            bands[name] = dict(
                f_lo_hz=float(lo),
                f_hi_hz=float(hi),
                power_over_floor=ratio,
                z=(ratio - 1) / sd,
                mode=name.startswith("mode"),
            )
        out[s] = dict(
            freqs_hz=freqs,
            residual_psd=p_res,
            noise_psd=floor,
            bands=bands,
            mode_freqs_hz=[float(f) for f in modes],
        )
    return out


def where(ws: Workspace, sol: Solution, gam: dict, ph: Phases) -> dict[str, Any]:
    """Where the base model's residual exceeds the noise: by phase, band, suspension and
    motor speed, and feature, with a list of the places that carry the gap."""
    lay = ws.layout
    labels = ph.labels
    resid = {}
    for s in lay.suspensions:
        r_all, _ = sol.blocks[s]
        b = ws.batches[s]
        for i, run in enumerate(b.runs):
            resid[run.run_id] = r_all[i][b.mask[i]]
    overall = gap_table(ws, resid, labels)
    total_excess = sum(p["excess_chi2"] for p in overall["phases"].values())
    for p in overall["phases"].values():
        p["share_of_excess"] = p["excess_chi2"] / total_excess if total_excess > 0 else 0.0
    by_susp, by_group = {}, {}
    for s in lay.suspensions:
        ids = [r.run_id for r in ws.batches[s].runs]
        tab = gap_table(ws, {r: resid[r] for r in ids}, labels)
        by_susp[s] = tab
        for rpm in sorted({r.advertised_rpm for r in ws.batches[s].runs}):
            gids = [r.run_id for r in ws.batches[s].runs if r.advertised_rpm == rpm]
            g = gap_table(ws, {r: resid[r] for r in gids}, labels)
            by_group[f"{s} {rpm:g} rpm"] = dict(
                gap=g["gap"],
                rms_deg=g["rms_deg"],
                phases={p: v["gap"] for p, v in g["phases"].items()},
                runs=gids,
            )
    per_run = {}
    for rid, e in resid.items():
        g = gap_table(ws, {rid: e}, labels)
        per_run[rid] = dict(gap=g["gap"], phases={p: v["gap"] for p, v in g["phases"].items()})
    spec = spectrum(ws, sol, labels)
    feats = features(ws, sol, gam, ph)
    carriers = []
    for s in lay.suspensions:
        tab = by_susp[s]
        ex = sum(max(v["excess_chi2"], 0) for v in tab["phases"].values())
        for p, v in tab["phases"].items():
            # significance of a phase's excess: chi2 - N against sqrt(2 N x inflation)
            infl = float(gam[s][0] + 2 * gam[s][1:].sum())
            z = v["excess_chi2"] / math.sqrt(2 * max(v["n_samples"], 1) * max(infl, 1.0))
            v["z"] = z
            v["share_of_excess"] = max(v["excess_chi2"], 0) / ex if ex > 0 else 0.0
            if z > Z_CRIT and v["share_of_excess"] > 0.1:
                carriers.append(
                    dict(
                        kind="phase",
                        suspension=s,
                        name=p,
                        gap=v["gap"],
                        share=v["share_of_excess"],
                        z=z,
                    )
                )
        for name, band in spec[s]["bands"].items():
            if band["z"] > Z_CRIT:
                carriers.append(
                    dict(
                        kind="band",
                        suspension=s,
                        name=name,
                        power_over_floor=band["power_over_floor"],
                        z=band["z"],
                    )
                )
        for key, v in feats["pooled"][s].items():
            zval = v.get("z", v.get("t"))
            if zval is not None and abs(zval) > Z_CRIT:
                carriers.append(
                    dict(kind="feature", suspension=s, name=key, mean=v["mean"], z=zval)
                )
    return dict(
        overall=overall,
        by_suspension=by_susp,
        by_group=by_group,
        per_run=per_run,
        bands={s: v["bands"] for s, v in spec.items()},
        spectrum={
            s: dict(
                freqs_hz=v["freqs_hz"],
                residual_psd=v["residual_psd"],
                noise_psd=v["noise_psd"],
                mode_freqs_hz=v["mode_freqs_hz"],
            )
            for s, v in spec.items()
        },
        features=feats,
        carriers=carriers,
    )


# ----------------------------------------------------------------------------- driver


@dataclasses.dataclass
class Trial:
    """One model tried: its fit and held-out residuals per scheme."""

    active: tuple[str, ...]
    ws: Workspace
    solution: Solution
    heldout: dict[str, HeldOut]


def _n_free(sol: Solution) -> int:
    return int(np.sum(sol.free))


def _gn_stderr(ws: Workspace, sol: Solution) -> dict[str, float]:
    """Gauss-Newton (white-noise) standard errors of the free globals, external units."""
    f_idx = np.where(sol.free)[0]
    cov = np.linalg.pinv(ws.gn_covariance(sol), rcond=1e-13, hermitian=True)
    out = {}
    for k, i in enumerate(f_idx):
        if i < ws.layout.n_global:
            spec = ws.layout.global_specs[i]
            out[spec.name] = float(
                abs(spec.d_external(sol.theta[i])) * math.sqrt(max(cov[k, k], 0))
            )
    return out


def _params(ws: Workspace, sol: Solution, names: Sequence[str]) -> dict[str, Any]:
    ext = ws.globals_external(sol.theta)
    out = {}
    for n in names:
        i = ws.gidx[n]
        spec = ws.layout.global_specs[i]
        frac = float(jax.nn.sigmoid(sol.theta[i]))
        out[n] = dict(
            value=ext[n],
            unit=spec.unit,
            bounds=[spec.lower, spec.upper],
            at_bound=bool(frac < 1e-3 or frac > 1 - 1e-3),
        )
    return out


def _workspaces(data: Dataset, closed, forced, recipe, report) -> dict[str, Workspace]:
    """The closed-form workspace and, when friction or drag is a candidate, the
    force-integrating one (every effect), their programs compiled on two background
    threads while the base fit starts (XLA compiles without the GIL)."""
    pool = CompilePool(2)
    report("prepare model", 0, 1)
    spaces = {"closed": Workspace(data, [LIBRARY[n]() for n in closed], recipe)}
    spaces["closed"].warm_up(pool)
    report("prepare model", 1, 1)
    if forced:
        report("prepare friction/drag model", 0, 1)
        spaces["forced"] = Workspace(data, [LIBRARY[n]() for n in closed + forced], recipe)
        spaces["forced"].warm_up(pool)
        report("prepare friction/drag model", 1, 1)
    pool.close()  # the submitted compilations still run
    return spaces


def diagnose(
    dataset: Dataset,
    candidates: Sequence[str] | None = None,
    recipe: fitmod.Recipe | None = None,
    bin_samples: int = 4,
    max_effects: int = 2,
    z_crit: float = Z_CRIT,
    cv: str = "linear",
    progress: Callable[[str, int, int], None] | None = None,
) -> dict[str, Any]:
    """Diagnose the sim-to-real gap of ``dataset`` (see the module docstring).

    **Arguments:** `candidates` effect names (default: all of `LIBRARY`), `recipe` the
    base fit's (default per-suspension k and torque factor), `bin_samples` samples per
    averaging bin, `max_effects` how many effects greedy selection may add, `z_crit` the
    held-out test's threshold, `cv` ``linear`` (one Gauss-Newton step per fold) or
    ``exact`` (Levenberg-Marquardt refits per fold), `progress(stage, i, n)`.

    **Returns:** the content of ``diagnosis.json``: ``verdict``, ``selected``,
    ``ranking`` (round 1, against the base model), ``rounds``, ``where``, ``base``,
    ``test``, ``data`` and ``timing``; the residual spectra for the figure under
    ``where.spectrum`` (`to_json` drops those arrays).
    """
    t_all = time.perf_counter()
    timing = {}
    names = list(LIBRARY) if candidates is None else list(candidates)
    for n in names:
        if n not in LIBRARY:
            raise FlightTrainError(f"unknown effect {n!r}; known: {', '.join(LIBRARY)}")
    if cv not in ("linear", "exact"):
        raise FlightTrainError(f"cv must be 'linear' or 'exact', got {cv!r}")
    recipe = recipe or diagnosis_recipe()
    report = progress or (lambda stage, i, n: None)
    data = bin_dataset(dataset, bin_samples)
    closed = [n for n in names if not LIBRARY[n].has_force]
    forced = [n for n in names if LIBRARY[n].has_force]
    t0 = time.perf_counter()
    spaces = _workspaces(data, closed, forced, recipe, report)
    ws_c = spaces["closed"]

    def space_for(effect_names) -> Workspace:
        if not any(LIBRARY[n].has_force for n in effect_names):
            return ws_c
        return spaces["forced"]

    timing["prepare_s"] = time.perf_counter() - t0
    # ---- the calibrated base model
    t0 = time.perf_counter()
    report("base fit", 0, 1)
    base = ws_c.solve((), ws_c.with_active(ws_c.theta0, ()), max_iter=60)
    report("base fit", 1, 1)
    timing["base_fit_s"] = time.perf_counter() - t0
    gam = noise_autocovariance(ws_c, base.blocks)
    ph = phases(ws_c, base.theta)
    fold_sets = folds(ws_c)

    def heldout(ws, sol):
        fn = heldout_linear if cv == "linear" else heldout_exact
        return {sch: fn(ws, sol, fl) for sch, fl in fold_sets.items()}

    t0 = time.perf_counter()
    where_info = where(ws_c, base, gam, ph)
    where_info["motor_shifts"] = motor_shifts(ws_c, base)
    timing["where_s"] = time.perf_counter() - t0
    refs: dict[tuple, Trial] = {}

    def refined(trial: Trial) -> Trial:
        hos = {
            sch: refine(trial.ws, trial.solution, ho, fold_sets[sch])
            for sch, ho in trial.heldout.items()
        }
        return dataclasses.replace(trial, heldout=hos)

    def reference(active: tuple, ws: Workspace, seed: Trial) -> Trial:
        key = (active, id(ws))
        if key not in refs:
            if seed.ws is ws:
                refs[key] = refined(seed)
            else:
                th = ws.transfer(seed.ws, seed.solution.theta)
                sol = ws.solve(active, th, max_iter=15)
                refs[key] = refined(Trial(active, ws, sol, heldout(ws, sol)))
        return refs[key]

    noise_cache: dict[tuple, dict] = {}

    def noise_of(ws: Workspace, trial: Trial) -> dict:
        """Held-out noise evidence of a fitted model per scheme
        (`noise_evidence.heldout_noise_evidence`), once per model and refit state (the
        reference's is shared by every candidate of a round)."""
        n_ref = sum(h.n_refit_folds for h in trial.heldout.values())
        key = (id(ws), trial.active, trial.solution.theta.tobytes(), n_ref)
        if key not in noise_cache:
            by = {
                sch: noise_mod.heldout_noise_evidence(
                    ws, trial.active, trial.heldout[sch], fl, dataset, recipe.noise_guard_s
                )
                for sch, fl in fold_sets.items()
            }
            noise_cache[key] = dict(by_scheme=by, tested=any(v["tested"] for v in by.values()))
        return noise_cache[key]

    base_trial = Trial((), ws_c, base, heldout(ws_c, base))
    rounds = []
    selected: list[str] = []
    current = base_trial
    n_total = sum(len(names) - k for k in range(max_effects))
    done = 0
    t0 = time.perf_counter()
    for rnd in range(max_effects):
        todo = [n for n in names if n not in selected]
        if not todo:
            break
        trials: dict[str, Trial] = {}
        for name in todo:
            report(f"round {rnd + 1}: {name}", done, n_total)
            active = tuple(selected) + (name,)
            ws = space_for(active)
            ref = reference(tuple(selected), ws, current)
            start = ws.with_active(ref.solution.theta, active, start=(name,))
            sol = ws.solve(active, start, max_iter=30)
            # effects whose parameters make a multimodal fit name further starts: the best
            # of all, then polished
            extra = ws.effect(name).extra_starts()
            for values in extra:
                th = start.copy()
                for g in ws.effect_globals[name]:
                    spec = ws.layout.global_specs[ws.gidx[g]]
                    if spec.name in values:
                        th[ws.gidx[g]] = spec.to_internal(values[spec.name])
                alt = ws.solve(active, th, max_iter=30)
                if alt.chi2 < sol.chi2:
                    sol = alt
            if extra:
                sol = ws.solve(active, sol.theta, max_iter=30)
            if sol.chi2 > ref.solution.chi2 and ws.effect_globals[name]:
                # the start value led the fit astray (in-sample worse than without the
                # effect): restart at 20 % and 80 % of the effect's (transformed) range;
                # failing those, the fit from the effect's off value, where it is the
                # reference and can only gain
                for frac in (0.2, 0.8):
                    th = start.copy()
                    for g in ws.effect_globals[name]:
                        th[ws.gidx[g]] = math.log(frac / (1.0 - frac))
                    alt = ws.solve(active, th, max_iter=30)
                    if alt.chi2 < sol.chi2:
                        sol = alt
                if sol.chi2 > ref.solution.chi2:
                    sol = ws.solve(active, ws.with_active(ref.solution.theta, active), max_iter=10)
            trials[name] = Trial(active, ws, sol, heldout(ws, sol))
            done += 1
            report(f"round {rnd + 1}: {name}", done, n_total)

        def evaluate():
            out = []
            for name, tr in trials.items():
                ref = reference(tuple(selected), tr.ws, current)
                infl = run_param_inflation(tr.ws, ref.solution, name, gam)
                nev = (noise_of(tr.ws, ref), noise_of(tr.ws, tr))
                cmp = compare(tr.ws, ref.heldout, tr.heldout, gam, infl)
                if nev[0]["tested"] or nev[1]["tested"]:
                    cmp = noise_mod.add_noise_term(cmp, nev[0]["by_scheme"], nev[1]["by_scheme"])
                entry = _entry(name, tr.ws, ref, tr, cmp, gam, ph, z_crit)
                if nev[1]["tested"]:
                    entry["recorder_noise"] = dict(
                        deviance_gain={s: c["noise_deviance"] for s, c in cmp.items()},
                        groups={s: v["groups"] for s, v in nev[1]["by_scheme"].items()},
                    )
                out.append(entry)
            out.sort(key=lambda e: -e["score"])
            return out

        # linear held-out scores rank; folds a linear step may miss are refitted for the
        # top two and for every candidate that passes, until those are all exact
        while True:
            entries = evaluate()
            need = [
                e["effect"]
                for k, e in enumerate(entries)
                if (k < 2 or e["passes"])
                and any(h.flagged for h in trials[e["effect"]].heldout.values())
            ]
            if not need:
                break
            for name in need:
                report(f"round {rnd + 1}: refitting folds of {name}", done, n_total)
                trials[name] = refined(trials[name])
        for k, e in enumerate(entries):
            e["rank"] = k + 1
        passing = [e for e in entries if e["passes"]]
        winner = passing[0]["effect"] if passing else None
        margin_info = None
        if len(entries) > 1:
            a, b = entries[0], entries[1]
            ta, tb = trials[a["effect"]], trials[b["effect"]]
            m = _pair_margin(ta, tb, fold_sets, gam, z_crit, (noise_of(ta.ws, ta), noise_of(tb.ws, tb)))
            margin_info = dict(
                winner=a["effect"],
                runner_up=b["effect"],
                score_difference=a["score"] - b["score"],
                by_scheme={k: dict(v) for k, v in m.by_scheme.items()},
            )
        cls = None
        if winner is not None:
            tw = trials[winner]
            margins = {
                e["effect"]: _pair_margin(
                    tw,
                    trials[e["effect"]],
                    fold_sets,
                    gam,
                    z_crit,
                    (noise_of(tw.ws, tw), noise_of(trials[e["effect"]].ws, trials[e["effect"]])),
                )
                for e in entries
                if e["effect"] != winner and e["score"] > 0
            }
            cls = verdict_mod.class_verdict(entries, margins, winner, z_crit).to_dict()
        rounds.append(
            dict(
                round=rnd + 1,
                reference=list(selected) or ["base"],
                ranking=entries,
                winner=winner,
                margin=margin_info,
                verdict_class=cls,
            )
        )
        if winner is None:
            break
        selected.append(winner)
        current = trials[winner]
    timing["refits_s"] = time.perf_counter() - t0
    # the verdict names the class of round 1's winner (one name when it is separated
    # from every candidate with a held-out gain: `flighttrain.verdict`)
    verdict_class = rounds[0]["verdict_class"] if selected else None
    verdict = verdict_class["label"] if verdict_class else "none"
    # ---- how far: the gap of the selected model against the base, held out
    final = refined(current)
    base_ref = reference((), ws_c, base_trial)
    how_far = dict(
        model=["base"] + selected,
        before=gap_table(ws_c, [base_ref.heldout[s].residual for s in fold_sets], ph.labels),
        after=gap_table(final.ws, [final.heldout[s].residual for s in fold_sets], ph.labels),
    )
    how_far["shrink_fraction"] = _shrink(how_far["before"]["gap"], how_far["after"]["gap"])
    how_far["phase_shrink"] = {
        p: _shrink(how_far["before"]["phases"][p]["gap"], how_far["after"]["phases"][p]["gap"])
        for p in PHASES
    }
    base_se = _gn_stderr(ws_c, base)
    base_params = {
        n: dict(value=v, stderr_white=base_se.get(n))
        for n, v in ws_c.globals_external(base.theta).items()
        if n in ws_c.base_globals
    }
    final_params = {
        n: v
        for n, v in final.ws.globals_external(final.solution.theta).items()
        if n in final.ws.base_globals or any(n in final.ws.effect_globals[e] for e in selected)
    }
    timing["total_s"] = time.perf_counter() - t_all
    return dict(
        verdict=verdict,
        verdict_class=verdict_class,
        selected=selected,
        ranking=rounds[0]["ranking"] if rounds else [],
        rounds=rounds,
        where=where_info,
        how_far=how_far,
        base=dict(
            parameters=base_params,
            chi2=base.chi2,
            iterations=base.iterations,
            noise_deg={
                r.run_id: float(ws_c.batches[s].sigma[i])
                for s in ws_c.layout.suspensions
                for i, r in enumerate(ws_c.batches[s].runs)
            },
        ),
        final=dict(model=["base"] + selected, parameters=final_params),
        test=dict(
            statistic="held-out chi2 gain over the reference (sum over held-out runs, their "
            "nuisance refitted; each run's chi2 includes its motor-time shift prior, sd "
            f"{fitmod.shift_sd(recipe):g} s, so a delay the model explains is evidence), "
            "plus the Whittle deviance of the held-out runs' pre-motor noise spectra at the "
            "filter fitted on each fold's training runs, for an effect that filters the "
            "noise (sensor_lowpass; one-sided, null mean 1/2 and variance 5/4 per fold and "
            "noise group: flighttrain.noise_evidence), minus its null "
            "mean (per-run parameters fitted to noise), over its null sd (4 d'Cd + 2 "
            "kappa^2; C the noise autocovariance before motor-on, d the change of the "
            "held-out prediction)",
            rule=f"z > {z_crit:g} in both schemes ({', '.join(fold_sets)}) and delta BIC < 0",
            class_rule=(
                "the verdict names the winner's class: every candidate with a positive "
                "held-out gain that the winner does not beat by more than z_crit null sds "
                "of the pair's held-out difference in every scheme (flighttrain.verdict)"
            ),
            z_crit=z_crit,
            schemes={k: [f for f, _ in v] for k, v in fold_sets.items()},
            heldout_refits=(
                "one Gauss-Newton step from the full fit per fold (linearised)"
                if cv == "linear"
                else "Levenberg-Marquardt per fold"
            ),
            information_criterion="delta BIC = delta chi2 (in-sample) + delta n_free ln N",
        ),
        data=dict(
            folder=str(dataset.folder),
            n_runs=len(dataset.runs),
            bin_samples=bin_samples,
            n_samples_binned=ws_c.n_samples,
            candidates=names,
            phase_windows=dict(
                period_s=ph.period,
                definition="acceleration/deceleration: one damped dominant "
                "period from the fitted motor-on/off",
            ),
        ),
        timing=timing,
    )


def _shrink(before: float, after: float) -> float:
    return 1.0 - after / before if before > 0 else 0.0


def _pair_margin(ta: Trial, tb: Trial, fold_sets, gam, z_crit, noise=None) -> verdict_mod.Margin:
    """Held-out chi^2 of ``tb`` minus ``ta`` per scheme, with its null variance
    ``4 sum d'Cd + 4 sum dp^2`` (d: the two held-out residuals' difference, dp: the
    shift-prior residuals' difference): `flighttrain.verdict.margin`. ``noise``: the two
    trials' held-out noise evidence (``noise_of``): ``ta``'s deviance minus ``tb``'s, each
    less its null mean, is added, with variance `noise_evidence.NULL_VAR` per test."""
    deltas, variances = {}, {}
    for sch in fold_sets:
        if noise is not None:
            na, nb = noise[0]["by_scheme"][sch], noise[1]["by_scheme"][sch]
            # each deviance less its null mean (1/2 per test): what the noise alone gives
            deltas[sch] = (na["deviance"] - noise_mod.NULL_MEAN * na["n_tests"]) - (
                nb["deviance"] - noise_mod.NULL_MEAN * nb["n_tests"]
            )
            variances[sch] = noise_mod.NULL_VAR * (na["n_tests"] + nb["n_tests"])
        ha, hb = ta.heldout[sch], tb.heldout[sch]
        deltas[sch] = deltas.get(sch, 0.0) + sum(hb.chi2[r] - ha.chi2[r] for r in ha.chi2)
        variances[sch] = variances.get(sch, 0.0) + sum(
            4 * quad_form(ha.residual[r] - hb.residual[r], gam[ta.ws.run_loc[r][0]])
            + 4 * float(np.sum((ha.prior[r] - hb.prior[r]) ** 2))
            for r in ha.chi2
        )
    return verdict_mod.margin(tb.active[-1], deltas, variances, z_crit)


def _entry(name, ws, ref: Trial, trial: Trial, cmp, gam, ph: Phases, z_crit) -> dict[str, Any]:
    schemes = list(cmp)
    lab = ph.labels
    before = gap_table(ref.ws, [ref.heldout[s].residual for s in schemes], lab)
    after = gap_table(ws, [trial.heldout[s].residual for s in schemes], lab)
    pp_b = [pp_errors(ref.ws, ref.heldout[s].residual, lab) for s in schemes]
    pp_a = [pp_errors(ws, trial.heldout[s].residual, lab) for s in schemes]

    def rms_pp(rows, key):
        v = np.array([r[key] for d in rows for r in d.values()], float)
        v = v[np.isfinite(v)]
        return float(np.sqrt(np.mean(v**2))) if len(v) else float("nan")

    n_n = ws.n_samples
    d_free = _n_free(trial.solution) - _n_free(ref.solution)
    delta_bic = (trial.solution.chi2 - ref.solution.chi2) + d_free * math.log(n_n)
    z_min = min(c["z"] for c in cmp.values())
    score = float(np.mean([c["delta_chi2"] - c["null_mean"] for c in cmp.values()]))
    eff_names = ws.effect_globals[name]
    params = _params(ws, trial.solution, eff_names)
    ext_b = ref.ws.globals_external(ref.solution.theta)
    ext_a = ws.globals_external(trial.solution.theta)
    shifts = {n: dict(before=ext_b[n], after=ext_a[n]) for n in ws.base_globals}
    # the refitted model's globals with Gauss-Newton (white-noise) errors: what a caller
    # needs to reuse the calibration (`flighttrain.report` reads rayleigh_k/torque_factor)
    se = _gn_stderr(ws, trial.solution)
    parameters = {n: dict(value=ext_a[n], stderr=se.get(n)) for n in [*ws.base_globals, *eff_names]}
    eff = ws.effect(name)
    if eff.run_param_names():
        rates = []
        for s in ws.layout.suspensions:
            names = ws.layout.nuisance_names[s]
            for pn in eff.run_param_names():
                j = names.index(pn)
                rates += [float(eff.rate(u)) for u in trial.solution.theta[ws.nus[s][:, j]]]
        params["per_run_drift_deg_s"] = dict(
            median_abs=float(np.median(np.abs(rates))),
            max_abs=float(np.max(np.abs(rates))),
            n=len(rates),
        )
    return dict(
        effect=name,
        summary=LIBRARY[name].summary,
        heldout_rms_before_deg=before["rms_deg"],
        heldout_rms_after_deg=after["rms_deg"],
        gap_before=before["gap"],
        gap_after=after["gap"],
        shrink_fraction=_shrink(before["gap"], after["gap"]),
        gap_phases_before={p: v["gap"] for p, v in before["phases"].items()},
        gap_phases_after={p: v["gap"] for p, v in after["phases"].items()},
        pp_error_before_deg=dict(start=rms_pp(pp_b, "start"), stop=rms_pp(pp_b, "stop")),
        pp_error_after_deg=dict(start=rms_pp(pp_a, "start"), stop=rms_pp(pp_a, "stop")),
        delta_bic=delta_bic,
        delta_chi2_in_sample=trial.solution.chi2 - ref.solution.chi2,
        n_added_parameters=d_free,
        params=params,
        parameters=parameters,
        base_parameters=shifts,
        heldout=cmp,
        z_min=z_min,
        score=score,
        passes=bool(z_min > z_crit and delta_bic < 0),
        iterations=trial.solution.iterations,
        fit_wall_s=trial.solution.wall_s,
        folds_refitted=int(sum(h.n_refit_folds for h in trial.heldout.values())),
    )


# ----------------------------------------------------------------------------- outputs


def motor_shifts(ws: Workspace, sol: Solution) -> dict[str, Any]:
    """Fitted motor-on and motor-off shifts (s) per suspension and rpm: a start delay that
    the stop lacks (on minus off > 0, larger at low rpm) is what a dead zone does."""
    lay = ws.layout
    out = {}
    for s in lay.suspensions:
        names = lay.nuisance_names[s]
        if "shift_on_s" not in names or "shift_off_s" not in names:
            continue
        b = ws.batches[s]
        bound = ws.recipe.shift_bound_s
        for rpm in sorted({r.advertised_rpm for r in b.runs}):
            idx = [i for i, r in enumerate(b.runs) if r.advertised_rpm == rpm]
            on = [
                bound * math.tanh(sol.theta[ws.nus[s][i, names.index("shift_on_s")]]) for i in idx
            ]
            off = [
                bound * math.tanh(sol.theta[ws.nus[s][i, names.index("shift_off_s")]]) for i in idx
            ]
            out[f"{s} {rpm:g} rpm"] = dict(
                on_s=float(np.mean(on)),
                off_s=float(np.mean(off)),
                on_minus_off_s=float(np.mean(np.subtract(on, off))),
            )
    return out


def to_json(result: dict) -> dict:
    """``result`` without the spectrum arrays (they go to the figure)."""
    out = dict(result)
    w = dict(out["where"])
    w["spectrum"] = {s: dict(mode_freqs_hz=v["mode_freqs_hz"]) for s, v in w["spectrum"].items()}
    out["where"] = w
    return out


def _fmt(x, spec=".3g"):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return format(x, spec)


def _class_lines(cls: dict | None) -> list[str]:
    """Markdown of a class verdict (`flighttrain.verdict`): members, each one's held-out
    evidence and margin against the winner, and the separating measurement."""
    if not cls or not cls.get("is_class"):
        return []
    out = [
        "",
        f"**Class verdict**: these data cannot tell {', '.join(f'`{m}`' for m in cls['members'])} "
        f"apart ({cls['rule']}); the refit below uses `{cls['members'][0]}`.",
        "",
        "| member | held-out z per scheme | score | margin vs winner (z per scheme) |",
        "|---|---|---|---|",
    ]
    for name in cls["members"]:
        ev = cls["evidence"][name]
        z = ", ".join(f"{s} {v:.2f}" for s, v in ev["z_by_scheme"].items())
        mg = ev.get("margin_vs_winner")
        mz = ", ".join(f"{s} {v['z']:.2f}" for s, v in mg.items()) if mg else "(winner)"
        out.append(f"| `{name}` | {z} | {ev['score']:.1f} | {mz} |")
    out += ["", f"What would separate them: {cls['separating_measurement']}."]
    return out


def markdown(result: dict) -> str:
    """The diagnosis as a readable markdown report."""
    w = result["where"]
    lines = ["# Sim-to-real gap diagnosis", ""]
    sel = result["selected"]
    if sel:
        lines.append(
            f"**Verdict: `{result['verdict']}`**"
            + (
                f", then {', '.join(f'`{n}`' for n in sel[1:])} (greedy forward selection)"
                if len(sel) > 1
                else ""
            )
        )
    else:
        lines.append(
            "**Verdict: `none`**: no candidate beats the base model by more than the noise "
            "can explain."
        )
    lines += _class_lines(result.get("verdict_class"))
    hf = result["how_far"]
    lines += [
        "",
        f"Held-out gap (excess of the residual over the noise, sqrt(chi2/N - 1), noise units): "
        f"base {hf['before']['gap']:.3f} -> {' + '.join(hf['model'])} {hf['after']['gap']:.3f} "
        f"(shrink {hf['shrink_fraction']:.0%}); raw rms {hf['before']['rms_deg']:.4f} -> "
        f"{hf['after']['rms_deg']:.4f} deg.",
        "",
    ]
    d = result["data"]
    lines += [
        f"Data: `{d['folder']}`, {d['n_runs']} runs, averaged in bins of "
        f"{d['bin_samples']} samples "
        f"({d['n_samples_binned']} binned samples). Candidates: {', '.join(d['candidates'])}.",
        "",
    ]
    lines += [
        "Base model (calibrated): "
        + ", ".join(
            f"{n} = {p['value']:.4g}"
            + (f" ± {p['stderr_white']:.2g}" if p.get("stderr_white") else "")
            for n, p in result["base"]["parameters"].items()
        )
        + " (white-noise Gauss-Newton errors).",
        "",
    ]
    # where
    lines += [
        "## Where the gap lies (calibrated base model, in-sample)",
        "",
        "Gap per phase (noise units), its share of the excess chi2 and its z against the noise:",
        "",
        "| suspension | " + " | ".join(PHASES) + " | all |",
        "|---|" + "---|" * (len(PHASES) + 1),
    ]
    for s, tab in w["by_suspension"].items():
        cells = [
            f"{tab['phases'][p]['gap']:.3f} ({tab['phases'][p].get('share_of_excess', 0):.0%}, "
            f"z {tab['phases'][p].get('z', 0):.0f})"
            for p in PHASES
        ]
        lines.append(f"| {s} | " + " | ".join(cells) + f" | {tab['gap']:.3f} |")
    lines += [
        "",
        "Gap per suspension and motor speed:",
        "",
        "| group | gap | rms (deg) | " + " | ".join(PHASES) + " |",
        "|---|---|---|" + "---|" * len(PHASES),
    ]
    for g, v in w["by_group"].items():
        lines.append(
            f"| {g} | {v['gap']:.3f} | {v['rms_deg']:.4f} | "
            + " | ".join(f"{v['phases'][p]:.3f}" for p in PHASES)
            + " |"
        )
    lines += [
        "",
        "Residual power over the noise floor (measured before motor-on), per band:",
        "",
        "| suspension | band | f (Hz) | power / floor | z |",
        "|---|---|---|---|---|",
    ]
    for s, bands in w["bands"].items():
        for name, b in bands.items():
            lines.append(
                f"| {s} | {name} | {b['f_lo_hz']:.3f}-{b['f_hi_hz']:.3f} | "
                f"{b['power_over_floor']:.2f} | {b['z']:.1f} |"
            )
    lines += [
        "",
        "Features (data minus model unless stated; pooled over runs; z against the noise, "
        "t across runs for P-P):",
        "",
        "| suspension | feature | mean | z or t |",
        "|---|---|---|---|",
    ]
    for s, feats in w["features"]["pooled"].items():
        for k, v in feats.items():
            lines.append(
                f"| {s} | {k} | {v['mean']:.4g} | {v.get('z', v.get('t', float('nan'))):.1f} |"
            )
    if w.get("motor_shifts"):
        lines += [
            "",
            "Fitted motor-time shifts (s): a start delay the stop lacks is a dead zone's "
            "signature:",
            "",
            "| group | on | off | on - off |",
            "|---|---|---|---|",
        ]
        for g, v in w["motor_shifts"].items():
            lines.append(
                f"| {g} | {v['on_s']:+.3f} | {v['off_s']:+.3f} | {v['on_minus_off_s']:+.3f} |"
            )
    lines += ["", "**What carries the gap** (z > 3 and, for phases, > 10 % of the excess):", ""]
    for c in w["carriers"]:
        if c["kind"] == "phase":
            lines.append(
                f"- {c['suspension']}: phase *{c['name']}*, gap {c['gap']:.3f}, "
                f"{c['share']:.0%} of the excess (z {c['z']:.0f})"
            )
        elif c["kind"] == "band":
            lines.append(
                f"- {c['suspension']}: band *{c['name']}*, {c['power_over_floor']:.1f} x the "
                f"noise floor (z {c['z']:.0f})"
            )
        else:
            lines.append(
                f"- {c['suspension']}: feature *{c['name']}*, mean {c['mean']:.4g} (z {c['z']:.1f})"
            )
    if not w["carriers"]:
        lines.append("- nothing: the residual is consistent with the noise everywhere")
    lines += [
        "",
        "A level change between before and after the move shows as a gap *before motor-on* "
        "too: the fitted "
        "offset splits the difference.",
        "",
    ]
    # which
    t = result["test"]
    lines += [
        "## Which effect",
        "",
        f"Test: {t['statistic']}. Rule: {t['rule']}. Held-out refits: "
        f"{t['heldout_refits']}; {t['information_criterion']}.",
        "",
    ]
    for rd in result["rounds"]:
        lines += [
            f"### Round {rd['round']}: against {' + '.join(rd['reference'])}",
            "",
            "| rank | effect | held-out dchi2 rpm-out (z) | trial-out (z) | dBIC | "
            "gap before -> after | shrink | P-P err start/stop before -> after (deg) | "
            "parameters | verdict |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for e in rd["ranking"]:
            ho = e["heldout"]
            cells = [
                f"{ho[sch]['delta_chi2']:.0f} ({ho[sch]['z']:.1f})"
                for sch in FOLD_SCHEMES
                if sch in ho
            ]
            params = ", ".join(
                f"{n}={v['value']:.3g}{' (at bound)' if v.get('at_bound') else ''}"
                if "value" in v
                else f"median abs drift {v['median_abs']:.2g} deg/s"
                for n, v in e["params"].items()
            )
            ppb, ppa = e["pp_error_before_deg"], e["pp_error_after_deg"]
            lines.append(
                f"| {e['rank']} | {e['effect']} | "
                + " | ".join(cells)
                + f" | {e['delta_bic']:.0f} | {e['gap_before']:.3f} -> {e['gap_after']:.3f} | "
                f"{e['shrink_fraction']:.0%} | "
                f"{_fmt(ppb['start'], '.4f')}/{_fmt(ppb['stop'], '.4f')} -> "
                f"{_fmt(ppa['start'], '.4f')}/{_fmt(ppa['stop'], '.4f')} | "
                f"{params} | {'**passes**' if e['passes'] else 'fails'} |"
            )
        for e in rd["ranking"]:
            rn = e.get("recorder_noise")
            if rn:
                lines += [
                    "",
                    f"Recorder noise (spectrum of the samples before motor-on, "
                    f"{NOISE_BAND_LO_HZ:g} Hz to {NOISE_BAND_HI_FRACTION:g} x Nyquist): "
                    f"`{e['effect']}`, held out (each fold's held-out runs at the filter "
                    f"fitted on its training runs), Whittle deviance gain "
                    + ", ".join(f"{s} {d:.1f}" for s, d in rn["deviance_gain"].items())
                    + " ("
                    + ", ".join(
                        f"{s} {g['fold']} {g['suspension']}: {g['deviance']:.1f}, fraction "
                        f"filtered {g['fraction_filtered']:.2f}"
                        for s, gs in rn["groups"].items()
                        for g in gs
                    )
                    + "); a roll-off of the noise floor is what a filter in the recording "
                    "chain does to the sensor noise.",
                ]
        m = rd["margin"]
        if m:
            lines += [
                "",
                f"Winner over runner-up: `{m['winner']}` vs `{m['runner_up']}`, mean held-out chi2 "
                f"difference {m['score_difference']:.1f}; per scheme "
                + ", ".join(f"{k} z {v['z']:.1f}" for k, v in m["by_scheme"].items())
                + ".",
            ]
        lines.append("")
    # how far
    lines += [
        "## How far the gap shrinks (held out, pooled over both schemes)",
        "",
        "| phase | gap before | gap after | shrink | rms before (deg) | rms after (deg) |",
        "|---|---|---|---|---|---|",
    ]
    for p in PHASES:
        b, a = hf["before"]["phases"][p], hf["after"]["phases"][p]
        lines.append(
            f"| {p} | {b['gap']:.3f} | {a['gap']:.3f} | {hf['phase_shrink'][p]:.0%} | "
            f"{b['rms_deg']:.4f} | {a['rms_deg']:.4f} |"
        )
    lines.append(
        f"| all | {hf['before']['gap']:.3f} | {hf['after']['gap']:.3f} | "
        f"{hf['shrink_fraction']:.0%} | "
        f"{hf['before']['rms_deg']:.4f} | {hf['after']['rms_deg']:.4f} |"
    )
    fp = result["final"]["parameters"]
    lines += [
        "",
        "Final model parameters: " + ", ".join(f"{n} = {v:.4g}" for n, v in fp.items()),
        "",
        f"Wall time {result['timing']['total_s']:.0f} s.",
        "",
    ]
    return "\n".join(lines) + "\n"


def figure(result: dict, path) -> None:
    """Four panels: gap per phase (base, in-sample), residual spectrum against the noise
    floor, the candidates' held-out z, and the gap before/after the selected model."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w = result["where"]
    fig, axes = plt.subplots(2, 2, figsize=(13, 9), constrained_layout=True)
    ax = axes[0, 0]
    susps = list(w["by_suspension"])
    x = np.arange(len(PHASES))
    for k, s in enumerate(susps):
        vals = [w["by_suspension"][s]["phases"][p]["gap"] for p in PHASES]
        ax.bar(x + (k - (len(susps) - 1) / 2) * 0.38, vals, 0.38, label=s)
    ax.set_xticks(x, [p.replace("_", " ") for p in PHASES])
    ax.set(ylabel="gap, sqrt(chi2/N - 1) (noise units)", title="where: base-model gap per phase")
    ax.legend()
    ax = axes[0, 1]
    for k, s in enumerate(susps):
        sp = w["spectrum"][s]
        f = np.asarray(sp["freqs_hz"])
        sel = f > 0
        ax.loglog(
            f[sel],
            np.asarray(sp["residual_psd"])[sel],
            lw=0.7,
            color=f"C{k}",
            label=f"{s} residual",
        )
        ax.loglog(
            f[sel],
            np.asarray(sp["noise_psd"])[sel],
            lw=1.2,
            ls="--",
            color=f"C{k}",
            label=f"{s} noise floor",
        )
        for fm in sp["mode_freqs_hz"]:
            ax.axvspan(fm * 0.88, fm * 1.12, color=f"C{k}", alpha=0.12)
    ax.set(
        xlabel="frequency (Hz)",
        ylabel="PSD (noise units^2 / Hz)",
        title="where: residual spectrum vs noise floor (bands: pitch modes)",
    )
    ax.legend(fontsize=8)
    ax = axes[1, 0]
    rk = result["rounds"][0]["ranking"] if result["rounds"] else []
    names = [e["effect"] for e in rk]
    y = np.arange(len(names))
    for k, sch in enumerate(FOLD_SCHEMES):
        zs = [e["heldout"][sch]["z"] if sch in e["heldout"] else 0 for e in rk]
        ax.barh(y + (k - 0.5) * 0.38, zs, 0.38, label=sch.replace("_", " "))
    ax.axvline(result["test"]["z_crit"], color="k", ls="--", lw=0.8, label="z_crit")
    ax.set_xscale("symlog", linthresh=3)
    ax.set_yticks(y, names)
    ax.invert_yaxis()
    ax.set(xlabel="held-out z (vs base)", title=f"which: round 1, verdict {result['verdict']}")
    ax.legend(fontsize=8)
    ax = axes[1, 1]
    hf = result["how_far"]
    b = [hf["before"]["phases"][p]["gap"] for p in PHASES] + [hf["before"]["gap"]]
    a = [hf["after"]["phases"][p]["gap"] for p in PHASES] + [hf["after"]["gap"]]
    x = np.arange(len(b))
    ax.bar(x - 0.2, b, 0.4, label="base")
    ax.bar(x + 0.2, a, 0.4, label=" + ".join(hf["model"]))
    ax.set_xticks(x, [p.replace("_", " ") for p in PHASES] + ["all"])
    ax.set(
        ylabel="held-out gap (noise units)", title=f"how far: shrink {hf['shrink_fraction']:.0%}"
    )
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ----------------------------------------------------------------------------- P-P tables

#: candidates that cannot act on a peak-to-peak value, and why
PP_NOT_ACTING = {
    "gyro_drift": "a slow per-run slope of the orientation estimate: it moves the level, "
    "not the peak-to-peak of one period (and would add one free parameter per row)",
}
#: the recorder filters of the thesis rig (section 4.3): quad runs at 3 Hz, single none
THESIS_LOWPASS_HZ = {"quad": 3.0, "single": None}
_PP_RATE_HZ = 25.0
_PP_AFTER_OFF_S = 30.0


def _pp_grid(suspension: str, rpms: Sequence[int]) -> Dataset:
    """The model-evaluation grid for P-P rows: one run per motor at the rig's Table 4.3
    motor times, sampled at 25 Hz until 30 s after motor-off, the payload at rest.

    The grid's pitch column is NOT data: a fixed pseudo-random sequence (numpy
    default_rng(0), 0.01 deg rms) only so that the fit machinery's noise estimate is
    defined; every P-P computed on the grid is the model's own, noise-free."""
    from .torque import SMALLSCALE_MOTORS

    rng = np.random.default_rng(0)
    runs = []
    for rpm in rpms:
        m = SMALLSCALE_MOTORS[rpm]
        t = np.arange(0.0, m["off"] + _PP_AFTER_OFF_S, 1.0 / _PP_RATE_HZ)
        runs.append(
            Run(
                run_id=f"{suspension}_{rpm:02d}rpm_grid",
                file=f"{suspension}_{rpm:02d}rpm_grid",
                suspension=suspension,
                advertised_rpm=float(rpm),
                load_rpm=float(m["load_rpm"]),
                direction="cw",
                trial=1,
                motor_on_s=float(m["on"]),
                motor_off_s=float(m["off"]),
                lowpass_hz=THESIS_LOWPASS_HZ[suspension],
                sample_rate_hz=_PP_RATE_HZ,
                notes="model-evaluation grid (no data)",
                metadata={},
                t=t,
                pitch_deg=0.01 * rng.standard_normal(t.size),
            )
        )
    return Dataset(folder=Path("<P-P grid>"), runs=tuple(runs))


class _PPModel:
    """Noise-free start/stop P-P (deg) of the base model + any subset of ``effects`` for
    one suspension's motors: the predicted recording over one damped dominant period after
    motor-on (start) and motor-off (stop), as `flighttrain.fit.model_pp` measures it."""

    def __init__(self, suspension: str, rpms: Sequence[int], effects, recipe):
        self.suspension = suspension
        self.rpms = list(rpms)
        self.ws = Workspace(_pp_grid(suspension, rpms), effects, recipe)
        ws = self.ws
        self.b = ws.batches[suspension]
        self.n = ws.n_real[suspension]  # the problem's runs are padded beyond the batch
        self.w = np.asarray(ws.problem.w[suspension])[:, : self.n]
        self.k_name = ws.layout.physical_name("rayleigh_k", suspension)
        self.f_name = ws.layout.physical_name("torque_factor", suspension)
        self.system = ws.problem.models[suspension].system

    def theta(self, active: Sequence[str], values: dict[str, float]) -> np.ndarray:
        ws = self.ws
        th = ws.with_active(ws.theta0, active, start=active)
        th[ws.nus[self.suspension]] = 0.0  # at rest, no offset, no motor-time shifts
        for n, v in values.items():
            th[ws.gidx[n]] = ws.layout.global_specs[ws.gidx[n]].to_internal(v)
        return th

    def pp(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        res = np.asarray(
            fitmod.residuals_jit(self.ws.problem, jnp.asarray(theta), "linear")[self.suspension]
        )[:, : self.n]
        b = self.b
        pred = res / np.where(self.w > 0, self.w, np.inf) + b.y
        k = float(
            self.ws.layout.global_specs[self.ws.gidx[self.k_name]].to_external(
                theta[self.ws.gidx[self.k_name]]
            )
        )
        period = float(_period_jit(self.system.replace(rayleigh_k=k)))
        start = np.array(
            [
                fitmod.masked_window_pp(b.t[i], pred[i], b.mask[i], r.motor_on_s, period)
                for i, r in enumerate(b.runs)
            ]
        )
        stop = np.array(
            [
                fitmod.masked_window_pp(b.t[i], pred[i], b.mask[i], r.motor_off_s, period)
                for i, r in enumerate(b.runs)
            ]
        )
        return start, stop


def _fit_pp_rows(
    model: _PPModel, active: Sequence[str], rows: list[dict], start_points: list[dict[str, float]]
) -> dict[str, Any]:
    """Weighted least squares of the model's P-P to ``rows`` over the base k and torque
    factor and the ``active`` effects' globals (internal, bounded coordinates), from
    each of ``start_points``; the best fit."""
    from scipy.optimize import least_squares

    ws = model.ws
    names = [model.k_name, model.f_name] + [n for e in active for n in ws.effect_globals[e]]
    idx = [ws.gidx[n] for n in names]
    meas = np.array([r["measured_deg"] for r in rows])
    err = np.array([r["measured_err_deg"] for r in rows])
    col = [model.rpms.index(r["rpm"]) for r in rows]
    peak = [r["peak"] for r in rows]
    n_eval = 0

    def predict(u):
        th = base_th.copy()
        th[idx] = u
        start, stop = model.pp(th)
        return np.array([(start if p == "start" else stop)[c] for p, c in zip(peak, col)])

    def resid(u):
        nonlocal n_eval
        n_eval += 1
        return (predict(u) - meas) / err

    best = None
    for sp in start_points:
        base_th = model.theta(active, sp)
        u0 = base_th[idx]
        sol = least_squares(
            resid, u0, method="trf", diff_step=1e-4, x_scale=1.0, max_nfev=60 * len(idx)
        )
        chi2 = float(np.sum(sol.fun**2))
        if best is None or chi2 < best["chi2"]:
            best = dict(chi2=chi2, u=sol.x, th=base_th.copy())
    base_th = best["th"]
    fitted = predict(best["u"])
    specs = [ws.layout.global_specs[i] for i in idx]
    ext = [float(s.to_external(u)) for s, u in zip(specs, best["u"])]
    # Gauss-Newton errors (external units) from the Jacobian at the optimum
    jac = np.empty((len(rows), len(idx)))
    h = 1e-5
    for j in range(len(idx)):
        up, dn = best["u"].copy(), best["u"].copy()
        up[j] += h
        dn[j] -= h
        jac[:, j] = (predict(up) - predict(dn)) / (2 * h) / err
    cov = np.linalg.pinv(jac.T @ jac, rcond=1e-12)
    params = {}
    for j, (n, s) in enumerate(zip(names, specs)):
        frac = float(jax.nn.sigmoid(best["u"][j]))
        params[n] = dict(
            value=ext[j],
            stderr=float(abs(s.d_external(best["u"][j])) * math.sqrt(max(cov[j, j], 0.0))),
            unit=s.unit,
            at_bound=bool(frac < 1e-3 or frac > 1 - 1e-3),
        )
    n_par = len(idx)
    n_rows = len(rows)
    return dict(
        model=["base", *active],
        parameters=params,
        chi2=best["chi2"],
        n_parameters=n_par,
        dof=n_rows - n_par,
        bic=best["chi2"] + n_par * math.log(n_rows),
        fitted_deg=[float(v) for v in fitted],
        z=[float(v) for v in (fitted - meas) / err],
        n_model_evaluations=n_eval,
    )


def _start_points(model: _PPModel, active: Sequence[str], base_values: dict) -> list[dict]:
    """Starts for an effect's fit, all from the base fit's k and factor: the effect's
    globals at their start values, at 10, 30, 50, 70 and 90 % of their (transformed)
    ranges, and at their off values (so the effect never fits worse than the base)."""
    ws = model.ws
    out = [dict(base_values)]
    for frac in (0.1, 0.3, 0.5, 0.7, 0.9, None):
        d = dict(base_values)
        for e in active:
            offs = ws.effect(e).off()
            for n in ws.effect_globals[e]:
                spec = ws.layout.global_specs[ws.gidx[n]]
                if frac is None:
                    d[n] = offs[spec.name] if spec.name in offs else offs[n.rsplit("_", 1)[0]]
                elif spec.transform == "log":
                    d[n] = math.exp(
                        math.log(spec.lower) + frac * (math.log(spec.upper) - math.log(spec.lower))
                    )
                else:
                    d[n] = spec.lower + frac * (spec.upper - spec.lower)
        out.append(d)
    return out


PP_CAVEAT = (
    "P-P values are few numbers (start and stop at three motor speeds per suspension, each "
    "the mean of three trials) and the base k and torque factor are refitted to them too: "
    "effects that act the same way on a peak cannot be told apart from P-P values alone "
    "(torque_ramp and sensor_lowpass both shrink both peaks by a frequency-dependent "
    "factor; backlash raises only the start, gradual_stop lowers only the stop, and any "
    "mix of the two shows the same start/stop ratio). Stop peaks also depend on the phase of "
    "the residual swing at motor-off. A candidate that wins here is the one that best "
    "explains these numbers, not a proof of its mechanism: the traces (`flighttrain "
    "diagnose DATA_DIR`) separate effects by where and when they act."
)


def pp_table_diagnosis(
    table,
    candidates: Sequence[str] | None = None,
    suspensions: Sequence[str] = ("single",),
    recipe: fitmod.Recipe | None = None,
    progress: Callable[[str, int, int], None] | None = None,
) -> dict[str, Any]:
    """Which effect best explains a published start/stop P-P table (summary mode).

    For each suspension (default the single rope, whose start/stop asymmetry the thesis
    could not explain, section 4.4), the base model (k and torque factor free) and base +
    each candidate that can act on a P-P value (all of `LIBRARY` but `PP_NOT_ACTING`)
    are fitted by weighted least squares to the table's start and stop P-P (deg, errors
    as published); scored by chi^2 and BIC = chi^2 + n_par ln(n_rows). The best is the
    lowest BIC if it beats the base (delta BIC < 0); candidates within 2 BIC of it are
    reported as not separable by these numbers. ``table``: a path (read with
    `flighttrain.fit.measured_table`) or that function's DataFrame.
    """
    recipe = recipe or fitmod.default_recipe()
    report = progress or (lambda stage, i, n: None)
    source = None
    if not hasattr(table, "iterrows"):
        source = str(table)
        table = fitmod.measured_table(table)
    names = list(LIBRARY) if candidates is None else list(candidates)
    for n in names:
        if n not in LIBRARY:
            raise FlightTrainError(f"unknown effect {n!r}; known: {', '.join(LIBRARY)}")
    skipped = {n: PP_NOT_ACTING[n] for n in names if n in PP_NOT_ACTING}
    names = [n for n in names if n not in PP_NOT_ACTING]
    out: dict[str, Any] = dict(
        source=source, candidates=names, not_acting_on_pp=skipped, suspensions={}, caveat=PP_CAVEAT
    )
    from .torque import SMALLSCALE_MOTORS

    t_all = time.perf_counter()
    for susp in suspensions:
        sub = table[table["suspension"] == susp]
        if sub.empty:
            raise FlightTrainError(f"P-P table{' ' + source if source else ''}: no {susp} rows")
        rows = []
        for _, r in sub.iterrows():
            rpm = int(round(float(r["advertised_rpm"])))
            if rpm not in SMALLSCALE_MOTORS or abs(float(r["advertised_rpm"]) - rpm) > 1e-9:
                raise FlightTrainError(
                    f"P-P table row {susp}/{r['advertised_rpm']}: the P-P diagnosis knows the "
                    f"rig's {sorted(SMALLSCALE_MOTORS)} rpm motors only"
                )
            err = float(r["measured_err_deg"])
            if not err > 0:
                raise FlightTrainError(
                    f"P-P table row {susp}/{rpm}/{r['peak']}: "
                    f"measured_err_deg must be > 0, got {err}"
                )
            rows.append(
                dict(
                    rpm=rpm,
                    peak=str(r["peak"]),
                    measured_deg=float(r["measured_deg"]),
                    measured_err_deg=err,
                )
            )
        rpms = sorted({r["rpm"] for r in rows})
        effects = [LIBRARY[n]() for n in names]
        closed = [e for e in effects if not e.has_force]
        forced = [e for e in effects if e.has_force]
        report(f"{susp}: prepare model", 0, 1)
        models = {"closed": _PPModel(susp, rpms, closed, recipe)}
        report(f"{susp}: prepare model", 1, 1)
        m0 = models["closed"]
        k0 = recipe.specs["rayleigh_k"].start
        starts = [{m0.k_name: k, m0.f_name: f} for k in (k0, 4 * k0) for f in (0.5,)]
        report(f"{susp}: base fit", 0, 1)
        base = _fit_pp_rows(m0, (), rows, starts)
        report(f"{susp}: base fit", 1, 1)
        base_values = {n: p["value"] for n, p in base["parameters"].items()}
        entries = []
        for i, name in enumerate(names):
            report(f"{susp}: {name}", i, len(names))
            if LIBRARY[name].has_force:
                if "forced" not in models:
                    models["forced"] = _PPModel(susp, rpms, closed + forced, recipe)
                model = models["forced"]
            else:
                model = m0
            fit = _fit_pp_rows(model, (name,), rows, _start_points(model, (name,), base_values))
            fit.update(
                effect=name,
                delta_chi2=fit["chi2"] - base["chi2"],
                delta_bic=fit["bic"] - base["bic"],
            )
            entries.append(fit)
            report(f"{susp}: {name}", i + 1, len(names))
        entries.sort(key=lambda e: e["bic"])
        best = entries[0] if entries and entries[0]["delta_bic"] < 0 else None
        tied = [e["effect"] for e in entries[1:] if e["bic"] - best["bic"] < 2.0] if best else []

        def ratio(vals, rpm):
            s = next(v for r, v in zip(rows, vals) if r["rpm"] == rpm and r["peak"] == "start")
            t = next(v for r, v in zip(rows, vals) if r["rpm"] == rpm and r["peak"] == "stop")
            return s / t if t > 0 else float("nan")

        have_pairs = [
            rpm for rpm in rpms if {r["peak"] for r in rows if r["rpm"] == rpm} == {"start", "stop"}
        ]
        meas = [r["measured_deg"] for r in rows]
        out["suspensions"][susp] = dict(
            rows=rows,
            start_stop_ratio=dict(
                measured={rpm: ratio(meas, rpm) for rpm in have_pairs},
                base={rpm: ratio(base["fitted_deg"], rpm) for rpm in have_pairs},
                **{
                    e["effect"]: {rpm: ratio(e["fitted_deg"], rpm) for rpm in have_pairs}
                    for e in entries
                },
            ),
            base=base,
            ranking=entries,
            best=best["effect"] if best else "none",
            not_separable_from_best=tied,
        )
    out["wall_s"] = time.perf_counter() - t_all
    return out


def pp_markdown(pp: dict) -> str:
    """The P-P table diagnosis as markdown."""
    lines = ["# Which effect explains the published start/stop P-P", ""]
    if pp.get("source"):
        lines += [f"Table: `{pp['source']}`.", ""]
    for susp, d in pp["suspensions"].items():
        rows = d["rows"]
        lines += [
            f"## {susp}",
            "",
            f"Best (lowest BIC, and below the base model's): **{d['best']}**"
            + (
                f"; within 2 BIC of it, not separable by these numbers: "
                f"{', '.join(d['not_separable_from_best'])}"
                if d["not_separable_from_best"]
                else ""
            )
            + ".",
            "",
            "| model | chi2 | dof | BIC | delta BIC | parameters |",
            "|---|---|---|---|---|---|",
        ]
        for e in [d["base"], *d["ranking"]]:
            par = ", ".join(
                f"{n}={p['value']:.3g}±{p['stderr']:.2g}" + (" (at bound)" if p["at_bound"] else "")
                for n, p in e["parameters"].items()
            )
            dbic = e.get("delta_bic")
            lines.append(
                f"| {' + '.join(e['model'])} | {e['chi2']:.2f} | {e['dof']} | "
                f"{e['bic']:.2f} | {'-' if dbic is None else format(dbic, '+.2f')} | "
                f"{par} |"
            )
        lines += [
            "",
            "P-P (deg): measured ± error, and fitted (z in units of the error):",
            "",
            "| rpm | peak | measured | base | "
            + " | ".join(e["effect"] for e in d["ranking"])
            + " |",
            "|---|---|---|---|" + "---|" * len(d["ranking"]),
        ]
        for j, r in enumerate(rows):
            cells = [
                f"{e['fitted_deg'][j]:.3f} ({e['z'][j]:+.1f})" for e in [d["base"], *d["ranking"]]
            ]
            lines.append(
                f"| {r['rpm']} | {r['peak']} | {r['measured_deg']:.3f} ± "
                f"{r['measured_err_deg']:.3f} | " + " | ".join(cells) + " |"
            )
        ssr = d["start_stop_ratio"]
        lines += [
            "",
            "Start/stop P-P ratio per motor speed:",
            "",
            "| model | " + " | ".join(f"{rpm} rpm" for rpm in ssr["measured"]) + " |",
            "|---|" + "---|" * len(ssr["measured"]),
        ]
        for name, v in ssr.items():
            lines.append(f"| {name} | " + " | ".join(f"{x:.2f}" for x in v.values()) + " |")
        lines.append("")
    if pp["not_acting_on_pp"]:
        lines += [
            "Not tried (cannot act on a P-P value): "
            + "; ".join(f"`{n}`: {why}" for n, why in pp["not_acting_on_pp"].items()),
            "",
        ]
    lines += [f"**Caveat.** {pp['caveat']}", "", f"Wall time {pp['wall_s']:.0f} s.", ""]
    return "\n".join(lines) + "\n"
