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
        sc = torque.spb2_scenario(scenario)
    else:
        sc = torque.smallscale_scenario(rpm, decel=decel)
    if duration is not None:
        import equinox as eqx
        import jax.numpy as jnp

        last = float(sc.edges()[-2])
        if duration <= last:
            raise FlightTrainError(
                f"--duration {duration}: must exceed the end of the last move ({last:g} s)"
            )
        sc = eqx.tree_at(lambda s: s.t_end, sc, jnp.asarray(float(duration)))
    return sc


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
    sc = _scenario(sys_, scenario, rpm, duration, decel)
    out = prepare_out_dir(out or Path("out") / f"simulate_{sys_.name}_{sc.name}_{mode}")
    pin_to_one_core()
    with console.status(f"solving {sys_.name} / {sc.name} ({mode})..."):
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
            system=sys_.name, scenario=sc.name, mode=mode, **summ,
            pp_window_s=window, wall_time_s=wall, modes=modes,
            pp_definition="max - min of payload pitch over one damped period of the dominant "
            "pitch mode after the first motor-on (start) and after the last motor-off (stop)",
        ),
    )
    fig = pitch_figure(
        traj.t, traj.pitch_deg, traj.roll_deg, traj.yaw_deg,
        float(sc.t_on[0]), float(sc.motor_off[-1]), window,
        f"{sys_.name} / {sc.name} ({mode} mode)",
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
