r"""Evidence of a recorder filter in the sensor noise before motor-on (issue 13, item 4).

An effect that filters the recorded signal (`flighttrain.effects.Effect.recorder_gain`:
an unnamed low-pass) filters the sensor noise too; the spectrum of the quiet seconds
before motor-on, which no mechanics can fit, is then evidence for it
(`recorder_noise_evidence`: a one-sided Whittle test of the fraction of the noise that
went through the filter).

**Held out.** `heldout_noise_evidence` scores each fold's held-out runs' quiet spectra
at the filter fitted on that fold's TRAINING runs (the fold's globals): the filter is
learnt without the noise it is scored on, as every other held-out term. Under the null
(no undeclared filter) each (fold, noise group) deviance is a one-sided likelihood
ratio of one fraction on [0, 1]: $\tfrac12\chi^2_0 + \tfrac12\chi^2_1$, mean 1/2 and
variance 5/4 (`NULL_MEAN`, `NULL_VAR`); the tests of different folds use disjoint runs,
so the sum over them has mean and variance n/2 and 5n/4. `add_noise_term` adds that
sum to a scheme's held-out chi^2 gain with this null, in place of a full-data deviance
with an ad hoc variance. The null is checked on synthetic none-set noise
(`experiments/blind_noise_calibration.py`, tests/test_blind_noise.py).
"""

from __future__ import annotations

import math
from collections.abc import Collection, Sequence
from typing import Any

import numpy as np
import scipy.optimize

from ..data.imu import Dataset
from ..filters import butterworth2_gain

#: one-sided LR of one fraction on [0, 1]: 1/2 chi2_0 + 1/2 chi2_1
NULL_MEAN = 0.5
NULL_VAR = 1.25

NOISE_SEGMENT_S = 2.56  # Welch segments of the quiet seconds before motor-on
NOISE_BAND_LO_HZ = 2.0  # above the pitch modes' leakage
NOISE_BAND_HI_FRACTION = 0.8  # of the Nyquist frequency


def noise_spectra(
    dataset: Dataset, guard_s: float, run_ids: Collection[str] | None = None
) -> list[dict[str, Any]]:
    """Welch spectra (deg^2/Hz) of the raw samples before motor-on (minus ``guard_s``),
    pooled over the runs of one suspension, sample rate and declared recorder low-pass
    (only the runs ``run_ids`` when given): per group its frequencies in the test band,
    mean periodogram, segment count and the power gain of the declared filter
    (second-order Butterworth, as the fit models it)."""
    groups: dict[tuple, dict] = {}
    for run in dataset.runs:
        if run_ids is not None and run.run_id not in run_ids:
            continue
        dt = run.median_dt_s
        if not (np.isfinite(dt) and dt > 0):
            continue
        n = int(round(NOISE_SEGMENT_S / dt))
        x = run.pitch_deg[run.t < run.motor_on_s - guard_s]
        if n < 32 or len(x) < n:
            continue
        key = (run.suspension, n, round(1.0 / dt), run.lowpass_hz)
        g = groups.setdefault(key, dict(psd=0.0, n_seg=0, runs=[]))
        w = np.hanning(n)
        ramp = np.arange(n)
        for k in range(0, len(x) - n + 1, n // 2):
            y = x[k : k + n]
            y = y - np.polyval(np.polyfit(ramp, y, 1), ramp)
            g["psd"] = g["psd"] + np.abs(np.fft.rfft(y * w)) ** 2 * (2 * dt / np.sum(w**2))
            g["n_seg"] += 1
        g["runs"].append(run.run_id)
    out = []
    for (susp, n, fs, lp), g in groups.items():
        f = np.fft.rfftfreq(n, 1.0 / fs)
        band = (f >= NOISE_BAND_LO_HZ) & (f <= NOISE_BAND_HI_FRACTION * fs / 2)
        if band.sum() < 8:
            continue
        declared = np.ones(band.sum()) if lp is None else butterworth2_gain(f[band], 1 / fs, lp)
        out.append(
            dict(
                suspension=susp,
                fs_hz=fs,
                lowpass_hz=lp,
                freqs_hz=f[band],
                psd=g["psd"][band] / g["n_seg"],
                n_seg=g["n_seg"],
                declared_gain=declared,
                runs=g["runs"],
            )
        )
    return out


def recorder_noise_evidence(spec: dict[str, Any], gain) -> dict[str, float]:
    """Whittle deviance for an undeclared filter of power gain ``gain`` (on
    ``spec["freqs_hz"]``) acting on part of the sensor noise before motor-on.

    Reference: white noise through the declared filter plus a white floor (quantisation,
    noise entering after the filter), S = a D + c; alternative: a fraction ``w`` in
    [0, 1] of it through ``gain`` as well, S = a D ((1 - w) + w gain) + c; a, c >= 0 and
    w by maximum likelihood (L-BFGS-B). ``deviance`` = 2 (max log L alt - max log L
    ref) >= 0, with the half-overlapping segments counted as ``n_seg / 2`` independent
    ones; 0 when the noise shows no roll-off: the test is one-sided (noise added after a
    filter is no evidence against it)."""
    p = np.asarray(spec["psd"], float)
    d = np.asarray(spec["declared_gain"], float)
    g = np.asarray(gain, float)
    k = spec["n_seg"] / 2.0
    scale = float(np.mean(p))
    pn = p / scale

    def nll(x, with_w):
        a, c = math.exp(x[0]), math.exp(x[1])
        w = x[2] if with_w else 0.0
        shape = d * ((1.0 - w) + w * g)
        sp = a * shape + c
        return float(np.sum(np.log(sp) + pn / sp))

    def fit(with_w, starts):
        best = None
        for x0 in starts:
            bounds = [(-30, 10), (-30, 10)] + ([(0.0, 1.0)] if with_w else [])
            r = scipy.optimize.minimize(nll, x0, args=(with_w,), method="L-BFGS-B", bounds=bounds)
            if best is None or r.fun < best.fun:
                best = r
        return best

    starts = [[0.0, c0] for c0 in (-12.0, -6.0, -2.0)]
    ref = fit(False, starts)
    alt = fit(True, [[*ref.x, w0] for w0 in (0.0, 0.5, 0.95)])
    dev = 2.0 * k * (ref.fun - alt.fun)
    return dict(deviance=max(dev, 0.0), fraction_filtered=float(alt.x[2]))


def _gain(ws, active: Sequence[str], ext: dict, spec: dict):
    """The product of the ``active`` effects' recorder gains on ``spec``'s frequencies at
    the globals ``ext``; ``None`` when none filters the noise."""
    gain = None
    for name in active:
        eff = ws.effect(name)
        gi = eff.recorder_gain(eff.params(ext, spec["suspension"]), spec["freqs_hz"])
        if gi is not None:
            gain = gi if gain is None else gain * gi
    return gain


def _scored(ws, active, ext, spectra, label: dict) -> list[dict]:
    out = []
    for spec in spectra:
        gain = _gain(ws, active, ext, spec)
        if gain is not None:
            ev = recorder_noise_evidence(spec, gain)
            out.append(
                dict(label, suspension=spec["suspension"], lowpass_hz=spec["lowpass_hz"], **ev)
            )
    return out


def model_noise_evidence(ws, theta, active: Sequence[str], spectra) -> dict:
    """`recorder_noise_evidence` of the recorder gains of the ``active`` effects (their
    product) at the fitted ``theta`` (``ws`` a `flighttrain.diagnose.Workspace`), summed
    over the noise groups; zero deviance when no active effect filters the noise."""
    groups = _scored(ws, active, ws.globals_external(theta), spectra, {})
    return dict(deviance=sum(g["deviance"] for g in groups), groups=groups, tested=bool(groups))


def fold_spectra(dataset: Dataset, guard_s: float, fold_list) -> dict[str, list]:
    """`noise_spectra` of each fold's held-out runs, by fold name: the data's, the same
    for every model scored on these folds (a diagnosis computes them once)."""
    return {name: noise_spectra(dataset, guard_s, run_ids=set(held)) for name, held in fold_list}


def heldout_noise_evidence(ws, active: Sequence[str], heldout, fold_list, dataset, guard_s,
                           spectra: dict[str, list] | None = None):
    """Per fold: the held-out runs' quiet spectra (``spectra``, `fold_spectra` of
    ``dataset``; computed here when not given) scored at the fold's training globals
    (``heldout.globals_by_fold``); ``deviance`` summed over folds and groups, ``n_tests``
    how many (fold, group) tests, ``groups`` each."""
    spectra = fold_spectra(dataset, guard_s, fold_list) if spectra is None else spectra
    groups = []
    for name, _ in fold_list:
        groups += _scored(ws, active, heldout.globals_by_fold[name], spectra[name],
                          dict(fold=name))
    return dict(
        deviance=float(sum(g["deviance"] for g in groups)),
        n_tests=len(groups),
        groups=groups,
        tested=bool(groups),
    )


def add_noise_term(cmp: dict, ref: dict, cand: dict) -> dict:
    """``cmp`` (`flighttrain.diagnose.compare`'s per-scheme rows) with the held-out noise
    evidence added per scheme: gain ``cand - ref`` deviance, null mean
    ``NULL_MEAN (n_cand - n_ref)``, null variance ``NULL_VAR (n_cand + n_ref)``
    (``ref``/``cand``: scheme -> `heldout_noise_evidence`)."""
    out = {}
    for scheme, c in cmp.items():
        r, k = ref[scheme], cand[scheme]
        d = k["deviance"] - r["deviance"]
        mean = NULL_MEAN * (k["n_tests"] - r["n_tests"])
        var = c["null_sd"] ** 2 + NULL_VAR * (k["n_tests"] + r["n_tests"])
        gain, mean0 = c["delta_chi2"] + d, c["null_mean"] + mean
        sd = math.sqrt(max(var, 1e-12))
        out[scheme] = dict(c, delta_chi2=gain, null_mean=mean0, null_sd=sd, z=(gain - mean0) / sd)
        out[scheme]["noise_deviance"] = d
    return out
