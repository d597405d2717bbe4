"""Where the gap lies: the base model's gap by phase, suspension, motor speed and run,
the bands and features where the residual exceeds the noise, and the list of the places
that carry the gap (`where`)."""

from __future__ import annotations

import math
from typing import Any

from .features import features, spectrum
from .gaps import Phases, gap_table, masked_residuals
from .settings import Z_CRIT
from .workspace import Solution, Workspace


def _gap_breakdown(ws: Workspace, resid: dict, labels: dict) -> dict[str, Any]:
    """The gap tables (`gap_table`) overall (with each phase's share of the excess), per
    suspension, per suspension and motor speed, and per run."""
    overall = gap_table(ws, resid, labels)
    total_excess = sum(p["excess_chi2"] for p in overall["phases"].values())
    for p in overall["phases"].values():
        p["share_of_excess"] = p["excess_chi2"] / total_excess if total_excess > 0 else 0.0
    by_susp, by_group = {}, {}
    for s in ws.layout.suspensions:
        runs = ws.batches[s].runs
        by_susp[s] = gap_table(ws, {r.run_id: resid[r.run_id] for r in runs}, labels)
        for rpm in sorted({r.advertised_rpm for r in runs}):
            gids = [r.run_id for r in runs if r.advertised_rpm == rpm]
            g = gap_table(ws, {r: resid[r] for r in gids}, labels)
            by_group[f"{s} {rpm:g} rpm"] = dict(
                gap=g["gap"],
                rms_deg=g["rms_deg"],
                phases={p: v["gap"] for p, v in g["phases"].items()},
                runs=gids,
            )
    per_run = {}
    for rid, e in resid.items():
        g = gap_table(ws, {rid: e}, labels)
        per_run[rid] = dict(gap=g["gap"], phases={p: v["gap"] for p, v in g["phases"].items()})
    return dict(overall=overall, by_suspension=by_susp, by_group=by_group, per_run=per_run)


def _carriers(s: str, tab: dict, bands: dict, pooled: dict, gam) -> list[dict[str, Any]]:
    """The places of suspension ``s`` that carry the gap (z > `Z_CRIT`): phases with more
    than 10 % of the excess chi2 (each phase's ``z`` and ``share_of_excess`` are set in
    ``tab``), bands above the noise floor, features off zero."""
    out = []
    ex = sum(max(v["excess_chi2"], 0) for v in tab["phases"].values())
    for p, v in tab["phases"].items():
        # significance of a phase's excess: chi2 - N against sqrt(2 N x inflation)
        infl = float(gam[0] + 2 * gam[1:].sum())
        z = v["excess_chi2"] / math.sqrt(2 * max(v["n_samples"], 1) * max(infl, 1.0))
        v["z"] = z
        v["share_of_excess"] = max(v["excess_chi2"], 0) / ex if ex > 0 else 0.0
        if z > Z_CRIT and v["share_of_excess"] > 0.1:
            out.append(dict(kind="phase", suspension=s, name=p, gap=v["gap"],
                            share=v["share_of_excess"], z=z))
    for name, band in bands.items():
        if band["z"] > Z_CRIT:
            out.append(dict(kind="band", suspension=s, name=name,
                            power_over_floor=band["power_over_floor"], z=band["z"]))
    for key, v in pooled.items():
        zval = v.get("z", v.get("t"))
        if zval is not None and abs(zval) > Z_CRIT:
            out.append(dict(kind="feature", suspension=s, name=key, mean=v["mean"], z=zval))
    return out


def where(ws: Workspace, sol: Solution, gam: dict, ph: Phases) -> dict[str, Any]:
    """Where the base model's residual exceeds the noise: by phase, band, suspension and
    motor speed, and feature, with a list of the places that carry the gap."""
    out = _gap_breakdown(ws, masked_residuals(ws, sol), ph.labels)
    spec = spectrum(ws, sol, ph.labels)
    feats = features(ws, sol, gam, ph)
    carriers = [
        c
        for s in ws.layout.suspensions
        for c in _carriers(s, out["by_suspension"][s], spec[s]["bands"], feats["pooled"][s],
                           gam[s])
    ]
    keys = ("freqs_hz", "residual_psd", "noise_psd", "mode_freqs_hz")
    return dict(
        **out,
        bands={s: v["bands"] for s, v in spec.items()},
        spectrum={s: {k: v[k] for k in keys} for s, v in spec.items()},
        features=feats,
        carriers=carriers,
    )
