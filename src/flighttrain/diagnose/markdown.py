"""The diagnosis as a markdown report (`markdown`): the verdict, where the gap lies,
which effect (every selection round), how far the gap shrinks."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from .noise_evidence import NOISE_BAND_HI_FRACTION, NOISE_BAND_LO_HZ
from .settings import FOLD_SCHEMES, PHASES
from .types import Diagnosis, to_json


def _fmt(x, spec=".3g"):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return format(x, spec)


def _class_lines(cls: dict | None) -> list[str]:
    """Markdown of a class verdict (`flighttrain.verdict`): members, each one's held-out
    evidence and margin against the winner, and the separating measurement."""
    if not cls or not cls.get("is_class"):
        return []
    out = [
        "",
        f"**Class verdict**: these data cannot tell {', '.join(f'`{m}`' for m in cls['members'])} "
        f"apart ({cls['rule']}); the refit below uses `{cls['members'][0]}`.",
        "",
        "| member | held-out z per scheme | score | margin vs winner (z per scheme) |",
        "|---|---|---|---|",
    ]
    for name in cls["members"]:
        ev = cls["evidence"][name]
        z = ", ".join(f"{s} {v:.2f}" for s, v in ev["z_by_scheme"].items())
        mg = ev.get("margin_vs_winner")
        mz = ", ".join(f"{s} {v['z']:.2f}" for s, v in mg.items()) if mg else "(winner)"
        out.append(f"| `{name}` | {z} | {ev['score']:.1f} | {mz} |")
    out += ["", f"What would separate them: {cls['separating_measurement']}."]
    return out


def _summary_lines(result: dict) -> list[str]:
    """The title, the verdict (and its class), the held-out gap before and after, the data
    and the base model's parameters."""
    lines = ["# Sim-to-real gap diagnosis", ""]
    sel = result["selected"]
    if sel:
        lines.append(
            f"**Verdict: `{result['verdict']}`**"
            + (
                f", then {', '.join(f'`{n}`' for n in sel[1:])} (greedy forward selection)"
                if len(sel) > 1
                else ""
            )
        )
    else:
        lines.append(
            "**Verdict: `none`**: no candidate beats the base model by more than the noise "
            "can explain."
        )
    lines += _class_lines(result.get("verdict_class"))
    hf = result["how_far"]
    lines += [
        "",
        f"Held-out gap (excess of the residual over the noise, sqrt(chi2/N - 1), noise units): "
        f"base {hf['before']['gap']:.3f} -> {' + '.join(hf['model'])} {hf['after']['gap']:.3f} "
        f"(shrink {hf['shrink_fraction']:.0%}); raw rms {hf['before']['rms_deg']:.4f} -> "
        f"{hf['after']['rms_deg']:.4f} deg.",
        "",
    ]
    d = result["data"]
    lines += [
        f"Data: `{d['folder']}`, {d['n_runs']} runs, averaged in bins of "
        f"{d['bin_samples']} samples "
        f"({d['n_samples_binned']} binned samples). Candidates: {', '.join(d['candidates'])}.",
        "",
    ]
    lines += [
        "Base model (calibrated): "
        + ", ".join(
            f"{n} = {p['value']:.4g}"
            + (f" ± {p['stderr_white']:.2g}" if p.get("stderr_white") else "")
            for n, p in result["base"]["parameters"].items()
        )
        + " (white-noise Gauss-Newton errors).",
        "",
    ]
    return lines


def _gap_tables(w: dict) -> list[str]:
    """The base model's gap per suspension and phase, and per suspension and motor speed."""
    lines: list[str] = []
    lines += [
        "## Where the gap lies (calibrated base model, in-sample)",
        "",
        "Gap per phase (noise units), its share of the excess chi2 and its z against the noise:",
        "",
        "| suspension | " + " | ".join(PHASES) + " | all |",
        "|---|" + "---|" * (len(PHASES) + 1),
    ]
    for s, tab in w["by_suspension"].items():
        cells = [
            f"{tab['phases'][p]['gap']:.3f} ({tab['phases'][p].get('share_of_excess', 0):.0%}, "
            f"z {tab['phases'][p].get('z', 0):.0f})"
            for p in PHASES
        ]
        lines.append(f"| {s} | " + " | ".join(cells) + f" | {tab['gap']:.3f} |")
    lines += [
        "",
        "Gap per suspension and motor speed:",
        "",
        "| group | gap | rms (deg) | " + " | ".join(PHASES) + " |",
        "|---|---|---|" + "---|" * len(PHASES),
    ]
    for g, v in w["by_group"].items():
        lines.append(
            f"| {g} | {v['gap']:.3f} | {v['rms_deg']:.4f} | "
            + " | ".join(f"{v['phases'][p]:.3f}" for p in PHASES)
            + " |"
        )
    return lines


def _band_feature_tables(w: dict) -> list[str]:
    """The residual power per band, the pooled features and the fitted motor-time shifts."""
    lines: list[str] = []
    lines += [
        "",
        "Residual power over the noise floor (measured before motor-on), per band:",
        "",
        "| suspension | band | f (Hz) | power / floor | z |",
        "|---|---|---|---|---|",
    ]
    for s, bands in w["bands"].items():
        for name, b in bands.items():
            lines.append(
                f"| {s} | {name} | {b['f_lo_hz']:.3f}-{b['f_hi_hz']:.3f} | "
                f"{b['power_over_floor']:.2f} | {b['z']:.1f} |"
            )
    lines += [
        "",
        "Features (data minus model unless stated; pooled over runs; z against the noise, "
        "t across runs for P-P):",
        "",
        "| suspension | feature | mean | z or t |",
        "|---|---|---|---|",
    ]
    for s, feats in w["features"]["pooled"].items():
        for k, v in feats.items():
            lines.append(
                f"| {s} | {k} | {v['mean']:.4g} | {v.get('z', v.get('t', float('nan'))):.1f} |"
            )
    if w.get("motor_shifts"):
        lines += [
            "",
            "Fitted motor-time shifts (s): a start delay the stop lacks is a dead zone's "
            "signature:",
            "",
            "| group | on | off | on - off |",
            "|---|---|---|---|",
        ]
        for g, v in w["motor_shifts"].items():
            lines.append(
                f"| {g} | {v['on_s']:+.3f} | {v['off_s']:+.3f} | {v['on_minus_off_s']:+.3f} |"
            )
    return lines


def _carrier_lines(w: dict) -> list[str]:
    """What carries the gap, as a list."""
    lines: list[str] = []
    lines += ["", "**What carries the gap** (z > 3 and, for phases, > 10 % of the excess):", ""]
    for c in w["carriers"]:
        if c["kind"] == "phase":
            lines.append(
                f"- {c['suspension']}: phase *{c['name']}*, gap {c['gap']:.3f}, "
                f"{c['share']:.0%} of the excess (z {c['z']:.0f})"
            )
        elif c["kind"] == "band":
            lines.append(
                f"- {c['suspension']}: band *{c['name']}*, {c['power_over_floor']:.1f} x the "
                f"noise floor (z {c['z']:.0f})"
            )
        else:
            lines.append(
                f"- {c['suspension']}: feature *{c['name']}*, mean {c['mean']:.4g} (z {c['z']:.1f})"
            )
    if not w["carriers"]:
        lines.append("- nothing: the residual is consistent with the noise everywhere")
    lines += [
        "",
        "A level change between before and after the move shows as a gap *before motor-on* "
        "too: the fitted "
        "offset splits the difference.",
        "",
    ]
    return lines


def _recorder_noise_lines(e: dict) -> list[str]:
    """A candidate's held-out recorder-noise evidence (an effect that filters the noise)."""
    rn = e.get("recorder_noise")
    if not rn:
        return []
    return [
        "",
        f"Recorder noise (spectrum of the samples before motor-on, "
        f"{NOISE_BAND_LO_HZ:g} Hz to {NOISE_BAND_HI_FRACTION:g} x Nyquist): "
        f"`{e['effect']}`, held out (each fold's held-out runs at the filter "
        f"fitted on its training runs), Whittle deviance gain "
        + ", ".join(f"{s} {d:.1f}" for s, d in rn["deviance_gain"].items())
        + " ("
        + ", ".join(
            f"{s} {g['fold']} {g['suspension']}: {g['deviance']:.1f}, fraction "
            f"filtered {g['fraction_filtered']:.2f}"
            for s, gs in rn["groups"].items()
            for g in gs
        )
        + "); a roll-off of the noise floor is what a filter in the recording "
        "chain does to the sensor noise.",
    ]


def _round_lines(rd: dict) -> list[str]:
    """One selection round: the ranking table, the recorder-noise evidence, the margin."""
    lines: list[str] = []
    lines += [
        f"### Round {rd['round']}: against {' + '.join(rd['reference'])}",
        "",
        "| rank | effect | held-out dchi2 rpm-out (z) | trial-out (z) | dBIC | "
        "gap before -> after | shrink | P-P err start/stop before -> after (deg) | "
        "parameters | verdict |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for e in rd["ranking"]:
        ho = e["heldout"]
        cells = [
            f"{ho[sch]['delta_chi2']:.0f} ({ho[sch]['z']:.1f})"
            for sch in FOLD_SCHEMES
            if sch in ho
        ]
        params = ", ".join(
            f"{n}={v['value']:.3g}{' (at bound)' if v.get('at_bound') else ''}"
            if "value" in v
            else f"median abs drift {v['median_abs']:.2g} deg/s"
            for n, v in e["params"].items()
        )
        ppb, ppa = e["pp_error_before_deg"], e["pp_error_after_deg"]
        lines.append(
            f"| {e['rank']} | {e['effect']} | "
            + " | ".join(cells)
            + f" | {e['delta_bic']:.0f} | {e['gap_before']:.3f} -> {e['gap_after']:.3f} | "
            f"{e['shrink_fraction']:.0%} | "
            f"{_fmt(ppb['start'], '.4f')}/{_fmt(ppb['stop'], '.4f')} -> "
            f"{_fmt(ppa['start'], '.4f')}/{_fmt(ppa['stop'], '.4f')} | "
            f"{params} | {'**passes**' if e['passes'] else 'fails'} |"
        )
    for e in rd["ranking"]:
        lines += _recorder_noise_lines(e)
    m = rd["margin"]
    if m:
        lines += [
            "",
            f"Winner over runner-up: `{m['winner']}` vs `{m['runner_up']}`, mean held-out chi2 "
            f"difference {m['score_difference']:.1f}; per scheme "
            + ", ".join(f"{k} z {v['z']:.1f}" for k, v in m["by_scheme"].items())
            + ".",
        ]
    lines.append("")
    return lines


def _which_lines(result: dict) -> list[str]:
    """The test and every selection round."""
    lines: list[str] = []
    t = result["test"]
    lines += [
        "## Which effect",
        "",
        f"Test: {t['statistic']}. Rule: {t['rule']}. Held-out refits: "
        f"{t['heldout_refits']}; {t['information_criterion']}.",
        "",
    ]
    for rd in result["rounds"]:
        lines += _round_lines(rd)
    return lines


def _how_far_lines(result: dict) -> list[str]:
    """How far the gap shrinks per phase, the final model's parameters, the wall time
    (when the result has it: a diagnosis.json without ``timing`` has none)."""
    lines: list[str] = []
    hf = result["how_far"]
    lines += [
        "## How far the gap shrinks (held out, pooled over both schemes)",
        "",
        "| phase | gap before | gap after | shrink | rms before (deg) | rms after (deg) |",
        "|---|---|---|---|---|---|",
    ]
    for p in PHASES:
        b, a = hf["before"]["phases"][p], hf["after"]["phases"][p]
        lines.append(
            f"| {p} | {b['gap']:.3f} | {a['gap']:.3f} | {hf['phase_shrink'][p]:.0%} | "
            f"{b['rms_deg']:.4f} | {a['rms_deg']:.4f} |"
        )
    lines.append(
        f"| all | {hf['before']['gap']:.3f} | {hf['after']['gap']:.3f} | "
        f"{hf['shrink_fraction']:.0%} | "
        f"{hf['before']['rms_deg']:.4f} | {hf['after']['rms_deg']:.4f} |"
    )
    fp = result["final"]["parameters"]
    lines += [
        "",
        "Final model parameters: " + ", ".join(f"{n} = {v:.4g}" for n, v in fp.items()),
        "",
    ]
    if result.get("timing"):
        lines += [f"Wall time {result['timing']['total_s']:.0f} s.", ""]
    return lines


def markdown(diagnosis: Diagnosis | Mapping[str, Any]) -> str:
    """The diagnosis (a `Diagnosis`, or the content of a diagnosis.json) as a readable
    markdown report, rendered from its JSON content."""
    result = to_json(diagnosis)
    w = result["where"]
    lines = _summary_lines(result)
    lines += _gap_tables(w) + _band_feature_tables(w) + _carrier_lines(w)
    lines += _which_lines(result) + _how_far_lines(result)
    return "\n".join(lines) + "\n"
