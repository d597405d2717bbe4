"""The findings the page states: the bottom line, finding 3 (thesis model against the
exact model), the assumptions and their effect, the worst-phase settle time."""

from __future__ import annotations

import numpy as np

from .. import uncertainty as unc
from .serialize import SCENARIOS, SUMMARY_KEYS, THRESHOLD_DEG


def worst_phase_settle(spb2_json, mode, rules, threshold_deg=None) -> None:
    r"""Add ``settle_time_worst_phase_s`` per scenario and rule: the time for a swing of
    half the stop-phase envelope to decay below 10% of the budget at the dominant pitch
    mode's rate, $t = \ln(A/\theta_\mathrm{thr}) / (\zeta\omega)$ with $\zeta$ at the
    rule's median k (an estimate: one mode, the envelope's median/lo90/hi90 as $A$; the
    nominal timing's ``settle_time_abs_s`` can be 0 where the stop happens to cancel the
    start's swing)."""
    from ..sweep import DEFAULT_SETTLE_DEG

    thr = DEFAULT_SETTLE_DEG if threshold_deg is None else threshold_deg
    for by_rule in spb2_json.values():
        for r in rules:
            s = by_rule[r]
            rate = float(mode.zeta(s["k_spb2"]["median"])) * mode.omega
            s["settle_time_worst_phase_s"] = {
                q: (max(0.0, float(np.log(s["stop_pp_envelope_deg"][q] / 2 / thr))) / rate)
                for q in SUMMARY_KEYS
            }


def finding3(spb2, struct) -> dict:
    """Thesis model against the exact model, with the calibrated uncertainty (``struct``:
    the structural summaries per scenario by `uncertainty.Variant` key)."""
    out = {}
    for sc in SCENARIOS:
        exact = spb2[sc]["same_k"]
        thesis = struct[sc].get(unc.THESIS_CALIBRATED)
        un_e = struct[sc][unc.UNCALIBRATED_EXACT]
        un_t = struct[sc][unc.UNCALIBRATED_THESIS]
        out[sc] = dict(
            exact_calibrated_start_pp_deg=exact["start_pp_deg"],
            thesis_calibrated_start_pp_deg=thesis["start_pp_deg"] if thesis else None,
            exact_uncalibrated_start_pp_deg=un_e["start_pp_deg"]["median"],
            thesis_uncalibrated_start_pp_deg=un_t["start_pp_deg"]["median"],
            exact_uncalibrated_stop_pp_deg=un_e["stop_pp_deg"]["median"],
            thesis_uncalibrated_stop_pp_deg=un_t["stop_pp_deg"]["median"],
            ratio_start_exact_over_thesis=un_e["start_pp_deg"]["median"]
            / un_t["start_pp_deg"]["median"],
            table54_start_deg=0.004,
            table54_stop_deg={"pm6": 0.008, "p6m90": 0.005}[sc],
        )
    return out


def answer(spb2, struct, rules) -> dict:
    """The bottom line over rules and scenarios (the stop P-P as its phase envelope
    where computed) and over the structural variants (nominal timing)."""
    has_env = "stop_pp_envelope_deg" in spb2[SCENARIOS[0]][rules[0]]
    stop_key = "stop_pp_envelope_deg" if has_env else "stop_pp_deg"
    worst = max(spb2[sc][r][stop_key]["hi90"] for sc in SCENARIOS for r in rules)
    worst_start = max(spb2[sc][r]["start_pp_deg"]["hi90"] for sc in SCENARIOS for r in rules)
    p = max(spb2[sc][r]["p_exceed_0p1deg"] for sc in SCENARIOS for r in rules)
    p_key = "p_pp_envelope_exceed_0p1deg" if stop_key != "stop_pp_deg" else "p_pp_exceed_0p1deg"
    p_pp = max(spb2[sc][r][p_key] for sc in SCENARIOS for r in rules)
    worst_struct = max(v["stop_pp_deg"]["hi90"] for sc in SCENARIOS for v in struct[sc].values())
    worst_struct_start = max(
        v["start_pp_deg"]["hi90"] for sc in SCENARIOS for v in struct[sc].values()
    )
    hi = max(worst, worst_start)
    if p == 0 and p_pp == 0 and hi < THRESHOLD_DEG:
        verdict = "No"
    elif p >= 0.5 or p_pp >= 0.5:
        verdict = "Yes, more likely than not"
    else:
        verdict = "Possibly"
    return dict(
        verdict=verdict,
        max_hi90_pp_deg=max(worst, worst_start),
        max_p_exceed_0p1deg=p,
        max_p_pp_exceed_0p1deg=p_pp,
        threshold_deg=THRESHOLD_DEG,
        max_hi90_pp_structural_deg=max(worst_struct, worst_struct_start),
        margin_factor=THRESHOLD_DEG / max(worst, worst_start),
    )


def assumptions(spb2, struct, variants, checks, diag, susp, rules) -> list[dict]:
    """The assumptions behind the answer and their effect on it (pm6): those of the model
    and its transfer, then those of the method (``struct``: the structural summaries per
    scenario by key, ``variants`` the `uncertainty.Variant`s by key)."""
    return (_model_assumptions(spb2, struct, variants, susp, rules)
            + _method_assumptions(struct, checks, diag))


def _med(sc, key, src):
    return src[key]["median"]


def _model_assumptions(spb2, struct, variants, susp, rules) -> list[dict]:
    """The transfer rule, the torque factor, the suspension, the exact model."""
    med = _med
    sc = "pm6"
    base = spb2[sc]["same_k"]
    rows = []
    stops = {r: spb2[sc][r]["stop_pp_deg"]["median"] for r in rules}
    rows.append(
        dict(
            assumption="damping transfer rule (same_k: the thesis's; same_zeta; inertia_scaled)",
            effect=f"pm6 stop P-P median {min(stops.values()):.4f} to "
            f"{max(stops.values()):.4f} deg "
            "across rules; start P-P is set by the torque and barely changes",
            values=stops,
        )
    )
    nf = struct[sc][unc.NOMINAL_TORQUE]
    rows.append(
        dict(
            assumption="the rig's torque factor carries over to SPB2's Euler-equation torques",
            effect=f"with the nominal torque (f = 1) the pm6 start P-P is "
            f"{med(sc, 'start_pp_deg', nf):.4f} deg instead of {med(sc, 'start_pp_deg', base):.4f}"
            " (P-P is proportional to the torque)",
            values=dict(
                nominal=med(sc, "start_pp_deg", nf), calibrated=med(sc, "start_pp_deg", base)
            ),
        )
    )
    others = [k for k in struct[sc] if variants[k].calibration.suspension != susp]
    if others:
        vals = {variants[k].label: struct[sc][k]["start_pp_deg"]["median"] for k in others}
        rows.append(
            dict(
                assumption=f"the {susp} rope's calibration transfers (its four ropes are the "
                "analogue "
                "of SPB2's four cables)",
                effect="with the other suspension's calibration the pm6 start P-P median is "
                + ", ".join(f"{v:.4f}" for v in sorted(set(vals.values())))
                + f" deg against {med(sc, 'start_pp_deg', base):.4f}",
                values=vals,
            )
        )
    th = struct[sc].get(unc.THESIS_CALIBRATED)
    un_t = struct[sc][unc.UNCALIBRATED_THESIS]
    un_e = struct[sc][unc.UNCALIBRATED_EXACT]
    rows.append(
        dict(
            assumption="the exact rigid-body model, torque about the payload's pitch axis (not the "
            "thesis's Listing A.1 energy and Listing A.3 torque order)",
            effect=f"thesis model: start P-P {med(sc, 'start_pp_deg', un_t):.4f} deg at k = 9, "
            "f = 1 "
            f"(Table 5.4: 0.004) against {med(sc, 'start_pp_deg', un_e):.4f} in the exact model, "
            f"{med(sc, 'start_pp_deg', un_e) / med(sc, 'start_pp_deg', un_t):.1f}x; calibrated: "
            f"{med(sc, 'start_pp_deg', th):.4f} against {med(sc, 'start_pp_deg', base):.4f}",
            values=dict(thesis=med(sc, "start_pp_deg", un_t), exact=med(sc, "start_pp_deg", un_e)),
        )
    )
    return rows


def _method_assumptions(struct, checks, diag) -> list[dict]:
    """The linear fast path, no unmodelled effect, the torque, rest before the move."""
    med = _med
    sc = "pm6"
    rows = []
    chk = max((c["max_rel_diff"] for c in checks.values()), default=None)
    rows.append(
        dict(
            assumption="the linear fast path for the parameter draws",
            effect=(
                "largest P-P difference from the nonlinear solve on the checked draws: "
                f"{chk:.1e} (allowed: 1e-2)"
            )
            if chk is not None
            else "not checked in this run",
            values=dict(max_rel_diff=chk),
        )
    )
    if unc.DIAGNOSED in struct[sc]:
        d = struct[sc][unc.DIAGNOSED]
        rows.append(
            dict(
                assumption="no unmodelled effect in the calibration",
                effect=f"refitted with the diagnosed effect: pm6 start P-P "
                f"{med(sc, 'start_pp_deg', d):.4f} deg",
                values=dict(diagnosed=med(sc, "start_pp_deg", d)),
            )
        )
    else:
        rows.append(
            dict(
                assumption="no unmodelled effect in the calibration",
                effect=diag.get(
                    "note", "the diagnosis gives no refitted calibration; not propagated"
                ),
                values={},
            )
        )
    rows.append(
        dict(
            assumption="Table 5.1's torque: Euler's equation (eq. 3.10) with the acceleration "
            "'motor speed over 1 s' for 0.5 s, a pure torque on the payload",
            effect="not varied here; P-P scales with it (the section 5.1 sweep shows the torque's "
            "effect through the telescope's mass and speed)",
            values={},
        )
    )
    rows.append(
        dict(
            assumption="the gondola is at rest before the move (as the thesis assumes)",
            effect="residual motion adds or subtracts at the stop depending on its phase; the stop "
            "P-P here is at the nominal timing",
            values={},
        )
    )
    return rows

