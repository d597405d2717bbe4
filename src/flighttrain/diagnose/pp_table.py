"""Which effect best explains a published start/stop P-P table (the summary-mode
diagnosis), and its markdown."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np

from .. import calibrate as calib
from ..calibrate.pp_table import estimates, fit_rows
from ..data.imu import Dataset, Run
from ..data.pp_table import PPRow, pp_rows, read_pp_table
from ..drive import SMALLSCALE_MOTORS
from ..effects import LIBRARY
from ..errors import FlightTrainError
from .gaps import period_jit
from .select import _space
from .workspace import Workspace

#: candidates that cannot act on a peak-to-peak value, and why
PP_NOT_ACTING = {
    "gyro_drift": "a slow per-run slope of the orientation estimate: it moves the level, "
    "not the peak-to-peak of one period (and would add one free parameter per row)",
}
#: the recorder filters of the thesis rig (section 4.3): quad runs at 3 Hz, single none
THESIS_LOWPASS_HZ = {"quad": 3.0, "single": None}
_PP_RATE_HZ = 25.0
_PP_AFTER_OFF_S = 30.0


def _pp_grid(suspension: str, rpms: Sequence[int]) -> Dataset:
    """The model-evaluation grid for P-P rows: one run per motor at the rig's Table 4.3
    motor times, sampled at 25 Hz until 30 s after motor-off, the payload at rest.

    The grid's pitch column is NOT data: a fixed pseudo-random sequence (numpy
    default_rng(0), 0.01 deg rms) only so that the fit machinery's noise estimate is
    defined; every P-P computed on the grid is the model's own, noise-free."""
    rng = np.random.default_rng(0)
    runs = []
    for rpm in rpms:
        m = SMALLSCALE_MOTORS[rpm]
        t = np.arange(0.0, m["off"] + _PP_AFTER_OFF_S, 1.0 / _PP_RATE_HZ)
        runs.append(
            Run(
                run_id=f"{suspension}_{rpm:02d}rpm_grid",
                file=f"{suspension}_{rpm:02d}rpm_grid",
                suspension=suspension,
                advertised_rpm=float(rpm),
                load_rpm=float(m["load_rpm"]),
                direction="cw",
                trial=1,
                motor_on_s=float(m["on"]),
                motor_off_s=float(m["off"]),
                lowpass_hz=THESIS_LOWPASS_HZ[suspension],
                sample_rate_hz=_PP_RATE_HZ,
                notes="model-evaluation grid (no data)",
                metadata={},
                t=t,
                pitch_deg=0.01 * rng.standard_normal(t.size),
            )
        )
    return Dataset(folder=Path("<P-P grid>"), runs=tuple(runs))


class _PPModel:
    """Noise-free start/stop P-P (deg) of the base model + any subset of ``effects`` for
    one suspension's motors: the predicted recording over one damped dominant period after
    motor-on (start) and motor-off (stop), as `flighttrain.calibrate.model_pp` measures it."""

    def __init__(self, suspension: str, rpms: Sequence[int], effects, recipe):
        self.suspension = suspension
        self.rpms = list(rpms)
        self.ws = Workspace(_pp_grid(suspension, rpms), effects, recipe)
        ws = self.ws
        self.b = ws.batches[suspension]
        self.n = ws.n_real[suspension]  # the problem's runs are padded beyond the batch
        self.w = np.asarray(ws.problem.w[suspension])[:, : self.n]
        self.k_name = ws.layout.physical_name("rayleigh_k", suspension)
        self.f_name = ws.layout.physical_name("torque_factor", suspension)
        self.system = ws.problem.models[suspension].system

    def theta(self, active: Sequence[str], values: dict[str, float]) -> np.ndarray:
        ws = self.ws
        th = ws.with_active(ws.theta0, active, start=active)
        th[ws.nus[self.suspension]] = 0.0  # at rest, no offset, no motor-time shifts
        for n, v in values.items():
            th[ws.gidx[n]] = ws.layout.global_specs[ws.gidx[n]].to_internal(v)
        return th

    def pp(self, theta: np.ndarray, active: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
        """Start and stop P-P (deg) per run at ``theta``, the effects ``active`` on."""
        problem = self.ws.problem_for(None, active)
        res = np.asarray(
            calib.residuals_jit(problem, jnp.asarray(theta), "linear")[self.suspension]
        )[:, : self.n]
        b = self.b
        pred = res / np.where(self.w > 0, self.w, np.inf) + b.y
        k = float(
            self.ws.layout.global_specs[self.ws.gidx[self.k_name]].to_external(
                theta[self.ws.gidx[self.k_name]]
            )
        )
        period = float(period_jit(self.system.replace(rayleigh_k=k)))
        start = np.array(
            [
                calib.masked_window_pp(b.t[i], pred[i], b.mask[i], r.motor_on_s, period)
                for i, r in enumerate(b.runs)
            ]
        )
        stop = np.array(
            [
                calib.masked_window_pp(b.t[i], pred[i], b.mask[i], r.motor_off_s, period)
                for i, r in enumerate(b.runs)
            ]
        )
        return start, stop


def _fit_pp_rows(
    model: _PPModel, active: Sequence[str], rows: list[PPRow], start_points: list[dict[str, float]]
) -> dict[str, Any]:
    """Weighted least squares of the model's P-P to ``rows`` over the base k and torque
    factor and the ``active`` effects' globals (internal, bounded coordinates), from
    each of ``start_points`` (`flighttrain.calibrate.pp_table.fit_rows`); the best fit."""
    ws = model.ws
    names = [model.k_name, model.f_name] + [n for e in active for n in ws.effect_globals[e]]
    idx = [ws.gidx[n] for n in names]
    col = [model.rpms.index(r.rpm) for r in rows]
    # the start points differ only in the fitted entries ``idx``
    base_th = model.theta(active, start_points[0])

    def predict(u):
        th = base_th.copy()
        th[idx] = u
        start, stop = model.pp(th, active)
        return np.array([(start if r.peak == "start" else stop)[c] for r, c in zip(rows, col)])

    fit = fit_rows(predict, rows, [model.theta(active, sp)[idx] for sp in start_points])
    meas = np.array([r.measured_deg for r in rows])
    err = np.array([r.measured_err_deg for r in rows])
    n_par = len(idx)
    n_rows = len(rows)
    return dict(
        model=["base", *active],
        parameters=estimates(names, [ws.layout.global_specs[i] for i in idx], fit),
        chi2=fit.chi2,
        n_parameters=n_par,
        dof=n_rows - n_par,
        bic=fit.chi2 + n_par * math.log(n_rows),
        fitted_deg=[float(v) for v in fit.fitted_deg],
        z=[float(v) for v in (fit.fitted_deg - meas) / err],
        n_model_evaluations=fit.n_evaluations,
    )


def _start_points(model: _PPModel, active: Sequence[str], base_values: dict) -> list[dict]:
    """Starts for an effect's fit, all from the base fit's k and factor: the effect's
    globals at their start values, at 10, 30, 50, 70 and 90 % of their (transformed)
    ranges, and at their off values (so the effect never fits worse than the base)."""
    ws = model.ws
    out = [dict(base_values)]
    for frac in (0.1, 0.3, 0.5, 0.7, 0.9, None):
        d = dict(base_values)
        for e in active:
            offs = ws.effect(e).off()
            for n in ws.effect_globals[e]:
                spec = ws.layout.global_specs[ws.gidx[n]]
                if frac is None:
                    d[n] = offs[ws.layout.global_keys[ws.gidx[n]].base]
                elif spec.transform == "log":
                    d[n] = math.exp(
                        math.log(spec.lower) + frac * (math.log(spec.upper) - math.log(spec.lower))
                    )
                else:
                    d[n] = spec.lower + frac * (spec.upper - spec.lower)
        out.append(d)
    return out


PP_CAVEAT = (
    "P-P values are few numbers (start and stop at three motor speeds per suspension, each "
    "the mean of three trials) and the base k and torque factor are refitted to them too: "
    "effects that act the same way on a peak cannot be told apart from P-P values alone "
    "(torque_ramp and sensor_lowpass both shrink both peaks by a frequency-dependent "
    "factor; backlash raises only the start, gradual_stop lowers only the stop, and any "
    "mix of the two shows the same start/stop ratio). Stop peaks also depend on the phase of "
    "the residual swing at motor-off. A candidate that wins here is the one that best "
    "explains these numbers, not a proof of its mechanism: the traces (`flighttrain "
    "diagnose DATA_DIR`) separate effects by where and when they act."
)


def _table_rows(table, susp: str, source: str | None) -> list[PPRow]:
    """The rows of suspension ``susp``, checked (`flighttrain.data.pp_table.pp_rows`)."""
    rows = pp_rows(table, susp, source)
    if not rows:
        raise FlightTrainError(f"{source or table.attrs.get('source') or 'P-P table'}: "
                               f"no {susp} rows")
    return rows


def _start_stop_ratios(rows: list[dict], rpms, base: dict, entries: list[dict]) -> dict:
    """Start over stop P-P per motor speed with both peaks: measured, base, each fit."""

    def ratio(vals, rpm):
        s = next(v for r, v in zip(rows, vals) if r["rpm"] == rpm and r["peak"] == "start")
        t = next(v for r, v in zip(rows, vals) if r["rpm"] == rpm and r["peak"] == "stop")
        return s / t if t > 0 else float("nan")

    have_pairs = [
        rpm for rpm in rpms if {r["peak"] for r in rows if r["rpm"] == rpm} == {"start", "stop"}
    ]
    meas = [r["measured_deg"] for r in rows]
    return dict(
        measured={rpm: ratio(meas, rpm) for rpm in have_pairs},
        base={rpm: ratio(base["fitted_deg"], rpm) for rpm in have_pairs},
        **{e["effect"]: {rpm: ratio(e["fitted_deg"], rpm) for rpm in have_pairs} for e in entries},
    )


def _diagnose_suspension(susp: str, rows: list[PPRow], names: list[str], recipe, report):
    """The base fit and each candidate's fit to one suspension's rows, ranked by BIC."""
    rpms = sorted({r.rpm for r in rows})
    space = {n: _space([n]) for n in names}  # the engine each effect's chain needs
    closed = [LIBRARY[n]() for n in names if space[n] == "closed"]
    forced = [LIBRARY[n]() for n in names if space[n] == "forced"]
    report(f"{susp}: prepare model", 0, 1)
    models = {"closed": _PPModel(susp, rpms, closed, recipe)}
    report(f"{susp}: prepare model", 1, 1)
    m0 = models["closed"]
    k0 = recipe.specs["rayleigh_k"].start
    starts = [{m0.k_name: k, m0.f_name: f} for k in (k0, 4 * k0) for f in (0.5,)]
    report(f"{susp}: base fit", 0, 1)
    base = _fit_pp_rows(m0, (), rows, starts)
    report(f"{susp}: base fit", 1, 1)
    base_values = {n: p["value"] for n, p in base["parameters"].items()}
    entries = []
    for i, name in enumerate(names):
        report(f"{susp}: {name}", i, len(names))
        if space[name] == "forced" and "forced" not in models:
            models["forced"] = _PPModel(susp, rpms, closed + forced, recipe)
        model = models[space[name]]
        fit = _fit_pp_rows(model, (name,), rows, _start_points(model, (name,), base_values))
        fit.update(effect=name, delta_chi2=fit["chi2"] - base["chi2"],
                   delta_bic=fit["bic"] - base["bic"])
        entries.append(fit)
        report(f"{susp}: {name}", i + 1, len(names))
    entries.sort(key=lambda e: e["bic"])
    best = entries[0] if entries and entries[0]["delta_bic"] < 0 else None
    tied = [e["effect"] for e in entries[1:] if e["bic"] - best["bic"] < 2.0] if best else []
    rows_json = [dict(rpm=r.rpm, peak=r.peak, measured_deg=r.measured_deg,
                      measured_err_deg=r.measured_err_deg) for r in rows]
    return dict(
        rows=rows_json,
        start_stop_ratio=_start_stop_ratios(rows_json, rpms, base, entries),
        base=base,
        ranking=entries,
        best=best["effect"] if best else "none",
        not_separable_from_best=tied,
    )


def pp_table_diagnosis(
    table,
    candidates: Sequence[str] | None = None,
    suspensions: Sequence[str] = ("single",),
    recipe: calib.Recipe | None = None,
    progress: Callable[[str, int, int], None] | None = None,
) -> dict[str, Any]:
    """Which effect best explains a published start/stop P-P table (summary mode).

    For each suspension (default the single rope, whose start/stop asymmetry the thesis
    could not explain, section 4.4), the base model (k and torque factor free) and base +
    each candidate that can act on a P-P value (all of `LIBRARY` but `PP_NOT_ACTING`)
    are fitted by weighted least squares to the table's start and stop P-P (deg, errors
    as published); scored by chi^2 and BIC = chi^2 + n_par ln(n_rows). The best is the
    lowest BIC if it beats the base (delta BIC < 0); candidates within 2 BIC of it are
    reported as not separable by these numbers. ``table``: a path (read with
    `flighttrain.data.pp_table.read_pp_table`) or that function's DataFrame.
    """
    recipe = recipe or calib.default_recipe()
    report = progress or (lambda stage, i, n: None)
    source = None
    if not hasattr(table, "iterrows"):
        source = str(table)
        table = read_pp_table(table)
    names = list(LIBRARY) if candidates is None else list(candidates)
    for n in names:
        if n not in LIBRARY:
            raise FlightTrainError(f"unknown effect {n!r}; known: {', '.join(LIBRARY)}")
    skipped = {n: PP_NOT_ACTING[n] for n in names if n in PP_NOT_ACTING}
    names = [n for n in names if n not in PP_NOT_ACTING]
    out: dict[str, Any] = dict(
        source=source, candidates=names, not_acting_on_pp=skipped, suspensions={}, caveat=PP_CAVEAT
    )
    t_all = time.perf_counter()
    for susp in suspensions:
        rows = _table_rows(table, susp, source)
        out["suspensions"][susp] = _diagnose_suspension(susp, rows, names, recipe, report)
    out["wall_s"] = time.perf_counter() - t_all
    return out


def _pp_suspension_lines(susp: str, d: dict) -> list[str]:
    """One suspension's section: the best fit, the fits, the P-P values, the ratios."""
    lines: list[str] = []
    rows = d["rows"]
    lines += [
        f"## {susp}",
        "",
        f"Best (lowest BIC, and below the base model's): **{d['best']}**"
        + (
            f"; within 2 BIC of it, not separable by these numbers: "
            f"{', '.join(d['not_separable_from_best'])}"
            if d["not_separable_from_best"]
            else ""
        )
        + ".",
        "",
        "| model | chi2 | dof | BIC | delta BIC | parameters |",
        "|---|---|---|---|---|---|",
    ]
    for e in [d["base"], *d["ranking"]]:
        par = ", ".join(
            f"{n}={p['value']:.3g}±{p['stderr']:.2g}" + (" (at bound)" if p["at_bound"] else "")
            for n, p in e["parameters"].items()
        )
        dbic = e.get("delta_bic")
        lines.append(
            f"| {' + '.join(e['model'])} | {e['chi2']:.2f} | {e['dof']} | "
            f"{e['bic']:.2f} | {'-' if dbic is None else format(dbic, '+.2f')} | "
            f"{par} |"
        )
    lines += [
        "",
        "P-P (deg): measured ± error, and fitted (z in units of the error):",
        "",
        "| rpm | peak | measured | base | "
        + " | ".join(e["effect"] for e in d["ranking"])
        + " |",
        "|---|---|---|---|" + "---|" * len(d["ranking"]),
    ]
    for j, r in enumerate(rows):
        cells = [
            f"{e['fitted_deg'][j]:.3f} ({e['z'][j]:+.1f})" for e in [d["base"], *d["ranking"]]
        ]
        lines.append(
            f"| {r['rpm']} | {r['peak']} | {r['measured_deg']:.3f} ± "
            f"{r['measured_err_deg']:.3f} | " + " | ".join(cells) + " |"
        )
    ssr = d["start_stop_ratio"]
    lines += [
        "",
        "Start/stop P-P ratio per motor speed:",
        "",
        "| model | " + " | ".join(f"{rpm} rpm" for rpm in ssr["measured"]) + " |",
        "|---|" + "---|" * len(ssr["measured"]),
    ]
    for name, v in ssr.items():
        lines.append(f"| {name} | " + " | ".join(f"{x:.2f}" for x in v.values()) + " |")
    lines.append("")
    return lines


def pp_markdown(pp: dict) -> str:
    """The P-P table diagnosis as markdown."""
    lines = ["# Which effect explains the published start/stop P-P", ""]
    if pp.get("source"):
        lines += [f"Table: `{pp['source']}`.", ""]
    for susp, d in pp["suspensions"].items():
        lines += _pp_suspension_lines(susp, d)
    if pp["not_acting_on_pp"]:
        lines += [
            "Not tried (cannot act on a P-P value): "
            + "; ".join(f"`{n}`: {why}" for n, why in pp["not_acting_on_pp"].items()),
            "",
        ]
    lines += [f"**Caveat.** {pp['caveat']}", "", f"Wall time {pp['wall_s']:.0f} s.", ""]
    return "\n".join(lines) + "\n"
