"""One candidate scored against its reference: the tried model (`Trial`), the pair's
held-out margin, and the candidate's row of a round's ranking (`candidate_row`: the
held-out test, the in-sample BIC, the gap before and after, the refitted parameters)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..effects import LIBRARY
from . import noise_evidence as noise_mod
from . import verdict as verdict_mod
from .gaps import Phases, gap_table, pp_errors
from .heldout import HeldOut
from .noise import quad_form
from .workspace import Solution, Workspace


@dataclasses.dataclass(frozen=True)
class Trial:
    """One model tried: its ``active`` effects, the workspace ``ws`` it was fitted in
    (``space``: its key, ``closed`` or ``forced``), its fit, its held-out residuals per
    scheme and their held-out noise evidence (``noise``: per scheme,
    `noise_evidence.heldout_noise_evidence`, and whether any was ``tested``)."""

    active: tuple[str, ...]
    ws: Workspace
    solution: Solution
    heldout: dict[str, HeldOut]
    space: str = "closed"
    noise: dict | None = None


def _n_free(sol: Solution) -> int:
    return int(np.sum(sol.free))


def _gn_stderr(ws: Workspace, sol: Solution) -> dict[str, float]:
    """Gauss-Newton (white-noise) standard errors of the free globals, external units."""
    f_idx = np.where(sol.free)[0]
    cov = np.linalg.pinv(ws.gn_covariance(sol), rcond=1e-13, hermitian=True)
    out = {}
    for k, i in enumerate(f_idx):
        if i < ws.layout.n_global:
            spec = ws.layout.global_specs[i]
            out[spec.name] = spec.external_stderr(sol.theta[i], cov[k, k])
    return out


def _params(ws: Workspace, sol: Solution, names: Sequence[str]) -> dict[str, Any]:
    ext = ws.globals_external(sol.theta)
    out = {}
    for n in names:
        i = ws.gidx[n]
        spec = ws.layout.global_specs[i]
        out[n] = dict(
            value=ext[n],
            unit=spec.unit,
            bounds=[spec.lower, spec.upper],
            at_bound=spec.at_bound(sol.theta[i]),
        )
    return out


def _shrink(before: float, after: float) -> float:
    return 1.0 - after / before if before > 0 else 0.0


def _pair_margin(ta: Trial, tb: Trial, fold_sets, gam, z_crit, noise=None) -> verdict_mod.Margin:
    """Held-out chi^2 of ``tb`` minus ``ta`` per scheme, with its null variance
    ``4 sum d'Cd + 4 sum dp^2`` (d: the two held-out residuals' difference, dp: the
    shift-prior residuals' difference): `flighttrain.diagnose.verdict.margin`. ``noise``:
    the two trials' held-out noise evidence (`Trial.noise`): ``ta``'s deviance minus
    ``tb``'s, each less its null mean, is added, with variance `noise_evidence.NULL_VAR`
    per test."""
    deltas, variances = {}, {}
    for sch in fold_sets:
        if noise is not None:
            na, nb = noise[0]["by_scheme"][sch], noise[1]["by_scheme"][sch]
            # each deviance less its null mean (1/2 per test): what the noise alone gives
            deltas[sch] = (na["deviance"] - noise_mod.NULL_MEAN * na["n_tests"]) - (
                nb["deviance"] - noise_mod.NULL_MEAN * nb["n_tests"]
            )
            variances[sch] = noise_mod.NULL_VAR * (na["n_tests"] + nb["n_tests"])
        ha, hb = ta.heldout[sch], tb.heldout[sch]
        deltas[sch] = deltas.get(sch, 0.0) + sum(hb.chi2[r] - ha.chi2[r] for r in ha.chi2)
        variances[sch] = variances.get(sch, 0.0) + sum(
            4 * quad_form(ha.residual[r] - hb.residual[r], gam[ta.ws.run_loc[r][0]])
            + 4 * float(np.sum((ha.prior[r] - hb.prior[r]) ** 2))
            for r in ha.chi2
        )
    return verdict_mod.margin(tb.active[-1], deltas, variances, z_crit)


def _rms_pp(rows: list[dict], key: str) -> float:
    """Rms over runs (and schemes) of the start or stop P-P error (deg), NaN if none."""
    v = np.array([r[key] for d in rows for r in d.values()], float)
    v = v[np.isfinite(v)]
    return float(np.sqrt(np.mean(v**2))) if len(v) else float("nan")


def _gap_columns(ref: Trial, trial: Trial, schemes: Sequence[str], ph: Phases) -> dict[str, Any]:
    """The held-out gap, raw rms and P-P errors before (``ref``) and after (``trial``),
    pooled over ``schemes``: the ranking row's columns of how far the gap shrinks."""
    lab = ph.labels
    before = gap_table(ref.ws, [ref.heldout[s].residual for s in schemes], lab)
    after = gap_table(trial.ws, [trial.heldout[s].residual for s in schemes], lab)
    pp_b = [pp_errors(ref.ws, ref.heldout[s].residual, lab) for s in schemes]
    pp_a = [pp_errors(trial.ws, trial.heldout[s].residual, lab) for s in schemes]
    return dict(
        heldout_rms_before_deg=before["rms_deg"],
        heldout_rms_after_deg=after["rms_deg"],
        gap_before=before["gap"],
        gap_after=after["gap"],
        shrink_fraction=_shrink(before["gap"], after["gap"]),
        gap_phases_before={p: v["gap"] for p, v in before["phases"].items()},
        gap_phases_after={p: v["gap"] for p, v in after["phases"].items()},
        pp_error_before_deg=dict(start=_rms_pp(pp_b, "start"), stop=_rms_pp(pp_b, "stop")),
        pp_error_after_deg=dict(start=_rms_pp(pp_a, "start"), stop=_rms_pp(pp_a, "stop")),
    )


def _drift_summary(ws: Workspace, name: str, theta) -> dict[str, Any] | None:
    """Median and largest |rate| (deg/s) of effect ``name``'s per-run parameters, None
    when it has none."""
    eff = ws.effect(name)
    if not eff.run_param_names():
        return None
    rates = []
    for s in ws.layout.suspensions:
        names = ws.layout.nuisance_names[s]
        for pn in eff.run_param_names():
            j = names.index(pn)
            rates += [float(eff.rate(u)) for u in theta[ws.nus[s][:, j]]]
    return dict(
        median_abs=float(np.median(np.abs(rates))),
        max_abs=float(np.max(np.abs(rates))),
        n=len(rates),
    )


def _entry(name, ws, ref: Trial, trial: Trial, cmp, gam, ph: Phases, z_crit) -> dict[str, Any]:
    """The ranking row of candidate ``name`` (``trial``, fitted in ``ws``, its
    ``trial.ws``) against ``ref``
    with the held-out comparison ``cmp`` (`flighttrain.diagnose.compare`'s per-scheme
    rows): the keys of `flighttrain.diagnose.types.CandidateScore`, in its order."""
    d_free = _n_free(trial.solution) - _n_free(ref.solution)
    delta_bic = (trial.solution.chi2 - ref.solution.chi2) + d_free * math.log(ws.n_samples)
    z_min = min(c["z"] for c in cmp.values())
    score = float(np.mean([c["delta_chi2"] - c["null_mean"] for c in cmp.values()]))
    eff_names = ws.effect_globals[name]
    params = _params(ws, trial.solution, eff_names)
    ext_b = ref.ws.globals_external(ref.solution.theta)
    ext_a = ws.globals_external(trial.solution.theta)
    # the refitted model's globals with Gauss-Newton (white-noise) errors: what a caller
    # needs to reuse the calibration (`flighttrain.report` reads rayleigh_k/torque_factor)
    se = _gn_stderr(ws, trial.solution)
    drift = _drift_summary(ws, name, trial.solution.theta)
    if drift is not None:
        params["per_run_drift_deg_s"] = drift
    return dict(
        effect=name,
        summary=LIBRARY[name].summary,
        **_gap_columns(ref, trial, list(cmp), ph),
        delta_bic=delta_bic,
        delta_chi2_in_sample=trial.solution.chi2 - ref.solution.chi2,
        n_added_parameters=d_free,
        params=params,
        parameters={
            n: dict(value=ext_a[n], stderr=se.get(n)) for n in [*ws.base_globals, *eff_names]
        },
        base_parameters={n: dict(before=ext_b[n], after=ext_a[n]) for n in ws.base_globals},
        heldout=cmp,
        z_min=z_min,
        score=score,
        passes=bool(z_min > z_crit and delta_bic < 0),
        iterations=trial.solution.iterations,
        fit_wall_s=trial.solution.wall_s,
        folds_refitted=int(sum(h.n_refit_folds for h in trial.heldout.values())),
    )
