"""The diagnosis's outputs: ``diagnosis.json`` (`to_json`), the markdown report and the
four-panel figure."""

from __future__ import annotations

import math

import numpy as np

from .noise_evidence import NOISE_BAND_HI_FRACTION, NOISE_BAND_LO_HZ
from .settings import FOLD_SCHEMES, PHASES


def to_json(result: dict) -> dict:
    """``result`` without the spectrum arrays (they go to the figure)."""
    out = dict(result)
    w = dict(out["where"])
    w["spectrum"] = {s: dict(mode_freqs_hz=v["mode_freqs_hz"]) for s, v in w["spectrum"].items()}
    out["where"] = w
    return out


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


def markdown(result: dict) -> str:
    """The diagnosis as a readable markdown report."""
    w = result["where"]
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
    # where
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
    # which
    t = result["test"]
    lines += [
        "## Which effect",
        "",
        f"Test: {t['statistic']}. Rule: {t['rule']}. Held-out refits: "
        f"{t['heldout_refits']}; {t['information_criterion']}.",
        "",
    ]
    for rd in result["rounds"]:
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
            rn = e.get("recorder_noise")
            if rn:
                lines += [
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
    # how far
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
        f"Wall time {result['timing']['total_s']:.0f} s.",
        "",
    ]
    return "\n".join(lines) + "\n"


def figure(result: dict, path) -> None:
    """Four panels: gap per phase (base, in-sample), residual spectrum against the noise
    floor, the candidates' held-out z, and the gap before/after the selected model."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w = result["where"]
    fig, axes = plt.subplots(2, 2, figsize=(13, 9), constrained_layout=True)
    ax = axes[0, 0]
    susps = list(w["by_suspension"])
    x = np.arange(len(PHASES))
    for k, s in enumerate(susps):
        vals = [w["by_suspension"][s]["phases"][p]["gap"] for p in PHASES]
        ax.bar(x + (k - (len(susps) - 1) / 2) * 0.38, vals, 0.38, label=s)
    ax.set_xticks(x, [p.replace("_", " ") for p in PHASES])
    ax.set(ylabel="gap, sqrt(chi2/N - 1) (noise units)", title="where: base-model gap per phase")
    ax.legend()
    ax = axes[0, 1]
    for k, s in enumerate(susps):
        sp = w["spectrum"][s]
        f = np.asarray(sp["freqs_hz"])
        sel = f > 0
        ax.loglog(
            f[sel],
            np.asarray(sp["residual_psd"])[sel],
            lw=0.7,
            color=f"C{k}",
            label=f"{s} residual",
        )
        ax.loglog(
            f[sel],
            np.asarray(sp["noise_psd"])[sel],
            lw=1.2,
            ls="--",
            color=f"C{k}",
            label=f"{s} noise floor",
        )
        for fm in sp["mode_freqs_hz"]:
            ax.axvspan(fm * 0.88, fm * 1.12, color=f"C{k}", alpha=0.12)
    ax.set(
        xlabel="frequency (Hz)",
        ylabel="PSD (noise units^2 / Hz)",
        title="where: residual spectrum vs noise floor (bands: pitch modes)",
    )
    ax.legend(fontsize=8)
    ax = axes[1, 0]
    rk = result["rounds"][0]["ranking"] if result["rounds"] else []
    names = [e["effect"] for e in rk]
    y = np.arange(len(names))
    for k, sch in enumerate(FOLD_SCHEMES):
        zs = [e["heldout"][sch]["z"] if sch in e["heldout"] else 0 for e in rk]
        ax.barh(y + (k - 0.5) * 0.38, zs, 0.38, label=sch.replace("_", " "))
    ax.axvline(result["test"]["z_crit"], color="k", ls="--", lw=0.8, label="z_crit")
    ax.set_xscale("symlog", linthresh=3)
    ax.set_yticks(y, names)
    ax.invert_yaxis()
    ax.set(xlabel="held-out z (vs base)", title=f"which: round 1, verdict {result['verdict']}")
    ax.legend(fontsize=8)
    ax = axes[1, 1]
    hf = result["how_far"]
    b = [hf["before"]["phases"][p]["gap"] for p in PHASES] + [hf["before"]["gap"]]
    a = [hf["after"]["phases"][p]["gap"] for p in PHASES] + [hf["after"]["gap"]]
    x = np.arange(len(b))
    ax.bar(x - 0.2, b, 0.4, label="base")
    ax.bar(x + 0.2, a, 0.4, label=" + ".join(hf["model"]))
    ax.set_xticks(x, [p.replace("_", " ") for p in PHASES] + ["all"])
    ax.set(
        ylabel="held-out gap (noise units)", title=f"how far: shrink {hf['shrink_fraction']:.0%}"
    )
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)
