"""The base fit's phases and gaps: a phase label per sample (from the fitted motor times
and the dominant damped period), the gap per phase in noise units, the start/stop P-P
errors and the fitted motor-time shifts."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import equinox as eqx
import numpy as np

from ..linear import dominant_pitch_period
from ..metrics import moving_average, window_pp
from .settings import PHASES
from .workspace import Solution, Workspace

#: the dominant damped pitch period (s) of a system, compiled once
period_jit = eqx.filter_jit(dominant_pitch_period)
_period_jit = period_jit  # the former private name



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
        period = float(period_jit(ws.problem.models[s].system.replace(rayleigh_k=k)))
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
    """Centred moving average over ``width`` samples (`flighttrain.metrics.moving_average`)."""
    return moving_average(y, width)


def _pp(t, y, t0, length):
    """P-P in the window ``[t0, t0 + length]`` (`flighttrain.metrics.window_pp`)."""
    return window_pp(t, y, t0, length)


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


def masked_residuals(ws: Workspace, sol: Solution) -> dict[str, np.ndarray]:
    """Each run's weighted residual on its samples (run id -> (N,), noise units)."""
    out = {}
    for s in ws.layout.suspensions:
        r_all, _ = sol.blocks[s]
        b = ws.batches[s]
        for i, run in enumerate(b.runs):
            out[run.run_id] = r_all[i][b.mask[i]]
    return out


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
