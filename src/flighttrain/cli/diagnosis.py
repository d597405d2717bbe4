"""The ``diagnose`` command: the sim-to-real gap, its place and its cause."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from ..errors import FlightTrainError
from . import common
from .app import app
from .common import (
    _check_out,
    _default,
    _load_data,
    _out_opt,
    _outliers_opt,
    _overwrite_opt,
    _pitch_col_opt,
    _print_notes,
    _progress,
    _suspension_opt,
    _time_col_opt,
    _time_unit_opt,
    console,
)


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
    from ..pipeline import DiagnosisOptions, diagnosis_stage

    options = DiagnosisOptions(max_effects=max_effects, cv=cv)  # checked before loading
    inputs = tuple(p for p in (data_dir,) if p is not None)
    dataset = None
    if data_dir is not None:
        dataset = _load_data(data_dir, time_col, pitch_col, time_unit, outliers, suspension)
    final = _check_out(out or Path("out") / "diagnosis", overwrite, inputs=inputs)
    common.compute_setup()
    from .. import diagnose as diag
    from ..outputs import staged_out_dir, write_json, write_text

    options = dataclasses.replace(options, candidates=_effect_list(effects))
    names = options.candidates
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
                outcome = diagnosis_stage(dataset, options, out,
                                          progress=_diagnose_progress(progress, tasks))
            result = outcome.result
            written += ["diagnosis.json", "diagnosis.md", "diagnosis.png"]
            _diagnosis_summary(diag, result)
    console.print(f"wrote {final}/: " + ", ".join(written))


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
    from ..effects import LIBRARY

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


def _diagnosis_summary(diag, result) -> None:
    """The ranking table, the verdict and where the gap lies (a `Diagnosis`), on the
    console."""
    wall = result.timing["total_s"]
    table = Table(title=f"candidates against the base model ({wall:.0f} s)")
    for col in ("rank", "effect", "z rpm-out", "z trial-out", "dBIC", "gap before -> after",
                "shrink", "test"):
        table.add_column(col, no_wrap=col == "effect")
    for e in result.ranking:
        ho = e.heldout
        table.add_row(str(e.rank), e.effect,
                      *(f"{ho[s]['z']:.1f}" if s in ho else "-" for s in diag.FOLD_SCHEMES),
                      f"{e.delta_bic:.0f}", f"{e.gap_before:.3f} -> {e.gap_after:.3f}",
                      f"{e.shrink_fraction:.0%}", "passes" if e.passes else "fails")
    console.print(table)
    hf = result.how_far
    model = " + ".join(hf["model"])
    console.print(f"verdict: [bold]{result.verdict}[/bold] (selected: {model}); "
                  "held-out gap "
                  f"{hf['before']['gap']:.3f} -> {hf['after']['gap']:.3f} noise units "
                  f"(shrink {hf['shrink_fraction']:.0%})")
    carriers = result.where["carriers"]
    if carriers:
        console.print("where: " + "; ".join(f"{c['suspension']} {c['kind']} {c['name']}"
                                            for c in carriers[:6]))

