"""The page: `render_html` from the content of report.json alone (and the figures)."""

from __future__ import annotations

import html
import json

from .designs import _design_html
from .detection import NOT_GIVEN, detection_html
from .diagnosis_view import RANKING_KEYS
from .format import CSS, _f, _img, _iv, _settle_text, _table, _trend_word
from .html_answer import (
    _answer_html,
    _answer_table_html,
    _float_air_html,
    _pp_comparison_note,
    _provenance_html,
    _sources_html,
)
from .serialize import SCENARIOS


def render_html(rep: dict, figures: dict[str, bytes]) -> str:
    """The page, from the content of ``report.json`` alone (and the figures, PNG bytes)."""
    m = rep["meta"]
    parts = [
        f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
        f"<title>{html.escape(m['title'])}</title><style>{CSS}</style></head><body>",
        f"<h1>{html.escape(m['title'])}</h1>",
        f"<p class='note'>Data: <code>{html.escape(m['data_dir'])}</code> (sha256 "
        f"{m['data_sha256'][:16]}...), created {m['created']}, flighttrain "
        f"{html.escape(m['versions'].get('flighttrain', '?'))}, {m['n_draws']} parameter draws "
        f"(seed {m['seed']}). Every number on this page is in <code>report.json</code>.</p>",
    ]
    parts.append(_provenance_html(rep))
    parts.append(_answer_html(rep))
    parts.append(_answer_table_html(rep))
    parts.append(_sources_html(rep))
    parts.extend(_prediction_html(rep, figures))
    parts.extend(_structural_html(rep))
    parts.extend(_data_html(rep, figures))
    parts.extend(_calibration_html(rep, figures))
    parts.extend(_diagnosis_html(rep))
    parts.extend(detection_html(rep.get("detection_limits", NOT_GIVEN)))
    parts.extend(_transfer_html(rep))
    parts.extend(_sweeps_html(rep, figures))
    parts.extend(_modes_html(rep))
    parts.extend(_assumptions_html(rep))
    parts.extend(_design_html(rep.get("design", []), figures))
    st = rep["stages_s"]
    parts.append(
        "<p class='note'>Stage times (s): "
        + ", ".join(f"{k} {_f(v, 3)}" for k, v in st.items())
        + "</p>"
    )
    parts.append("</body></html>")
    return "\n".join(p for p in parts if p)




def _prediction_html(rep: dict, figures: dict[str, bytes]) -> list[str]:
    parts: list[str] = []
    m = rep["meta"]
    rules = rep["meta"]["rules"]
    parts.append("<h2>SPB2 prediction per scenario and transfer rule</h2>")
    parts.append(
        f"<p>Source: {html.escape(rep['answer'].get('source_label', ''))}. "
        f"Calibration of the <b>{m['transferred_suspension']}</b> rope transferred; "
        "median [90% interval] over the parameter draws (Laplace, HAC covariance). "
        f"Settle time: after the last motor-off until |pitch| stays below 10% of its "
        f"maximum; and until below {m['settle_threshold_deg']} deg (a tenth of the "
        "requirement; 0 when never above it).</p>"
    )
    rows = [_prediction_row(sc, r, rep["spb2"][sc][r]) for sc in SCENARIOS for r in rules]
    parts.append(_table(_prediction_header(m["settle_threshold_deg"]), rows, left=(0, 1)))
    parts.append(_img(figures, "prediction", "prediction intervals"))
    parts.append(_img(figures, "draws", "draw histograms"))
    for sc in SCENARIOS:
        parts.append(_img(figures, f"trajectory_{sc}", f"trajectory {sc}"))
    parts.append(_nonlinear_check_html(rep))
    return parts


def _prediction_row(sc: str, rule: str, s: dict) -> list[str]:
    """One row of the prediction table: scenario ``sc``, ``rule``, its summary ``s``."""
    return [
        f"{sc}",
        rule,
        _iv(s["rayleigh_k"]),
        _iv(s["start_pp_deg"]),
        _iv(s["stop_pp_deg"]),
        _iv(s["stop_pp_envelope_deg"]) if "stop_pp_envelope_deg" in s else "-",
        _iv(s["max_abs_pitch_deg"]),
        _f(s["p_exceed_0p1deg"]),
        _f(s.get("p_pp_envelope_exceed_0p1deg", s["p_pp_exceed_0p1deg"])),
        _iv(s["settle_time_s"], 3),
        _settle_text(s["settle_time_abs_s"]),
        _settle_text(s["settle_time_worst_phase_s"])
        if "settle_time_worst_phase_s" in s
        else "-",
    ]


def _prediction_header(settle_deg) -> list[str]:
    return [
        "scenario",
        "rule",
        "SPB2 k (N m s)",
        "start P-P (deg)",
        "stop P-P, nominal timing (deg)",
        "stop P-P, phase envelope (deg)",
        "max |pitch| (deg)",
        "P(|pitch| > 0.1)",
        "P(P-P envelope > 0.1)",
        "settle to 10% (s)",
        f"settle to {settle_deg} deg (10% of the budget), nominal timing",
        "the same at the worst stop phase (estimate)",
    ]


def _nonlinear_check_html(rep: dict) -> str:
    chk = rep["checks"]["nonlinear"]
    if chk:
        crow = [
            [
                sc,
                _f(c["max_rel_diff"], 2),
                ", ".join(_f(k, 3) for k in c["k"]),
                "ok" if c["ok"] else "FAILED",
            ]
            for sc, c in chk.items()
        ]
        return (
            "<p>Linear fast path against the nonlinear diffrax solve on a sample of "
            "draws (rtol 1e-8):</p>"
            + _table(
                ["scenario", "largest relative P-P difference", "k of the draws", "within 1%"],
                crow,
                left=(0, 2),
            )
        )
    else:
        return (
            "<p class='warn'>The nonlinear check of the linear fast path was left out "
            "of this run.</p>"
        )


def _structural_html(rep: dict) -> list[str]:
    parts: list[str] = []
    parts.append(
        "<h2>The thesis's model against the exact model (finding 3), and other "
        "structural uncertainty</h2>"
    )
    parts.append(
        "<p>The thesis (Listing A.3) puts Table 5.1's (pitch, roll, yaw) torque triple "
        "in listing order onto (phi2, tht2, psi1), so its reported pitch responds to the "
        "-4.22 N m roll component, and its energy counts the payload's M d^2 twice. The "
        "rows below carry the same parameter uncertainty through each variant.</p>"
    )
    srows = []
    for sc in SCENARIOS:
        for lab, s in rep["structural"][sc].items():
            srows.append(
                [
                    sc,
                    html.escape(lab),
                    _iv(s["rayleigh_k"]),
                    _iv(s["torque_factor"], 3),
                    _iv(s["start_pp_deg"]),
                    _iv(s["stop_pp_deg"]),
                    _f(s["p_exceed_0p1deg"]),
                ]
            )
    parts.append(
        _table(
            [
                "scenario",
                "variant",
                "SPB2 k",
                "torque factor",
                "start P-P (deg)",
                "stop P-P (deg)",
                "P(|pitch| > 0.1)",
            ],
            srows,
            left=(0, 1),
        )
    )
    frows = [
        [
            sc,
            _f(f["thesis_uncalibrated_start_pp_deg"]),
            _f(f["table54_start_deg"]),
            _f(f["exact_uncalibrated_start_pp_deg"]),
            _f(f["ratio_start_exact_over_thesis"], 3),
            _iv(f["exact_calibrated_start_pp_deg"]),
            _iv(f["thesis_calibrated_start_pp_deg"])
            if f["thesis_calibrated_start_pp_deg"]
            else "-",
        ]
        for sc, f in rep["finding3"].items()
    ]
    parts.append(
        _table(
            [
                "scenario",
                "thesis model, k = 9, f = 1",
                "Table 5.4",
                "exact model, k = 9, f = 1",
                "exact / thesis",
                "exact, calibrated",
                "thesis model, calibrated",
            ],
            frows,
        )
    )
    return parts


def _data_html(rep: dict, figures: dict[str, bytes]) -> list[str]:
    parts: list[str] = []
    d = rep["data"]
    parts.append("<h2>The data</h2>")
    parts.append(
        f"<p>{d['n_runs']} runs from <code>{html.escape(d['folder'])}</code>. Noise "
        "(rms, measured on the quiet seconds before motor-on): "
        + "; ".join(
            f"{s}: median {_f(v['median'], 3)} deg ({_f(v['min'], 3)} to {_f(v['max'], 3)})"
            for s, v in d["noise_deg"].items()
        )
        + ".</p>"
    )
    parts.append(
        _table(
            [
                "run",
                "suspension",
                "rpm",
                "trial",
                "samples",
                "noise (deg)",
                "residual rms (deg)",
                "lag-1 autocorrelation",
            ],
            [
                [
                    r["run_id"],
                    r["suspension"],
                    _f(r["rpm"]),
                    r["trial"],
                    r["n_samples"],
                    _f(r["noise_deg"], 3),
                    _f(r["residual_rms_deg"], 3),
                    _f(r["lag1_autocorrelation"], 3),
                ]
                for r in d["runs"]
            ],
            left=(0, 1),
        )
    )
    for msg in d["messages"]:
        parts.append(f"<p class='note'>{html.escape(msg)}</p>")
    parts.append(_img(figures, "data", "the runs"))
    return parts


def _calibration_html(rep: dict, figures: dict[str, bytes]) -> list[str]:
    parts: list[str] = []
    c = rep["calibration"]
    parts.append("<h2>The calibration</h2>")
    parts.append(
        f"<p>Fit engine {html.escape(c['engine'])}; converged: {_f(c['converged'])}; "
        "90% Laplace intervals (log-normal; HAC: Newey-West, for autocorrelated "
        "residuals; white: Gauss-Newton assuming white noise). On synthetic data from known "
        "parameters (50 seeds) the HAC intervals, with Andrews' AR(1) plug-in bandwidth, "
        "cover the truth 88-90% of the time on the single rope and 84-90% on the quad rope, "
        "whose recorder low-passes the noise "
        "(<code>experiments/results/coverage.md</code>).</p>"
    )
    parts.append(
        _table(
            ["parameter", "value", "stderr (HAC)", "90% (HAC)", "stderr (white)", "90% (white)"],
            [
                [
                    n,
                    _f(p["value"]),
                    _f(p["stderr"], 3),
                    f"[{_f(p['lo90'])}, {_f(p['hi90'])}]",
                    _f(p["stderr_white"], 3),
                    f"[{_f(p['lo90_white'])}, {_f(p['hi90_white'])}]",
                ]
                for n, p in c["parameters"].items()
            ],
        )
    )
    parts.extend(_profile_html(c["profile"], figures))
    ident = c["identifiability"]
    notes = [
        f"{k}: {html.escape(str(v))}"
        for k, v in ident.items()
        if k in ("no_effect", "flat_directions", "correlated_pairs", "at_bound") and v
    ]
    if notes:
        parts.append(
            "<p class='note'>Identifiability notes (nuisance parameters): "
            + "; ".join(notes)
            + "</p>"
        )
    if c["pp_comparison"]:
        parts.append(_pp_comparison_note(rep))
        parts.append(_pp_comparison_table(c["pp_comparison"]))
    parts.append(_img(figures, "fit_overview", "fit overview"))
    for k in sorted(figures):
        if k.startswith("fit_") and k != "fit_overview":
            parts.append(_img(figures, k, k))
    return parts


def _profile_html(profile: dict, figures: dict[str, bytes]) -> list[str]:
    """The profile-likelihood table and figure (or a note that they were left out)."""
    if not profile:
        return ["<p class='warn'>Profile likelihoods were left out of this run.</p>"]
    parts: list[str] = []
    prow = []
    for dd in profile.values():
        for n, p in dd.items():
            prow.append(
                [
                    p["parameter"],
                    _f(p["estimate"]),
                    f"[{_f(p['interval'][0])}, {_f(p['interval'][1])}]",
                    f"[{_f(p['laplace_interval'][0])}, {_f(p['laplace_interval'][1])}]",
                    f"[{_f(p['interval_white'][0])}, {_f(p['interval_white'][1])}]",
                    _f(p["adjustment"], 3),
                    "yes" if p["identified"] else "NO",
                ]
            )
    parts.append(
        "<p>Profile likelihood (everything else re-optimised at each point). The "
        "adjusted profile scales the white-noise likelihood ratio by "
        "stderr_white^2 / stderr_HAC^2; a parameter whose adjusted profile does not "
        "reach the 90% threshold on both sides is poorly identified.</p>"
    )
    parts.append(
        _table(
            [
                "parameter",
                "estimate",
                "90% profile (adjusted)",
                "90% Laplace",
                "90% profile (white)",
                "adjustment",
                "identified",
            ],
            prow,
        )
    )
    parts.append(_img(figures, "profile", "profile likelihoods"))
    return parts


def _pp_comparison_table(rows: list[dict]) -> str:
    """The P-P comparison: published table, this folder, the model (deg)."""
    return _table(
        [
            "suspension",
            "rpm",
            "peak",
            "published thesis table (deg)",
            "error",
            "measured in this folder (deg)",
            "uncalibrated",
            "calibrated",
        ],
        [
            [
                r["suspension"],
                _f(r["rpm"]),
                r["peak"],
                _f(r["measured_deg"], 3),
                _f(r["measured_err_deg"], 3),
                _f(r.get("folder_measured_deg"), 3),
                _f(r["uncalibrated_deg"]),
                _f(r["calibrated_deg"]),
            ]
            for r in rows
        ],
        left=(0, 2),
    )


def _diagnosis_html(rep: dict) -> list[str]:
    parts: list[str] = []
    dg = rep["diagnosis"]
    parts.append("<h2>The sim-to-real diagnosis</h2>")
    if dg.get("available"):
        parts.append(
            f"<p><b>Verdict:</b> {html.escape(str(dg.get('verdict')))} (effects selected: "
            f"{html.escape(', '.join(dg.get('selected') or []) or 'none')}; the diagnosis took "
            f"{_f(dg.get('wall_s'), 3)} s in its own process; details in "
            "<code>diagnosis/diagnosis.md</code>)</p>"
        )
        parts.extend(_class_verdict_html(dg.get("verdict_class")))
        rk = dg.get("ranking") or []
        if rk and isinstance(rk, list) and isinstance(rk[0], dict):
            keys = [k for k in RANKING_KEYS if k in rk[0]] or [
                k for k in rk[0] if not isinstance(rk[0][k], (dict, list))
            ][:8]
            parts.append(
                _table(
                    keys,
                    [
                        [
                            _f(r.get(k)) if not isinstance(r.get(k), str) else html.escape(r.get(k))
                            for k in keys
                        ]
                        for r in rk
                    ],
                    left=(0,),
                )
            )
        elif rk:
            parts.append(f"<p>{html.escape(json.dumps(rk)[:2000])}</p>")
        if dg.get("note"):
            parts.append(f"<p class='note'>{html.escape(dg['note'])}</p>")
    else:
        parts.append(f"<p class='warn'>{html.escape(dg.get('note', 'not available'))}</p>")
    return parts


def _class_verdict_html(vc) -> list[str]:
    """A class verdict: its members' held-out evidence and the separating measurement."""
    if not (isinstance(vc, dict) and vc.get("is_class")):
        return []
    rows = []
    for name in vc.get("members", []):
        ev = (vc.get("evidence") or {}).get(name, {})
        z = ev.get("z_by_scheme") or {}
        z_text = ", ".join(f"{s} {_f(v, 3)}" for s, v in z.items())
        rows.append([html.escape(name), html.escape(z_text),
                     _f(ev.get("score")), _f(ev.get("delta_bic"))])
    return [
        f"<p class='warn'><b>Class verdict:</b> {html.escape(str(vc.get('label')))}: the data "
        "do not separate these candidates (none beats another by the held-out test). "
        f"What would separate them: {html.escape(str(vc.get('separating_measurement')))}.</p>",
        _table(["member", "held-out z per scheme", "score", "delta BIC"], rows, left=(0, 1)),
        f"<p class='note'>Rule: {html.escape(str(vc.get('rule', '')))}</p>",
    ]


def _transfer_html(rep: dict) -> list[str]:
    parts: list[str] = []
    parts.append("<h2>Transfer rules</h2>")
    parts.append(
        _table(
            [
                "rule",
                "formula",
                "assumption",
                "rig k",
                "SPB2 k",
                "rig zeta",
                "SPB2 zeta",
                "torque factor",
            ],
            [
                [
                    r,
                    html.escape(t["formula"]),
                    html.escape(t["assumption"]),
                    _f(t["rig_rayleigh_k"]),
                    _f(t["rayleigh_k"]),
                    _f(t["rig_pitch_mode"]["damping_ratio"], 3),
                    _f(t["target_pitch_mode"]["damping_ratio"], 3),
                    _f(t["torque_factor"]),
                ]
                for r, t in rep["transfer"].items()
            ],
            left=(0, 1, 2),
        )
    )
    t0 = next(iter(rep["transfer"].values()))
    parts.append(
        f"<p class='note'>Pitch modes: rig ({t0['rig_pitch_mode']['system']}) period "
        f"{_f(t0['rig_pitch_mode']['period_s'])} s, pitch-mode inertia "
        f"{_f(t0['rig_pitch_mode']['inertia_kgm2'])} kg m^2; SPB2 period "
        f"{_f(t0['target_pitch_mode']['period_s'])} s, inertia "
        f"{_f(t0['target_pitch_mode']['inertia_kgm2'])} kg m^2.</p>"
    )
    parts.append(_float_air_html(rep))
    return parts


def _sweeps_html(rep: dict, figures: dict[str, bytes]) -> list[str]:
    parts: list[str] = []
    parts.append("<h2>Sweeps</h2>")
    sw = rep.get("sweeps") or {}
    if sw:
        s51 = sw["section51"]
        parts.append(
            "<p>Section 5.1 of the thesis: four telescope masses x three motor speeds, 12 deg "
            "moves, the telescope torque from its inertia by Euler's equation (eq. 3.10; the "
            "inertia recovered from Table 5.1), the payload's mass and pitch inertia changing "
            f"with the telescope's, at the thesis's SPB2 k = {_f(s51['rayleigh_k'])} N m s and the "
            f"nominal torque (factor {_f(s51['torque_factor'])}), as in the thesis (evaluated on "
            f"{s51['n_devices']} jax device(s)). Start P-P is "
            f"{_trend_word(s51['min_r2_start_vs_speed'])} in speed (R^2 >= "
            f"{_f(s51['min_r2_start_vs_speed'], 6)}) and {_trend_word(s51['min_r2_start_vs_mass'])}"
            f" in mass (R^2 >= {_f(s51['min_r2_start_vs_mass'], 6)}: the payload's pitch inertia "
            "grows with the telescope's mass); the stop P-P is "
            f"<b>{_trend_word(s51['min_r2_stop_vs_mass'])}</b> in mass (R^2 down to "
            f"{_f(s51['min_r2_stop_vs_mass'], 4)}; the thesis reports R^2 >= 0.999): the stop "
            "P-P depends on the phase of the residual swing when the deceleration starts, and "
            "the move's duration changes with speed.</p>"
        )
        rows = s51["rows"]
        parts.append(
            _table(
                [
                    "telescope mass (kg)",
                    "motor speed (deg/s)",
                    "start P-P (deg)",
                    "stop P-P (deg)",
                    "max |pitch| (deg)",
                    "settle to 10% (s)",
                ],
                [
                    [
                        _f(rows["telescope_mass"][i]),
                        _f(rows["telescope_speed_deg_s"][i]),
                        _f(rows["start_pp_deg"][i]),
                        _f(rows["stop_pp_deg"][i]),
                        _f(rows["max_abs_pitch_deg"][i]),
                        _f(rows["settle_time_s"][i], 3),
                    ]
                    for i in range(len(rows["telescope_mass"]))
                ],
            )
        )
        parts.append(_img(figures, "section51", "section 5.1 sweep"))
        parts.append(_img(figures, "k_sweep", "k sweep"))
        parts.append(
            f"<p class='note'>CSV: {s51['csv']}, "
            + ", ".join(v["csv"] for v in sw["rayleigh_k"].values())
            + "</p>"
        )
    else:
        parts.append("<p class='warn'>Sweeps were left out of this run.</p>")
    return parts


def _modes_html(rep: dict) -> list[str]:
    parts: list[str] = []
    parts.append("<h2>Modes</h2>")
    for r, table in rep["modes"]["spb2"].items():
        parts.append(f"<p>SPB2 with the {html.escape(r)} k:</p>")
        parts.append(_modes_table(table))
    for s, table in rep["modes"]["rig"].items():
        parts.append(f"<p>Rig, {html.escape(s)} rope, calibrated k:</p>")
        parts.append(_modes_table(table))
    return parts


def _assumptions_html(rep: dict) -> list[str]:
    parts: list[str] = []
    parts.append("<h2>Assumptions and their effect on the answer</h2>")
    parts.append(
        _table(
            ["assumption", "effect on the answer"],
            [[html.escape(a["assumption"]), html.escape(a["effect"])] for a in rep["assumptions"]],
            left=(0, 1),
        )
    )
    return parts


def _modes_table(rows) -> str:
    return _table(
        ["mode", "f (Hz)", "period (s)", "zeta", "tau (s)", "main", "dominant pitch"],
        [
            [
                r["mode"],
                _f(r["frequency_hz"]),
                _f(r["period_s"]),
                _f(r["damping_ratio"], 3),
                _f(r["time_constant_s"], 4),
                r["dominant_coordinate"],
                "yes" if r["dominant_pitch_mode"] else "",
            ]
            for r in rows
        ],
    )

