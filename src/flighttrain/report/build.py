"""`build_report`: every stage of the report, from the folder to the page."""

from __future__ import annotations

import base64
import datetime as _dt
import json
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .designs import load_designs
from .diagnosis_view import diagnosed_calibration, finish_diagnosis, start_diagnosis
from .figures import (_nominal_trajectories, _png_saved, data_figure, draws_figure, k_sweep_figure,
                      prediction_figure, profile_figure, section51_figure, trajectory_figure)
from .findings import _answer, _assumptions, _finding3, _worst_phase_settle
from .html import render_html
from .serialize import (SCENARIOS, THRESHOLD_DEG, _clean_summary, _data_json, _pp_table_json,
                        _source_json)
from .sources import _calibration_sources, _torque_variants
from .stages import Stages, _loadavg


def build_report(
    data_dir: str | Path,
    out: str | Path,
    *,
    recipe=None,
    engine: str | None = None,
    n_draws: int = 1000,
    seed: int = 20251214,
    diagnose: bool = True,
    profile: bool = True,
    check: bool = True,
    sweeps: bool = True,
    run_figures: bool = True,
    pp_table: str | Path | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    status: Callable[[str], None] | None = None,
    dataset=None,
    diagnose_args: Sequence[str] = (),
    designs: Sequence[str | Path] = (),
) -> dict:
    """Run every stage and write ``report.json``, ``report.html`` and their companions.

    **Arguments:** `data_dir` the IMU folder; `out` the output folder (never inside the
    data folder); `recipe` a fit recipe (default per-suspension); `engine` the fit's
    last stage (default the recipe's, ``diffrax``); `n_draws` parameter draws (at least
    1000 for the report proper); `seed` of the draws; `diagnose`, `profile`, `check`
    (the nonlinear check of the linear fast path), `sweeps`, `run_figures` (a fit figure
    per run): stages that can be left out (the page says so); `pp_table` a published
    start/stop P-P table (CSV, `flighttrain.fit.measured_table`): a second, real-data
    calibration source (`flighttrain.pptable.pp_table_calibration`) carried to SPB2
    beside the folder's, and the answer's source when the folder is synthetic;
    `progress(stage, i, n)` and `status(text)` callbacks; `dataset` the folder already
    loaded (with the CLI's column, unit, suspension and outlier options), `diagnose_args`
    those options for the diagnosis subprocess; `designs` folders written by
    ``flighttrain design`` (each with ``design.json`` and ``design.png``): their move-design
    sections go on the page (`load_designs`).

    **Returns:** the content of ``report.json``.
    """
    from .. import fit as fitmod
    from .. import linear, pptable, sweep, torque, transfer, uncertainty
    from .. import answer as answer_mod
    from ..imu import load_folder
    from ..outputs import prepare_out_dir, write_csv, write_json, write_text
    from ..plots import fit_overview_figure, fit_run_figure
    from ..provenance import data_provenance
    from ..systems import load_system

    say = status or (lambda s: None)
    data_dir = Path(data_dir)
    design_json, design_figs = load_designs(designs)
    pp_frame = fitmod.measured_table(pp_table) if pp_table is not None else None
    out = prepare_out_dir(out, inputs=(data_dir,))
    stages = Stages()
    load_start = _loadavg()
    figures: dict[str, str] = {}

    diag_handle = None
    if diagnose:
        diag_handle = start_diagnosis(data_dir, out / "diagnosis", diagnose_args)
        if diag_handle is not None:
            say("diagnosis started in a subprocess (flighttrain diagnose)")

    say("loading the data")
    if dataset is None:
        dataset = stages.run("load", load_folder, data_dir)
    prov = data_provenance(data_dir, dataset.runs, dataset.fingerprint())
    say("fitting k and the torque factor (flighttrain.fit)")
    rec = recipe or fitmod.default_recipe()
    result = stages.run("fit", fitmod.fit, dataset, rec, engine=engine, progress=progress)
    cal = fitmod.calibration_dict(result, dataset)
    pp_rows = stages.run("fit", fitmod.pp_comparison, result)
    cal["pp_comparison"] = pp_rows
    write_json(out / "calibration.json", cal)
    suspensions = list(result.layout.suspensions)
    main_susp = (
        transfer.DEFAULT_SUSPENSION
        if transfer.DEFAULT_SUSPENSION in suspensions
        else suspensions[0]
    )
    laplace = uncertainty.laplace_table(cal["parameters"])

    profiles = {}
    if profile:
        say(f"profile likelihoods of k and the torque factor ({main_susp})")
        profiles[main_susp] = stages.run(
            "profile", uncertainty.profile_likelihood, dataset, result, main_susp, progress=progress
        )

    say("transfer to SPB2")
    target = load_system("spb2")
    cals = {
        s: transfer.calibrated(cal, s, source=f"fit of {data_dir} ({s} rope)") for s in suspensions
    }
    pp_cal = {}
    if pp_frame is not None:
        say(f"calibrating on the published P-P table {pp_table}")
        pp_cal = stages.run(
            "pp_table", pptable.pp_table_calibration, pp_frame, source=str(pp_table)
        )
    all_susp = list(dict.fromkeys([*suspensions, *pp_cal]))
    modes_by_susp = stages.run(
        "transfer",
        lambda: {
            s: (transfer.pitch_mode(load_system(s)), transfer.pitch_mode(target))
            for s in all_susp
        },
    )
    sources = _calibration_sources(
        data_dir, prov, cals[main_susp], pp_table, pp_cal, main_susp
    )
    primary = next(src for src in sources if src["used_for_answer"])
    p_cal = primary["calibrated"]
    transfers = {
        r: transfer.transfer(p_cal, target, r, modes=modes_by_susp[p_cal.suspension])
        for r in transfer.RULES
    }
    rules = list(transfer.RULES)
    scenarios = {n: torque.spb2_scenario(n) for n in SCENARIOS}
    torque_variants = _torque_variants(cals, pp_cal, n_draws, seed)

    src_preds = {}
    for src in sources:
        cal_s = src["calibrated"]
        say(f"propagating {n_draws} parameter draws of {src['id']} to SPB2 (vmapped)")
        src_preds[src["id"]] = stages.run(
            "uncertainty",
            uncertainty.propagate,
            cal_s,
            target,
            scenarios,
            modes_by_susp[cal_s.suspension],
            rules=rules,
            n_draws=n_draws,
            seed=seed,
            check=check and src is primary,
            progress=progress,
            torque_variants=torque_variants,
        )
    pred = src_preds[primary["id"]]
    air = transfer.float_air_inputs(
        target,
        modes_by_susp[p_cal.suspension][1],
        p_cal.f * transfer.predicted_amplitude_rad(target),
    )

    say("structural variants")
    uncal = transfer.Calibrated(
        suspension=main_susp,
        k=9.0,
        f=1.0,
        cov=np.zeros((2, 2)),
        source="thesis values: k = 9 (Table 5.3), torque factor 1",
    )
    nominal_f = transfer.Calibrated(
        suspension=main_susp,
        k=cals[main_susp].k,
        f=1.0,
        cov=np.diag([cals[main_susp].cov[0, 0], 0.0]),
        source="calibrated k, nominal torque (factor 1)",
    )
    variants = {}
    for s in suspensions:
        if s != main_susp:
            for r in rules:
                variants[f"calibrated ({s}), {r}"] = (cals[s], r, "exact")
    variants[f"thesis model, calibrated ({main_susp}), same_k"] = (
        cals[main_susp],
        "same_k",
        "thesis",
    )
    variants["nominal torque (f = 1), calibrated k, same_k"] = (nominal_f, "same_k", "exact")
    variants["uncalibrated exact model: k = 9, f = 1"] = (uncal, "same_k", "exact")
    variants["uncalibrated thesis model: k = 9, f = 1 (Table 5.4)"] = (uncal, "same_k", "thesis")
    struct = stages.run(
        "uncertainty",
        uncertainty.structural,
        variants,
        target,
        scenarios,
        modes_by_susp,
        n_draws=n_draws,
        seed=seed,
    )

    sweep_json: dict[str, Any] = {}
    if sweeps:
        say("sweeps: section 5.1 (telescope mass x speed) and SPB2 k")
        s51, trends = stages.run(
            "sweeps",
            sweep.section51,
            target,
            progress=((lambda d, n: progress("sweep 5.1", d, n)) if progress else None),
        )
        write_csv(out / "sweep_section51.csv", s51.columns())
        k_vals = np.logspace(0, np.log10(5000.0), 60)
        k_rows = {}
        for sc_name, sc in scenarios.items():
            r = stages.run(
                "sweeps",
                sweep.run_sweep,
                target,
                sc.scale_torque(p_cal.f),
                [("rayleigh_k", k_vals)],
            )
            k_rows[sc_name] = r.columns()
            write_csv(out / f"sweep_rayleigh_k_{sc_name}.csv", r.columns())
        start_r2 = min(v["r2"] for v in trends["vs_mass"]["start_pp_deg"].values())
        stop_r2 = min(v["r2"] for v in trends["vs_mass"]["stop_pp_deg"].values())
        speed_r2 = min(v["r2"] for v in trends["vs_speed"]["start_pp_deg"].values())
        sweep_json = dict(
            section51=dict(
                masses_kg=list(sweep.SECTION51_MASSES),
                speeds_deg_s=list(sweep.SECTION51_SPEEDS),
                rows={k: v.tolist() for k, v in s51.columns().items()},
                trends=trends,
                min_r2_start_vs_mass=start_r2,
                min_r2_stop_vs_mass=stop_r2,
                min_r2_start_vs_speed=speed_r2,
                telescope=dict(
                    (k, np.asarray(v).tolist()) for k, v in sweep.telescope_check().items()
                ),
                n_devices=s51.n_devices,
                rayleigh_k=float(target.rayleigh_k),
                torque_factor=1.0,
                csv="sweep_section51.csv",
            ),
            rayleigh_k={
                sc: dict(
                    csv=f"sweep_rayleigh_k_{sc}.csv",
                    torque_factor=p_cal.f,
                    rows={k: v.tolist() for k, v in rows.items()},
                )
                for sc, rows in k_rows.items()
            },
        )
        if run_figures:
            figures["section51"] = stages.run("figures", section51_figure, s51, trends)
            figures["k_sweep"] = stages.run(
                "figures", k_sweep_figure, k_rows, {r: t.k_target for r, t in transfers.items()}
            )

    say("modes")
    modes_json = dict(
        rig={
            s: linear.mode_table(load_system(s).replace(rayleigh_k=cals[s].k)) for s in suspensions
        },
        spb2={r: linear.mode_table(t.system) for r, t in transfers.items()},
    )

    say("figures")
    if run_figures:
        figures["data"] = stages.run("figures", data_figure, dataset)
        figures["fit_overview"] = stages.run(
            "figures",
            lambda: _png_saved(fit_overview_figure(result.runs, pp_rows, result.parameters)),
        )
        preds = result.predictions()
        for s in suspensions:
            b = result.batches[s]
            for i, run in enumerate(b.runs):
                if run.trial != min(r.trial for r in b.runs):
                    continue
                figures[f"fit_{run.run_id}"] = stages.run(
                    "figures",
                    lambda: _png_saved(
                        fit_run_figure(
                            b.t[i],
                            b.y[i],
                            preds[s][i],
                            b.mask[i],
                            run.run_id,
                            run.motor_on_s,
                            run.motor_off_s,
                            float(b.sigma[i]),
                        )
                    ),
                )
        if profiles:
            figures["profile"] = stages.run("figures", profile_figure, profiles)
        trajs = stages.run("figures", _nominal_trajectories, target, scenarios, transfers)
        for sc_name, sc in scenarios.items():
            figures[f"trajectory_{sc_name}"] = stages.run(
                "figures",
                trajectory_figure,
                trajs[sc_name],
                float(sc.t_on[0]),
                float(sc.motor_off[-1]),
                f"SPB2 {sc_name}: payload pitch at the calibrated values, by transfer rule",
            )
        figures["draws"] = stages.run("figures", draws_figure, pred.draws, rules)

    say("waiting for the diagnosis" if diag_handle else "no diagnosis module")
    t_wait = time.perf_counter()
    diag = (
        finish_diagnosis(diag_handle)
        if diagnose
        else dict(available=False, note="diagnosis left out (--no-diagnose)")
    )
    stages.times["diagnosis_wait"] = time.perf_counter() - t_wait
    if "wall_s" in diag:
        stages.times["diagnosis"] = diag["wall_s"]
    dcal, dname = diagnosed_calibration(diag, main_susp, cals[main_susp])
    if dcal is not None:
        more = {f"diagnosed effect ({dname}) refit, same_k": (dcal, "same_k", "exact")}
        extra = stages.run(
            "uncertainty",
            uncertainty.structural,
            more,
            target,
            scenarios,
            modes_by_susp,
            n_draws=n_draws,
            seed=seed,
        )
        for sc in SCENARIOS:
            struct[sc].update(extra[sc])
    elif diag.get("available") and dname not in (None, "none"):
        diag["note"] = (
            f"the diagnosis selects {dname!r} but reports no refitted k and "
            "torque factor; its effect on SPB2 is not propagated"
        )
    elif diag.get("available"):
        diag["note"] = (
            "the diagnosis selects no effect (none passes its held-out test): the "
            "calibration stands as fitted"
        )

    spb2_json = {sc: {r: _clean_summary(pred.summary[sc][r]) for r in rules} for sc in SCENARIOS}
    for sc in SCENARIOS:
        env = {}
        for key in ("start_pp_deg", "stop_pp_deg", "max_abs_pitch_deg"):
            env[key] = dict(
                lo90=min(spb2_json[sc][r][key]["lo90"] for r in rules),
                hi90=max(spb2_json[sc][r][key]["hi90"] for r in rules),
            )
        env["p_exceed_0p1deg"] = max(spb2_json[sc][r]["p_exceed_0p1deg"] for r in rules)
        spb2_json[sc]["all_rules"] = env
        for key in ("stop_pp_envelope_deg", "max_abs_pitch_envelope_deg"):
            env[key] = dict(
                lo90=min(spb2_json[sc][r][key]["lo90"] for r in rules),
                hi90=max(spb2_json[sc][r][key]["hi90"] for r in rules),
                set_by=max(rules, key=lambda r: spb2_json[sc][r][key]["hi90"]),
            )
    _worst_phase_settle(spb2_json, modes_by_susp[p_cal.suspension][1], rules)
    sources_json = [
        _source_json(src, src_preds[src["id"]], rules) for src in sources
    ]
    for src in sources_json:  # the primary's predictions are the top-level ``spb2``
        if src["used_for_answer"]:
            src["spb2"] = {sc: {r: spb2_json[sc][r] for r in rules} for sc in SCENARIOS}
    answer_json = answer_mod.build_answer(
        next(s for s in sources_json if s["used_for_answer"]), sources_json, rules
    )
    struct_json = {
        sc: {lab: _clean_summary(s) for lab, s in struct[sc].items()} for sc in SCENARIOS
    }
    if run_figures:
        figures["prediction"] = stages.run(
            "figures", prediction_figure, spb2_json, struct_json, rules
        )

    report = dict(
        meta=dict(
            title="EUSO-SPB2 pitch from the telescope's rotation: prediction and uncertainty",
            created=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            data_dir=str(data_dir),
            data_sha256=dataset.fingerprint(),
            pp_table=str(pp_table) if pp_table is not None else None,
            versions=fitmod.versions(),
            n_draws=n_draws,
            seed=seed,
            threshold_deg=THRESHOLD_DEG,
            settle_threshold_deg=sweep.DEFAULT_SETTLE_DEG,
            transferred_suspension=p_cal.suspension,
            rules=rules,
            stages_skipped=[
                n
                for n, on in (
                    ("diagnosis", diagnose),
                    ("profile", profile),
                    ("nonlinear check", check),
                    ("sweeps", sweeps),
                )
                if not on
            ],
        ),
        data_provenance=prov,
        calibration_sources=sources_json,
        pp_table_calibration=_pp_table_json(pp_cal),
        data=_data_json(dataset, result),
        calibration=dict(
            parameters=laplace,
            converged=result.converged,
            loss=result.loss,
            engine=result.engine,
            identifiability=result.identifiability,
            pp_comparison=pp_rows,
            profile=profiles,
            correlation=result.correlation,
            wall_s=result.wall_s,
        ),
        diagnosis={k: v for k, v in diag.items() if k != "raw"},
        transfer={r: t.as_dict() for r, t in transfers.items()},
        float_air=air,
        spb2=spb2_json,
        checks=dict(nonlinear=pred.checks),
        structural=struct_json,
        finding3=_finding3(spb2_json, struct_json, main_susp),
        sweeps=sweep_json,
        modes=modes_json,
        assumptions=_assumptions(spb2_json, struct_json, pred.checks, diag, main_susp, rules),
        answer=dict(_answer(spb2_json, struct_json, rules), **answer_json),
        answer_table=answer_mod.answer_rows(sources_json, rules),
        design=design_json,
    )
    figures.update(design_figs)
    stages.times["total"] = stages.total
    report["stages_s"] = dict(stages.times)
    report["machine"] = dict(
        cpu_count=os.cpu_count(), loadavg_start=load_start, loadavg_end=_loadavg()
    )
    write_json(out / "report.json", report)
    t = time.perf_counter()
    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    for name, b64 in figures.items():  # the page embeds them; copies for other uses
        (fig_dir / f"{name}.png").write_bytes(base64.b64decode(b64))
    page = render_html(json.loads((out / "report.json").read_text(encoding="utf-8")), figures)
    write_text(out / "report.html", page)
    report["stages_s"]["html"] = time.perf_counter() - t
    report["stages_s"]["total"] = stages.total
    write_json(out / "report.json", report)
    return report

