"""report.json's pieces: the calibration sources, ``spb2`` with its envelope over the
rules, the P-P table calibration, the data section and the sweeps, as JSON-ready dicts
(the predictions' own form, quantiles cut to median/lo90/hi90 (`SUMMARY_KEYS`), is their
``to_json``: `flighttrain.prediction`)."""

from __future__ import annotations

import numpy as np

from ..constants import THRESHOLD_DEG

SCENARIOS = ("pm6", "p6m90")


SCENARIO_LABELS = {"pm6": "+/-6 deg (12 deg, 666.67 s)", "p6m90": "+6/-90 deg (96 deg, 5333.33 s)"}




SUMMARY_KEYS = ("median", "lo90", "hi90")


def source_json(src: dict, pred, rules) -> dict:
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
    out["spb2"] = pred.to_json(rules)
    return out


def uncertainty_interval(value, stderr):
    from ..uncertainty import interval

    return interval(value, stderr)


def pp_table_json(pp_cal: dict) -> dict:
    return {
        s: {k: v for k, v in d.items() if k not in ("calibrated", "profile")}
        for s, d in pp_cal.items()
    }


def data_json(dataset, result) -> dict:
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



def spb2_json(pred, rules) -> dict:
    """``spb2`` of the `flighttrain.prediction.Prediction` ``pred``: per scenario the
    summary of each rule (median/lo90/hi90) and ``all_rules``, the envelope over the
    rules (lowest lo90, highest hi90, the largest exceedance probability, and which rule
    sets the envelopes' hi90)."""
    out = {sc: {r: pred.summary_for(sc, r).to_json() for r in rules} for sc in SCENARIOS}
    for sc in SCENARIOS:
        by_rule = out[sc]
        env = {}
        for key in ("start_pp_deg", "stop_pp_deg", "max_abs_pitch_deg"):
            env[key] = dict(lo90=min(by_rule[r][key]["lo90"] for r in rules),
                            hi90=max(by_rule[r][key]["hi90"] for r in rules))
        env["p_exceed_0p1deg"] = max(by_rule[r]["p_exceed_0p1deg"] for r in rules)
        env["threshold_deg"] = THRESHOLD_DEG
        by_rule["all_rules"] = env
        for key in ("stop_pp_envelope_deg", "max_abs_pitch_envelope_deg"):
            env[key] = dict(lo90=min(by_rule[r][key]["lo90"] for r in rules),
                            hi90=max(by_rule[r][key]["hi90"] for r in rules),
                            set_by=max(rules, key=lambda r: by_rule[r][key]["hi90"]))
    return out


def sweeps_json(s51, trends: dict, k_rows: dict, target, factor: float) -> dict:
    """``sweeps``: the section 5.1 sweep (`sweep.section51`'s result and trends) and the
    SPB2 k sweeps per scenario (their columns), at torque factor ``factor``."""
    from .. import sweep

    def min_r2(by, key):
        return min(v["r2"] for v in trends[by][key].values())

    return dict(
        section51=dict(
            masses_kg=list(sweep.SECTION51_MASSES),
            speeds_deg_s=list(sweep.SECTION51_SPEEDS),
            rows={k: v.tolist() for k, v in s51.columns().items()},
            trends=trends,
            min_r2_start_vs_mass=min_r2("vs_mass", "start_pp_deg"),
            min_r2_stop_vs_mass=min_r2("vs_mass", "stop_pp_deg"),
            min_r2_start_vs_speed=min_r2("vs_speed", "start_pp_deg"),
            telescope=dict(
                (k, np.asarray(v).tolist()) for k, v in sweep.telescope_check().items()
            ),
            n_devices=s51.n_devices,
            rayleigh_k=float(target.rayleigh_k),
            torque_factor=1.0,
            csv="sweep_section51.csv",
        ),
        rayleigh_k={
            sc: dict(
                csv=f"sweep_rayleigh_k_{sc}.csv",
                torque_factor=factor,
                rows={k: v.tolist() for k, v in rows.items()},
            )
            for sc, rows in k_rows.items()
        },
    )
