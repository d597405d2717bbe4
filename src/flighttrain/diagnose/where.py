"""Where the gap lies: phase labels, the gap per phase, band and group, the start/stop
P-P errors, the feature errors, the residual spectrum and the fitted motor-time shifts."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import equinox as eqx
import numpy as np

from ..linear import dominant_pitch_period
from .noise import quad_form
from .settings import PHASES, Z_CRIT
from .workspace import Solution, Workspace

_period_jit = eqx.filter_jit(dominant_pitch_period)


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
