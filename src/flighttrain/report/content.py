"""report.json's content, assembled from the pipeline's typed stage results (its schema:
the keys of earlier versions, extended, never removed)."""

from __future__ import annotations

import datetime as _dt


def report_content(data_dir, dataset, prov, fitted, profiles, pred,
             diag, sweep_json, designs, opts, stages,
             figures: dict, limits=None) -> dict:
    """The content of report.json (without the stage times and the machine), from the
    pipeline's stages: `fitted` (`pipeline.FitOutcome`), `pred`
    (`pipeline.SPB2Prediction`), `diag` (`DiagnosisView`), `opts`
    (`pipeline.ReportOptions`), `limits` the blind benchmark's detection limits
    (`report.detection.DetectionLimits`, or None); the prediction figure goes into
    ``figures``."""
    from .. import answer as answer_mod
    from .. import linear, uncertainty
    from ..systems import load_system
    from . import figures as figs
    from . import findings
    from . import serialize as ser
    from .detection import NOT_GIVEN

    rules, main = pred.rules, fitted.main_suspension
    spb2_json = ser.spb2_json(pred.main, rules)
    findings.worst_phase_settle(spb2_json, pred.modes_by_susp[pred.primary["calibrated"]
                                                              .suspension][1], rules)
    sources_json = [ser.source_json(src, pred.by_source[src["id"]], rules)
                    for src in pred.sources]
    for src in sources_json:  # the primary's predictions are the top-level ``spb2``
        if src["used_for_answer"]:
            src["spb2"] = {sc: {r: spb2_json[sc][r] for r in rules} for sc in ser.SCENARIOS}
    answer_json = answer_mod.build_answer(
        next(s for s in sources_json if s["used_for_answer"]), sources_json, rules)
    struct = {sc: {key: s.to_json() for key, s in pred.structural[sc].items()}
              for sc in ser.SCENARIOS}  # by `uncertainty.Variant` key; report.json by label
    struct_json = {sc: {pred.variants[key].label: s for key, s in struct[sc].items()}
                   for sc in ser.SCENARIOS}
    if opts.run_figures:
        figures["prediction"] = stages.run("figures", figs.prediction_figure, spb2_json,
                                           struct_json, rules)
    result = fitted.result
    return dict(
        meta=_meta(data_dir, dataset, pred, opts),
        data_provenance=prov,
        calibration_sources=sources_json,
        pp_table_calibration=ser.pp_table_json(pred.pp_cal),
        data=ser.data_json(dataset, result),
        calibration=dict(
            parameters=uncertainty.laplace_table(fitted.calibration["parameters"]),
            converged=result.converged,
            loss=result.loss,
            engine=result.engine,
            identifiability=result.identifiability,
            pp_comparison=fitted.pp_rows,
            profile=profiles,
            correlation=result.correlation,
            wall_s=result.wall_s,
        ),
        diagnosis=diag.to_json(),
        detection_limits=NOT_GIVEN if limits is None else limits.to_json(),
        transfer={r: t.as_dict() for r, t in pred.transfers.items()},
        float_air=pred.float_air,
        spb2=spb2_json,
        checks=dict(nonlinear=pred.main.checks),
        structural=struct_json,
        finding3=findings.finding3(spb2_json, struct),
        sweeps=sweep_json,
        modes=dict(
            rig={s: linear.mode_table(load_system(s).replace(rayleigh_k=pred.cals[s].k))
                 for s in fitted.suspensions},
            spb2={r: linear.mode_table(t.system) for r, t in pred.transfers.items()},
        ),
        assumptions=findings.assumptions(spb2_json, struct, pred.variants, pred.main.checks,
                                         diag.to_json(), main, rules),
        answer=dict(findings.answer(spb2_json, struct, rules), **answer_json),
        answer_table=answer_mod.answer_rows(sources_json, rules),
        design=designs,
    )


def _meta(data_dir, dataset, pred, opts) -> dict:
    """report.json's ``meta``: title, time, data, versions, draws, thresholds, rules."""
    from .. import calibrate as calib
    from .. import sweep
    from . import serialize as ser

    return dict(
        title="EUSO-SPB2 pitch from the telescope's rotation: prediction and uncertainty",
        created=_dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        data_dir=str(data_dir),
        data_sha256=dataset.fingerprint(),
        pp_table=str(opts.pp_table) if opts.pp_table is not None else None,
        versions=calib.versions(),
        n_draws=opts.n_draws,
        seed=opts.seed,
        threshold_deg=ser.THRESHOLD_DEG,
        settle_threshold_deg=sweep.DEFAULT_SETTLE_DEG,
        transferred_suspension=pred.primary["calibrated"].suspension,
        rules=pred.rules,
        stages_skipped=opts.skipped,
    )
