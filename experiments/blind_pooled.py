"""The registered blind benchmark v3 pooled with its registered curve supplement (issue 13).

    python experiments/blind_pooled.py

v3 (`experiments/blind/registry.toml`) dropped 153 curve sets before any diagnosis
(their size missed their level); its supplement
(`experiments/blind/registry_v3_supplement.toml`, its own master seed, fixed before its
run) drew new sets for those cells with the bracket sizing. This script checks that
both runs are complete and that the supplement names v3 as its base, then scores v3's
rows without its dropped curve sets plus every supplement row (a set the supplement
could not size either stays dropped, with the sizes it reached) with v3's registry and
scorer (`blind_registered.finish`): ``experiments/results/blind_registered.{json,md,png}``
and ``detection_limits.{json,md,png}``, the pooled runs described in the JSON's
``runs`` block. The headline sets are v3's alone; the detection limits pool every
effect set of both runs (`blind_scoring.score`). Exit 2 on bad input.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from experiments import blind_registered as br  # noqa: E402
from experiments.blind_registry import RegistryError, load_registry  # noqa: E402

BLIND = ROOT / "experiments" / "blind"


def finished_rows(reg, registry: Path, partial: Path) -> tuple[dict, list[dict]]:
    """The header and the rows (one per planned set) of ``reg``'s finished registered run
    in ``partial`` (`blind_registered.read_partial`: the same registry file and seed), or
    `RegistryError`."""
    want = dict(
        registry_sha256=hashlib.sha256(registry.read_bytes()).hexdigest(),
        master_seed=reg.seeds.registered,
    )
    header, rows = br.read_partial(partial, want, method=False)
    if header is None:
        raise RegistryError(f"{partial}: no partial results")
    if header.get("dev"):
        raise RegistryError(f"{partial}: a dev run, not the registered one")
    by_id = {r["set_id"]: r for r in rows}
    missing = [s["set_id"] for s in br.plan(reg, reg.seeds.registered) if s["set_id"] not in by_id]
    if missing:
        raise RegistryError(f"{partial}: {len(missing)} planned set(s) not run yet")
    return header, list(by_id.values())


def pool(base_rows: list[dict], sup_rows: list[dict]) -> list[dict]:
    """v3's rows less its dropped curve sets, then the supplement's (tagged)."""
    keep = [r for r in base_rows if not (r["part"] == "curve" and r.get("dropped"))]
    return keep + [dict(r, run="supplement") for r in sup_rows]


def _run_block(header: dict, doc_path: Path, reg_path: Path) -> dict:
    last = json.loads(doc_path.read_text()) if doc_path.exists() else {}
    keys = ("commit", "method_tree", "command", "registry_sha256", "master_seed")
    return dict(
        {k: header.get(k) for k in keys},
        registry=str(reg_path.resolve().relative_to(ROOT))
        if reg_path.resolve().is_relative_to(ROOT)
        else str(reg_path),
        n_sets_scored=last.get("n_sets"),
        n_dropped=last.get("n_dropped"),
        wall_s_last_invocation=last.get("wall_s"),
    )


def keep_base(results: Path) -> Path:
    """v3's own results (``blind_registered.*``, ``detection_limits.*``) copied once to
    ``registered_v3/`` before the pooled results replace them; returns that folder."""
    import shutil

    folder = results / "registered_v3"
    current = results / "blind_registered.json"
    if not (folder / "blind_registered.json").exists():
        if not current.exists() or "runs" in json.loads(current.read_text()):
            raise RegistryError(f"{current}: not v3's own results, and {folder} has no copy")
        folder.mkdir(exist_ok=True)
        for stem in ("blind_registered", "detection_limits"):
            for ext in (".json", ".md", ".png"):
                shutil.copy2(results / (stem + ext), folder / (stem + ext))
    return folder


POOLED_MD = """
## Pooled with the registered curve supplement

These results pool v3 with its supplement (`{sup}`, master seed {seed}, fixed before its
run; method src tree `{tree}`): v3's 153 curve sets that its secant sizing dropped before
any diagnosis were drawn anew for the same (effect, level, family) cells and sized by a
bracket search (`blind_registered.bracket_to_level`); {n_sup} of them reached their level
and were diagnosed, {n_sup_drop} were dropped again with the sizes the bracket grid met
(the level lies outside what the effect's magnitude parameter reaches). The headline sets,
and so the confusion matrices' headline rows, are v3's alone; the detection limits pool
every effect set of both runs. v3 alone: `registered_v3/`. Command:
`python experiments/blind_pooled.py`.
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="v3 pooled with its curve supplement (issue 13)")
    ap.add_argument("--registry", type=Path, default=BLIND / "registry.toml")
    ap.add_argument("--supplement", type=Path, default=BLIND / "registry_v3_supplement.toml")
    ap.add_argument("--results", type=Path, default=br.RESULTS)
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    try:
        reg, sup = load_registry(args.registry), load_registry(args.supplement)
        if (ROOT / (sup.supplements or "")).resolve() != args.registry.resolve():
            raise RegistryError(
                f"{args.supplement}: supplements {sup.supplements!r}, not {args.registry}"
            )
        base_h, base_rows = finished_rows(
            reg, args.registry, args.results / "blind_registered.partial.jsonl"
        )
        sup_h, sup_rows = finished_rows(
            sup, args.supplement, args.results / "blind_registered_supplement.partial.jsonl"
        )
        v3_dir = keep_base(args.results)
    except RegistryError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    rows = pool(base_rows, sup_rows)
    runs = dict(
        v3=_run_block(base_h, v3_dir / "blind_registered.json", args.registry),
        supplement=_run_block(
            sup_h, args.results / "blind_registered_supplement.json", args.supplement
        ),
    )
    head = dict(base_h, command="python experiments/blind_pooled.py (v3 + its supplement)")
    out = args.results / "blind_registered"
    doc = br.finish(
        rows,
        reg,
        head,
        out,
        runs["v3"]["wall_s_last_invocation"],
        list(reg.sets.families),
        limits_out=args.results / "detection_limits",
    )
    doc["runs"] = runs
    doc["pooled"] = (
        "v3's rows without its dropped curve sets, plus every row of its registered curve "
        "supplement (same method; new seeds; bracket sizing): headline sets v3's alone"
    )
    br._write_atomic(out.with_suffix(".json"), json.dumps(doc, indent=1, default=float) + "\n")
    lim_p = (args.results / "detection_limits").with_suffix(".json")
    lim = json.loads(lim_p.read_text())
    lim["runs"] = runs
    br._write_atomic(lim_p, json.dumps(lim, indent=1) + "\n")
    n_sup_ok = sum(not r.get("dropped") for r in sup_rows)
    note = POOLED_MD.format(
        sup=args.supplement.relative_to(ROOT) if args.supplement.is_absolute() else args.supplement,
        seed=sup_h.get("master_seed"),
        tree=str(sup_h.get("method_tree"))[:12],
        n_sup=n_sup_ok,
        n_sup_drop=len(sup_rows) - n_sup_ok,
    )
    for stem in ("blind_registered", "detection_limits"):
        md = (args.results / stem).with_suffix(".md")
        br._write_atomic(md, md.read_text().rstrip("\n") + "\n" + note)
    print(
        f"wrote {out}.json/.md/.png: {doc['n_sets']} sets scored ({n_sup_ok} from the "
        f"supplement), {doc['n_dropped']} dropped"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
