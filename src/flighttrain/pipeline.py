"""The one orchestrator of the fit stage, the diagnosis and the report.

::

    folder --load--> Dataset --fit_stage--> FitOutcome (calibration.json)
                        |                        |
                        +--diagnosis_stage--> diagnosis.json      (a worker process beside
                        |                        |                 the report's stages; then
                        |                        |                 any --run-design)
                        |                 DiagnosisView (report/diagnosis_view.py)
                        v                        v
                  predict: sources, transfer, propagation -> SPB2Prediction
                        v
                  build_report -> Report (report.json, report.html, figures/)

`fit_stage` is what ``flighttrain fit`` and ``flighttrain report`` both run;
`diagnosis_stage` what ``flighttrain diagnose`` runs and what the report runs in a
worker process (`flighttrain.worker`: in-process code, never the command line); the report's
stages are the functions below `build_report`, each a named step. Results pass between
stages as frozen objects (`FitOutcome`, `SPB2Prediction`, `Report`), never as JSON read back.
The library never prints: progress goes to the ``progress`` and ``status`` callbacks.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .errors import FlightTrainError
from .report.content import report_content
from .report.diagnosis_view import DiagnosisView
from .report.figures import report_figures
from .report.stages import Stages, _loadavg
from .worker import DesignJob, DiagnosisJob, Worker

Progress = Callable[[str, int, int], None]
Status = Callable[[str], None]

#: the thesis values of the uncalibrated structural variants: k (N m s, Table 5.3), factor
THESIS_K = 9.0
THESIS_FACTOR = 1.0


def configure_process(pin: bool = False) -> None:
    """Before the first computation of a command (or of a worker process): XLA's faster
    CPU compilation (`flighttrain.runtime.fast_compile`), the XLA compile cache,
    equinox's runtime checks as NaN, freed memory kept for reuse
    (`flighttrain.runtime.keep_freed_memory`), optionally one core.

    Equinox's runtime checks return NaN instead of raising through a host callback
    (``EQX_ON_ERROR=nan``, unless the environment sets it): JAX never writes a program
    with a host callback to its persistent compilation cache, so with them every solve
    recompiled in every process. The only such checks in the programs the commands run
    are diffrax's checks of the ``SaveAt`` times, which `flighttrain.simulate.solve`
    builds sorted and within range itself; solver failures come back through
    ``Trajectory.result``. Set for processes the command line owns (and the report's
    worker), not at ``import flighttrain``, so that a library user's own ``eqx.error_if``
    keeps raising.
    """
    import sys

    if "equinox" not in sys.modules:
        os.environ.setdefault("EQX_ON_ERROR", "nan")
    from .runtime import fast_compile, keep_freed_memory, pin_to_one_core

    fast_compile()
    enable_compile_cache()
    keep_freed_memory()
    if pin:
        pin_to_one_core()


def enable_compile_cache() -> None:
    """Keep XLA compilations across invocations (``~/.cache/flighttrain/jax``): a repeated
    command skips the compile. ``FLIGHTTRAIN_CACHE=0`` turns it off. Every program that
    took at least 0.1 s to compile is kept (JAX's default keeps those of 1 s: a warm
    `fit` recompiled ~40 smaller ones, 6.3 s of compilation against 2.5 s now)."""
    import jax

    if os.environ.get("FLIGHTTRAIN_CACHE", "1") == "0":
        return
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "flighttrain" / "jax"
    try:
        base.mkdir(parents=True, exist_ok=True)
    except OSError:
        return
    jax.config.update("jax_compilation_cache_dir", str(base))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.1)


# ----------------------------------------------------------------------------- options


@dataclasses.dataclass(frozen=True)
class DiagnosisOptions:
    """What the diagnosis tries: `candidates` effect names (None: the whole library),
    `max_effects` how many greedy selection may add, `cv` ``linear`` or ``exact``."""

    candidates: tuple[str, ...] | None = None
    max_effects: int = 2
    cv: str = "linear"

    def __post_init__(self):
        if self.max_effects < 1:
            raise FlightTrainError(f"--max-effects must be at least 1, got {self.max_effects}")
        if self.cv not in ("linear", "exact"):
            raise FlightTrainError(f"--cv must be linear or exact, got {self.cv!r}")
        if self.candidates is not None:
            object.__setattr__(self, "candidates", tuple(self.candidates))


@dataclasses.dataclass(frozen=True)
class ReportOptions:
    """The report's stages and their settings (`build_report` documents each)."""

    recipe: Any = None
    engine: str | None = None
    n_draws: int = 1000
    seed: int = 20251214
    diagnose: bool = True
    diagnosis: DiagnosisOptions = DiagnosisOptions()
    profile: bool = True
    check: bool = True
    sweeps: bool = True
    run_figures: bool = True
    pp_table: Path | None = None
    designs: tuple[Path, ...] = ()
    design_runs: tuple = ()
    detection_limits: Path | None = None

    def __post_init__(self):
        if self.n_draws < 1:
            raise FlightTrainError(f"--draws must be positive, got {self.n_draws}")
        if self.engine not in (None, "diffrax", "linear"):
            raise FlightTrainError(f"--engine must be 'diffrax' or 'linear', got {self.engine!r}")
        object.__setattr__(self, "designs", tuple(Path(d) for d in self.designs))
        object.__setattr__(self, "design_runs", tuple(self.design_runs))
        names = [r.folder_name() for r in self.design_runs]  # each request built once here
        if len(set(names)) < len(names):
            raise FlightTrainError(f"--run-design: two requests write the same folder "
                                   f"({', '.join(sorted(n for n in names if names.count(n) > 1))})")
        if self.pp_table is not None:
            object.__setattr__(self, "pp_table", Path(self.pp_table))
        if self.detection_limits is not None:
            object.__setattr__(self, "detection_limits", Path(self.detection_limits))

    @property
    def skipped(self) -> list[str]:
        """The stages left out, in report.json's order."""
        flags = (("diagnosis", self.diagnose), ("profile", self.profile),
                 ("nonlinear check", self.check), ("sweeps", self.sweeps))
        return [n for n, on in flags if not on]


# ----------------------------------------------------------------------------- fit stage


@dataclasses.dataclass(frozen=True)
class FitOutcome:
    """The fit stage: the fit (`flighttrain.fit.FitResult`), the content of
    ``calibration.json`` (with the P-P comparison) and the P-P comparison rows."""

    result: Any
    calibration: dict
    pp_rows: list

    @property
    def suspensions(self) -> list[str]:
        return list(self.result.layout.suspensions)

    @property
    def main_suspension(self) -> str:
        """The suspension whose calibration transfers to SPB2 (quad when fitted)."""
        from .transfer import DEFAULT_SUSPENSION

        s = self.suspensions
        return DEFAULT_SUSPENSION if DEFAULT_SUSPENSION in s else s[0]

    @property
    def stuck(self) -> list[str]:
        """Global parameters the fit left at a bound."""
        return [n for n, p in self.result.parameters.items() if p["at_bound"]]


def fit_stage(dataset, recipe=None, *, suspension: str = "all", engine: str | None = None,
              progress: Progress | None = None, stages: Stages | None = None) -> FitOutcome:
    """Fit ``dataset`` with ``recipe`` (default per-suspension k and torque factor) and
    build calibration.json's content; the wall time goes to ``stages["fit"]``."""
    from . import calibrate as calib

    stages = stages or Stages()
    rec = recipe or calib.default_recipe()
    result = stages.run("fit", calib.fit, dataset, rec, suspension=suspension, engine=engine,
                        progress=progress)
    cal = calib.calibration_dict(result, dataset)
    pp_rows = stages.run("fit", calib.pp_comparison, result)
    cal["pp_comparison"] = pp_rows
    return FitOutcome(result=result, calibration=cal, pp_rows=pp_rows)


# ----------------------------------------------------------------------------- diagnosis


@dataclasses.dataclass(frozen=True)
class DiagnosisOutcome:
    """The diagnosis stage: `flighttrain.diagnose.diagnose`'s result (with the folder
    loader's messages) and the content of ``diagnosis.json`` (JSON-ready)."""

    result: Any  # flighttrain.diagnose.Diagnosis (imported where the stage runs)
    payload: dict


def diagnosis_stage(dataset, options: DiagnosisOptions, out: Path | None = None,
                    progress: Progress | None = None) -> DiagnosisOutcome:
    """Diagnose ``dataset``; with ``out``, write ``diagnosis.json``, ``diagnosis.md`` and
    ``diagnosis.png`` there (the files ``flighttrain diagnose`` writes)."""
    from . import diagnose as diag
    from .outputs import jsonable, write_json, write_text

    result = diag.diagnose(dataset, candidates=options.candidates,
                           max_effects=options.max_effects, cv=options.cv, progress=progress)
    result = dataclasses.replace(result, load_messages=list(dataset.messages))
    payload = jsonable(result.to_json())
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / "diagnosis.json", payload)
        write_text(out / "diagnosis.md", diag.markdown(result))
        diag.figure(result, out / "diagnosis.png")
    return DiagnosisOutcome(result=result, payload=payload)


# ----------------------------------------------------------------------------- prediction


@dataclasses.dataclass(frozen=True)
class SPB2Prediction:
    """The transfer to SPB2 and the propagated predictions of every calibration source.

    `cals` the folder's calibration per suspension, `pp_cal` the P-P table's,
    `modes_by_susp` (rig pitch mode, SPB2 pitch mode) per suspension, `sources` the
    calibration sources (`report.sources`), `transfers` per rule for the answer's source,
    `by_source` the propagation per source id (`uncertainty.propagate`'s
    `uncertainty.Prediction`), `structural` the structural variants' summaries per
    scenario by `uncertainty.Variant` key, `float_air` the air-drag inputs, `variants` the
    structural variants by key (their labels are report.json's keys).
    """

    target: Any
    scenarios: dict
    rules: list
    cals: dict
    pp_cal: dict
    modes_by_susp: dict
    sources: list
    transfers: dict
    by_source: dict
    structural: dict
    float_air: dict
    variants: dict = dataclasses.field(default_factory=dict)

    @property
    def primary(self) -> dict:
        """The calibration source the answer uses."""
        return next(src for src in self.sources if src["used_for_answer"])

    @property
    def main(self):
        """The propagation of the answer's source."""
        return self.by_source[self.primary["id"]]


@dataclasses.dataclass(frozen=True)
class Report:
    """A built report: the content of ``report.json``, its figures (PNG bytes) and the
    fit stage it rests on."""

    content: dict
    figures: dict
    fit: FitOutcome | None = None

    def to_json(self) -> dict:
        """The content of ``report.json`` (JSON-ready)."""
        from .outputs import jsonable

        return jsonable(self.content)

    def write(self, out: Path, stages: Stages | None = None) -> None:
        """``figures/*.png``, ``report.html`` (rendered from the JSON content alone) and
        ``report.json`` (written once, with the page's time as stage ``html`` and the
        final ``total`` when ``stages`` is given)."""
        from .outputs import write_json, write_text
        from .report.html import render_html

        t = time.perf_counter()
        fig_dir = out / "figures"
        fig_dir.mkdir(exist_ok=True)
        for name, png in self.figures.items():  # the page embeds them; copies for other uses
            (fig_dir / f"{name}.png").write_bytes(png)
        write_text(out / "report.html", render_html(self.to_json(), self.figures))
        if stages is not None:
            self.content["stages_s"]["html"] = time.perf_counter() - t
            self.content["stages_s"]["total"] = stages.total
        write_json(out / "report.json", self.content)


# ----------------------------------------------------------------------------- the report


def build_report(
    data_dir: str | Path,
    out: str | Path,
    *,
    recipe=None,
    engine: str | None = None,
    n_draws: int = 1000,
    seed: int = 20251214,
    diagnose: bool = True,
    diagnosis: DiagnosisOptions | None = None,
    profile: bool = True,
    check: bool = True,
    sweeps: bool = True,
    run_figures: bool = True,
    pp_table: str | Path | None = None,
    progress: Progress | None = None,
    status: Status | None = None,
    dataset=None,
    designs: Sequence[str | Path] = (),
    design_runs: Sequence = (),
    detection_limits: str | Path | None = None,
) -> dict:
    """Run every stage and write ``report.json``, ``report.html`` and their companions.

    **Arguments:** `data_dir` the IMU folder; `out` the output folder (never inside the
    data folder); `recipe` a fit recipe (default per-suspension); `engine` the fit's
    last stage (default the recipe's, ``diffrax``); `n_draws` parameter draws (at least
    1000 for the report proper); `seed` of the draws; `diagnose`, `profile`, `check`
    (the nonlinear check of the linear fast path), `sweeps`, `run_figures` (a fit figure
    per run): stages that can be left out (the page says so); `diagnosis` what the
    diagnosis tries (`DiagnosisOptions`); `pp_table` a published start/stop P-P table
    (CSV, `flighttrain.fit.measured_table`): a second, real-data calibration source
    (`flighttrain.pptable.pp_table_calibration`) carried to SPB2 beside the folder's,
    and the answer's source when the folder is synthetic; `progress(stage, i, n)` and
    `status(text)` callbacks; `dataset` the folder already loaded (with the CLI's
    column, unit, suspension and outlier options); `designs` folders written by
    ``flighttrain design`` (each with ``design.json`` and ``design.png``): their
    move-design sections go on the page (`report.load_designs`); `design_runs` designs to
    run (`flighttrain.design.DesignRequest`) in the worker process beside the stages, after
    the diagnosis: each writes its folder into `out` and its section goes on the page
    after those of `designs` (one that fails there fails the report: `FlightTrainError`
    naming it); `detection_limits` the
    blind benchmark's ``detection_limits.json``: the page's "what this rig can and
    cannot see" (`flighttrain.report.detection`).

    **Returns:** the content of ``report.json``.
    """
    opts = ReportOptions(recipe=recipe, engine=engine, n_draws=n_draws, seed=seed,
                         diagnose=diagnose, diagnosis=diagnosis or DiagnosisOptions(),
                         profile=profile, check=check, sweeps=sweeps, run_figures=run_figures,
                         pp_table=pp_table, designs=tuple(designs),
                         design_runs=tuple(design_runs), detection_limits=detection_limits)
    return run_report(Path(data_dir), Path(out), opts, dataset=dataset, progress=progress,
                      status=status).content


def run_report(data_dir: Path, out: Path, opts: ReportOptions, *, dataset=None,
               progress: Progress | None = None, status: Status | None = None) -> Report:
    """`build_report` with its options as one `ReportOptions`; returns the `Report`."""
    from . import calibrate as calib
    from .data.imu import load_folder
    from .outputs import prepare_out_dir, write_json
    from .provenance import data_provenance
    from .report.designs import load_designs
    from .report.detection import load_detection_limits

    say = status or (lambda s: None)
    given = load_designs(opts.designs)
    limits = (None if opts.detection_limits is None
              else load_detection_limits(opts.detection_limits))
    pp_frame = calib.measured_table(opts.pp_table) if opts.pp_table is not None else None
    out = prepare_out_dir(out, inputs=(data_dir,))
    stages = Stages()
    load_start = _loadavg()
    if dataset is None:
        say("loading the data")
        dataset = stages.run("load", load_folder, data_dir)
    worker, job, design_jobs = _start_worker(dataset, opts, out, say)
    try:
        prov = data_provenance(data_dir, dataset.runs, dataset.fingerprint())
        say("fitting k and the torque factor (flighttrain.fit)")
        fitted = fit_stage(dataset, opts.recipe, engine=opts.engine, progress=progress,
                           stages=stages)
        write_json(out / "calibration.json", fitted.calibration)
        profiles = _profiles(dataset, fitted, opts, stages, say, progress)
        pred = predict(data_dir, prov, fitted, pp_frame, opts, stages, say, progress)
        figures: dict[str, str] = {}
        sweep_json = _sweeps(pred, opts, out, stages, figures, say, progress)
        if opts.run_figures:
            say("figures")
            report_figures(dataset, fitted, profiles, pred, stages, figures)
        say("waiting for the diagnosis" if job else "diagnosis left out")
        diag, pred = _diagnosis(job, fitted, pred, opts, stages)
        designs = _designs(given, design_jobs, stages, say)
    finally:
        if worker is not None:
            worker.close()
    content = report_content(data_dir, dataset, prov, fitted, profiles, pred, diag, sweep_json,
                       designs[0], opts, stages, figures, limits)
    figures.update(designs[1])
    stages.times["total"] = stages.total
    content["stages_s"] = dict(stages.times)
    content["machine"] = dict(cpu_count=os.cpu_count(), loadavg_start=load_start,
                              loadavg_end=_loadavg())
    report = Report(content=content, figures=figures, fit=fitted)
    report.write(out, stages)
    return report


def _start_worker(dataset, opts: ReportOptions, out: Path, say):
    """``(worker, diagnosis job, design jobs)``: the worker process beside the report's
    stages (None when it has nothing to do) and what it runs, the diagnosis first."""
    if not (opts.diagnose or opts.design_runs):
        return None, None, []
    worker = Worker()
    job = (DiagnosisJob(dataset, opts.diagnosis, out / "diagnosis", worker) if opts.diagnose
           else None)
    jobs = [DesignJob(r, out / r.folder_name(), worker) for r in opts.design_runs]
    say("in a worker process: " + ", ".join(
        (["the diagnosis (flighttrain.diagnose)"] if job else [])
        + [f"the design {r.text} (flighttrain.design)" for r in opts.design_runs]))
    return worker, job, jobs


def _designs(given: tuple[list, dict], jobs: list[DesignJob], stages: Stages, say
             ) -> tuple[list[dict], dict[str, bytes]]:
    """The page's designs: the folders given (`given`, read at the start; absolute paths)
    and then those the worker wrote (their folders named relative to report.html)."""
    from .report.designs import load_designs

    entries, figs = list(given[0]), dict(given[1])
    for job in jobs:
        say(f"waiting for the design {job.request.text}")
        t_wait = time.perf_counter()
        wall = job.wait()
        stages.times["design_wait"] = (stages.times.get("design_wait", 0.0)
                                       + time.perf_counter() - t_wait)
        stages.times["design"] = stages.times.get("design", 0.0) + wall
        more, more_figs = load_designs([job.out], first=len(entries))
        entries += [dict(e, folder=f"{job.out.name}/") for e in more]
        figs.update(more_figs)
    return entries, figs


def _profiles(dataset, fitted: FitOutcome, opts, stages, say, progress) -> dict:
    """Profile likelihoods of k and the torque factor of the main suspension."""
    from .calibrate.profile import profile_likelihood

    if not opts.profile:
        return {}
    s = fitted.main_suspension
    say(f"profile likelihoods of k and the torque factor ({s})")
    return {s: stages.run("profile", profile_likelihood, dataset, fitted.result, s,
                          progress=progress)}


def predict(data_dir: Path, prov: dict, fitted: FitOutcome, pp_frame, opts: ReportOptions,
            stages: Stages, say: Status, progress: Progress | None) -> SPB2Prediction:
    """Transfer every calibration source to SPB2 and propagate its draws; the structural
    variants of the answer's source."""
    from . import pptable, torque, transfer, uncertainty
    from .report.serialize import SCENARIOS
    from .report.sources import calibration_sources, torque_variants
    from .systems import load_system

    say("transfer to SPB2")
    target = load_system("spb2")
    main = fitted.main_suspension
    cals = {s: transfer.calibrated(fitted.calibration, s, source=f"fit of {data_dir} ({s} rope)")
            for s in fitted.suspensions}
    pp_cal = {}
    if pp_frame is not None:
        say(f"calibrating on the published P-P table {opts.pp_table}")
        pp_cal = stages.run("pp_table", pptable.pp_table_calibration, pp_frame,
                            source=str(opts.pp_table))
    all_susp = list(dict.fromkeys([*fitted.suspensions, *pp_cal]))
    modes_by_susp = stages.run("transfer", lambda: {
        s: (transfer.pitch_mode(load_system(s)), transfer.pitch_mode(target)) for s in all_susp})
    sources = calibration_sources(data_dir, prov, cals[main], opts.pp_table, pp_cal, main)
    primary = next(src for src in sources if src["used_for_answer"])
    p_cal = primary["calibrated"]
    transfers = {r: transfer.transfer(p_cal, target, r, modes=modes_by_susp[p_cal.suspension])
                 for r in transfer.RULES}
    rules = list(transfer.RULES)
    scenarios = {n: torque.spb2_scenario(n) for n in SCENARIOS}
    variants = torque_variants(cals, pp_cal, opts.n_draws, opts.seed)
    by_source = {}
    for src in sources:
        cal_s = src["calibrated"]
        say(f"propagating {opts.n_draws} parameter draws of {src['id']} to SPB2 (vmapped)")
        by_source[src["id"]] = stages.run(
            "uncertainty", uncertainty.propagate, cal_s, target, scenarios,
            modes_by_susp[cal_s.suspension], rules=rules, n_draws=opts.n_draws, seed=opts.seed,
            check=opts.check and src is primary, progress=progress, torque_variants=variants)
    air = transfer.float_air_inputs(target, modes_by_susp[p_cal.suspension][1],
                                    p_cal.f * transfer.predicted_amplitude_rad(target))
    say("structural variants")
    struct_variants = structural_variants(cals, main, rules)
    struct = stages.run("uncertainty", uncertainty.structural, struct_variants, target, scenarios,
                        modes_by_susp, n_draws=opts.n_draws, seed=opts.seed)
    return SPB2Prediction(target=target, scenarios=scenarios, rules=rules, cals=cals, pp_cal=pp_cal,
                      modes_by_susp=modes_by_susp, sources=sources, transfers=transfers,
                      by_source=by_source, structural=struct, float_air=air,
                      variants={v.key: v for v in struct_variants})


def structural_variants(cals: dict, main: str, rules: list) -> list:
    """The structural variants (`uncertainty.Variant`), in report.json's order."""
    from . import uncertainty as unc
    from .transfer import Calibrated

    uncal = Calibrated(suspension=main, k=THESIS_K, f=THESIS_FACTOR, cov=np.zeros((2, 2)),
                       source="thesis values: k = 9 (Table 5.3), torque factor 1")
    nominal_f = Calibrated(suspension=main, k=cals[main].k, f=1.0,
                           cov=np.diag([cals[main].cov[0, 0], 0.0]),
                           source="calibrated k, nominal torque (factor 1)")
    variants = [unc.Variant(unc.suspension_key(s, r), f"calibrated ({s}), {r}", cals[s], r)
                for s in cals if s != main for r in rules]
    return variants + [
        unc.Variant(unc.THESIS_CALIBRATED, f"thesis model, calibrated ({main}), same_k",
                    cals[main], "same_k", "thesis"),
        unc.Variant(unc.NOMINAL_TORQUE, "nominal torque (f = 1), calibrated k, same_k",
                    nominal_f),
        unc.Variant(unc.UNCALIBRATED_EXACT, "uncalibrated exact model: k = 9, f = 1", uncal),
        unc.Variant(unc.UNCALIBRATED_THESIS, "uncalibrated thesis model: k = 9, f = 1 (Table 5.4)",
                    uncal, "same_k", "thesis"),
    ]


def _sweeps(pred: SPB2Prediction, opts: ReportOptions, out: Path, stages: Stages, figures: dict,
            say: Status, progress: Progress | None) -> dict:
    """Section 5.1 (telescope mass x speed) and the SPB2 k sweep: their CSVs written,
    their figures added to ``figures``; report.json's ``sweeps``."""
    from . import sweep
    from .outputs import write_csv
    from .report import figures as figs
    from .report.serialize import sweeps_json

    if not opts.sweeps:
        return {}
    say("sweeps: section 5.1 (telescope mass x speed) and SPB2 k")
    cb = (lambda d, n: progress("sweep 5.1", d, n)) if progress else None
    s51, trends = stages.run("sweeps", sweep.section51, pred.target, progress=cb)
    write_csv(out / "sweep_section51.csv", s51.columns())
    k_vals = np.logspace(0, np.log10(5000.0), 60)
    f = pred.primary["calibrated"].f
    k_rows = {}
    for sc_name, sc in pred.scenarios.items():
        r = stages.run("sweeps", sweep.run_sweep, pred.target, sc.scale_torque(f),
                       [("rayleigh_k", k_vals)])
        k_rows[sc_name] = r.columns()
        write_csv(out / f"sweep_rayleigh_k_{sc_name}.csv", r.columns())
    if opts.run_figures:
        figures["section51"] = stages.run("figures", figs.section51_figure, s51, trends)
        figures["k_sweep"] = stages.run("figures", figs.k_sweep_figure, k_rows,
                                        {r: t.k_target for r, t in pred.transfers.items()})
    return sweeps_json(s51, trends, k_rows, pred.target, f)


def _diagnosis(job: DiagnosisJob | None, fitted: FitOutcome, pred: SPB2Prediction,
               opts: ReportOptions, stages: Stages) -> tuple[DiagnosisView, SPB2Prediction]:
    """Wait for the diagnosis; with an effect selected and refitted, its calibration is
    propagated as one more structural variant (the `SPB2Prediction` returned)."""
    from . import uncertainty
    from .report.serialize import SCENARIOS

    t_wait = time.perf_counter()
    diag = job.view() if job is not None else DiagnosisView.left_out()
    stages.times["diagnosis_wait"] = time.perf_counter() - t_wait
    if diag.wall_s is not None:
        stages.times["diagnosis"] = diag.wall_s
    main = fitted.main_suspension
    dcal, dname = diag.refit(main, pred.cals[main])
    if dcal is None:
        return diag.with_outcome_note(dname), pred
    more = uncertainty.Variant(uncertainty.DIAGNOSED, f"diagnosed effect ({dname}) refit, same_k",
                               dcal)
    extra = stages.run("uncertainty", uncertainty.structural, [more], pred.target,
                       pred.scenarios, pred.modes_by_susp, n_draws=opts.n_draws, seed=opts.seed)
    struct = {sc: {**pred.structural[sc], **extra[sc]} for sc in SCENARIOS}
    return diag, dataclasses.replace(pred, structural=struct,
                                     variants={**pred.variants, more.key: more})
