"""Commands that write the answer: ``report``, ``design``."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from ..errors import FlightTrainError, NotIdentified
from . import common
from .app import app
from .common import (
    _allow_bounds_opt,
    _check_choice,
    _check_out,
    _check_system_name,
    _default,
    _iv_text,
    _load_data,
    _out_opt,
    _outliers_opt,
    _overwrite_opt,
    _pitch_col_opt,
    _print_notes,
    _progress,
    _progress_callback,
    _read_calibration,
    _suspension_opt,
    _system,
    _time_col_opt,
    _time_unit_opt,
    console,
)


@app.command("report")
def report_command(
    data_dir: Path = typer.Argument(..., help="IMU data folder (manifest.csv + run CSVs)"),
    out: Optional[Path] = _out_opt("out/report"),
    draws: int = typer.Option(1000, help="parameter draws for the propagation (>= 1000)"),
    seed: int = typer.Option(20251214, help="seed of the parameter draws"),
    recipe: Optional[Path] = typer.Option(
        None, help=f"fit recipe TOML {_default('k and factor per suspension')}"),
    engine: Optional[str] = typer.Option(
        None, help=f"fit's last stage: diffrax or linear {_default('diffrax')}"),
    diagnose: bool = typer.Option(True, help="run the sim-to-real diagnosis (when installed)"),
    profile: bool = typer.Option(True, help="profile likelihoods of k and the torque factor"),
    check: bool = typer.Option(True, help="check the linear fast path against the nonlinear solve"),
    stages_json: Optional[Path] = typer.Option(None, "--stages-json",
                                               help="also write the stage times here"),
    time_col: str = _time_col_opt(),
    pitch_col: str = _pitch_col_opt(),
    time_unit: str = _time_unit_opt(),
    suspension: str = _suspension_opt(),
    outliers: str = _outliers_opt(),
    allow_bounds: bool = _allow_bounds_opt(),
    overwrite: bool = _overwrite_opt(),
    pp_table: Optional[Path] = typer.Option(
        None, "--pp-table", help="published start/stop P-P table (CSV): a real-data calibration "
        "source beside the folder's (the answer's source when the folder is synthetic)"),
    design: list[Path] = typer.Option(
        [], "--design", help="a folder written by `flighttrain design`: its move-design "
        "section goes on the page (repeat for several) [default: none]"),
    run_design: list[str] = typer.Option(
        [], "--run-design", metavar="SYSTEM[:MOVE]", help="design the slew of SYSTEM's MOVE "
        "(spb2:p6m90, quad:20) as `flighttrain design` does, in the report's worker process "
        "beside its stages: the folder goes into the report's, its section on the page "
        "(repeat for several) [default: none]"),
    detection_limits: Optional[Path] = typer.Option(
        None, "--detection-limits", help="the blind benchmark's detection_limits.json: the "
        "page's 'what this rig can and cannot see' [default: none]"),
):
    """Fit, diagnose, transfer, propagate, sweep: write report.html and report.json."""
    if draws < 1:
        raise FlightTrainError(f"--draws must be positive, got {draws}")
    if engine is not None:
        _check_choice("--engine", engine, ("diffrax", "linear"))
    dataset = _load_data(data_dir, time_col, pitch_col, time_unit, outliers, suspension)
    final = _check_out(out or Path("out") / "report", overwrite, inputs=(data_dir,))
    common.compute_setup()
    from .. import calibrate as calib
    from .. import pipeline
    from ..design.request import DesignRequest
    from ..outputs import staged_out_dir

    rec = calib.load_recipe(recipe) if recipe else None
    if pp_table is not None:
        calib.measured_table(pp_table)  # a bad table fails here, before any work
    opts = pipeline.ReportOptions(recipe=rec, engine=engine, n_draws=draws, seed=seed,
                                  diagnose=diagnose, profile=profile, check=check,
                                  pp_table=pp_table, designs=tuple(design),
                                  design_runs=tuple(map(DesignRequest.parse, run_design)),
                                  detection_limits=detection_limits)
    if detection_limits is not None:
        from ..report.detection import load_detection_limits

        load_detection_limits(detection_limits)  # a bad file fails here, before any work
    if design:
        from ..report import load_designs

        load_designs(design)  # a folder that holds no design fails here, before any work
    _print_notes(dataset)
    tasks: dict = {}
    t0 = time.perf_counter()
    with staged_out_dir(final, inputs=(data_dir,), overwrite=overwrite, command="report") as tmp:
        with _progress() as progress:
            cb = _progress_callback(progress, tasks)

            def status(text):
                progress.console.print(f"[dim]{time.perf_counter() - t0:6.1f} s[/dim] {text}")

            report = pipeline.run_report(data_dir, tmp, opts, dataset=dataset, progress=cb,
                                         status=status)
    rep = report.content
    if stages_json is not None:
        _write_stages_json(stages_json, data_dir, final, draws, rep)
    _print_report_summary(rep, final)
    stuck = report.fit.stuck
    if stuck and not allow_bounds:
        raise NotIdentified(
            f"fit did not identify {', '.join(stuck)}: ended at a bound, so the report's "
            f"predictions rest on it (see {final}/calibration.json); pass --allow-bounds to "
            "accept"
        )


@app.command("design")
def design_command(
    system: str = typer.Argument(..., help="quad, single, spb2, or a system .toml file"),
    scenario: Optional[str] = typer.Option(
        None, help=f"SPB2 scenario: pm6 or p6m90 {_default('pm6 for spb2')}"),
    rpm: Optional[int] = typer.Option(
        None, help=f"small-scale run by advertised rpm: 4, 10, 20 {_default('20 for the rig')}"),
    move_deg: Optional[float] = typer.Option(
        None, help=f"custom move: total angle (deg) {_default('the scenario or run')}"),
    move_s: Optional[float] = typer.Option(
        None, help=f"custom move: trapezoid's duration (s) {_default('the scenario or run')}"),
    calibration: Optional[Path] = typer.Option(
        None, help=f"calibration.json (k, torque factor) {_default('the system file, factor 1')}"),
    robust: int = typer.Option(0, help="model draws for the robust design (0: nominal)"),
    max_extra_s: Optional[float] = typer.Option(
        None, help=f"extra move time allowed (s) {_default('max(5 % of the move, one period)')}"),
    max_torque: Optional[float] = typer.Option(
        None, help=f"drive's peak torque (N m) {_default('the thesis trapezoid')}"),
    out: Optional[Path] = _out_opt("out/design_<system>_<move>[_robust]"),
    overwrite: bool = _overwrite_opt(),
):
    """Design the telescope's slew profile so the gondola stays still; write profile.csv,
    baseline_*.csv, design.json and design.png."""
    _check_system_name(system)
    common.compute_setup(pin=True)
    from .. import design as dz
    from ..design.request import default_folder
    from ..outputs import check_out_dir, staged_out_dir

    sys_ = _system(system, False)
    factor, draws = 1.0, None
    if calibration is not None:
        from ..transfer import calibrated, transfer
        from ..uncertainty import draw_calibrated

        raw = _read_calibration(calibration)
        if sys_.name.startswith("spb2"):
            t = transfer(raw, sys_)
            sys_, factor, cal = t.system, t.torque_factor, t.calibration
        else:
            cal = calibrated(raw, sys_.name, source=str(calibration))
            sys_, factor = sys_.replace(rayleigh_k=cal.k), cal.f
        draws = draw_calibrated(cal, max(robust, 1), seed=0)[1] if robust else None
    move = dz.move_for(sys_, scenario=scenario, rpm=rpm, move_deg=move_deg, move_s=move_s,
                       max_torque_nm=max_torque)
    options = dz.DesignOptions(robust_draws=robust, max_extra_s=max_extra_s)
    final = check_out_dir(out or Path("out") / default_folder(sys_, move, robust > 0),
                          overwrite=overwrite)
    t0 = time.perf_counter()
    with staged_out_dir(final, overwrite=overwrite, command="design") as tmp:
        with console.status("designing...") as status:
            run = dz.run_design(sys_, move, options, factor=factor, factor_draws=draws,
                                progress=lambda msg: status.update(msg + "..."))
            dz.write_outputs(run, tmp)
    t = run.result.targets
    console.print(f"designed: ring-down P-P {t['nominal_ratio']:.3g}x below the trapezoid "
                  f"(nonlinear), {t['extra_s']:.3g} s extra of {t['budget_s']:.3g} s"
                  + (f"; worst over the spread {t['spread_ratio']:.3g}x" if "spread_ratio" in t
                     else "") + f" ({time.perf_counter() - t0:.1f} s)")
    console.print(f"wrote {final}/profile.csv, baseline_*.csv, design.json, design.png")


def _write_stages_json(stages_json: Path, data_dir: Path, final: Path, draws: int,
                       rep: dict) -> None:
    """The stage times (`--stages-json`), for benchmarks/results/."""
    import os

    from ..outputs import write_json

    stages_json.parent.mkdir(parents=True, exist_ok=True)
    write_json(stages_json, dict(data_dir=str(data_dir), out=str(final), n_draws=draws,
                                 stages_s=rep["stages_s"], cpu_count=os.cpu_count(),
                                 machine=rep.get("machine"),
                                 note="the diagnosis, then any --run-design, run in a worker "
                                      "process in parallel; diagnosis_wait and design_wait "
                                      "are the time spent waiting for them"))


def _print_report_summary(rep: dict, final: Path) -> None:
    """The provenance, the SPB2 table, the answer and where the page is."""
    console.print(f"data: {rep['data_provenance']['label']}; answer from "
                  f"{rep['answer']['source_label']}")
    table = Table(title="SPB2 start P-P / stop P-P phase envelope (deg): median [90%]")
    for col in ("scenario", "rule", "start P-P", "stop P-P envelope", "P(P-P > 0.1 deg)"):
        table.add_column(col)
    for sc, by_rule in rep["spb2"].items():
        for r, s in by_rule.items():
            if r == "all_rules":
                continue
            table.add_row(sc, r, _iv_text(s["start_pp_deg"]), _iv_text(s["stop_pp_envelope_deg"]),
                          f"{s['p_pp_envelope_exceed_0p1deg']:.3g}")
    console.print(table)
    env = rep["answer"]["envelope"]
    console.print(f"answer: {rep['answer']['verdict']}: upper 90% bound {env['hi90_deg']:.4f} deg "
                  f"({env['margin_factor']:.2f}x), set by {env['rule']} in {env['scenario']}")
    console.print(f"report: {final / 'report.html'} (numbers in report.json); "
                  f"{rep['stages_s']['total']:.0f} s")
