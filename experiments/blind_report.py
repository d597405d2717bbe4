"""The page and figure of `blind_registered.json` (experiments/blind_registered.py):
confusion matrices per family, the detection-limit table ("what this rig can and cannot
see") and the detection curves."""

from __future__ import annotations

from pathlib import Path


def _pct(v) -> str:
    return "-" if v is None else f"{v:.0%}"


def _num(v) -> str:
    return "not reached" if v is None else f"{v:.3g}"


def largest_physical(doc: dict, effect: str) -> float | None:
    """The largest magnitude (noise units) among ``effect``'s scored headline sets (drawn
    in the registered physical range); None without such sets."""
    phys = [
        r["magnitude_noise"]
        for r in doc["sets"]
        if r["truth"] == effect and r["part"] == "headline" and r.get("verdict") is not None
    ]
    return max(phys) if phys else None


def limit_rows(doc: dict, reg) -> list[str]:
    """One table row per effect: mag50/mag90, the largest headline (physical) magnitude,
    and how many times the trials (noise / sqrt(n)) would bring mag90 into that range
    (`flighttrain.report.detection.EffectLimit.trials_factor`, the report page's rule)."""
    from flighttrain.report.detection import EffectLimit

    rows = []
    for eff, d in doc["detection_limits"].items():
        lim = EffectLimit(eff, d["mag50_noise"], d["mag90_noise"], d["n_sets"],
                          d["below_tested"], largest_physical(doc, eff) or None)
        factor = lim.trials_factor()
        trials = "-" if factor is None else ("in view" if factor == 1 else f"x{factor}")
        flag = " (censored below)" if d["below_tested"] else ""
        top = lim.largest_physical_noise
        rows.append(
            f"| {eff} | {_num(d['mag50_noise'])}{flag} | {_num(d['mag90_noise'])} | "
            f"{'-' if top is None else f'{top:.3g}'} | {trials} | {d['n_sets']} |"
        )
    return rows


def _excluded(doc: dict) -> str:
    """The sets not scored and the refused ones, in words."""
    reasons: dict[str, int] = {}
    for r in doc["sets"]:
        if r.get("dropped"):
            why = str(r.get("drop_reason", "size off its level")).split(":")[0].split(" (")[0]
            reasons[why] = reasons.get(why, 0) + 1
    dropped = ", ".join(f"{n} {why}" for why, n in sorted(reasons.items())) or "none"
    refused = sum(r.get("verdict") == "refused" for r in doc["sets"])
    return (
        f"{doc['n_sets']} sets scored; dropped (not scored): {dropped}; refused by the "
        f"method (scored as `refused`: never top-1, not a wrong name): {refused}"
    )


def markdown(doc: dict, reg) -> str:
    kind = "DEV SMOKE (dev seed, not a result)" if doc["dev"] else "registered"
    lines = [
        f"# Blind benchmark of `flighttrain diagnose`: {kind}",
        "",
        f"SYNTHETIC sets from `{doc['registry']}` (sha256 {doc['registry_sha256'][:12]}), master "
        f"seed {doc['master_seed']}; method commit `{doc['commit']}` (src tree "
        f"`{str(doc.get('method_tree'))[:12]}`); command `{doc['command']}`. "
        f"{_excluded(doc)}; {doc['resumed_sets']} resumed; wall time of the last invocation "
        + ("not recorded." if doc["wall_s"] is None else f"{doc['wall_s'] / 60:.1f} min."),
        "",
        "## Per family (headline sets: magnitudes in the physical range)",
        "",
        "| family | sets | top-1 above limit | wrong name above limit | false effect on none | "
        "not wrong below limit |",
        "|---|---|---|---|---|---|",
    ]
    for f, s in doc["families"].items():
        lines.append(
            f"| {f} | {s['n_sets']} | {_pct(s['top1_above_limit'])} ({s['n_above_limit']}) | "
            f"{_pct(s['wrong_name_above_limit'])} | {_pct(s['false_effect_rate_none'])} | "
            f"{_pct(s['none_below_limit'])} ({s['n_below_limit']}) |"
        )
    for f, s in doc["families"].items():
        cols = [c for c in next(iter(s["confusion"].values()))]
        lines += [
            "",
            f"### Confusion matrix, family {f} (rows: hidden, columns: verdict)",
            "",
            "| hidden \\ verdict | " + " | ".join(cols) + " |",
            "|---|" + "---|" * len(cols),
        ]
        for t, row in s["confusion"].items():
            lines.append(f"| {t} | " + " | ".join(str(row.get(c, 0)) for c in cols) + " |")
    lines += [
        "",
        "## What this rig can and cannot see (detection limits, all families pooled)",
        "",
        "Magnitude: the effect's largest change of the noise-free 20 rpm "
        f"{reg.noise_reference}-rope record in noise rms. Trials: how many times more trials "
        "(noise falling as 1/sqrt(n)) bring the largest physical magnitude to mag90.",
        "",
        "| effect | mag50 | mag90 | largest physical | trials to see it | sets |",
        "|---|---|---|---|---|---|",
        *limit_rows(doc, reg),
        "",
        "Curve sets whose magnitude parameter lies outside the registered physical range are "
        "marked `beyond_physical` in the .json; they enter the curves, never the headline.",
    ]
    return "\n".join(lines) + "\n"


def limits_markdown(doc: dict, reg) -> str:
    """``detection_limits.md``: the table alone, with its provenance."""
    head = (
        f"SYNTHETIC registered sets (`{doc['registry']}`, master seed "
        f"{doc['master_seed']}), method commit `{doc['commit']}`, command "
        f"`{doc['command']}`. Magnitude: the effect's largest change of the noise-free "
        f"20 rpm {reg.noise_reference}-rope record in noise rms."
    )
    lines = [
        "# What this rig can and cannot see: detection limits of `flighttrain diagnose`",
        "",
        head,
        "",
        "| effect | mag50 | mag90 | largest physical | trials to see it | sets |",
        "|---|---|---|---|---|---|",
        *limit_rows(doc, reg),
    ]
    return "\n".join(lines) + "\n"


def figure(doc: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5), constrained_layout=True)
    for i, (eff, d) in enumerate(doc["detection_limits"].items()):
        fit = d["fit"]
        ax.plot(fit["magnitude_noise"], fit["p_correct"], "-o", ms=3, color=f"C{i}", label=eff)
    ax.axhline(0.9, color="0.5", ls="--", lw=0.8)
    ax.axhline(0.5, color="0.5", ls=":", lw=0.8)
    ax.set_xscale("log")
    ax.set(
        xlabel="effect magnitude (noise rms)",
        ylabel="P(correct verdict), isotonic fit",
        title=("DEV SMOKE, " if doc["dev"] else "") + "detection curves (SYNTHETIC sets)",
        ylim=(-0.05, 1.05),
    )
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)
