"""The shape of the base model's residual: feature errors per run and pooled (start and
stop P-P, free-decay envelope, phase lag, final offset) and the residual spectrum
against the noise floor, per band."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .gaps import Phases, masked_residuals, pp_errors
from .noise import quad_form
from .workspace import Solution, Workspace

#: the regression features, pooled by inverse-variance weights (z against the noise)
REGRESSION_FEATURES = (
    "decay_envelope_per_100s",
    "phase_lag_on_s",
    "phase_lag_off_s",
    "final_offset_deg",
)


def _ls_feature(e, basis, gam):
    """Least-squares coefficient of ``e`` on ``basis`` and its noise standard error."""
    bb = float(basis @ basis)
    if bb <= 0:
        return float("nan"), float("nan")
    coef = float(basis @ e) / bb
    se = math.sqrt(max(quad_form(basis, gam), 1e-300)) / bb
    return coef, se


def _run_features(t, d, model, lab, sig, g, on, off, per) -> dict[str, tuple[float, float]]:
    """One run's regression features (value, noise standard error): ``d`` data minus
    model (noise units) on the samples ``t`` (s), ``model`` its prediction (deg), ``lab``
    its phase labels, ``sig`` its noise (deg), ``g`` the noise autocovariance, ``on`` /
    ``off`` the fitted motor times and ``per`` the dominant period (s)."""
    row = {}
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
    on_w = (t >= on) & (t < min(on + 3 * per, off))
    off_w = (t >= off) & (t < off + 3 * per)
    for key, w in (("phase_lag_on_s", on_w), ("phase_lag_off_s", off_w)):
        if w.sum() > 10:
            row[key] = _ls_feature(d[w], -dm[w] / sig, g)
    last = t >= t[-1] - 10.0
    pre = lab == 0
    if last.sum() > 5 and pre.sum() > 5:
        infl = float(g[0] + 2 * g[1:].sum())
        diff = (d[last].mean() - d[pre].mean()) * sig
        se = sig * math.sqrt(max(infl, 1e-3) * (1 / last.sum() + 1 / pre.sum()))
        row["final_offset_deg"] = (diff, se)
    return row


def _pooled(rows: list[dict]) -> dict[str, Any]:
    """One suspension's features pooled over its runs' ``rows``: the P-P errors' mean with
    the across-run t, the regression features' inverse-variance mean with its z."""
    out = {}
    for key in ("start_pp_deg", "stop_pp_deg"):
        v = np.array([row[key] for row in rows], float)
        v = v[np.isfinite(v)]
        if len(v) > 1:
            sd = float(np.std(v, ddof=1))
            t = float(v.mean() / (sd / math.sqrt(len(v)))) if sd > 0 else 0.0
            out[key] = dict(mean=float(v.mean()), t=t, n=len(v))
    for key in REGRESSION_FEATURES:
        vals = [row[key] for row in rows if key in row and np.isfinite(row[key][1])]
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
    return out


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
    resid = masked_residuals(ws, sol)
    pps = pp_errors(ws, resid, ph.labels)
    preds = ws.predictions(sol)
    per_run = {}
    for s in ws.layout.suspensions:
        b = ws.batches[s]
        for i, run in enumerate(b.runs):
            m = b.mask[i]
            pp = pps[run.run_id]
            row = dict(start_pp_deg=pp["start"], stop_pp_deg=pp["stop"])
            row.update(_run_features(
                b.t[i][m], -resid[run.run_id], preds[s][i][m], ph.labels[s][i][m],
                float(b.sigma[i]), gam[s], ph.on[s][i], ph.off[s][i], ph.period[s],
            ))
            per_run[run.run_id] = row
    pooled = {
        s: _pooled([per_run[r.run_id] for r in ws.batches[s].runs]) for s in ws.layout.suspensions
    }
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


def _psd(x: np.ndarray, fs: float, n_fft: int | None = None) -> np.ndarray:
    """One-sided Hann-windowed periodogram (units^2 / Hz) of ``x`` sampled at ``fs``."""
    w = np.hanning(len(x))
    return np.abs(np.fft.rfft(x * w, n_fft)) ** 2 / np.sum(w**2) / fs * 2


def _bands(modes: np.ndarray, f_lowest: float, fs: float) -> list[tuple[str, float, float]]:
    """The bands (name, lo, hi Hz): each pitch mode's +/-12 %, then below, above and
    between the modes."""
    edges = [(f"mode {f:.3f} Hz", f * 0.88, f * 1.12) for f in modes]
    lo_all = edges[0][1] if edges else fs / 2
    hi_all = edges[-1][2] if edges else 0.0
    rest = [("below the modes", f_lowest, lo_all), ("above the modes", hi_all, fs / 2)]
    for k in range(len(edges) - 1):
        if edges[k + 1][1] > edges[k][2]:
            name = f"between {modes[k]:.3f} and {modes[k + 1]:.3f} Hz"
            rest.append((name, edges[k][2], edges[k + 1][1]))
    return edges + rest


def _suspension_spectrum(b, r_all: np.ndarray, labels: list, modes, fs: float) -> dict:
    """Residual PSD after motor-on (mean over runs), the Welch noise floor before it (128
    samples, half overlap) on the residual's grid, and the excess per band."""
    n_fft = 1 << int(math.ceil(math.log2(max(b.t.shape[1], 256))))
    freqs = np.fft.rfftfreq(n_fft, 1 / fs)
    seg = 128
    f_seg = np.fft.rfftfreq(seg, 1 / fs)
    p_res, p_noise, n_seg = np.zeros(len(freqs)), np.zeros(len(f_seg)), 0
    for i in range(b.n_runs):
        e = r_all[i][b.mask[i]]
        lab = labels[i][b.mask[i]]
        x = e[lab >= 1]
        x = x - x.mean()
        p_res += _psd(x, fs, n_fft)
        pre = e[lab == 0]
        for k in range(0, len(pre) - seg + 1, seg // 2):
            p_noise += _psd(pre[k : k + seg] - pre[k : k + seg].mean(), fs)
            n_seg += 1
    p_res /= b.n_runs
    p_noise /= max(n_seg, 1)
    floor = np.interp(freqs, f_seg, p_noise)
    bands = {}
    df = freqs[1] - freqs[0]
    for name, lo, hi in _bands(modes, 1.0 / (b.t[0, b.mask[0]][-1]), fs):
        sel = (freqs >= lo) & (freqs < hi)
        if sel.sum() < 1:
            continue
        ratio = float(p_res[sel].sum() / max(floor[sel].sum(), 1e-300))
        # the last run's post-motor-on length sets the resolution (as it always has)
        n_eff = max(sel.sum() * df * (len(x) / fs) * b.n_runs / 1.5, 1.0)
        sd = math.sqrt(2.0 / n_eff + 1.0 / max(n_seg, 1))
        bands[name] = dict(f_lo_hz=float(lo), f_hi_hz=float(hi), power_over_floor=ratio,
                           z=(ratio - 1) / sd, mode=name.startswith("mode"))
    return dict(freqs_hz=freqs, residual_psd=p_res, noise_psd=floor, bands=bands,
                mode_freqs_hz=[float(f) for f in modes])


def spectrum(ws: Workspace, sol: Solution, labels: dict) -> dict[str, Any]:
    """Residual power spectrum (noise units) after motor-on against the noise floor before
    it, per suspension, and the excess power per band: each pitch mode's band (+/-12 %)
    and the rest (below, between, above the modes)."""
    out = {}
    for s in ws.layout.suspensions:
        b = ws.batches[s]
        fs = 1.0 / float(np.median(b.dt))
        modes = np.sort(np.asarray(ws.problem.models[s].init_omegas) / (2 * math.pi))
        out[s] = _suspension_spectrum(b, sol.blocks[s][0], labels[s], modes, fs)
    return out
