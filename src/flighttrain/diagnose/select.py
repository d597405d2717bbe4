"""The diagnosis's driver: the base fit, every candidate refitted and scored held out,
greedy forward selection, the class verdict and how far the gap shrinks (see
`flighttrain.diagnose`)."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import numpy as np

from .. import fit as fitmod
from ..effects import LIBRARY
from ..errors import FlightTrainError
from ..imu import Dataset
from . import noise_evidence as noise_mod
from . import verdict as verdict_mod
from .heldout import (
    HeldOut,
    compare,
    folds,
    heldout_exact,
    heldout_linear,
    refine,
    run_param_inflation,
)
from .noise import bin_dataset, noise_autocovariance, quad_form
from .settings import PHASES, Z_CRIT, diagnosis_recipe
from .where import Phases, gap_table, motor_shifts, phases, pp_errors, where
from .workspace import CompilePool, Solution, Workspace

# ----------------------------------------------------------------------------- driver


@dataclasses.dataclass
class Trial:
    """One model tried: its fit and held-out residuals per scheme."""

    active: tuple[str, ...]
    ws: Workspace
    solution: Solution
    heldout: dict[str, HeldOut]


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
            out[spec.name] = float(
                abs(spec.d_external(sol.theta[i])) * math.sqrt(max(cov[k, k], 0))
            )
    return out


def _params(ws: Workspace, sol: Solution, names: Sequence[str]) -> dict[str, Any]:
    ext = ws.globals_external(sol.theta)
    out = {}
    for n in names:
        i = ws.gidx[n]
        spec = ws.layout.global_specs[i]
        frac = float(jax.nn.sigmoid(sol.theta[i]))
        out[n] = dict(
            value=ext[n],
            unit=spec.unit,
            bounds=[spec.lower, spec.upper],
            at_bound=bool(frac < 1e-3 or frac > 1 - 1e-3),
        )
    return out


def _workspaces(data: Dataset, closed, forced, recipe, report) -> dict[str, Workspace]:
    """The closed-form workspace and, when friction or drag is a candidate, the
    force-integrating one (every effect), their programs compiled on two background
    threads while the base fit starts (XLA compiles without the GIL)."""
    pool = CompilePool(2)
    report("prepare model", 0, 1)
    spaces = {"closed": Workspace(data, [LIBRARY[n]() for n in closed], recipe)}
    spaces["closed"].warm_up(pool)
    report("prepare model", 1, 1)
    if forced:
        report("prepare friction/drag model", 0, 1)
        spaces["forced"] = Workspace(data, [LIBRARY[n]() for n in closed + forced], recipe)
        spaces["forced"].warm_up(pool)
        report("prepare friction/drag model", 1, 1)
    pool.close()  # the submitted compilations still run
    return spaces


def diagnose(
    dataset: Dataset,
    candidates: Sequence[str] | None = None,
    recipe: fitmod.Recipe | None = None,
    bin_samples: int = 4,
    max_effects: int = 2,
    z_crit: float = Z_CRIT,
    cv: str = "linear",
    progress: Callable[[str, int, int], None] | None = None,
) -> dict[str, Any]:
    """Diagnose the sim-to-real gap of ``dataset`` (see the module docstring).

    **Arguments:** `candidates` effect names (default: all of `LIBRARY`), `recipe` the
    base fit's (default per-suspension k and torque factor), `bin_samples` samples per
    averaging bin, `max_effects` how many effects greedy selection may add, `z_crit` the
    held-out test's threshold, `cv` ``linear`` (one Gauss-Newton step per fold) or
    ``exact`` (Levenberg-Marquardt refits per fold), `progress(stage, i, n)`.

    **Returns:** the content of ``diagnosis.json``: ``verdict``, ``selected``,
    ``ranking`` (round 1, against the base model), ``rounds``, ``where``, ``base``,
    ``test``, ``data`` and ``timing``; the residual spectra for the figure under
    ``where.spectrum`` (`to_json` drops those arrays).
    """
    t_all = time.perf_counter()
    timing = {}
    names = list(LIBRARY) if candidates is None else list(candidates)
    for n in names:
        if n not in LIBRARY:
            raise FlightTrainError(f"unknown effect {n!r}; known: {', '.join(LIBRARY)}")
    if cv not in ("linear", "exact"):
        raise FlightTrainError(f"cv must be 'linear' or 'exact', got {cv!r}")
    recipe = recipe or diagnosis_recipe()
    report = progress or (lambda stage, i, n: None)
    data = bin_dataset(dataset, bin_samples)
    closed = [n for n in names if not LIBRARY[n].has_force]
    forced = [n for n in names if LIBRARY[n].has_force]
    t0 = time.perf_counter()
    spaces = _workspaces(data, closed, forced, recipe, report)
    ws_c = spaces["closed"]

    def space_for(effect_names) -> Workspace:
        if not any(LIBRARY[n].has_force for n in effect_names):
            return ws_c
        return spaces["forced"]

    timing["prepare_s"] = time.perf_counter() - t0
    # ---- the calibrated base model
    t0 = time.perf_counter()
    report("base fit", 0, 1)
    base = ws_c.solve((), ws_c.with_active(ws_c.theta0, ()), max_iter=60)
    report("base fit", 1, 1)
    timing["base_fit_s"] = time.perf_counter() - t0
    gam = noise_autocovariance(ws_c, base.blocks)
    ph = phases(ws_c, base.theta)
    fold_sets = folds(ws_c)

    def heldout(ws, sol):
        fn = heldout_linear if cv == "linear" else heldout_exact
        return {sch: fn(ws, sol, fl) for sch, fl in fold_sets.items()}

    t0 = time.perf_counter()
    where_info = where(ws_c, base, gam, ph)
    where_info["motor_shifts"] = motor_shifts(ws_c, base)
    timing["where_s"] = time.perf_counter() - t0
    refs: dict[tuple, Trial] = {}

    def refined(trial: Trial) -> Trial:
        hos = {
            sch: refine(trial.ws, trial.solution, ho, fold_sets[sch])
            for sch, ho in trial.heldout.items()
        }
        return dataclasses.replace(trial, heldout=hos)

    def reference(active: tuple, ws: Workspace, seed: Trial) -> Trial:
        key = (active, id(ws))
        if key not in refs:
            if seed.ws is ws:
                refs[key] = refined(seed)
            else:
                th = ws.transfer(seed.ws, seed.solution.theta)
                sol = ws.solve(active, th, max_iter=15)
                refs[key] = refined(Trial(active, ws, sol, heldout(ws, sol)))
        return refs[key]

    noise_cache: dict[tuple, dict] = {}

    def noise_of(ws: Workspace, trial: Trial) -> dict:
        """Held-out noise evidence of a fitted model per scheme
        (`noise_evidence.heldout_noise_evidence`), once per model and refit state (the
        reference's is shared by every candidate of a round)."""
        n_ref = sum(h.n_refit_folds for h in trial.heldout.values())
        key = (id(ws), trial.active, trial.solution.theta.tobytes(), n_ref)
        if key not in noise_cache:
            by = {
                sch: noise_mod.heldout_noise_evidence(
                    ws, trial.active, trial.heldout[sch], fl, dataset, recipe.noise_guard_s
                )
                for sch, fl in fold_sets.items()
            }
            noise_cache[key] = dict(by_scheme=by, tested=any(v["tested"] for v in by.values()))
        return noise_cache[key]

    base_trial = Trial((), ws_c, base, heldout(ws_c, base))
    rounds = []
    selected: list[str] = []
    current = base_trial
    n_total = sum(len(names) - k for k in range(max_effects))
    done = 0
    t0 = time.perf_counter()
    for rnd in range(max_effects):
        todo = [n for n in names if n not in selected]
        if not todo:
            break
        trials: dict[str, Trial] = {}
        for name in todo:
            report(f"round {rnd + 1}: {name}", done, n_total)
            active = tuple(selected) + (name,)
            ws = space_for(active)
            ref = reference(tuple(selected), ws, current)
            start = ws.with_active(ref.solution.theta, active, start=(name,))
            sol = ws.solve(active, start, max_iter=30)
            # effects whose parameters make a multimodal fit name further starts: the best
            # of all, then polished
            extra = ws.effect(name).extra_starts()
            for values in extra:
                th = start.copy()
                for g in ws.effect_globals[name]:
                    spec = ws.layout.global_specs[ws.gidx[g]]
                    if spec.name in values:
                        th[ws.gidx[g]] = spec.to_internal(values[spec.name])
                alt = ws.solve(active, th, max_iter=30)
                if alt.chi2 < sol.chi2:
                    sol = alt
            if extra:
                sol = ws.solve(active, sol.theta, max_iter=30)
            if sol.chi2 > ref.solution.chi2 and ws.effect_globals[name]:
                # the start value led the fit astray (in-sample worse than without the
                # effect): restart at 20 % and 80 % of the effect's (transformed) range;
                # failing those, the fit from the effect's off value, where it is the
                # reference and can only gain
                for frac in (0.2, 0.8):
                    th = start.copy()
                    for g in ws.effect_globals[name]:
                        th[ws.gidx[g]] = math.log(frac / (1.0 - frac))
                    alt = ws.solve(active, th, max_iter=30)
                    if alt.chi2 < sol.chi2:
                        sol = alt
                if sol.chi2 > ref.solution.chi2:
                    sol = ws.solve(active, ws.with_active(ref.solution.theta, active), max_iter=10)
            trials[name] = Trial(active, ws, sol, heldout(ws, sol))
            done += 1
            report(f"round {rnd + 1}: {name}", done, n_total)

        def evaluate():
            out = []
            for name, tr in trials.items():
                ref = reference(tuple(selected), tr.ws, current)
                infl = run_param_inflation(tr.ws, ref.solution, name, gam)
                nev = (noise_of(tr.ws, ref), noise_of(tr.ws, tr))
                cmp = compare(tr.ws, ref.heldout, tr.heldout, gam, infl)
                if nev[0]["tested"] or nev[1]["tested"]:
                    cmp = noise_mod.add_noise_term(cmp, nev[0]["by_scheme"], nev[1]["by_scheme"])
                entry = _entry(name, tr.ws, ref, tr, cmp, gam, ph, z_crit)
                if nev[1]["tested"]:
                    entry["recorder_noise"] = dict(
                        deviance_gain={s: c["noise_deviance"] for s, c in cmp.items()},
                        groups={s: v["groups"] for s, v in nev[1]["by_scheme"].items()},
                    )
                out.append(entry)
            out.sort(key=lambda e: -e["score"])
            return out

        # linear held-out scores rank; folds a linear step may miss are refitted for the
        # top two and for every candidate that passes, until those are all exact
        while True:
            entries = evaluate()
            need = [
                e["effect"]
                for k, e in enumerate(entries)
                if (k < 2 or e["passes"])
                and any(h.flagged for h in trials[e["effect"]].heldout.values())
            ]
            if not need:
                break
            for name in need:
                report(f"round {rnd + 1}: refitting folds of {name}", done, n_total)
                trials[name] = refined(trials[name])
        for k, e in enumerate(entries):
            e["rank"] = k + 1
        passing = [e for e in entries if e["passes"]]
        winner = passing[0]["effect"] if passing else None
        margin_info = None
        if len(entries) > 1:
            a, b = entries[0], entries[1]
            ta, tb = trials[a["effect"]], trials[b["effect"]]
            m = _pair_margin(ta, tb, fold_sets, gam, z_crit, (noise_of(ta.ws, ta), noise_of(tb.ws, tb)))
            margin_info = dict(
                winner=a["effect"],
                runner_up=b["effect"],
                score_difference=a["score"] - b["score"],
                by_scheme={k: dict(v) for k, v in m.by_scheme.items()},
            )
        cls = None
        if winner is not None:
            tw = trials[winner]
            margins = {
                e["effect"]: _pair_margin(
                    tw,
                    trials[e["effect"]],
                    fold_sets,
                    gam,
                    z_crit,
                    (noise_of(tw.ws, tw), noise_of(trials[e["effect"]].ws, trials[e["effect"]])),
                )
                for e in entries
                if e["effect"] != winner and e["score"] > 0
            }
            cls = verdict_mod.class_verdict(entries, margins, winner, z_crit).to_dict()
        rounds.append(
            dict(
                round=rnd + 1,
                reference=list(selected) or ["base"],
                ranking=entries,
                winner=winner,
                margin=margin_info,
                verdict_class=cls,
            )
        )
        if winner is None:
            break
        selected.append(winner)
        current = trials[winner]
    timing["refits_s"] = time.perf_counter() - t0
    # the verdict names the class of round 1's winner (one name when it is separated
    # from every candidate with a held-out gain: `flighttrain.verdict`)
    verdict_class = rounds[0]["verdict_class"] if selected else None
    verdict = verdict_class["label"] if verdict_class else "none"
    # ---- how far: the gap of the selected model against the base, held out
    final = refined(current)
    base_ref = reference((), ws_c, base_trial)
    how_far = dict(
        model=["base"] + selected,
        before=gap_table(ws_c, [base_ref.heldout[s].residual for s in fold_sets], ph.labels),
        after=gap_table(final.ws, [final.heldout[s].residual for s in fold_sets], ph.labels),
    )
    how_far["shrink_fraction"] = _shrink(how_far["before"]["gap"], how_far["after"]["gap"])
    how_far["phase_shrink"] = {
        p: _shrink(how_far["before"]["phases"][p]["gap"], how_far["after"]["phases"][p]["gap"])
        for p in PHASES
    }
    base_se = _gn_stderr(ws_c, base)
    base_params = {
        n: dict(value=v, stderr_white=base_se.get(n))
        for n, v in ws_c.globals_external(base.theta).items()
        if n in ws_c.base_globals
    }
    final_params = {
        n: v
        for n, v in final.ws.globals_external(final.solution.theta).items()
        if n in final.ws.base_globals or any(n in final.ws.effect_globals[e] for e in selected)
    }
    timing["total_s"] = time.perf_counter() - t_all
    return dict(
        verdict=verdict,
        verdict_class=verdict_class,
        selected=selected,
        ranking=rounds[0]["ranking"] if rounds else [],
        rounds=rounds,
        where=where_info,
        how_far=how_far,
        base=dict(
            parameters=base_params,
            chi2=base.chi2,
            iterations=base.iterations,
            noise_deg={
                r.run_id: float(ws_c.batches[s].sigma[i])
                for s in ws_c.layout.suspensions
                for i, r in enumerate(ws_c.batches[s].runs)
            },
        ),
        final=dict(model=["base"] + selected, parameters=final_params),
        test=dict(
            statistic="held-out chi2 gain over the reference (sum over held-out runs, their "
            "nuisance refitted; each run's chi2 includes its motor-time shift prior, sd "
            f"{fitmod.shift_sd(recipe):g} s, so a delay the model explains is evidence), "
            "plus the Whittle deviance of the held-out runs' pre-motor noise spectra at the "
            "filter fitted on each fold's training runs, for an effect that filters the "
            "noise (sensor_lowpass; one-sided, null mean 1/2 and variance 5/4 per fold and "
            "noise group: flighttrain.noise_evidence), minus its null "
            "mean (per-run parameters fitted to noise), over its null sd (4 d'Cd + 2 "
            "kappa^2; C the noise autocovariance before motor-on, d the change of the "
            "held-out prediction)",
            rule=f"z > {z_crit:g} in both schemes ({', '.join(fold_sets)}) and delta BIC < 0",
            class_rule=(
                "the verdict names the winner's class: every candidate with a positive "
                "held-out gain that the winner does not beat by more than z_crit null sds "
                "of the pair's held-out difference in every scheme (flighttrain.verdict)"
            ),
            z_crit=z_crit,
            schemes={k: [f for f, _ in v] for k, v in fold_sets.items()},
            heldout_refits=(
                "one Gauss-Newton step from the full fit per fold (linearised)"
                if cv == "linear"
                else "Levenberg-Marquardt per fold"
            ),
            information_criterion="delta BIC = delta chi2 (in-sample) + delta n_free ln N",
        ),
        data=dict(
            folder=str(dataset.folder),
            n_runs=len(dataset.runs),
            bin_samples=bin_samples,
            n_samples_binned=ws_c.n_samples,
            candidates=names,
            phase_windows=dict(
                period_s=ph.period,
                definition="acceleration/deceleration: one damped dominant "
                "period from the fitted motor-on/off",
            ),
        ),
        timing=timing,
    )


def _shrink(before: float, after: float) -> float:
    return 1.0 - after / before if before > 0 else 0.0


def _pair_margin(ta: Trial, tb: Trial, fold_sets, gam, z_crit, noise=None) -> verdict_mod.Margin:
    """Held-out chi^2 of ``tb`` minus ``ta`` per scheme, with its null variance
    ``4 sum d'Cd + 4 sum dp^2`` (d: the two held-out residuals' difference, dp: the
    shift-prior residuals' difference): `flighttrain.verdict.margin`. ``noise``: the two
    trials' held-out noise evidence (``noise_of``): ``ta``'s deviance minus ``tb``'s, each
    less its null mean, is added, with variance `noise_evidence.NULL_VAR` per test."""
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


def _entry(name, ws, ref: Trial, trial: Trial, cmp, gam, ph: Phases, z_crit) -> dict[str, Any]:
    schemes = list(cmp)
    lab = ph.labels
    before = gap_table(ref.ws, [ref.heldout[s].residual for s in schemes], lab)
    after = gap_table(ws, [trial.heldout[s].residual for s in schemes], lab)
    pp_b = [pp_errors(ref.ws, ref.heldout[s].residual, lab) for s in schemes]
    pp_a = [pp_errors(ws, trial.heldout[s].residual, lab) for s in schemes]

    def rms_pp(rows, key):
        v = np.array([r[key] for d in rows for r in d.values()], float)
        v = v[np.isfinite(v)]
        return float(np.sqrt(np.mean(v**2))) if len(v) else float("nan")

    n_n = ws.n_samples
    d_free = _n_free(trial.solution) - _n_free(ref.solution)
    delta_bic = (trial.solution.chi2 - ref.solution.chi2) + d_free * math.log(n_n)
    z_min = min(c["z"] for c in cmp.values())
    score = float(np.mean([c["delta_chi2"] - c["null_mean"] for c in cmp.values()]))
    eff_names = ws.effect_globals[name]
    params = _params(ws, trial.solution, eff_names)
    ext_b = ref.ws.globals_external(ref.solution.theta)
    ext_a = ws.globals_external(trial.solution.theta)
    shifts = {n: dict(before=ext_b[n], after=ext_a[n]) for n in ws.base_globals}
    # the refitted model's globals with Gauss-Newton (white-noise) errors: what a caller
    # needs to reuse the calibration (`flighttrain.report` reads rayleigh_k/torque_factor)
    se = _gn_stderr(ws, trial.solution)
    parameters = {n: dict(value=ext_a[n], stderr=se.get(n)) for n in [*ws.base_globals, *eff_names]}
    eff = ws.effect(name)
    if eff.run_param_names():
        rates = []
        for s in ws.layout.suspensions:
            names = ws.layout.nuisance_names[s]
            for pn in eff.run_param_names():
                j = names.index(pn)
                rates += [float(eff.rate(u)) for u in trial.solution.theta[ws.nus[s][:, j]]]
        params["per_run_drift_deg_s"] = dict(
            median_abs=float(np.median(np.abs(rates))),
            max_abs=float(np.max(np.abs(rates))),
            n=len(rates),
        )
    return dict(
        effect=name,
        summary=LIBRARY[name].summary,
        heldout_rms_before_deg=before["rms_deg"],
        heldout_rms_after_deg=after["rms_deg"],
        gap_before=before["gap"],
        gap_after=after["gap"],
        shrink_fraction=_shrink(before["gap"], after["gap"]),
        gap_phases_before={p: v["gap"] for p, v in before["phases"].items()},
        gap_phases_after={p: v["gap"] for p, v in after["phases"].items()},
        pp_error_before_deg=dict(start=rms_pp(pp_b, "start"), stop=rms_pp(pp_b, "stop")),
        pp_error_after_deg=dict(start=rms_pp(pp_a, "start"), stop=rms_pp(pp_a, "stop")),
        delta_bic=delta_bic,
        delta_chi2_in_sample=trial.solution.chi2 - ref.solution.chi2,
        n_added_parameters=d_free,
        params=params,
        parameters=parameters,
        base_parameters=shifts,
        heldout=cmp,
        z_min=z_min,
        score=score,
        passes=bool(z_min > z_crit and delta_bic < 0),
        iterations=trial.solution.iterations,
        fit_wall_s=trial.solution.wall_s,
        folds_refitted=int(sum(h.n_refit_folds for h in trial.heldout.values())),
    )
