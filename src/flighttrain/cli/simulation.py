"""Commands that simulate: ``simulate``, ``modes``, ``sweep``."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from ..constants import MODES, SETTLE_THRESHOLD_DEG
from ..errors import FlightTrainError
from . import common
from .app import app
from .common import (
    _check_choice,
    _check_out,
    _check_scenario_args,
    _check_system_name,
    _default,
    _out_opt,
    _overwrite_opt,
    _progress,
    _scenario,
    _system,
    console,
)


@app.command()
def simulate(
    system: str = typer.Argument(..., help="quad, single, spb2, or a system .toml file"),
    scenario: Optional[str] = typer.Option(
        None, help=f"SPB2 scenario: pm6 or p6m90 {_default('pm6 for spb2')}"),
    rpm: Optional[int] = typer.Option(
        None,
        help=f"small-scale run by advertised rpm: 4, 10, 20 {_default('20 for quad/single')}"),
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
    common.compute_setup(pin=True)
    from .. import linear
    from .. import simulate as sim
    from ..outputs import check_out_dir, staged_out_dir, write_csv, write_json
    from ..plots import pitch_figure, save_figure
    from ..trajectory import summary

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
    common.compute_setup()
    from ..linear import mode_table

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
        raise FlightTrainError(
            "give at least one --param NAME=START:STOP:N (or --preset section5.1)")
    _check_system_name(system)
    _check_scenario_args(scenario, rpm)
    common.compute_setup()
    import json

    import jax

    from .. import sweep as sw
    from ..outputs import staged_out_dir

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
        summary = _write_sweep(out, res, trends, threshold)
    if trends is not None:
        for key in ("start_pp_deg", "stop_pp_deg"):
            r2 = {s: round(v["r2"], 5) for s, v in trends["vs_mass"][key].items()}
            console.print(f"{key} vs telescope mass, R^2 per speed (deg/s): {json.dumps(r2)}")
    console.print(
        f"{summary['n_points']} points on {res.n_devices} device(s) in {res.wall_s:.1f} s")
    console.print(f"wrote {final}/sweep.csv, sweep.json, sweep.png"
                  + (", section51.png" if trends is not None else ""))


def _write_sweep(out: Path, res, trends, threshold: float) -> dict:
    """sweep.csv, sweep.json (returned), sweep.png and, for section 5.1, section51.png."""
    import numpy as np

    from ..outputs import write_csv, write_json
    from ..plots import save_figure

    write_csv(out / "sweep.csv", res.columns())
    summary = dict(system=res.system, scenario=res.scenario, mode=res.mode,
                   axes={n: np.asarray(v).tolist() for n, v in res.axes},
                   n_points=int(len(next(iter(res.metrics.values())))),
                   n_devices=res.n_devices, wall_time_s=res.wall_s,
                   settle_threshold_deg=threshold, engine="exact linear response")
    if trends is not None:
        summary["trends"] = trends
        from ..report.figures import section51_plot

        save_figure(section51_plot(res, trends), out / "section51.png")
    write_json(out / "sweep.json", summary)
    save_figure(_sweep_figure(res), out / "sweep.png")
    return summary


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

