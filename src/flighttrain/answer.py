"""The SPB2 answer: the envelope over transfer rules, torque variants and the budget.

Works on the summaries of `flighttrain.uncertainty.propagate` (as cleaned for
``report.json``): per scenario and rule, ``torque_variants[name]`` holds the P-P under
each torque-transfer assumption with its ``worst_pp_deg`` (max of the start P-P and the
stop-phase envelope, per draw) and ``margin_factor`` (0.1 deg over its upper 90% bound).

**The budget** (thesis section 5.2): the telescope's own motion is added to a measured
float-altitude pitch motion of about 0.06 deg (the thesis's reference [28], a 30 km
flight): the thesis added 0.008 deg (its Table 5.4 stop P-P) and concluded
0.068 deg < 0.1 deg. `budget` does the same with a prediction, as a linear sum and as a
root sum of squares (independent motions), with the margin of each.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

from .constants import THRESHOLD_DEG

#: thesis section 5.2: measured float-altitude pitch motion (its reference [28])
FLOAT_PITCH_DEG = 0.06
#: the thesis's own telescope term in the section 5.2 budget (Table 5.4, pm6 stop P-P)
THESIS_TELESCOPE_DEG = 0.008
CALIBRATED = "calibrated"


def budget(telescope_deg: float, float_pitch_deg: float = FLOAT_PITCH_DEG) -> dict:
    """Section 5.2's budget: ``telescope + float`` (linear) and ``sqrt(t^2 + f^2)`` (RSS),
    each with its margin to 0.1 deg as a difference (deg) and a factor."""
    lin = telescope_deg + float_pitch_deg
    rss = math.hypot(telescope_deg, float_pitch_deg)
    return dict(
        telescope_deg=telescope_deg,
        float_pitch_deg=float_pitch_deg,
        linear_sum_deg=lin,
        rss_deg=rss,
        margin_linear_deg=THRESHOLD_DEG - lin,
        margin_rss_deg=THRESHOLD_DEG - rss,
        margin_linear_factor=THRESHOLD_DEG / lin,
        margin_rss_factor=THRESHOLD_DEG / rss,
        within_linear=lin < THRESHOLD_DEG,
        within_rss=rss < THRESHOLD_DEG,
    )


def worst_case(spb2: Mapping, rules: Sequence[str], variant: str = CALIBRATED) -> dict:
    """The largest upper 90% bound of ``worst_pp_deg`` over scenarios and rules under one
    torque variant, and which scenario and rule set it."""
    best = None
    for sc, by_rule in spb2.items():
        for r in rules:
            tv = by_rule.get(r, {}).get("torque_variants", {}).get(variant)
            if tv is None:
                continue
            hi = tv["worst_pp_deg"]["hi90"]
            if best is None or hi > best["hi90_deg"]:
                best = dict(
                    hi90_deg=hi,
                    median_deg=tv["worst_pp_deg"]["median"],
                    scenario=sc,
                    rule=r,
                    p_exceed_0p1deg=tv["p_pp_envelope_exceed_0p1deg"],
                    threshold_deg=THRESHOLD_DEG,
                    margin_factor=tv["margin_factor"],
                )
    if best is None:
        return {}
    best["max_p_exceed_0p1deg"] = max(
        by_rule[r]["torque_variants"][variant]["p_pp_envelope_exceed_0p1deg"]
        for by_rule in spb2.values()
        for r in rules
        if variant in by_rule.get(r, {}).get("torque_variants", {})
    )
    best["budget"] = budget(best["hi90_deg"])
    return best


def verdict(hi90_deg: float, p_exceed: float) -> str:
    """``No`` (every draw and the 90% bound below 0.1 deg), ``Yes, more likely than
    not`` (P >= 0.5) or ``Possibly``."""
    if p_exceed == 0 and hi90_deg < THRESHOLD_DEG:
        return "No"
    if p_exceed >= 0.5:
        return "Yes, more likely than not"
    return "Possibly"


def answer_rows(sources: Sequence[Mapping], rules: Sequence[str]) -> list[dict]:
    """One row per scenario x rule x calibration source x torque variant: median and 90%
    interval of the start P-P and of the stop-phase envelope, P(max > 0.1 deg), margin."""
    rows = []
    for src in sources:
        for sc, by_rule in src["spb2"].items():
            for r in rules:
                s = by_rule[r]
                for name, tv in s.get("torque_variants", {}).items():
                    rows.append(
                        dict(
                            scenario=sc,
                            rule=r,
                            source=src["id"],
                            source_label=src["label"],
                            torque_variant=name,
                            k_spb2=s["k_spb2"],
                            torque_factor=tv["torque_factor"],
                            start_pp_deg=tv["start_pp_deg"],
                            stop_pp_envelope_deg=tv["stop_pp_envelope_deg"],
                            p_exceed_0p1deg=tv["p_pp_envelope_exceed_0p1deg"],
                            threshold_deg=THRESHOLD_DEG,
                            margin_factor=tv["margin_factor"],
                        )
                    )
    return rows


def variant_margins(spb2: Mapping, rules: Sequence[str]) -> dict:
    """Per torque variant: the worst case over scenarios and rules (`worst_case`)."""
    names = []
    for by_rule in spb2.values():
        for r in rules:
            for n in by_rule.get(r, {}).get("torque_variants", {}):
                if n not in names:
                    names.append(n)
    return {n: worst_case(spb2, rules, n) for n in names}


def settle_rows(spb2: Mapping, rules: Sequence[str], horizon_s: float = 1e6) -> list[dict]:
    """Settle time to 10% of the budget (0.01 deg) per scenario and rule (s and hours),
    at the worst stop phase where computed (``settle_time_worst_phase_s``), else at the
    nominal timing; ``settles`` False where it exceeds ``horizon_s``."""
    rows = []
    for sc, by_rule in spb2.items():
        for r in rules:
            st = by_rule[r].get("settle_time_worst_phase_s", by_rule[r]["settle_time_abs_s"])
            rows.append(
                dict(
                    scenario=sc,
                    rule=r,
                    settle_s=st,
                    settle_h={k: v / 3600.0 for k, v in st.items()},
                    settles=st["hi90"] < horizon_s,
                )
            )
    return rows


def build_answer(primary: Mapping, sources: Sequence[Mapping], rules: Sequence[str]) -> dict:
    """The page's answer from the primary source: the envelope over all rules (and the
    rule that sets it), the margin under every torque variant, the section 5.2 budget;
    plus the worst case over every source and variant."""
    spb2 = primary["spb2"]
    main = worst_case(spb2, rules, CALIBRATED)
    by_variant = variant_margins(spb2, rules)
    overall = None
    for src in sources:
        for name, w in variant_margins(src["spb2"], rules).items():
            if w and (overall is None or w["hi90_deg"] > overall["hi90_deg"]):
                overall = dict(w, source=src["id"], torque_variant=name)
    return dict(
        source=primary["id"],
        source_label=primary["label"],
        verdict=verdict(main["hi90_deg"], main["max_p_exceed_0p1deg"]),
        envelope=main,
        set_by_rule=main["rule"],
        set_by_scenario=main["scenario"],
        torque_variants=by_variant,
        worst_over_everything=overall,
        thesis_budget=budget(THESIS_TELESCOPE_DEG),
        settle=settle_rows(spb2, rules),
    )
