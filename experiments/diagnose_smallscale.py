"""`flighttrain diagnose` on the bundled data `data/imu/smallscale/`, against its truth.

The data are SYNTHETIC (`experiments/make_reference_data.py`); what they were made with
is in `data/imu/smallscale_truth.toml`, outside the folder: this script reads it only
to score the diagnosis, which sees the folder alone. One diagnosis with up to
``--max-effects`` effects (default 4; the CLI's default of 2 is its first two rounds:
greedy selection makes them identical) is run, and for every hidden effect the script
says whether it was selected, in which round and with what held-out test statistic, or
where it stood when it was not.

    python experiments/diagnose_smallscale.py   # experiments/results/diagnose_smallscale.{md,json,png}
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "experiments" / "results"
DATA = ROOT / "data" / "imu" / "smallscale"
TRUTH = ROOT / "data" / "imu" / "smallscale_truth.toml"

# the manifest declares the quad's recorder low-pass: the base model includes it, so it is
# not an effect to find
DECLARED = {"sensor_lowpass"}


def find_rows(result: dict, name: str) -> list[dict]:
    """The candidate ``name``'s row in every round: (round, rank, z by scheme, passes)."""
    rows = []
    for rd in result["rounds"]:
        for e in rd["ranking"]:
            if e["effect"] == name:
                rows.append(
                    dict(
                        round=rd["round"],
                        reference=" + ".join(rd["reference"]),
                        rank=e["rank"],
                        z={k: v["z"] for k, v in e["heldout"].items()},
                        passes=e["passes"],
                        shrink=e["shrink_fraction"],
                        gap=(e["gap_before"], e["gap_after"]),
                        params={k: v for k, v in e["params"].items() if "value" in v},
                        winner=rd["winner"],
                    )
                )
    return rows


def verdict_lines(result: dict, truth: dict) -> tuple[list[str], dict]:
    hidden = [n for n in truth["effects"] if n not in DECLARED]
    lines, summary = [], {}
    for name in hidden:
        rows = find_rows(result, name)
        sel = name in result["selected"]
        summary[name] = dict(found=sel, rows=rows)
        if sel:
            r = next(r for r in rows if r["winner"] == name)
            z = "/".join(f"{v:.1f}" for v in r["z"].values())
            p = ", ".join(f"{k}={v['value']:.3g}" for k, v in r["params"].items())
            lines.append(
                f"- **{name}: found** (round {r['round']} winner against {r['reference']}, "
                f"held-out z {z}, gap {r['gap'][0]:.3f} -> {r['gap'][1]:.3f}, shrink "
                f"{r['shrink']:.0%}; " + (f"fitted {p}; " if p else "")
                + f"truth {truth['effects'][name]})"
            )
        else:
            where = "; ".join(
                f"round {r['round']}: rank {r['rank']}, z "
                + "/".join(f"{v:.1f}" for v in r["z"].values())
                + (" (passes, not the winner)" if r["passes"] else " (fails)")
                for r in rows
            )
            lines.append(f"- **{name}: NOT found** ({where})")
    extra = [n for n in result["selected"] if n not in hidden]
    for name in extra:
        lines.append(f"- **{name}: selected, not in the truth** (a false addition)")
    summary["false_additions"] = extra
    return lines, summary


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-effects", type=int, default=4)
    ap.add_argument("--results", type=Path, default=RESULTS)
    args = ap.parse_args(argv)

    from flighttrain import diagnose as diag
    from flighttrain.imu import load_folder

    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    from experiments.blind_registered import method_commit, method_tree

    commit, tree = method_commit(), method_tree()
    truth = tomllib.loads(TRUTH.read_text(encoding="utf-8"))
    t0 = time.perf_counter()
    diagnosis = diag.diagnose(load_folder(DATA), max_effects=args.max_effects)
    wall = time.perf_counter() - t0
    result = diagnosis.to_json()
    lines, summary = verdict_lines(result, truth)
    hidden = [n for n in truth["effects"] if n not in DECLARED]
    found = [n for n in hidden if summary[n]["found"]]
    head = [
        "# `flighttrain diagnose` on the bundled data `data/imu/smallscale/`",
        "",
        "The data are SYNTHETIC (18 runs: quad and single rope, 4/10/20 rpm, three trials; "
        f"made by `{truth['generator']}`, seed {truth['seed']}, models in "
        f"`{truth['generator_models']}`). What they were made with is in "
        "`data/imu/smallscale_truth.toml` (outside the folder; the tool did not read it): "
        + ", ".join(
            f"{s} k = {v['rayleigh_k']:g}, factor {v['torque_factor']:g}"
            for s, v in truth["suspension"].items()
        )
        + f"; hidden effects {', '.join(hidden)}, plus the quad's declared 3 Hz recorder "
        "low-pass (part of the base model, not something to find).",
        "",
        f"Command: `python experiments/diagnose_smallscale.py --max-effects "
        f"{args.max_effects}` at commit {commit} (`src/` tree {tree[:12]}; wall time "
        f"{wall:.0f} s on this machine). The CLI's default "
        "(`flighttrain diagnose data/imu/smallscale`, two effects) is rounds 1 and 2 below.",
        "",
        f"## Does it find the effects the data was made with? {len(found)} of {len(hidden)}",
        "",
        *lines,
        "",
        "Selected model: base + " + " + ".join(result["selected"])
        + f"; held-out gap (noise units) {result['how_far']['before']['gap']:.3f} -> "
        f"{result['how_far']['after']['gap']:.3f} (shrink "
        f"{result['how_far']['shrink_fraction']:.0%}).",
        "",
        "---",
        "",
        "The diagnosis report as `flighttrain diagnose` writes it (`diagnosis.md`):",
        "",
    ]
    body = diag.markdown(result).split("\n", 1)[1]  # without its title
    args.results.mkdir(parents=True, exist_ok=True)
    (args.results / "diagnose_smallscale.md").write_text(
        "\n".join(head) + body, encoding="utf-8"
    )
    (args.results / "diagnose_smallscale.json").write_text(
        json.dumps(
            dict(
                command=f"python experiments/diagnose_smallscale.py --max-effects {args.max_effects}",
                commit=commit,
                method_tree=tree,
                wall_s=wall,
                hidden=hidden,
                found=found,
                summary=summary,
                selected=result["selected"],
                how_far=result["how_far"],
            ),
            indent=1,
            default=float,
        ),
        encoding="utf-8",
    )
    diag.figure(diagnosis, args.results / "diagnose_smallscale.png")
    print("\n".join(lines))
    print(f"wrote {args.results}/diagnose_smallscale.{{md,json,png}} ({wall:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
