"""Collect `flighttrain design` runs into experiments/results/design.md.

Usage: python experiments/design_table.py RUN_DIR [RUN_DIR ...] --out experiments/results
Each RUN_DIR holds a design.json (and design.png) written by `flighttrain design`; a file
RUN_DIR/command.txt, if present, holds the exact command and its wall time. The table is
system x scenario x profile: duration, peak torque, start/stop ring-down P-P nominal
(nonlinear) and worst over the spread (linear), ratio to the trapezoid.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path


def _g(x, digits=3) -> str:
    if x is None:
        return "-"
    return f"{x:.{digits}g}"


def table(runs: list[Path]) -> str:
    lines = [
        "| system | scenario | design | profile | duration (s) | extra (s) | peak torque (N m) "
        "| start P-P (deg) | stop P-P (deg) | ratio start | ratio stop | worst start P-P "
        "spread (deg) | worst stop P-P spread (deg) | ratio spread (worst/worst) "
        "| min pointwise ratio |",
        "|" + "---|" * 15,
    ]
    for run in runs:
        d = json.loads((run / "design.json").read_text())
        kind = f"robust ({d['spread']['draws']} draws)" if d["spread"] else "nominal"
        for name, p in d["profiles"].items():
            sr = (None if p["spread_ratio_start"] is None
                  else min(p["spread_ratio_start"], p["spread_ratio_stop"]))
            lines.append("| " + " | ".join([
                d["system"], d["scenario"], kind, f"**{name}**" if name == "designed" else name,
                _g(p["duration_s"], 6), _g(p["extra_s"]), _g(p["peak_torque_nm"]),
                _g(p["nominal_start_pp_deg"]), _g(p["nominal_stop_pp_deg"]),
                _g(p["ratio_start"]), _g(p["ratio_stop"]),
                _g(p["spread_start_pp_deg"]), _g(p["spread_stop_pp_deg"]), _g(sr),
                _g(p["spread_min_pointwise_ratio"]),
            ]) + " |")
    return "\n".join(lines)


def pareto(runs: list[Path]) -> str:
    out = []
    for run in runs:
        d = json.loads((run / "design.json").read_text())
        if not d.get("pareto"):
            continue
        out.append(f"\n### Pareto front: {d['system']} / {d['scenario']} "
                   f"(robust, {d['spread']['draws']} draws; worst over the 41 x 5 spread grid, worst of start and stop)\n")
        out.append("| extra time (s) | extra / period | worst ring-down P-P (deg) "
                   "| trapezoid's worst / this | within budget | |")
        out.append("|---|---|---|---|---|---|")
        for p in d["pareto"]:
            out.append(f"| {p['extra_s']:.3g} | {p['extra_periods']:.3g} | {p['worst_pp_deg']:.3g} "
                       f"| {p['ratio_to_trapezoid']:.3g} | {'yes' if p['within_budget'] else 'no'} "
                       f"| {'**one extra period**' if p['one_period'] else ''} |")
    return "\n".join(out)


def commands(runs: list[Path]) -> str:
    out = []
    for run in runs:
        d = json.loads((run / "design.json").read_text())
        cmd = (run / "command.txt").read_text().strip() if (run / "command.txt").exists() else ""
        t = d["targets"]
        tgt = f"nominal {t['nominal_ratio']:.3g}x ({'met' if t['nominal_met'] else 'NOT met'})"
        if "robust_met" in t:
            tgt += (f"; spread worst/worst {t['spread_ratio']:.3g}x, pointwise min "
                    f"{t['spread_min_pointwise_ratio']:.3g}x "
                    f"({'met' if t['robust_met'] else 'NOT met'} at 20x)")
        out.append(f"- `{cmd}`: library wall time {d['wall_time_s']:.0f} s; {tgt}")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, default=Path("experiments/results"))
    args = ap.parse_args()
    copies = args.out / "design"
    copies.mkdir(parents=True, exist_ok=True)
    for run in args.runs:
        for f in ("design.json", "design.png", "command.txt"):
            if (run / f).exists():
                shutil.copy(run / f, copies / f"{run.name}_{f}")
    text = (Path(__file__).with_name("design_header.md").read_text()
            + "\n## Runs\n\n" + commands(args.runs) + "\n\n## Table\n\n" + table(args.runs)
            + "\n" + pareto(args.runs) + "\n")
    (args.out / "design.md").write_text(text)


if __name__ == "__main__":
    main()
