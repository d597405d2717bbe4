"""report.json's pieces: quantile summaries cut to median/lo90/hi90, the calibration
sources, the P-P table calibration and the data section, as JSON-ready dicts."""

from __future__ import annotations

import numpy as np


SCENARIOS = ("pm6", "p6m90")


SCENARIO_LABELS = {"pm6": "+/-6 deg (12 deg, 666.67 s)", "p6m90": "+6/-90 deg (96 deg, 5333.33 s)"}


THRESHOLD_DEG = 0.1


SUMMARY_KEYS = ("median", "lo90", "hi90")


def _q(d: dict) -> dict:
    """Only median/lo90/hi90 of a quantile summary."""
    return {k: d[k] for k in SUMMARY_KEYS}


def _clean_summary(s: dict) -> dict:
    """Quantile summaries cut to median/lo90/hi90, nested dicts (torque variants) too."""
    out = {}
    for k, v in s.items():
        if isinstance(v, dict) and "median" in v:
            out[k] = _q(v)
        elif isinstance(v, dict):
            out[k] = _clean_summary(v)
        else:
            out[k] = v
    return out


def _source_json(src: dict, pred, rules) -> dict:
    c = src["calibrated"]
    out = {k: v for k, v in src.items() if k != "calibrated"}
    lo_k, hi_k = uncertainty_interval(c.k, c.stderr[0])
    lo_f, hi_f = uncertainty_interval(c.f, c.stderr[1])
    out["calibration"] = dict(
        suspension=c.suspension,
        rayleigh_k=c.k,
        rayleigh_k_interval90=[lo_k, hi_k],
        torque_factor=c.f,
        torque_factor_interval90=[lo_f, hi_f],
        covariance=np.asarray(c.cov).tolist(),
        source=c.source,
    )
    out["spb2"] = {
        sc: {r: _clean_summary(pred.summary[sc][r]) for r in rules} for sc in pred.summary
    }
    return out


def uncertainty_interval(value, stderr):
    from ..uncertainty import interval

    return interval(value, stderr)


def _pp_table_json(pp_cal: dict) -> dict:
    return {
        s: {k: v for k, v in d.items() if k not in ("calibrated", "profile")}
        for s, d in pp_cal.items()
    }


def _data_json(dataset, result) -> dict:
    noise = {}
    for r in result.runs:
        noise.setdefault(r["suspension"], []).append(r["noise_deg"])
    return dict(
        folder=str(dataset.folder),
        n_runs=len(dataset.runs),
        runs=[
            dict(
                run_id=r["run_id"],
                suspension=r["suspension"],
                rpm=r["rpm"],
                trial=r["trial"],
                n_samples=r["n_samples"],
                noise_deg=r["noise_deg"],
                residual_rms_deg=r["residual_rms_deg"],
                lag1_autocorrelation=r["lag1_autocorrelation"],
            )
            for r in result.runs
        ],
        noise_deg={
            s: dict(median=float(np.median(v)), min=float(np.min(v)), max=float(np.max(v)))
            for s, v in noise.items()
        },
        messages=list(dataset.messages),
    )

