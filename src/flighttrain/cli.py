"""The ``flighttrain`` command line (typer + rich).

The library never prints or exits; this module turns `FlightTrainError` and bad
arguments into one clear line on stderr and exit code 2, a fit that leaves parameters
at a bound into exit code 3 (unless ``--allow-bounds``), Ctrl-C into exit code 130,
shows progress, and prints where it wrote its outputs.

Every command writes its result set into a temporary sibling of ``--out`` and renames
it into place when complete (`flighttrain.outputs.staged_out_dir`): an output folder
holds one complete result set or none. Arguments are checked before anything heavy is
imported (JAX is imported only inside the commands that compute), so ``--help``,
``--version`` and bad arguments answer at once.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table
from typer.exceptions import TyperException

from .errors import FlightTrainError, Interrupted, NotIdentified

app = typer.Typer(
    add_completion=False,
    pretty_exceptions_enable=False,
    no_args_is_help=True,
    help="Differentiable simulator of balloon flight trains: simulate, fit, diagnose, report.",
)
console = Console()

# Checked here, before JAX is imported; tests/test_cli.py checks they equal the library's
# (torque.SMALLSCALE_MOTORS, torque.SPB2_SCENARIOS, transfer.RULES, sweep.DEFAULT_SETTLE_DEG).
SMALLSCALE_RPM = (4, 10, 20)
SPB2_SCENARIO_NAMES = ("p6m90", "pm6")
TRANSFER_RULES = ("same_k", "same_zeta", "inertia_scaled", "float_air", "zero_damping")
#: the settle threshold on |pitch| of `simulate` and `sweep` (deg): a tenth of SPB2's
#: 0.1 deg pointing requirement
SETTLE_THRESHOLD_DEG = 0.01
MODES = ("exact", "thesis")
TIME_UNITS = ("s", "ms", "us")


def _default(text: str) -> str:
    """Help text for a default computed at run time (typer shows the others itself)."""
    return f"\\[default: {text}]"


def _version(value: bool):
    if value:
        from . import __version__

        console.print(f"flighttrain {__version__}")
        raise typer.Exit()


@app.callback()
def _main_options(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                 help="print the version and exit"),
):
    """Differentiable simulator of balloon flight trains: simulate, fit, diagnose, report."""


# ----------------------------------------------------------------------------- shared options


def _out_opt(default: str):
    return typer.Option(None, help=f"output folder {_default(default)}")


def _overwrite_opt():
    return typer.Option(False, "--overwrite",
                        help="replace a non-empty --out folder that flighttrain did not write")


def _time_col_opt():
    return typer.Option("time_s", "--time-col", help="time column of the run files")


def _pitch_col_opt():
    return typer.Option("pitch_deg", "--pitch-col", help="pitch column of the run files")


def _time_unit_opt():
    return typer.Option("s", "--time-unit", help="unit of the time column: s, ms or us")


def _outliers_opt():
    return typer.Option(
        "refuse", "--outliers",
        help="outlier samples (more than 20 robust units from their 11-sample median; "
             "see flighttrain.imu): refuse (name the rows) or mask (drop them, with a note)")


def _allow_bounds_opt():
    return typer.Option(
        False, "--allow-bounds",
        help="accept a fit whose k or torque factor ends at a bound (else exit code 3)")


def _suspension_opt(default: str = "all"):
    return typer.Option(default, "--suspension", help="runs to use: quad, single or all")


def _check_choice(flag: str, value: str, allowed) -> None:
    if value not in allowed:
        raise FlightTrainError(f"{flag} must be {' or '.join(repr(a) for a in allowed)}, "
                               f"got {value!r}")


def _check_system_name(system: str) -> None:
    """A built-in name or a .toml file / existing path (the file is read later)."""
    from importlib import resources

    folder = Path(str(resources.files("flighttrain") / "systems"))
    builtin = tuple(sorted(p.stem for p in folder.glob("*.toml")))
    if system in builtin:
        return
    if Path(system).suffix.lower() != ".toml" and not Path(system).exists():
        raise FlightTrainError(
            f"unknown system {system!r}: use one of {builtin} or a .toml file")


def _check_scenario_args(scenario: Optional[str], rpm: Optional[int]) -> None:
    if scenario is not None and rpm is not None:
        raise FlightTrainError("give either --scenario or --rpm, not both")
    if rpm is not None and rpm not in SMALLSCALE_RPM:
        raise FlightTrainError(f"--rpm: the rig's motors are {sorted(SMALLSCALE_RPM)} rpm, "
                               f"got {rpm}")
    if scenario is not None and scenario not in SPB2_SCENARIO_NAMES:
        raise FlightTrainError(f"--scenario: SPB2 scenarios are {sorted(SPB2_SCENARIO_NAMES)}, "
                               f"got {scenario!r}")


def _compute_setup(pin: bool = False) -> None:
    """Before the first computation: the XLA compile cache, and optionally one core.

    The command line also makes equinox's runtime checks return NaN instead of raising
    through a host callback (``EQX_ON_ERROR=nan``, unless the environment sets it): JAX
    never writes a program with a host callback to its persistent compilation cache, so
    with them every solve recompiled in every process. The only such checks in the
    programs the commands run are diffrax's checks of the ``SaveAt`` times, which
    `flighttrain.simulate.solve` builds sorted and within range itself; solver failures
    come back through ``Trajectory.result``. Set here, in the process the command line
    owns, not at ``import flighttrain``, so that a library user's own ``eqx.error_if``
    keeps raising.
    """
    if "equinox" not in sys.modules:
        os.environ.setdefault("EQX_ON_ERROR", "nan")
    _enable_compile_cache()
    if pin:
        from .runtime import pin_to_one_core

        pin_to_one_core()


def _progress(*, bar: bool = True):
    """A rich progress display: spinner, label, bar, count and elapsed time per stage."""
    from rich.progress import (BarColumn, Progress, SpinnerColumn, TextColumn,
                               TimeElapsedColumn)

    cols = [SpinnerColumn(), TextColumn("{task.description}")]
    if bar:
        cols += [BarColumn(), TextColumn("{task.completed}/{task.total}")]
    return Progress(*cols, TimeElapsedColumn(), console=console, transient=False)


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
    scenario: Optional[str] = typer.Option(
        None, help=f"SPB2 scenario: pm6 or p6m90 {_default('pm6 for spb2')}"),
    rpm: Optional[int] = typer.Option(
        None, help=f"small-scale run by advertised rpm: 4, 10, 20 {_default('20 for quad/single')}"),
    mode: str = typer.Option("exact", help="exact (rigid body) or thesis (Listing A.1)"),
    duration: Optional[float] = typer.Option(
        None, help=f"end time of the run (s) {_default('the scenario end')}"),
    dt: Optional[float] = typer.Option(
        None, help=f"output sampling (s) {_default('the solver steps')}"),
    decel: str = typer.Option("at_off", help="small-scale deceleration: at_off or listing"),
    second_ring: bool = typer.Option(False, "--second-ring", help="add SPB2's second ring"),
    threshold: float = typer.Option(SETTLE_THRESHOLD_DEG,
                                    help="settle threshold on |pitch| (deg)"),
    out: Optional[Path] = _out_opt("out/simulate_<system>_<run>_<mode>"),
    overwrite: bool = _overwrite_opt(),
):
    """Simulate one run; write trajectory.csv, summary.json and pitch.png."""
    _check_choice("--mode", mode, MODES)
    _check_choice("--decel", decel, ("at_off", "listing"))
    if dt is not None and dt <= 0:
        raise FlightTrainError(f"--dt must be positive, got {dt}")
    if threshold <= 0:
        raise FlightTrainError(f"--threshold must be positive, got {threshold}")
    _check_system_name(system)
    _check_scenario_args(scenario, rpm)
    _compute_setup(pin=True)
    from . import linear
    from . import simulate as sim
    from .outputs import check_out_dir, staged_out_dir, write_csv, write_json
    from .plots import pitch_figure, save_figure
    from .trajectory import summary

    sys_ = _system(system, second_ring)
    sc, label = _scenario(sys_, scenario, rpm, duration, decel)
    final = check_out_dir(out or Path("out") / f"simulate_{sys_.name}_{label}_{mode}",
                          overwrite=overwrite)
    with staged_out_dir(final, overwrite=overwrite, command="simulate") as tmp:
        with console.status(f"solving {sys_.name} / {label} ({mode})..."):
            t0 = time.perf_counter()
            traj = sim.simulate(sys_, sc, mode=mode, dt=dt)
            wall = time.perf_counter() - t0
        summ = summary(traj, sc, threshold_deg=threshold)
        modes = linear.mode_table(sys_, mode)
        window = float(linear.dominant_pitch_period(sys_, mode))
        write_csv(
            tmp / "trajectory.csv",
            dict(time_s=traj.t, pitch_deg=traj.pitch_deg, roll_deg=traj.roll_deg,
                 yaw_deg=traj.yaw_deg),
        )
        write_json(
            tmp / "summary.json",
            dict(
                system=sys_.name, scenario=label, mode=mode, **summ,
                pp_window_s=window, wall_time_s=wall, modes=modes,
                pp_definition="max - min of payload pitch over one damped period of the "
                "dominant pitch mode after the first motor-on (start) and after the last "
                "motor-off (stop)",
            ),
        )
        fig = pitch_figure(
            traj.t, traj.pitch_deg, traj.roll_deg, traj.yaw_deg,
            float(sc.t_on[0]), float(sc.motor_off[-1]), window,
            f"{sys_.name} / {label} ({mode} mode)",
        )
        save_figure(fig, tmp / "pitch.png")
    console.print(
        f"start P-P {summ['start_pp_deg']:.5f} deg, stop P-P {summ['stop_pp_deg']:.5f} deg, "
        f"max |pitch| {summ['max_abs_pitch_deg']:.5f} deg, settle {summ['settle_time_s']:.1f} s "
        f"below {threshold:g} deg ({summ['solver_steps']} steps, {wall:.2f} s)"
    )
    console.print(f"wrote {final}/trajectory.csv, summary.json, pitch.png")


@app.command()
def modes(
    system: str = typer.Argument(..., help="quad, single, spb2, or a system .toml file"),
    mode: str = typer.Option("exact", help="exact or thesis"),
    second_ring: bool = typer.Option(False, "--second-ring",
                                     help="add SPB2's second ring (systems that define one)"),
):
    """Print the linear modes at rest: frequency, period, damping ratio, shape."""
    _check_choice("--mode", mode, MODES)
    _check_system_name(system)
    _compute_setup()
    from .linear import mode_table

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


def _read_calibration(path: Path) -> dict:
    import json

    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise FlightTrainError(f"{path}: cannot read the calibration ({exc.strerror})") from None
    except ValueError as exc:
        raise FlightTrainError(f"{path}: not valid JSON ({exc})") from None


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
    _compute_setup()
    from . import transfer as tr
    from .outputs import staged_out_dir, write_json
    from .sweep import response_metrics
    from .torque import spb2_scenario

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
                          *([f"{row['pm6']['start_pp_deg']:.5f}", f"{row['pm6']['stop_pp_deg']:.5f}",
                             f"{row['p6m90']['stop_pp_deg']:.5f}"] if is_spb2 else ["-"] * 3))
        write_json(out / "transfer.json", payload)
    console.print(table)
    for r in rules:
        console.print(f"[bold]{r}[/bold]: {tr.RULES[r].formula}; assumes {tr.RULES[r].assumption}")
    console.print(f"wrote {final}/transfer.json")


def _check_out(out: Path, overwrite: bool, inputs=()) -> Path:
    """The output folder checked (nothing created): see `outputs.check_out_dir`."""
    from .outputs import check_out_dir

    return check_out_dir(out, inputs=inputs, overwrite=overwrite)


@app.command("sweep")
def sweep_command(
    system: str = typer.Argument(..., help="quad, single, spb2, or a system .toml file"),
    param: list[str] = typer.Option([], "--param", help="NAME=START:STOP:N or NAME=v1,v2,... "
                                    "(repeat for a grid)"),
    preset: Optional[str] = typer.Option(None, help="built-in sweep: section5.1 (SPB2)"),
    scenario: Optional[str] = typer.Option(
        None, help=f"SPB2 scenario: pm6 or p6m90 {_default('pm6 for spb2')}"),
    rpm: Optional[int] = typer.Option(
        None, help=f"small-scale run by advertised rpm {_default('20 for quad/single')}"),
    mode: str = typer.Option("exact", help="exact or thesis"),
    batch_size: int = typer.Option(256, help="points per vmapped batch"),
    threshold: float = typer.Option(SETTLE_THRESHOLD_DEG,
                                    help="settle threshold on |pitch| (deg)"),
    out: Optional[Path] = _out_opt("out/sweep_<system>_<scenario or preset>"),
    overwrite: bool = _overwrite_opt(),
):
    """Sweep system/scenario parameters (vmapped, sharded over jax devices); CSV + figures."""
    _check_choice("--mode", mode, MODES)
    if batch_size < 1:
        raise FlightTrainError(f"--batch-size must be positive, got {batch_size}")
    if threshold <= 0:
        raise FlightTrainError(f"--threshold must be positive, got {threshold}")
    if preset not in (None, "section5.1"):
        raise FlightTrainError(f"--preset: the built-in sweep is section5.1, got {preset!r}")
    if preset is None and not param:
        raise FlightTrainError("give at least one --param NAME=START:STOP:N (or --preset section5.1)")
    _check_system_name(system)
    _check_scenario_args(scenario, rpm)
    _compute_setup()
    import json

    import jax
    import numpy as np

    from . import sweep as sw
    from .outputs import staged_out_dir, write_csv, write_json
    from .plots import save_figure

    axes = [sw.parse_param(p) for p in param]
    sys_ = _system(system, False)
    if preset == "section5.1" and not sys_.name.startswith("spb2"):
        raise FlightTrainError("--preset section5.1 is the thesis's SPB2 sweep: use system spb2")
    label = preset or (scenario or (f"{rpm}rpm" if rpm else "default"))
    final = _check_out(out or Path("out") / f"sweep_{sys_.name}_{label}", overwrite)
    sc = None
    if preset is None:
        sc, label = _scenario(sys_, scenario, rpm, None, "at_off")
    tasks: dict = {}
    with staged_out_dir(final, overwrite=overwrite, command="sweep") as out:
        with _progress() as progress:
            def cb(done, total):
                if "sweep" not in tasks:
                    tasks["sweep"] = progress.add_task(
                        f"sweep on {len(jax.devices())} device(s) (points)", total=total)
                progress.update(tasks["sweep"], completed=done, total=total)

            if preset == "section5.1":
                res, trends = sw.section51(sys_, mode=mode, batch_size=batch_size, progress=cb)
            else:
                res = sw.run_sweep(sys_, sc, axes, mode=mode, settle_threshold_deg=threshold,
                                   batch_size=batch_size, progress=cb, scenario_name=label)
                trends = None
        write_csv(out / "sweep.csv", res.columns())
        summary = dict(system=res.system, scenario=res.scenario, mode=res.mode,
                       axes={n: np.asarray(v).tolist() for n, v in res.axes},
                       n_points=int(len(next(iter(res.metrics.values())))),
                       n_devices=res.n_devices, wall_time_s=res.wall_s,
                       settle_threshold_deg=threshold, engine="exact linear response")
        if trends is not None:
            summary["trends"] = trends
            from .report import section51_figure
            import base64

            png = base64.b64decode(section51_figure(res, trends))
            (out / "section51.png").write_bytes(png)
        write_json(out / "sweep.json", summary)
        save_figure(_sweep_figure(res), out / "sweep.png")
    if trends is not None:
        for key in ("start_pp_deg", "stop_pp_deg"):
            r2 = {s: round(v["r2"], 5) for s, v in trends["vs_mass"][key].items()}
            console.print(f"{key} vs telescope mass, R^2 per speed (deg/s): {json.dumps(r2)}")
    console.print(f"{summary['n_points']} points on {res.n_devices} device(s) in {res.wall_s:.1f} s")
    console.print(f"wrote {final}/sweep.csv, sweep.json, sweep.png"
                  + (", section51.png" if trends is not None else ""))


def _sweep_figure(res):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = [n for n, _ in res.axes]
    x_name, x_vals = res.axes[-1]
    n_x = len(x_vals)
    groups = len(next(iter(res.metrics.values()))) // n_x
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2), constrained_layout=True)
    for ax, key in zip(axes, ("start_pp_deg", "stop_pp_deg", "max_abs_pitch_deg")):
        y = np.asarray(res.metrics[key]).reshape(groups, n_x)
        for g in range(min(groups, 12)):
            lab = ", ".join(f"{n}={res.params[n][g * n_x]:.4g}" for n in names[:-1]) or None
            ax.plot(x_vals, y[g], "o-", ms=3, lw=1, label=lab)
        ax.set(xlabel=x_name, ylabel=key, title=f"{res.system} {res.scenario}: {key}")
        if groups > 1:
            ax.legend(fontsize=6)
    return fig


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
):
    """Fit, diagnose, transfer, propagate, sweep: write report.html and report.json."""
    import os

    if draws < 1:
        raise FlightTrainError(f"--draws must be positive, got {draws}")
    if engine is not None:
        _check_choice("--engine", engine, ("diffrax", "linear"))
    dataset = _load_data(data_dir, time_col, pitch_col, time_unit, outliers, suspension)
    final = _check_out(out or Path("out") / "report", overwrite, inputs=(data_dir,))
    _compute_setup()
    from . import fit as fitmod
    from .outputs import staged_out_dir, write_json
    from .report import build_report

    rec = fitmod.load_recipe(recipe) if recipe else None
    if pp_table is not None:
        fitmod.measured_table(pp_table)  # a bad table fails here, before any work
    if design:
        from .report import load_designs

        load_designs(design)  # a folder that holds no design fails here, before any work
    _print_notes(dataset)
    diagnose_args = ("--time-col", time_col, "--pitch-col", pitch_col, "--time-unit", time_unit,
                     "--suspension", suspension, "--outliers", outliers)
    tasks: dict = {}
    t0 = time.perf_counter()
    with staged_out_dir(final, inputs=(data_dir,), overwrite=overwrite, command="report") as tmp:
        with _progress() as progress:
            cb = _progress_callback(progress, tasks)

            def status(text):
                progress.console.print(f"[dim]{time.perf_counter() - t0:6.1f} s[/dim] {text}")

            rep = build_report(data_dir, tmp, recipe=rec, engine=engine, n_draws=draws,
                               seed=seed, diagnose=diagnose, profile=profile, check=check,
                               progress=cb, status=status, dataset=dataset,
                               diagnose_args=diagnose_args, pp_table=pp_table,
                               designs=design)
    out = final
    if stages_json is not None:
        stages_json.parent.mkdir(parents=True, exist_ok=True)
        write_json(stages_json, dict(data_dir=str(data_dir), out=str(out), n_draws=draws,
                                     stages_s=rep["stages_s"], cpu_count=os.cpu_count(),
                                     machine=rep.get("machine"),
                                     note="diagnosis runs in a subprocess in parallel; "
                                          "diagnosis_wait is the time spent waiting for it"))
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
    cal = _read_calibration(final / "calibration.json")
    stuck = [n for n, p in cal["parameters"].items() if p.get("at_bound")]
    if stuck and not allow_bounds:
        raise NotIdentified(
            f"fit did not identify {', '.join(stuck)}: ended at a bound, so the report's "
            f"predictions rest on it (see {final}/calibration.json); pass --allow-bounds to "
            "accept"
        )


def _iv_text(d) -> str:
    return f"{d['median']:.4f} [{d['lo90']:.4f}, {d['hi90']:.4f}]"


def _progress_callback(progress, tasks):
    """Progress of a fit: a labelled bar per stage; the stage about to start (loading and
    compiling) shows as a spinner with its elapsed time until its first step."""
    labels = {"adam": "robust start (optax Adam)",
              "lm_linear": "Levenberg-Marquardt, exact-linear engine",
              "lm_diffrax": "Levenberg-Marquardt, diffrax nonlinear solve (compiles first)",
              "lm": "Levenberg-Marquardt"}
    tasks.setdefault("_prepare", progress.add_task("preparing the fit (compiling)", total=None))
    done: dict = {}

    def cb(stage, i, n):
        if "_prepare" in tasks:
            progress.update(tasks.pop("_prepare"), total=1, completed=1)
        if stage not in tasks:
            for key, task in tasks.items():  # an earlier stage ends when the next starts
                progress.update(task, total=max(done.get(key, 0), 1), completed=done.get(key, 0))
            tasks[stage] = progress.add_task(labels.get(stage, stage), total=n)
        done[stage] = i
        progress.update(tasks[stage], completed=i, total=n)

    def finish():  # a stage that converged early ends full: "2/2", not a bar stuck at 2/20
        for key, task in tasks.items():
            progress.update(task, total=max(done.get(key, 0), 1), completed=done.get(key, 0))

    cb.finish = finish
    return cb


def _load_data(data_dir: Path, time_col: str, pitch_col: str, time_unit: str,
               outliers: str = "refuse", suspension: str = "all"):
    """Load and validate the IMU folder (no JAX); runs of one suspension when asked."""
    import dataclasses

    from .imu import load_folder

    if time_unit not in TIME_UNITS:
        raise FlightTrainError(f"--time-unit must be s, ms or us, got {time_unit!r}")
    _check_choice("--outliers", outliers, ("refuse", "mask"))
    _check_choice("--suspension", suspension, ("all", "quad", "single"))
    ds = load_folder(data_dir, time_col=time_col, pitch_col=pitch_col, time_unit=time_unit,
                     outliers=outliers)
    if suspension != "all":
        runs = tuple(r for r in ds.runs if r.suspension == suspension)
        if not runs:
            raise FlightTrainError(f"{data_dir}: no runs with suspension {suspension} in "
                                   "manifest.csv (--suspension)")
        ds = dataclasses.replace(ds, runs=runs)
    return ds


def _print_notes(dataset) -> None:
    for msg in dataset.messages:
        console.print(f"[yellow]note:[/yellow] {msg}", soft_wrap=True)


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


def _not_identified(result) -> list[str]:
    """Global parameters a fit left at a bound."""
    return [n for n, p in result.parameters.items() if p["at_bound"]]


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
        _compute_setup()
        from . import fit as fitmod
        from .outputs import staged_out_dir, write_json

        rec = fitmod.load_recipe(recipe) if recipe else fitmod.default_recipe()
        table = fitmod.measured_table(pp_table)
        if suspension != "all":
            table = table[table["suspension"] == suspension]
        final = _check_out(out or Path("out") / f"fit_pp_{Path(pp_table).stem}", overwrite)
        summary = fitmod.fit_pp_table(table, rec)
        with staged_out_dir(final, overwrite=overwrite, command="fit --pp-table") as tmp:
            write_json(tmp / "calibration.json", dict(mode="pp_table", source=str(pp_table),
                                                      **summary, versions=fitmod.versions()))
        for name, p in summary["parameters"].items():
            console.print(f"{name} = {p['value']:.4f} ± {p['stderr']:.4f} "
                          f"(chi2 {p['chi2']:.2f} on {p['dof']} dof)")
        console.print(f"[dim]{summary['caveat']}[/dim]")
        console.print(f"wrote {final}/calibration.json")
        return
    dataset = _load_data(data_dir, time_col, pitch_col, time_unit, outliers)
    final = _check_out(out or Path("out") / f"fit_{Path(data_dir).resolve().name}", overwrite,
                       inputs=(data_dir,))
    _compute_setup()
    from . import fit as fitmod
    from .outputs import staged_out_dir, write_json, write_text
    from .plots import fit_overview_figure, fit_run_figure, save_figure

    rec = fitmod.load_recipe(recipe) if recipe else fitmod.default_recipe()
    _print_notes(dataset)
    tasks: dict = {}
    with staged_out_dir(final, inputs=(data_dir,), overwrite=overwrite, command="fit") as out:
        with _progress() as progress:
            cb = _progress_callback(progress, tasks)
            result = fitmod.fit(dataset, rec, suspension=suspension, engine=engine, progress=cb)
            cb.finish()
        pp_rows = fitmod.pp_comparison(result)
        cal = fitmod.calibration_dict(result, dataset)
        cal["pp_comparison"] = pp_rows
        write_json(out / "calibration.json", cal)
        stuck = _not_identified(result)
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
        if pp_rows:
            write_text(out / "pp_comparison.md", pp_markdown(pp_rows))
            console.print(_pp_table(pp_rows))
        if plots:
            preds = result.predictions()
            for s in result.layout.suspensions:
                b = result.batches[s]
                for i, run in enumerate(b.runs):
                    fig = fit_run_figure(b.t[i], b.y[i], preds[s][i], b.mask[i], run.run_id,
                                         run.motor_on_s, run.motor_off_s, float(b.sigma[i]))
                    save_figure(fig, out / f"fit_{run.run_id}.png")
            save_figure(fit_overview_figure(result.runs, pp_rows, result.parameters),
                        out / "overview.png")
    console.print(f"wrote {final}/calibration.json" + (", pp_comparison.md" if pp_rows else "")
                  + (", overview.png and a figure per run" if plots else ""))
    if stuck and not allow_bounds:
        raise NotIdentified(
            f"fit did not identify {', '.join(stuck)}: ended at a bound (standard errors not "
            f"meaningful; see {final}/calibration.json); check the data (outliers, --time-unit, "
            "motor times) or pass --allow-bounds to accept"
        )


def _diagnose_progress(progress, tasks):
    """Progress bars for `diagnose`: one bar per preparation stage, one for all refits
    (its label follows the candidate being refitted)."""

    def cb(stage, i, n):
        key = "refits" if stage.startswith("round") else stage
        if key not in tasks:
            tasks[key] = progress.add_task(stage, total=n)
        progress.update(tasks[key], completed=i, total=n, description=stage)

    return cb


def _effect_list(effects: Optional[str]) -> Optional[list[str]]:
    from .effects import LIBRARY

    if effects is None:
        return None
    names = [e.strip() for e in effects.split(",") if e.strip()]
    if not names:
        raise FlightTrainError("--effects: empty list; give comma-separated names from: "
                               + ", ".join(LIBRARY))
    for n in names:
        if n not in LIBRARY:
            raise FlightTrainError(f"--effects: unknown effect {n!r}; known: {', '.join(LIBRARY)}")
    if len(set(names)) != len(names):
        raise FlightTrainError(f"--effects: a name is repeated in {effects!r}")
    return names


@app.command("diagnose")
def diagnose_command(
    data_dir: Optional[Path] = typer.Argument(
        None, help="IMU data folder (manifest.csv + run CSVs); optional with --pp-table"),
    out: Optional[Path] = _out_opt("out/diagnosis"),
    effects: Optional[str] = typer.Option(
        None, "--effects",
        help=f"comma-separated candidate effects {_default('all of the library')}"),
    max_effects: int = typer.Option(2, "--max-effects", help="effects greedy selection may add"),
    cv: str = typer.Option("linear", "--cv", help="held-out refits: linear (one Gauss-Newton "
                           "step per fold) or exact (Levenberg-Marquardt per fold)"),
    pp_table: Optional[Path] = typer.Option(
        None, "--pp-table", help="also (or only) diagnose a published P-P table (CSV)"),
    time_col: str = _time_col_opt(),
    pitch_col: str = _pitch_col_opt(),
    time_unit: str = _time_unit_opt(),
    suspension: str = _suspension_opt(),
    outliers: str = _outliers_opt(),
    overwrite: bool = _overwrite_opt(),
):
    """Sim-to-real gap: where it lies, which unmodelled effect causes it, how far it shrinks."""
    if data_dir is None and pp_table is None:
        raise FlightTrainError("diagnose: give a DATA_DIR (IMU folder) or --pp-table CSV")
    if max_effects < 1:
        raise FlightTrainError(f"--max-effects must be at least 1, got {max_effects}")
    if cv not in ("linear", "exact"):
        raise FlightTrainError(f"--cv must be linear or exact, got {cv!r}")
    inputs = tuple(p for p in (data_dir,) if p is not None)
    dataset = None
    if data_dir is not None:
        dataset = _load_data(data_dir, time_col, pitch_col, time_unit, outliers, suspension)
    final = _check_out(out or Path("out") / "diagnosis", overwrite, inputs=inputs)
    _compute_setup()
    from . import diagnose as diag
    from .outputs import staged_out_dir, write_json, write_text

    names = _effect_list(effects)
    written = []
    with staged_out_dir(final, inputs=inputs, overwrite=overwrite, command="diagnose") as out:
        if pp_table is not None:
            pp = diag.pp_table_diagnosis(pp_table, candidates=names)
            write_json(out / "pp_table_diagnosis.json", pp)
            write_text(out / "pp_table_diagnosis.md", diag.pp_markdown(pp))
            written += ["pp_table_diagnosis.json", "pp_table_diagnosis.md"]
            from rich.markdown import Markdown

            console.print(Markdown(diag.pp_markdown(pp)))  # tables as tables, not raw text
        if dataset is not None:
            _print_notes(dataset)
            tasks: dict = {}
            with _progress() as progress:
                result = diag.diagnose(dataset, candidates=names, max_effects=max_effects, cv=cv,
                                       progress=_diagnose_progress(progress, tasks))
            payload = diag.to_json(result)
            payload["load_messages"] = list(dataset.messages)
            write_json(out / "diagnosis.json", payload)
            write_text(out / "diagnosis.md", diag.markdown(result))
            diag.figure(result, out / "diagnosis.png")
            written += ["diagnosis.json", "diagnosis.md", "diagnosis.png"]
            _diagnosis_summary(diag, result)
    console.print(f"wrote {final}/: " + ", ".join(written))


def _diagnosis_summary(diag, result) -> None:
    """The ranking table, the verdict and where the gap lies, on the console."""
    wall = result["timing"]["total_s"]
    table = Table(title=f"candidates against the base model ({wall:.0f} s)")
    for col in ("rank", "effect", "z rpm-out", "z trial-out", "dBIC", "gap before -> after",
                "shrink", "test"):
        table.add_column(col, no_wrap=col == "effect")
    for e in result["ranking"]:
        ho = e["heldout"]
        table.add_row(str(e["rank"]), e["effect"],
                      *(f"{ho[s]['z']:.1f}" if s in ho else "-" for s in diag.FOLD_SCHEMES),
                      f"{e['delta_bic']:.0f}", f"{e['gap_before']:.3f} -> {e['gap_after']:.3f}",
                      f"{e['shrink_fraction']:.0%}", "passes" if e["passes"] else "fails")
    console.print(table)
    hf = result["how_far"]
    model = " + ".join(hf["model"])
    console.print(f"verdict: [bold]{result['verdict']}[/bold] (selected: {model}); "
                  "held-out gap "
                  f"{hf['before']['gap']:.3f} -> {hf['after']['gap']:.3f} noise units "
                  f"(shrink {hf['shrink_fraction']:.0%})")
    carriers = result["where"]["carriers"]
    if carriers:
        console.print("where: " + "; ".join(f"{c['suspension']} {c['kind']} {c['name']}"
                                            for c in carriers[:6]))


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
    _compute_setup(pin=True)
    from . import design as dz
    from .outputs import check_out_dir, staged_out_dir

    sys_ = _system(system, False)
    factor, draws = 1.0, None
    if calibration is not None:
        from .transfer import calibrated, transfer
        from .uncertainty import draw_calibrated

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
    final = check_out_dir(out or Path("out") / f"design_{sys_.name}_{move.label}"
                          f"{'_robust' if robust else ''}", overwrite=overwrite)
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


def pp_markdown(rows: list[dict]) -> str:
    """The P-P comparison as a markdown table (deg)."""
    lines = ["| suspension | rpm | peak | published thesis table | error | measured in this folder "
             "| uncalibrated (k=9, f=1) | calibrated |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        folder = r.get("folder_measured_deg")
        lines.append(f"| {r['suspension']} | {r['rpm']:g} | {r['peak']} | {r['measured_deg']:.3f} | "
                     f"{r['measured_err_deg']:.3f} | "
                     f"{'-' if folder is None else f'{folder:.3f}'} | {r['uncalibrated_deg']:.4f} "
                     f"({r['uncalibrated_z']:+.1f} err) | {r['calibrated_deg']:.4f} "
                     f"({r['calibrated_z']:+.1f} err) |")
    chi_u = sum(r["uncalibrated_z"] ** 2 for r in rows)
    chi_c = sum(r["calibrated_z"] ** 2 for r in rows)
    lines.append("")
    lines.append(f"sum of squared errors in units of the table's error: uncalibrated {chi_u:.1f}, "
                 f"calibrated {chi_c:.1f} ({len(rows)} rows)")
    return "\n".join(lines) + "\n"


def _error_line(message: str) -> None:
    """One line on stderr (no wrapping, no markup)."""
    print("flighttrain: error: " + " ".join(str(message).split()), file=sys.stderr)


def _enable_compile_cache() -> None:
    """Keep XLA compilations across invocations (``~/.cache/flighttrain/jax``): a repeated
    command skips the compile. ``FLIGHTTRAIN_CACHE=0`` turns it off."""
    import os

    import jax

    if os.environ.get("FLIGHTTRAIN_CACHE", "1") == "0":
        return
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "flighttrain" / "jax"
    try:
        base.mkdir(parents=True, exist_ok=True)
    except OSError:
        return
    jax.config.update("jax_compilation_cache_dir", str(base))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def main(argv: list[str] | None = None) -> int:
    """Entry point: run the app; one line on stderr and exit code 2 on bad input, 3 when a
    fit leaves parameters at a bound, 130 on Ctrl-C."""
    try:
        rc = app(args=argv, standalone_mode=False)
    except FlightTrainError as exc:
        _error_line(str(exc))
        return 2
    except NotIdentified as exc:
        _error_line(str(exc))
        return 3
    except Interrupted as exc:
        _error_line(str(exc))
        return 130
    except (KeyboardInterrupt, typer.Abort):
        _error_line("interrupted; nothing written")
        return 130
    except typer.Exit as exc:
        return exc.exit_code
    except TyperException as exc:
        if type(exc).__name__ == "NoArgsIsHelpError":
            console.print(exc.format_message())
            return 0
        _error_line(exc.format_message())
        return 2
    if rc == 130:  # typer turns a KeyboardInterrupt outside our handlers into 130
        _error_line("interrupted; nothing written")
    return rc if isinstance(rc, int) else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
