"""The ``flighttrain`` command line (typer + rich).

The library never prints or exits; this module turns `FlightTrainError` and bad
arguments into one clear line on stderr and exit code 2, shows progress, and prints
where it wrote its outputs.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Optional

import typer
from typer.exceptions import TyperException
from rich.console import Console
from rich.table import Table

from .errors import FlightTrainError

app = typer.Typer(
    add_completion=False,
    pretty_exceptions_enable=False,
    no_args_is_help=True,
    help="Differentiable simulator of balloon flight trains: simulate, fit, diagnose, report.",
)
console = Console()


def _system(system: str, second_ring: bool):
    from .systems import load_system

    return load_system(system, second_ring=True if second_ring else None)


def _scenario(system, scenario: Optional[str], rpm: Optional[int], duration, decel: str):
    from . import torque

    if scenario is not None and rpm is not None:
        raise FlightTrainError("give either --scenario or --rpm, not both")
    is_spb2 = system.name.startswith("spb2")
    if scenario is None and rpm is None:
        if is_spb2:
            scenario = "pm6"
        elif system.name in ("quad", "single"):
            rpm = 20
        else:
            raise FlightTrainError(f"{system.name}: give --scenario pm6|p6m90 or --rpm 4|10|20")
    if scenario is not None:
        sc, label = torque.spb2_scenario(scenario), scenario
    else:
        sc, label = torque.smallscale_scenario(rpm, decel=decel), f"{rpm}rpm"
    if duration is not None:
        import equinox as eqx
        import jax.numpy as jnp

        last = float(sc.edges()[-2])
        if duration <= last:
            raise FlightTrainError(
                f"--duration {duration}: must exceed the end of the last move ({last:g} s)"
            )
        sc = eqx.tree_at(lambda s: s.t_end, sc, jnp.asarray(float(duration)))
    return sc, label


@app.command()
def simulate(
    system: str = typer.Argument(..., help="quad, single, spb2, or a system .toml file"),
    scenario: Optional[str] = typer.Option(None, help="SPB2 scenario: pm6 or p6m90"),
    rpm: Optional[int] = typer.Option(None, help="small-scale run by advertised rpm: 4, 10, 20"),
    mode: str = typer.Option("exact", help="exact (rigid body) or thesis (Listing A.1)"),
    duration: Optional[float] = typer.Option(None, help="end time of the run (s)"),
    dt: Optional[float] = typer.Option(None, help="output sampling (s)"),
    decel: str = typer.Option("at_off", help="small-scale deceleration: at_off or listing"),
    second_ring: bool = typer.Option(False, "--second-ring", help="add SPB2's second ring"),
    threshold: float = typer.Option(0.1, help="settle threshold on |pitch| (deg)"),
    out: Optional[Path] = typer.Option(None, help="output folder"),
):
    """Simulate one run; write trajectory.csv, summary.json and pitch.png."""
    from . import linear
    from . import simulate as sim
    from .outputs import prepare_out_dir, write_csv, write_json
    from .plots import pitch_figure, save_figure
    from .runtime import pin_to_one_core
    from .trajectory import summary

    if mode not in ("exact", "thesis"):
        raise FlightTrainError(f"--mode must be 'exact' or 'thesis', got {mode!r}")
    if dt is not None and dt <= 0:
        raise FlightTrainError(f"--dt must be positive, got {dt}")
    if threshold <= 0:
        raise FlightTrainError(f"--threshold must be positive, got {threshold}")
    sys_ = _system(system, second_ring)
    sc, label = _scenario(sys_, scenario, rpm, duration, decel)
    out = prepare_out_dir(out or Path("out") / f"simulate_{sys_.name}_{label}_{mode}")
    pin_to_one_core()
    with console.status(f"solving {sys_.name} / {label} ({mode})..."):
        t0 = time.perf_counter()
        traj = sim.simulate(sys_, sc, mode=mode, dt=dt)
        wall = time.perf_counter() - t0
    summ = summary(traj, sc, threshold_deg=threshold)
    modes = linear.mode_table(sys_, mode)
    window = float(linear.dominant_pitch_period(sys_, mode))
    write_csv(
        out / "trajectory.csv",
        dict(time_s=traj.t, pitch_deg=traj.pitch_deg, roll_deg=traj.roll_deg, yaw_deg=traj.yaw_deg),
    )
    write_json(
        out / "summary.json",
        dict(
            system=sys_.name, scenario=label, mode=mode, **summ,
            pp_window_s=window, wall_time_s=wall, modes=modes,
            pp_definition="max - min of payload pitch over one damped period of the dominant "
            "pitch mode after the first motor-on (start) and after the last motor-off (stop)",
        ),
    )
    fig = pitch_figure(
        traj.t, traj.pitch_deg, traj.roll_deg, traj.yaw_deg,
        float(sc.t_on[0]), float(sc.motor_off[-1]), window,
        f"{sys_.name} / {label} ({mode} mode)",
    )
    save_figure(fig, out / "pitch.png")
    console.print(
        f"start P-P {summ['start_pp_deg']:.5f} deg, stop P-P {summ['stop_pp_deg']:.5f} deg, "
        f"max |pitch| {summ['max_abs_pitch_deg']:.5f} deg, settle {summ['settle_time_s']:.1f} s "
        f"({summ['solver_steps']} steps, {wall:.2f} s)"
    )
    console.print(f"wrote {out}/trajectory.csv, summary.json, pitch.png")


@app.command()
def modes(
    system: str = typer.Argument(..., help="quad, single, spb2, or a system .toml file"),
    mode: str = typer.Option("exact", help="exact or thesis"),
    second_ring: bool = typer.Option(False, "--second-ring"),
):
    """Print the linear modes at rest: frequency, period, damping ratio, shape."""
    from .linear import mode_table

    if mode not in ("exact", "thesis"):
        raise FlightTrainError(f"--mode must be 'exact' or 'thesis', got {mode!r}")
    sys_ = _system(system, second_ring)
    rows = mode_table(sys_, mode)
    table = Table(title=f"{sys_.name} linear modes ({mode} mode, k = {float(sys_.rayleigh_k):g})")
    for col in ("mode", "f (Hz)", "period (s)", "zeta", "tau (s)", "main", "shape"):
        table.add_column(col, justify="right" if col != "shape" else "left",
                         no_wrap=col != "shape")
    for r in rows:
        shape = " ".join(f"{k}{v:+.2f}" for k, v in r["shape"].items() if abs(v) >= 0.005)
        mark = " *" if r["dominant_pitch_mode"] else ""
        table.add_row(
            f"{r['mode']}{mark}", f"{r['frequency_hz']:.5f}",
            f"{r['period_s']:.4f}" if r["frequency_hz"] > 0 else "-",
            f"{r['damping_ratio']:.2e}", f"{r['time_constant_s']:.4g}",
            r["dominant_coordinate"], shape,
        )
    console.print(table)
    console.print("* dominant pitch mode (its damped period is the P-P window)")


def _progress_callback(progress, tasks):
    labels = {"adam": "robust start (optax Adam)", "lm": "Levenberg-Marquardt"}

    def cb(stage, i, n):
        if stage not in tasks:
            tasks[stage] = progress.add_task(labels.get(stage, stage), total=n)
        progress.update(tasks[stage], completed=i, total=n)

    return cb


def _load_data(data_dir: Path, time_col: str, pitch_col: str, time_unit: str):
    from .imu import load_folder

    if time_unit not in ("s", "ms", "us"):
        raise FlightTrainError(f"--time-unit must be s, ms or us, got {time_unit!r}")
    return load_folder(data_dir, time_col=time_col, pitch_col=pitch_col, time_unit=time_unit)


@app.command("fit")
def fit_command(
    data_dir: Path = typer.Argument(..., help="IMU data folder (manifest.csv + run CSVs)"),
    recipe: Optional[Path] = typer.Option(None, help="fit recipe TOML (fitting/*.toml)"),
    suspension: str = typer.Option("all", help="quad, single or all"),
    engine: Optional[str] = typer.Option(None, help="final stage: diffrax (default) or linear"),
    pp_table: Optional[Path] = typer.Option(
        None, "--pp-table", help="summary mode: fit the torque factor to this P-P table instead"),
    out: Optional[Path] = typer.Option(None, help="output folder"),
    time_col: str = typer.Option("time_s", help="time column of the run files"),
    pitch_col: str = typer.Option("pitch_deg", help="pitch column of the run files"),
    time_unit: str = typer.Option("s", help="unit of the time column: s, ms or us"),
    plots: bool = typer.Option(True, help="write a figure per run and an overview"),
):
    """Calibrate Rayleigh k and the torque factor on IMU traces; write calibration.json."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from . import fit as fitmod
    from .outputs import prepare_out_dir, write_json, write_text
    from .plots import fit_overview_figure, fit_run_figure, save_figure

    rec = fitmod.load_recipe(recipe) if recipe else fitmod.default_recipe()
    if engine is not None and engine not in ("diffrax", "linear"):
        raise FlightTrainError(f"--engine must be diffrax or linear, got {engine!r}")
    if suspension not in ("all", "quad", "single"):
        raise FlightTrainError(f"--suspension must be quad, single or all, got {suspension!r}")
    if pp_table is not None:
        table = fitmod.measured_table(pp_table)
        if suspension != "all":
            table = table[table["suspension"] == suspension]
        summary = fitmod.fit_pp_table(table, rec)
        out = prepare_out_dir(out or Path("out") / f"fit_pp_{Path(pp_table).stem}")
        write_json(out / "calibration.json", dict(mode="pp_table", source=str(pp_table), **summary,
                                                   versions=fitmod.versions()))
        for name, p in summary["parameters"].items():
            console.print(f"{name} = {p['value']:.4f} ± {p['stderr']:.4f} "
                          f"(chi2 {p['chi2']:.2f} on {p['dof']} dof)")
        console.print(f"[dim]{summary['caveat']}[/dim]")
        console.print(f"wrote {out}/calibration.json")
        return
    dataset = _load_data(data_dir, time_col, pitch_col, time_unit)
    out = prepare_out_dir(out or Path("out") / f"fit_{Path(data_dir).resolve().name}",
                          inputs=(data_dir,))
    for msg in dataset.messages:
        console.print(f"[yellow]note:[/yellow] {msg}")
    tasks: dict = {}
    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                  TimeElapsedColumn(), console=console, transient=False) as progress:
        result = fitmod.fit(dataset, rec, suspension=suspension, engine=engine,
                            progress=_progress_callback(progress, tasks))
    pp_rows = fitmod.pp_comparison(result)
    cal = fitmod.calibration_dict(result, dataset)
    cal["pp_comparison"] = pp_rows
    write_json(out / "calibration.json", cal)
    table = Table(title=f"calibration ({result.engine}, {result.wall_s:.1f} s)")
    for col in ("parameter", "value", "stderr (HAC)", "stderr (white)", "note"):
        table.add_column(col)
    for name, p in result.parameters.items():
        table.add_row(name, f"{p['value']:.5g}", f"{p['stderr']:.3g}", f"{p['stderr_white']:.3g}",
                      "AT BOUND" if p["at_bound"] else "")
    console.print(table)
    conv = cal["convergence"]
    console.print(f"converged: {conv['converged']} (Gauss-Newton predicted decrease "
                  f"{conv['gn_predicted_decrease']:.2g} < 1e-3), loss {conv['loss']:.6g}, "
                  f"|gradient| {conv['gradient_norm_internal']:.3g} (internal parameters)")
    ident = result.identifiability
    for key, label in (("no_effect", "no effect on the loss"), ("flat_directions", "flat directions"),
                       ("correlated_pairs", "correlated above 0.95"), ("at_bound", "at a bound")):
        if ident[key]:
            console.print(f"[yellow]identifiability: {label}:[/yellow] {ident[key]}")
    if pp_rows:
        md = pp_markdown(pp_rows)
        write_text(out / "pp_comparison.md", md)
        console.print(md)
    if plots:
        preds = result.predictions()
        for s in result.layout.suspensions:
            b = result.batches[s]
            for i, run in enumerate(b.runs):
                fig = fit_run_figure(b.t[i], b.y[i], preds[s][i], b.mask[i], run.run_id,
                                     run.motor_on_s, run.motor_off_s, float(b.sigma[i]))
                save_figure(fig, out / f"fit_{run.run_id}.png")
        save_figure(fit_overview_figure(result.runs, pp_rows, result.parameters), out / "overview.png")
    console.print(f"wrote {out}/calibration.json" + (", pp_comparison.md" if pp_rows else "")
                  + (", overview.png and a figure per run" if plots else ""))


def pp_markdown(rows: list[dict]) -> str:
    """The P-P comparison as a markdown table (deg)."""
    lines = ["| suspension | rpm | peak | measured | error | uncalibrated (k=9, f=1) | calibrated |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['suspension']} | {r['rpm']:g} | {r['peak']} | {r['measured_deg']:.3f} | "
                     f"{r['measured_err_deg']:.3f} | {r['uncalibrated_deg']:.4f} "
                     f"({r['uncalibrated_z']:+.1f} err) | {r['calibrated_deg']:.4f} "
                     f"({r['calibrated_z']:+.1f} err) |")
    chi_u = sum(r["uncalibrated_z"] ** 2 for r in rows)
    chi_c = sum(r["calibrated_z"] ** 2 for r in rows)
    lines.append("")
    lines.append(f"sum of squared errors in units of the measured error: uncalibrated {chi_u:.1f}, "
                 f"calibrated {chi_c:.1f} ({len(rows)} rows)")
    return "\n".join(lines) + "\n"


def _error_line(message: str) -> None:
    """One line on stderr (no wrapping, no markup)."""
    print("flighttrain: error: " + " ".join(str(message).split()), file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Entry point: run the app; one line and exit code 2 on bad input."""
    try:
        app(args=argv, standalone_mode=False)
    except FlightTrainError as exc:
        _error_line(str(exc))
        return 2
    except typer.Exit as exc:
        return exc.exit_code
    except typer.Abort:
        print("flighttrain: aborted", file=sys.stderr)
        return 130
    except TyperException as exc:
        if type(exc).__name__ == "NoArgsIsHelpError":
            console.print(exc.format_message())
            return 0
        _error_line(exc.format_message())
        return 2
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
