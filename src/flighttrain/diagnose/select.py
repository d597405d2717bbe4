"""The diagnosis's driver: the base fit, every candidate refitted and scored held out,
greedy forward selection, the class verdict and how far the gap shrinks (see
`flighttrain.diagnose`).

What every fit and score of one diagnosis shares (the binned data, the workspaces, the
noise autocovariance, the phases, the folds) is one frozen `Context`; a tried model is a
`flighttrain.diagnose.scoring.Trial` that carries its own held-out residuals and noise
evidence, so nothing is cached by object identity.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

from .. import calibrate as calib
from ..data.imu import Dataset
from ..effects import LIBRARY, chain
from ..errors import FlightTrainError
from . import noise_evidence as noise_mod
from . import verdict as verdict_mod
from .gaps import Phases, gap_table, motor_shifts, phases
from .heldout import (
    HeldOut,
    compare,
    folds,
    heldout_exact,
    heldout_linear,
    refine,
    run_param_inflation,
)
from .noise import bin_dataset, noise_autocovariance
from .scoring import Trial, _entry, _gn_stderr, _pair_margin, _shrink
from .settings import PHASES, Z_CRIT, diagnosis_recipe
from .types import Diagnosis, Round
from .where import where
from .workspace import CompilePool, Solution, Workspace

Progress = Callable[[str, int, int], None]


def _space(effect_names: Sequence[str]) -> str:
    """``closed`` when the chain of ``effect_names`` runs on the closed form alone,
    ``forced`` otherwise (`flighttrain.effects.Chain.engine`; the diagnosis's library has
    no force the closed form cannot integrate)."""
    needs = chain(*(LIBRARY[n] for n in effect_names)).engine
    if needs == "ode":
        raise FlightTrainError(f"effects {list(effect_names)}: a force the diagnosis's "
                               "closed-form engines cannot integrate")
    return "closed" if needs == "linear" else "forced"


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


@dataclasses.dataclass(frozen=True)
class Context:
    """What every fit and score of one diagnosis shares: the loaded (unbinned)
    ``dataset`` (its quiet spectra are the noise evidence), the base ``recipe``, the
    workspaces by key (``closed``; ``forced`` when friction or drag is a candidate), the
    noise autocovariance ``gam`` per suspension, the base fit's phases ``ph``, the
    hold-out folds per scheme, the held-out refits (``cv``), ``z_crit``, ``report`` and
    the quiet spectra of each scheme's held-out runs by fold (``spectra``,
    `noise_evidence.fold_spectra`: the data's, shared by every model scored)."""

    dataset: Dataset
    recipe: calib.Recipe
    spaces: dict[str, Workspace]
    gam: dict[str, Any]
    ph: Phases
    fold_sets: dict[str, list]
    cv: str
    z_crit: float
    report: Progress
    spectra: dict[str, dict[str, list]]

    def space_for(self, effect_names: Sequence[str]) -> str:
        """The key of the workspace that fits ``effect_names``: ``closed`` when their
        chain needs the closed form only, ``forced`` when it has forces (friction, drag;
        `flighttrain.effects.Chain.engine`)."""
        return _space(effect_names)

    def heldout(self, ws: Workspace, sol: Solution) -> dict[str, HeldOut]:
        fn = heldout_linear if self.cv == "linear" else heldout_exact
        return {sch: fn(ws, sol, fl) for sch, fl in self.fold_sets.items()}

    def noise(self, ws: Workspace, active, heldout: dict[str, HeldOut]) -> dict:
        """Held-out noise evidence of a fitted model per scheme
        (`noise_evidence.heldout_noise_evidence`)."""
        by = {
            sch: noise_mod.heldout_noise_evidence(
                ws, active, heldout[sch], fl, self.dataset, self.recipe.noise_guard_s,
                spectra=self.spectra[sch],
            )
            for sch, fl in self.fold_sets.items()
        }
        return dict(by_scheme=by, tested=any(v["tested"] for v in by.values()))

    def trial(self, active: tuple, space: str, sol: Solution) -> Trial:
        """The model ``active`` fitted in workspace ``space``, scored held out."""
        ws = self.spaces[space]
        ho = self.heldout(ws, sol)
        return Trial(active, ws, sol, ho, space=space, noise=self.noise(ws, active, ho))

    def refined(self, trial: Trial) -> Trial:
        """``trial`` with its flagged folds refitted (`flighttrain.diagnose.refine`)."""
        if not any(h.flagged for h in trial.heldout.values()):
            return trial
        hos = {
            sch: refine(trial.ws, trial.solution, ho, self.fold_sets[sch])
            for sch, ho in trial.heldout.items()
        }
        return dataclasses.replace(
            trial, heldout=hos, noise=self.noise(trial.ws, trial.active, hos)
        )


class References:
    """The reference model of each round in each workspace, fitted once: by its active
    effects and workspace key."""

    def __init__(self, ctx: Context):
        self.ctx = ctx
        self._by_key: dict[tuple[tuple, str], Trial] = {}

    def get(self, active: tuple, space: str, seed: Trial) -> Trial:
        """The reference ``active`` in workspace ``space``: ``seed`` (the round's
        reference as fitted) refined, or refitted from it in another workspace."""
        key = (active, space)
        if key not in self._by_key:
            if seed.space == space:
                self._by_key[key] = self.ctx.refined(seed)
            else:
                ws = self.ctx.spaces[space]
                sol = ws.solve(active, ws.transfer(seed.ws, seed.solution.theta), max_iter=15)
                self._by_key[key] = self.ctx.refined(self.ctx.trial(active, space, sol))
        return self._by_key[key]


def _fit_candidate(ws: Workspace, name: str, active: tuple, ref: Trial) -> Solution:
    """Base + the reference's effects + ``name`` fitted from the reference's fit, with the
    effect's further starts (a multimodal fit) and, when the fit ends worse in-sample
    than the reference, restarts at 20 % and 80 % of the effect's (transformed) range;
    failing those, the fit from the effect's off value, where it is the reference and
    can only gain."""
    start = ws.with_active(ref.solution.theta, active, start=(name,))
    sol = ws.solve(active, start, max_iter=30)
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
    if extra:  # the best of all, polished
        sol = ws.solve(active, sol.theta, max_iter=30)
    if sol.chi2 > ref.solution.chi2 and ws.effect_globals[name]:
        for frac in (0.2, 0.8):
            th = start.copy()
            for g in ws.effect_globals[name]:
                th[ws.gidx[g]] = math.log(frac / (1.0 - frac))
            alt = ws.solve(active, th, max_iter=30)
            if alt.chi2 < sol.chi2:
                sol = alt
        if sol.chi2 > ref.solution.chi2:
            sol = ws.solve(active, ws.at_off(ref.solution.theta, (name,)), max_iter=10)
    return sol


def _score(ctx: Context, name: str, tr: Trial, ref: Trial) -> dict[str, Any]:
    """The ranking row of candidate ``name`` against its reference (`_entry`), its
    held-out gain with the recorder-noise term when either model filters the noise."""
    infl = run_param_inflation(tr.ws, ref.solution, name, ctx.gam)
    cmp = compare(tr.ws, ref.heldout, tr.heldout, ctx.gam, infl)
    if ref.noise["tested"] or tr.noise["tested"]:
        cmp = noise_mod.add_noise_term(cmp, ref.noise["by_scheme"], tr.noise["by_scheme"])
    entry = _entry(name, tr.ws, ref, tr, cmp, ctx.gam, ctx.ph, ctx.z_crit)
    if tr.noise["tested"]:
        entry["recorder_noise"] = dict(
            deviance_gain={s: c["noise_deviance"] for s, c in cmp.items()},
            groups={s: v["groups"] for s, v in tr.noise["by_scheme"].items()},
        )
    return entry


def _rank(ctx: Context, trials: dict[str, Trial], ref_of: Callable[[Trial], Trial],
          stage: str, done: int, n_total: int) -> list[dict[str, Any]]:
    """The round's rows, best first. Linear held-out scores rank; folds a linear step may
    miss are refitted for the top two and for every candidate that passes, until those
    are all exact (``trials`` is updated with the refined trials)."""
    while True:
        entries = sorted(
            (_score(ctx, name, tr, ref_of(tr)) for name, tr in trials.items()),
            key=lambda e: -e["score"],
        )
        need = [
            e["effect"]
            for k, e in enumerate(entries)
            if (k < 2 or e["passes"])
            and any(h.flagged for h in trials[e["effect"]].heldout.values())
        ]
        if not need:
            break
        for name in need:
            ctx.report(f"{stage}: refitting folds of {name}", done, n_total)
            trials[name] = ctx.refined(trials[name])
    for k, e in enumerate(entries):
        e["rank"] = k + 1
    return entries


def _margins(ctx: Context, entries: list[dict], trials: dict[str, Trial], winner: str | None):
    """The margin of the first over the second candidate (or None) and the winner's class
    verdict (`flighttrain.diagnose.verdict`; None without a winner)."""

    def pair(ta: Trial, tb: Trial):
        return _pair_margin(ta, tb, ctx.fold_sets, ctx.gam, ctx.z_crit, (ta.noise, tb.noise))

    margin_info = None
    if len(entries) > 1:
        a, b = entries[0], entries[1]
        m = pair(trials[a["effect"]], trials[b["effect"]])
        margin_info = dict(
            winner=a["effect"],
            runner_up=b["effect"],
            score_difference=a["score"] - b["score"],
            by_scheme={k: dict(v) for k, v in m.by_scheme.items()},
        )
    if winner is None:
        return margin_info, None
    margins = {
        e["effect"]: pair(trials[winner], trials[e["effect"]])
        for e in entries
        if e["effect"] != winner and e["score"] > 0
    }
    return margin_info, verdict_mod.class_verdict(entries, margins, winner, ctx.z_crit).to_dict()


def _round(ctx: Context, refs: References, rnd: int, todo: Sequence[str], selected: list,
           current: Trial, progress: list[int]) -> tuple[dict[str, Any], Trial | None]:
    """Round ``rnd`` (0-based): every candidate of ``todo`` added to the ``selected``
    model (``current``) and scored; the round's record and the winner's trial (None when
    none passes). ``progress``: [done, total] refits, updated."""
    stage = f"round {rnd + 1}"
    reference = tuple(selected)
    trials: dict[str, Trial] = {}
    for name in todo:
        ctx.report(f"{stage}: {name}", *progress)
        active = reference + (name,)
        space = ctx.space_for(active)
        ref = refs.get(reference, space, current)
        trials[name] = ctx.trial(active, space, _fit_candidate(ctx.spaces[space], name,
                                                                active, ref))
        progress[0] += 1
        ctx.report(f"{stage}: {name}", *progress)
    entries = _rank(ctx, trials, lambda tr: refs.get(reference, tr.space, current), stage,
                    *progress)
    passing = [e for e in entries if e["passes"]]
    winner = passing[0]["effect"] if passing else None
    margin_info, cls = _margins(ctx, entries, trials, winner)
    record = dict(round=rnd + 1, reference=list(selected) or ["base"], ranking=entries,
                  winner=winner, margin=margin_info, verdict_class=cls)
    return record, (trials[winner] if winner is not None else None)


def _how_far(ctx: Context, base_ref: Trial, final: Trial, selected: list) -> dict[str, Any]:
    """The gap of the selected model against the base, held out (pooled over schemes)."""
    ws_c = ctx.spaces["closed"]
    lab = ctx.ph.labels
    out = dict(
        model=["base"] + selected,
        before=gap_table(ws_c, [base_ref.heldout[s].residual for s in ctx.fold_sets], lab),
        after=gap_table(final.ws, [final.heldout[s].residual for s in ctx.fold_sets], lab),
    )
    out["shrink_fraction"] = _shrink(out["before"]["gap"], out["after"]["gap"])
    out["phase_shrink"] = {
        p: _shrink(out["before"]["phases"][p]["gap"], out["after"]["phases"][p]["gap"])
        for p in PHASES
    }
    return out


def _fits(ws_c: Workspace, base: Solution, final: Trial, selected: list) -> dict[str, Any]:
    """diagnosis.json's ``base`` (parameters with white-noise errors, chi2, iterations,
    noise per run) and ``final`` (the selected model's parameters)."""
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
    noise_deg = {
        r.run_id: float(ws_c.batches[s].sigma[i])
        for s in ws_c.layout.suspensions
        for i, r in enumerate(ws_c.batches[s].runs)
    }
    return dict(
        base=dict(parameters=base_params, chi2=base.chi2, iterations=base.iterations,
                  noise_deg=noise_deg),
        final=dict(model=["base"] + selected, parameters=final_params),
    )


def _test_record(recipe: calib.Recipe, z_crit: float, fold_sets: dict, cv: str) -> dict:
    """diagnosis.json's ``test``: the statistic, the rules and the folds, in words."""
    return dict(
        statistic="held-out chi2 gain over the reference (sum over held-out runs, their "
        "nuisance refitted; each run's chi2 includes its motor-time shift prior, sd "
        f"{calib.shift_sd(recipe):g} s, so a delay the model explains is evidence), "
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
    )


def _data_record(dataset: Dataset, ws_c: Workspace, bin_samples: int, names, ph) -> dict:
    """diagnosis.json's ``data``: the folder, the binning, the candidates, the phases."""
    return dict(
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
    )


def _candidate_names(candidates: Sequence[str] | None, cv: str) -> list[str]:
    names = list(LIBRARY) if candidates is None else list(candidates)
    for n in names:
        if n not in LIBRARY:
            raise FlightTrainError(f"unknown effect {n!r}; known: {', '.join(LIBRARY)}")
    if cv not in ("linear", "exact"):
        raise FlightTrainError(f"cv must be 'linear' or 'exact', got {cv!r}")
    return names


def _select(ctx: Context, base_trial: Trial, names: list, max_effects: int):
    """Greedy forward selection: the rounds, the selected effects, the last winner's (or
    the base) trial and the references."""
    refs = References(ctx)
    rounds, selected, current = [], [], base_trial
    progress = [0, sum(len(names) - k for k in range(max_effects))]
    for rnd in range(max_effects):
        todo = [n for n in names if n not in selected]
        if not todo:
            break
        record, won = _round(ctx, refs, rnd, todo, selected, current, progress)
        rounds.append(record)
        if won is None:
            break
        selected.append(record["winner"])
        current = won
    return rounds, selected, current, refs


def diagnose(
    dataset: Dataset,
    candidates: Sequence[str] | None = None,
    recipe: calib.Recipe | None = None,
    bin_samples: int = 4,
    max_effects: int = 2,
    z_crit: float = Z_CRIT,
    cv: str = "linear",
    progress: Progress | None = None,
) -> Diagnosis:
    """Diagnose the sim-to-real gap of ``dataset`` (see `flighttrain.diagnose`).

    **Arguments:** `candidates` effect names (default: all of `LIBRARY`), `recipe` the
    base fit's (default per-suspension k and torque factor), `bin_samples` samples per
    averaging bin, `max_effects` how many effects greedy selection may add, `z_crit` the
    held-out test's threshold, `cv` ``linear`` (one Gauss-Newton step per fold) or
    ``exact`` (Levenberg-Marquardt refits per fold), `progress(stage, i, n)`.

    **Returns:** a `flighttrain.diagnose.Diagnosis`: ``verdict``, ``selected``,
    ``ranking`` (round 1, against the base model), ``rounds``, ``where``, ``base``,
    ``test``, ``data`` and ``timing``; the residual spectra for the figure under
    ``where.spectrum`` (`Diagnosis.to_json`, the content of ``diagnosis.json``, keeps
    only their mode frequencies).
    """
    t_all = time.perf_counter()
    timing = {}
    names = _candidate_names(candidates, cv)
    recipe = recipe or diagnosis_recipe()
    report = progress or (lambda stage, i, n: None)
    data = bin_dataset(dataset, bin_samples)
    t0 = time.perf_counter()
    spaces = _workspaces(data, [n for n in names if _space([n]) == "closed"],
                         [n for n in names if _space([n]) == "forced"], recipe, report)
    ws_c = spaces["closed"]
    timing["prepare_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()  # the calibrated base model
    report("base fit", 0, 1)
    base = ws_c.solve((), ws_c.with_active(ws_c.theta0, ()), max_iter=60)
    report("base fit", 1, 1)
    timing["base_fit_s"] = time.perf_counter() - t0
    fold_sets = folds(ws_c)
    spectra = {sch: noise_mod.fold_spectra(dataset, recipe.noise_guard_s, fl)
               for sch, fl in fold_sets.items()}
    ctx = Context(dataset, recipe, spaces, noise_autocovariance(ws_c, base.blocks),
                  phases(ws_c, base.theta), fold_sets, cv, z_crit, report, spectra)
    t0 = time.perf_counter()
    where_info = where(ws_c, base, ctx.gam, ctx.ph)
    where_info["motor_shifts"] = motor_shifts(ws_c, base)
    timing["where_s"] = time.perf_counter() - t0
    base_trial = ctx.trial((), "closed", base)
    t0 = time.perf_counter()
    rounds, selected, current, refs = _select(ctx, base_trial, names, max_effects)
    timing["refits_s"] = time.perf_counter() - t0
    # the verdict names the class of round 1's winner (one name when it is separated
    # from every candidate with a held-out gain: `flighttrain.diagnose.verdict`)
    verdict_class = rounds[0]["verdict_class"] if selected else None
    final = ctx.refined(current)
    how_far = _how_far(ctx, refs.get((), "closed", base_trial), final, selected)
    fits = _fits(ws_c, base, final, selected)
    timing["total_s"] = time.perf_counter() - t_all
    return Diagnosis(
        verdict=verdict_class["label"] if verdict_class else "none",
        verdict_class=verdict_class,
        selected=selected,
        rounds=tuple(Round.from_json(r) for r in rounds),
        where=where_info,
        how_far=how_far,
        **fits,
        test=_test_record(recipe, z_crit, ctx.fold_sets, cv),
        data=_data_record(dataset, ws_c, bin_samples, names, ctx.ph),
        timing=timing,
    )
