"""The page's answer sections: provenance, the answer, the answer table, the sources,
the P-P comparison note, the float_air inputs."""

from __future__ import annotations

import html

from .format import _f, _iv, _table


def _provenance_html(rep: dict) -> str:
    pv = rep["data_provenance"]
    tab = rep["meta"].get("pp_table")
    cls = "warn" if pv["synthetic"] else "note"
    text = (
        f"<p class='{cls}'><b>Data:</b> <code>{html.escape(pv['folder'])}</code> is "
        f"<b>{html.escape(pv['label'])}</b>; decided by: "
        + "; ".join(html.escape(e) for e in pv["decided_by"])
        + "."
    )
    if pv.get("truth_file"):
        text += f" Its hidden truth: <code>{html.escape(pv['truth_file'])}</code>."
    if pv["tuned_to_published_table"]:
        text += (
            " The folder's truth was <b>tuned to the published thesis table</b> (its README: "
            f"&ldquo;{html.escape(pv['tuned_evidence'] or '')}&rdquo;): the comparison of this "
            "fit with that table is not evidence."
        )
    text += (
        f" Real-data source: the published thesis table <code>{html.escape(tab)}</code> "
        "(Tables 4.6/4.8)."
        if tab
        else " No real-data source was given (<code>--pp-table</code>)."
    )
    return text + "</p>"


def _answer_html(rep: dict) -> str:
    a, m = rep["answer"], rep["meta"]
    env = a["envelope"]
    f3 = rep["finding3"]["pm6"]
    b = env["budget"]
    variants = "; ".join(
        f"{html.escape(n)}: {_f(w['hi90_deg'])} deg ({_f(w['margin_factor'], 3)}x, "
        f"{html.escape(w['rule'])}, {w['scenario']})"
        for n, w in a["torque_variants"].items()
        if w
    )
    over = a.get("worst_over_everything") or {}
    settle = [r for r in a["settle"] if not r["settles"]]
    return (
        "<div class='answer'><b>Will the telescope's rotation push EUSO-SPB2's pitch past "
        f"{m['threshold_deg']} deg?</b> {html.escape(a['verdict'])}. Source: "
        f"{html.escape(a['source_label'])} ({html.escape(_source_why(rep))}). Over both "
        f"scenarios and all {len(m['rules'])} damping-transfer rules, the upper 90% bound "
        "of the larger of the start P-P and the stop P-P <i>envelope over the stop phase</i> "
        f"is <b>{_f(env['hi90_deg'])} deg</b> (median {_f(env['median_deg'])}), set by "
        f"<b>{html.escape(env['rule'])}</b> in {env['scenario']}: a margin of "
        f"{_f(env['margin_factor'], 3)}x; P(&gt; 0.1 deg) = {_f(env['max_p_exceed_0p1deg'])} "
        f"in {m['n_draws']} draws.<br><b>Torque transfer</b> (upper 90% bound, margin, rule "
        f"that sets it): {variants}. Worst over every source and torque variant: "
        f"{_f(over.get('hi90_deg'))} deg ({html.escape(str(over.get('source')))}, "
        f"{html.escape(str(over.get('torque_variant')))}, {html.escape(str(over.get('rule')))})."
        f"<br><b>Budget as thesis section 5.2 frames it</b> (plus about "
        f"{_f(b['float_pitch_deg'])} deg of measured float pitch motion, its reference [28]; the "
        f"thesis: 0.008 + 0.06 = 0.068 deg): linear sum {_f(b['linear_sum_deg'])} deg "
        f"(margin {_f(b['margin_linear_deg'])} deg, {_f(b['margin_linear_factor'], 3)}x), RSS "
        f"{_f(b['rss_deg'])} deg (margin {_f(b['margin_rss_deg'])} deg, "
        f"{_f(b['margin_rss_factor'], 3)}x)."
        + "<br><b>Settling</b> below 10% of the budget (0.01 deg) after the move, at the worst "
        "stop phase (median, slower scenario): "
        + _settle_summary(a["settle"])
        + (
            ". Under "
            + ", ".join(sorted({html.escape(r["rule"]) for r in settle}))
            + " the pitch does not settle within days: with (nearly) no damping the residual "
            "swing rings on."
            if settle
            else "."
        )
        + f"<br>Finding 3: the thesis's model gives a start P-P of "
        f"{_f(f3['thesis_uncalibrated_start_pp_deg'])} deg (Table 5.4: 0.004), the exact "
        f"model {_f(f3['exact_uncalibrated_start_pp_deg'])} deg at k = 9, f = 1 "
        f"({_f(f3['ratio_start_exact_over_thesis'], 3)}x).</div>"
    )


def _settle_summary(rows) -> str:
    by_rule: dict[str, float] = {}
    for r in rows:
        by_rule[r["rule"]] = max(by_rule.get(r["rule"], 0.0), r["settle_s"]["median"])
    return "; ".join(
        f"{html.escape(rule)} "
        + f"{_f(t / 3600, 3)} h"
        for rule, t in by_rule.items()
    )


def _source_why(rep: dict) -> str:
    src = next((s for s in rep["calibration_sources"] if s["used_for_answer"]), {})
    return src.get("why", "")


def _answer_table_html(rep: dict) -> str:
    rows = [
        [
            r["scenario"],
            html.escape(r["rule"]),
            html.escape(r["source"]),
            html.escape(r["torque_variant"]),
            _iv(r["k_spb2"], 3),
            _iv(r["torque_factor"], 3),
            _iv(r["start_pp_deg"]),
            _iv(r["stop_pp_envelope_deg"]),
            _f(r["p_exceed_0p1deg"]),
            _f(r["margin_factor"], 3),
        ]
        for r in rep["answer_table"]
    ]
    return (
        "<h2>Answer table: scenario x rule x calibration source x torque variant</h2>"
        "<p>Median [90% interval] over the parameter draws. Stop P-P: the envelope over the "
        "stop phase (one period of the slowest mode still ringing at motor-off). P: "
        "P(max(start P-P, stop envelope) &gt; 0.1 deg); margin: 0.1 deg over its upper 90% "
        "bound. Torque variants scale the P-P of each draw (exact for the linear response); "
        "'calibrated' is the source's own factor, drawn jointly with its k; float_air's k stays "
        "linearised at that factor's amplitude (at k of a few 1e-3 N m s the P-P moves by "
        "less than 0.1 % with k).</p>"
        + _table(
            [
                "scenario",
                "rule",
                "source",
                "torque variant",
                "SPB2 k (N m s)",
                "torque factor",
                "start P-P (deg)",
                "stop P-P envelope (deg)",
                "P(> 0.1)",
                "margin",
            ],
            rows,
            left=(0, 1, 2, 3),
        )
    )


def _sources_html(rep: dict) -> str:
    rows = []
    for s in rep["calibration_sources"]:
        c = s["calibration"]
        rows.append(
            [
                html.escape(s["id"]),
                html.escape(s["label"]),
                "yes" if s["synthetic"] else "no",
                html.escape(c["suspension"]),
                f"{_f(c['rayleigh_k'])} [{_f(c['rayleigh_k_interval90'][0])}, "
                f"{_f(c['rayleigh_k_interval90'][1])}]",
                f"{_f(c['torque_factor'])} [{_f(c['torque_factor_interval90'][0])}, "
                f"{_f(c['torque_factor_interval90'][1])}]",
                "<b>answer</b>" if s["used_for_answer"] else "beside",
                html.escape(s.get("why", "")),
            ]
        )
    out = "<h2>Calibration sources</h2>" + _table(
        ["id", "source", "synthetic", "suspension", "k (N m s) [90%]", "torque factor [90%]",
         "role", "why"],
        rows,
        left=(0, 1, 3, 6, 7),
    )
    pp = rep.get("pp_table_calibration") or {}
    if pp:
        out += (
            "<p>The published thesis table (Tables 4.6/4.8) fitted per suspension: weighted "
            "least squares of the noise-free exact model's start/stop P-P from rest, k on a "
            "log grid with the factor in closed form; 90% profile interval of k "
            "(delta chi^2 = 2.706), Laplace interval of the factor.</p>"
            + _table(
                ["suspension", "k (N m s)", "k 90% (profile)", "torque factor", "f 90%",
                 "chi^2 / dof", "k identified"],
                [
                    [
                        s,
                        _f(d["k"]),
                        f"[{_f(d['k_interval90'][0])}, {_f(d['k_interval90'][1])}]",
                        _f(d["f"]),
                        f"[{_f(d['f_interval90'][0])}, {_f(d['f_interval90'][1])}]",
                        f"{_f(d['chi2'], 3)} / {d['dof']}",
                        "yes" if d["identified"] else "NO (profile open)",
                    ]
                    for s, d in pp.items()
                ],
            )
        )
    return out


def _pp_comparison_note(rep: dict) -> str:
    pv = rep["data_provenance"]
    text = (
        "<p class='note'>P-P per suspension, rpm and peak: the <b>published thesis table</b> "
        "(Tables 4.6/4.8, mean of 3 trials of the thesis's rig), the P-P <b>measured in this "
        "folder's own traces</b> (mean over its runs, one damped dominant period after the "
        "noted motor-on/off, noise included), and the model.</p>"
    )
    if pv["tuned_to_published_table"]:
        text += (
            "<p class='warn'>This folder's synthetic truth was tuned to the published table: "
            "agreement of the fit with the table is not evidence.</p>"
        )
    return text


def _float_air_html(rep: dict) -> str:
    fa = rep.get("float_air")
    if not fa:
        return ""
    return (
        f"<p><b>float_air inputs</b>: air density {_f(fa['density_kg_m3'])} kg/m^3 (US "
        "Standard Atmosphere 1976, 33 km); linearised at the predicted pitch amplitude "
        f"{_f(fa['amplitude_deg'])} deg (half the start P-P at the calibrated torque factor); "
        f"damping ratio {_f(fa['damping_ratio'])}, k = {_f(fa['rayleigh_k'])} N m s.</p>"
        + _table(
            ["strip", "extent (m)", "width (m)", "Cd", "largest speed (m/s)", "Reynolds",
             "drag integral", "source"],
            [
                [
                    html.escape(st["name"]),
                    f"{_f(st['top_m'])} to {_f(st['bottom_m'])} (link {st['link'] + 1})",
                    _f(st["width_m"]),
                    _f(st["cd"]),
                    _f(st["max_speed_m_s"]),
                    _f(st["reynolds"], 3),
                    _f(st["drag_integral"]),
                    html.escape(st["source"]),
                ]
                for st in fa["strips"]
            ],
            left=(0, 1, 7),
        )
        + "<p class='note'>At these Reynolds numbers drag is no longer quadratic with the "
        "high-Re coefficients used here; Stokes-Oseen drag would be several times larger, "
        "which still leaves k orders of magnitude below the rig rules. zero_damping bounds "
        "the case from below.</p>"
    )

