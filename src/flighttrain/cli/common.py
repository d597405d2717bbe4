"""What the commands share: the console, the shared options (one definition each), the
argument checks made before JAX is imported, progress displays, data loading."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console

from ..constants import SMALLSCALE_RPM, SPB2_SCENARIO_NAMES, TIME_UNITS
from ..errors import FlightTrainError

console = Console()


def _default(text: str) -> str:
    """Help text for a default computed at run time (typer shows the others itself)."""
    return f"\\[default: {text}]"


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


def compute_setup(pin: bool = False) -> None:
    """Before the first computation: the compile cache, equinox's checks as NaN, optionally
    one core (`flighttrain.pipeline.configure_process`). Tests replace it to interrupt."""
    from ..pipeline import configure_process

    configure_process(pin)


def _progress(*, bar: bool = True):
    """A rich progress display: spinner, label, bar, count and elapsed time per stage."""
    from rich.progress import BarColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    cols = [SpinnerColumn(), TextColumn("{task.description}")]
    if bar:
        cols += [BarColumn(), TextColumn("{task.completed}/{task.total}")]
    return Progress(*cols, TimeElapsedColumn(), console=console, transient=False)


def _system(system: str, second_ring: bool):
    from ..systems import load_system

    return load_system(system, second_ring=True if second_ring else None)


def _scenario(system, scenario: Optional[str], rpm: Optional[int], duration, decel: str):
    from .. import drive as torque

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


def _read_calibration(path: Path) -> dict:
    import json

    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise FlightTrainError(f"{path}: cannot read the calibration ({exc.strerror})") from None
    except ValueError as exc:
        raise FlightTrainError(f"{path}: not valid JSON ({exc})") from None


def _check_out(out: Path, overwrite: bool, inputs=()) -> Path:
    """The output folder checked (nothing created): see `outputs.check_out_dir`."""
    from ..outputs import check_out_dir

    return check_out_dir(out, inputs=inputs, overwrite=overwrite)


def _iv_text(d) -> str:
    return f"{d['median']:.4f} [{d['lo90']:.4f}, {d['hi90']:.4f}]"


def _progress_callback(progress, tasks):
    """Progress of a fit: a labelled bar per stage; the stage about to start (loading and
    compiling) shows as a spinner with its elapsed time until its first step."""
    labels = {"adam": "robust start (optax Adam)",
              "lm_linear": "Levenberg-Marquardt, exact-linear engine",
              "lm_diffrax": "Levenberg-Marquardt, diffrax nonlinear solve (compiles first)",
              "diffrax_check": "diffrax check at the exact-linear optimum (compiles first)",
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

    from ..data.imu import load_folder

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


def _error_line(message: str) -> None:
    """One line on stderr (no wrapping, no markup)."""
    print("flighttrain: error: " + " ".join(str(message).split()), file=sys.stderr)

