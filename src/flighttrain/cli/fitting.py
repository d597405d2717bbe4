"""Commands that calibrate and transfer: ``fit``, ``transfer``."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from ..constants import TRANSFER_RULES
from ..errors import FlightTrainError, NotIdentified
from . import common
from .app import app
from .common import (
    _allow_bounds_opt,
    _check_choice,
    _check_out,
    _check_system_name,
    _default,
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
    _time_col_opt,
    _time_unit_opt,
    console,
)


@app.command("fit")
def fit_command(
    data_dir: Path = typer.Argument(..., help="IMU data folder (manifest.csv + run CSVs)"),
    recipe: Optional[Path] = typer.Option(
        None, help=f"fit recipe TOML (fitting/*.toml) {_default('k and factor per suspension')}"),
    suspension: str = _suspension_opt(),
    engine: Optional[str] = typer.Option(
        None, help=f"final stage: diffrax or linear {_default('the recipe engine, diffrax')}"),
    pp_table: Optional[Path] = typer.Option(
        None, "--pp-table", help="summary mode: fit the torque factor to this P-P table instead"),
    out: Optional[Path] = _out_opt("out/fit_<folder name>"),
    time_col: str = _time_col_opt(),
    pitch_col: str = _pitch_col_opt(),
    time_unit: str = _time_unit_opt(),
    outliers: str = _outliers_opt(),
    plots: bool = typer.Option(True, help="write a figure per run and an overview"),
    allow_bounds: bool = _allow_bounds_opt(),
    overwrite: bool = _overwrite_opt(),
):
    """Calibrate Rayleigh k and the torque factor on IMU traces; write calibration.json."""
    if engine is not None:
        _check_choice("--engine", engine, ("diffrax", "linear"))
    _check_choice("--suspension", suspension, ("all", "quad", "single"))
    if pp_table is not None:
        return _fit_pp_table(pp_table, recipe, suspension, out, overwrite)
    dataset = _load_data(data_dir, time_col, pitch_col, time_unit, outliers)
    final = _check_out(out or Path("out") / f"fit_{Path(data_dir).resolve().name}", overwrite,
                       inputs=(data_dir,))
    common.compute_setup()
    from .. import calibrate as calib
    from ..outputs import staged_out_dir, write_json, write_text
    from ..pipeline import fit_stage

    rec = calib.load_recipe(recipe) if recipe else calib.default_recipe()
    _print_notes(dataset)
    tasks: dict = {}
    with staged_out_dir(final, inputs=(data_dir,), overwrite=overwrite, command="fit") as out:
        with _progress() as progress:
            cb = _progress_callback(progress, tasks)
            fitted = fit_stage(dataset, rec, suspension=suspension, engine=engine, progress=cb)
            cb.finish()
        result, pp_rows, cal = fitted.result, fitted.pp_rows, fitted.calibration
        write_json(out / "calibration.json", cal)
        stuck = fitted.stuck
        _print_calibration(result, cal, stuck)
        if pp_rows:
            from ..report.markdown import pp_markdown

            write_text(out / "pp_comparison.md", pp_markdown(pp_rows))
            console.print(_pp_table(pp_rows))
        if plots:
            _fit_figures(result, pp_rows, out)
    console.print(f"wrote {final}/calibration.json" + (", pp_comparison.md" if pp_rows else "")
                  + (", overview.png and a figure per run" if plots else ""))
    if stuck and not allow_bounds:
        raise NotIdentified(
            f"fit did not identify {', '.join(stuck)}: ended at a bound (standard errors not "
            f"meaningful; see {final}/calibration.json); check the data (outliers, --time-unit, "
            "motor times) or pass --allow-bounds to accept"
        )


def _pp_table(rows: list[dict]) -> Table:
    """The P-P comparison as a rich table (deg)."""
    table = Table(title="P-P pitch (deg): the published thesis table (Tables 4.6/4.8) against "
                        "the model, errors in units of the table's error; measured in this folder")
    for col in ("suspension", "rpm", "peak", "published thesis table", "error",
                "measured in this folder", "uncalibrated (k=9, f=1)", "calibrated"):
        table.add_column(col, justify="left" if col in ("suspension", "peak") else "right")
    for r in rows:
        folder = r.get("folder_measured_deg")
        table.add_row(r["suspension"], f"{r['rpm']:g}", str(r["peak"]),
                      f"{r['measured_deg']:.3f}", f"{r['measured_err_deg']:.3f}",
                      "-" if folder is None else f"{folder:.3f}",
                      f"{r['uncalibrated_deg']:.4f} ({r['uncalibrated_z']:+.1f})",
                      f"{r['calibrated_deg']:.4f} ({r['calibrated_z']:+.1f})")
    chi_u = sum(r["uncalibrated_z"] ** 2 for r in rows)
    chi_c = sum(r["calibrated_z"] ** 2 for r in rows)
    table.caption = (f"sum of squared errors: uncalibrated {chi_u:.1f}, calibrated {chi_c:.1f} "
                     f"({len(rows)} rows)")
    return table


@app.command("transfer")
def transfer_command(
    calibration: Path = typer.Argument(..., help="calibration.json written by `flighttrain fit`"),
    system: str = typer.Option("spb2", help="target system: spb2 or a system .toml file"),
    rule: str = typer.Option(
        "all", help="same_k, same_zeta, inertia_scaled, float_air, zero_damping, or all"),
    suspension: str = typer.Option("quad", help="whose calibration transfers: quad or single"),
    out: Optional[Path] = _out_opt("out/transfer"),
    overwrite: bool = _overwrite_opt(),
):
    """Carry a rig calibration to SPB2 under the named transfer rules; write transfer.json."""
    if rule != "all" and rule not in TRANSFER_RULES:
        raise FlightTrainError(f"--rule: unknown transfer rule {rule!r}; use one of "
                               f"{list(TRANSFER_RULES)} or all")
    _check_choice("--suspension", suspension, ("quad", "single"))
    if system != "spb2":
        _check_system_name(system)
    raw = _read_calibration(calibration)
    final = _check_out(out or Path("out") / "transfer", overwrite)
    common.compute_setup()
    from .. import transfer as tr
    from ..drive import spb2_scenario
    from ..outputs import staged_out_dir, write_json
    from ..sweep import response_metrics

    rules = list(tr.RULES) if rule == "all" else [tr.check_rule(rule)]
    cal = tr.calibrated(raw, suspension, source=str(calibration))
    with staged_out_dir(final, overwrite=overwrite, command="transfer") as out:
        with console.status("pitch modes and the transferred systems..."):
            results = tr.transfer_all(cal, system)
        is_spb2 = results[rules[0]].system.name.startswith("spb2")
        table = Table(title=f"{suspension} calibration -> {results[rules[0]].system.name}: "
                            f"k = {cal.k:.4g} N m s, torque factor {cal.f:.4g}")
        for col in ("rule", "k (N m s)", "zeta", "start P-P pm6", "stop P-P pm6",
                    "stop P-P p6m90"):
            table.add_column(col, justify="right" if col != "rule" else "left")
        payload = dict(calibration=str(calibration), suspension=suspension, rules={})
        for r in rules:
            t = results[r]
            row = t.as_dict()
            if is_spb2:
                with console.status(f"nominal SPB2 response ({r})..."):
                    for sc in ("pm6", "p6m90"):
                        m = response_metrics(t.system,
                                             spb2_scenario(sc).scale_torque(t.torque_factor))
                        row[sc] = {k: float(v) for k, v in m.items()}
            payload["rules"][r] = row
            table.add_row(r, f"{t.k_target:.4g}",
                          f"{row['target_pitch_mode']['damping_ratio']:.3g}",
                          *([f"{row['pm6']['start_pp_deg']:.5f}",
                             f"{row['pm6']['stop_pp_deg']:.5f}",
                             f"{row['p6m90']['stop_pp_deg']:.5f}"] if is_spb2 else ["-"] * 3))
        write_json(out / "transfer.json", payload)
    console.print(table)
    for r in rules:
        console.print(f"[bold]{r}[/bold]: {tr.RULES[r].formula}; assumes {tr.RULES[r].assumption}")
    console.print(f"wrote {final}/transfer.json")


def _fit_pp_table(pp_table: Path, recipe, suspension: str, out, overwrite: bool) -> None:
    """`fit --pp-table`: the torque factor fitted to a published P-P table."""
    common.compute_setup()
    from .. import calibrate as calib
    from ..outputs import staged_out_dir, write_json

    rec = calib.load_recipe(recipe) if recipe else calib.default_recipe()
    table = calib.measured_table(pp_table)
    if suspension != "all":
        table = table[table["suspension"] == suspension]
    final = _check_out(out or Path("out") / f"fit_pp_{Path(pp_table).stem}", overwrite)
    summary = calib.fit_pp_table(table, rec)
    with staged_out_dir(final, overwrite=overwrite, command="fit --pp-table") as tmp:
        write_json(tmp / "calibration.json", dict(mode="pp_table", source=str(pp_table),
                                                  **summary, versions=calib.versions()))
    for name, p in summary["parameters"].items():
        console.print(f"{name} = {p['value']:.4f} ± {p['stderr']:.4f} "
                      f"(chi2 {p['chi2']:.2f} on {p['dof']} dof)")
    console.print(f"[dim]{summary['caveat']}[/dim]")
    console.print(f"wrote {final}/calibration.json")


def _print_calibration(result, cal: dict, stuck: list[str]) -> None:
    """The fitted parameters, the convergence and the identifiability notes."""
    table = Table(title=f"calibration ({result.engine}, {result.wall_s:.1f} s)")
    for col in ("parameter", "value", "stderr (HAC)", "stderr (white)", "note"):
        table.add_column(col)
    for name, p in result.parameters.items():
        bound = p["at_bound"]
        table.add_row(name, f"{p['value']:.5g}",
                      "n/a" if bound else f"{p['stderr']:.3g}",
                      "n/a" if bound else f"{p['stderr_white']:.3g}",
                      "AT BOUND: not identified" if bound else "")
    console.print(table)
    conv = cal["convergence"]
    console.print(f"converged: {conv['converged']} (Gauss-Newton predicted decrease "
                  f"{conv['gn_predicted_decrease']:.2g} < 1e-3), loss {conv['loss']:.6g}, "
                  f"|gradient| {conv['gradient_norm_internal']:.3g} (internal parameters)"
                  + (f"; NOT identified: {', '.join(stuck)} at a bound" if stuck else ""))
    ident = result.identifiability
    for key, label in (("no_effect", "no effect on the loss"),
                       ("flat_directions", "flat directions"),
                       ("correlated_pairs", "correlated above 0.95"),
                       ("at_bound", "at a bound")):
        if ident[key]:
            console.print(f"[yellow]identifiability: {label}:[/yellow] {ident[key]}")


def _fit_figures(result, pp_rows, out: Path) -> None:
    """A figure per run (drawn in worker processes) and the overview (drawn here
    meanwhile)."""
    import numpy as np

    from ..plots import fit_overview_figure, save_figure, save_run_figures

    preds = result.predictions()
    jobs = []
    for s in result.layout.suspensions:
        b = result.batches[s]
        for i, run in enumerate(b.runs):
            args = (np.asarray(b.t[i]), np.asarray(b.y[i]), np.asarray(preds[s][i]),
                    np.asarray(b.mask[i]), run.run_id, float(run.motor_on_s),
                    float(run.motor_off_s), float(b.sigma[i]))
            jobs.append((out / f"fit_{run.run_id}.png", args))
    save_run_figures(jobs, meanwhile=lambda: save_figure(
        fit_overview_figure(result.runs, pp_rows, result.parameters), out / "overview.png"))
