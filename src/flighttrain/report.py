"""The report: from an IMU folder to an SPB2 prediction with its uncertainty, on one page.

`build_report` runs every stage from scratch (no cached results): load the data, fit
(`flighttrain.fit`), profile likelihoods (`flighttrain.uncertainty`), the sim-to-real
diagnosis (`flighttrain.diagnose`, in a subprocess in parallel with the rest, when the
module exists), transfer to SPB2 (`flighttrain.transfer`), propagation of the
parameter uncertainty and the structural variants, sweeps (`flighttrain.sweep`), figures.
It writes ``report.json`` (every number the page shows: the page is rendered from it
alone) and ``report.html`` (self-contained: figures embedded as base64 PNG, no script,
no network), plus ``calibration.json`` and the sweep CSVs.

Key numbers: ``spb2.<scenario>.<rule>.start_pp_deg`` / ``.stop_pp_deg`` (each
``{"median", "lo90", "hi90"}``, deg) and ``spb2.<scenario>.<rule>.p_exceed_0p1deg``.
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import importlib.util
import io
import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .errors import FlightTrainError

SCENARIOS = ("pm6", "p6m90")
SCENARIO_LABELS = {"pm6": "+/-6 deg (12 deg, 666.67 s)", "p6m90": "+6/-90 deg (96 deg, 5333.33 s)"}
THRESHOLD_DEG = 0.1
SUMMARY_KEYS = ("median", "lo90", "hi90")


def _q(d: dict) -> dict:
    """Only median/lo90/hi90 of a quantile summary."""
    return {k: d[k] for k in SUMMARY_KEYS}


def _clean_summary(s: dict) -> dict:
    """Quantile summaries cut to median/lo90/hi90, nested dicts (torque variants) too."""
    out = {}
    for k, v in s.items():
        if isinstance(v, dict) and "median" in v:
            out[k] = _q(v)
        elif isinstance(v, dict):
            out[k] = _clean_summary(v)
        else:
            out[k] = v
    return out


class Stages:
    """Wall time of each stage (s)."""

    def __init__(self):
        self.times: dict[str, float] = {}
        self._t0 = time.perf_counter()

    def run(self, name: str, fn, *args, **kwargs):
        t = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            self.times[name] = self.times.get(name, 0.0) + time.perf_counter() - t

    @property
    def total(self) -> float:
        return time.perf_counter() - self._t0


# ----------------------------------------------------------------------------- diagnosis


def diagnose_available() -> bool:
    """Whether the sim-to-real diagnosis module (`flighttrain.diagnose`) is installed."""
    try:
        return importlib.util.find_spec("flighttrain.diagnose") is not None
    except (ImportError, ValueError):
        return False


def start_diagnosis(data_dir: Path, out: Path, args: Sequence[str] = ()):
    """Start ``flighttrain diagnose DATA_DIR --out OUT ARGS`` in a subprocess (runs in
    parallel with the rest of the report; its log is ``OUT/../diagnose.log``, beside the
    folder the command writes atomically); ``None`` when the module is not there."""
    if not diagnose_available():
        return None
    out.parent.mkdir(parents=True, exist_ok=True)
    log = open(out.parent / "diagnose.log", "w", encoding="utf-8")
    env = dict(os.environ, FLIGHTTRAIN_PIN="0")
    proc = subprocess.Popen(
        [sys.executable, "-m", "flighttrain.cli", "diagnose", str(data_dir), "--out", str(out),
         *args],
        stdout=log,
        stderr=subprocess.STDOUT,
        env=env,
    )
    handle = dict(proc=proc, log=log, out=out, t0=time.perf_counter(), t_exit=None)

    def watch():  # the subprocess's own wall time, whenever the report comes to wait
        proc.wait()
        handle["t_exit"] = time.perf_counter()

    threading.Thread(target=watch, daemon=True).start()
    return handle


#: the longest the report waits for the diagnosis after its own stages are done (s)
DIAGNOSIS_TIMEOUT_S = 900.0


def finish_diagnosis(handle, timeout_s: float = DIAGNOSIS_TIMEOUT_S) -> dict:
    """Wait for the diagnosis; its ``diagnosis.json`` summarised, or a note saying why not."""
    if handle is None:
        return dict(
            available=False,
            note="flighttrain.diagnose is not installed in this "
            "version: the report goes on without the sim-to-real diagnosis",
        )
    proc = handle["proc"]
    try:
        code = proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        code = None
    handle["log"].close()
    t_exit = handle["t_exit"] if handle["t_exit"] is not None else time.perf_counter()
    wall = t_exit - handle["t0"]
    path = handle["out"] / "diagnosis.json"
    log_path = handle["out"].parent / "diagnose.log"
    tail = log_path.read_text(encoding="utf-8", errors="replace")[-600:]
    if code != 0 or not path.exists():
        why = f"timed out after {timeout_s:g} s" if code is None else f"exited with code {code}"
        return dict(
            available=False,
            wall_s=wall,
            note=f"flighttrain diagnose {why}; the report goes on without the sim-to-real "
            "diagnosis. Log tail: " + " ".join(tail.split()),
        )
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        return dict(available=False, wall_s=wall, note=f"diagnosis.json unreadable ({exc})")
    return dict(
        available=True,
        wall_s=wall,
        verdict=data.get("verdict"),
        selected=data.get("selected", []),
        ranking=data.get("ranking", []),
        path=str(path),
        raw=data,
    )


#: the columns of the diagnosis's ranking shown on the page (those present)
RANKING_KEYS = (
    "rank",
    "effect",
    "passes",
    "z_min",
    "delta_bic",
    "score",
    "shrink_fraction",
    "heldout_rms_before_deg",
    "heldout_rms_after_deg",
)


def diagnosed_calibration(diag: dict, suspension: str, fallback=None):
    """``(Calibrated, effect)``: the k and torque factor of ``suspension`` refitted with
    the effect the diagnosis selects (its ``verdict``), or ``(None, verdict)`` when it
    selects none or reports no refitted values. A missing standard error takes the
    relative error of ``fallback`` (the base calibration)."""
    from .transfer import Calibrated

    if not diag.get("available"):
        return None, None
    verdict = diag.get("verdict")
    ranking = diag.get("ranking") or []
    if not verdict or verdict == "none" or not isinstance(ranking, list):
        return None, verdict
    entry = next((e for e in ranking if isinstance(e, dict) and e.get("effect") == verdict), None)
    params = (entry or {}).get("parameters") or {}
    if not isinstance(params, dict):
        return None, verdict

    def get(base, rel_fallback):
        for key in (f"{base}_{suspension}", base):
            p = params.get(key)
            if isinstance(p, dict) and p.get("value") is not None:
                v = float(p["value"])
                se = p.get("stderr")
                se = float(se) if se is not None and np.isfinite(se) else rel_fallback * v
                return v, se
        return None

    rel = (0.0, 0.0)
    if fallback is not None:
        rel = (fallback.stderr[0] / fallback.k, fallback.stderr[1] / fallback.f)
    k, f = get("rayleigh_k", rel[0]), get("torque_factor", rel[1])
    if k is None or f is None:
        return None, verdict
    cov = np.diag([k[1] ** 2, f[1] ** 2])
    return (
        Calibrated(
            suspension=suspension,
            k=k[0],
            f=f[0],
            cov=cov,
            source=f"diagnosis: refit with {verdict}",
        ),
        verdict,
    )


# ----------------------------------------------------------------------------- figures


def _png(fig) -> str:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def data_figure(dataset) -> str:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4), constrained_layout=True)
    colours = {4: "C0", 10: "C1", 20: "C2"}
    for ax, susp in zip(axes, ("quad", "single")):
        runs = dataset.select(suspension=susp)
        for r in runs:
            ax.plot(
                r.t - r.motor_on_s,
                r.pitch_deg,
                lw=0.3,
                color=colours.get(int(r.advertised_rpm), "0.4"),
            )
        ax.set(
            title=f"{susp} rope: {len(runs)} runs (colour by rpm: 4, 10, 20)",
            xlabel="time after the noted motor-on (s)",
            ylabel="pitch (deg)",
        )
    return _png(fig)


def profile_figure(profiles: dict) -> str:
    plt = _plt()
    items = [(s, n, p) for s, d in profiles.items() for n, p in d.items()]
    fig, axes = plt.subplots(
        1, len(items), figsize=(4.2 * len(items), 3.6), constrained_layout=True, squeeze=False
    )
    for ax, (s, n, p) in zip(axes[0], items):
        g = np.asarray(p["grid"])
        ax.plot(g, p["delta_adjusted"], "o-", label="adjusted (HAC)")
        ax.plot(g, p["delta"], "s--", ms=3, lw=0.8, color="0.5", label="white noise")
        ax.axhline(p["threshold"], color="C3", lw=0.8, ls=":", label="90% threshold")
        for x in p["interval"]:
            ax.axvline(x, color="C0", lw=0.6)
        for x in p["laplace_interval"]:
            ax.axvline(x, color="C2", lw=0.6, ls="--")
        ax.set(
            xlabel=p["parameter"],
            ylabel="2 delta loss",
            title=f"{s}: {n}",
            ylim=(0, max(3 * p["threshold"], np.nanmax(p["delta_adjusted"]) * 1.05)),
        )
        ax.legend(fontsize=7)
    return _png(fig)


def prediction_figure(spb2: dict, structural: dict, rules) -> str:
    """Start and stop P-P with 90% intervals for every rule and structural variant."""
    plt = _plt()
    fig, axes = plt.subplots(
        1, 2, figsize=(13, 0.45 * (len(rules) + 12) + 1.5), constrained_layout=True, sharey=True
    )
    for ax, sc in zip(axes, SCENARIOS):
        labels, rows = [], []
        for r in rules:
            labels.append(f"calibrated (quad), {r}")
            rows.append(spb2[sc][r])
        for lab, s in structural[sc].items():
            labels.append(lab)
            rows.append(s)
        y = np.arange(len(rows))[::-1]
        for key, dy, c in (("start_pp_deg", 0.15, "C0"), ("stop_pp_deg", -0.15, "C1")):
            med = np.array([r[key]["median"] for r in rows])
            lo = np.array([r[key]["lo90"] for r in rows])
            hi = np.array([r[key]["hi90"] for r in rows])
            ax.errorbar(
                med,
                y + dy,
                xerr=[med - lo, hi - med],
                fmt="o",
                color=c,
                ms=4,
                capsize=2,
                label=key.replace("_pp_deg", " P-P"),
            )
        ax.axvline(THRESHOLD_DEG, color="C3", lw=1.2, label="0.1 deg requirement")
        ax.set_xscale("log")
        ax.set_yticks(y, labels, fontsize=7)
        ax.set(xlabel="pitch P-P (deg), median and 90% interval", title=f"SPB2 {sc}")
        ax.grid(axis="x", which="both", alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    return _png(fig)


def trajectory_figure(trajs: dict, t_on: float, t_off: float, title: str) -> str:
    plt = _plt()
    fig = plt.figure(figsize=(12, 9), constrained_layout=True)
    gs = fig.add_gridspec(3, 2)
    ax = fig.add_subplot(gs[0, :])
    for i, (rule, tr) in enumerate(trajs.items()):
        ax.plot(tr["t"], tr["pitch"], lw=0.5, color=f"C{i}", label=rule)
    ax.set(title=title, xlabel="time (s)", ylabel="payload pitch (deg)")
    ax.legend(fontsize=8)
    for col, (t0, name) in enumerate(((t_on, "motor on"), (t_off, "motor off"))):
        ax = fig.add_subplot(gs[1, col])
        for i, (rule, tr) in enumerate(trajs.items()):
            sel = (tr["tz"] >= t0 - 5) & (tr["tz"] <= t0 + 25)
            ax.plot(tr["tz"][sel], tr[f"pitch_zoom_{col}"][sel], lw=0.8, color=f"C{i}", label=rule)
        ax.axvline(t0, color="0.5", ls="--", lw=0.8)
        ax.set(title=f"zoom at {name} ({t0:g} s)", xlabel="time (s)", ylabel="pitch (deg)")
    ax = fig.add_subplot(gs[2, :])
    rule0, tr = next(iter(trajs.items()))
    for key, c in (("pitch", "C0"), ("roll", "C1"), ("yaw", "C2")):
        ax.plot(tr["t"], tr[key], lw=0.5, color=c, label=key)
    ax.set(title=f"pitch, roll and yaw ({rule0})", xlabel="time (s)", ylabel="angle (deg)")
    ax.legend(fontsize=8)
    return _png(fig)


def draws_figure(draws: dict, rules) -> str:
    plt = _plt()
    fig, axes = plt.subplots(1, 2 * len(SCENARIOS), figsize=(16, 3.4), constrained_layout=True)
    i = 0
    for sc in SCENARIOS:
        for key in ("start_pp_deg", "stop_pp_deg"):
            ax = axes[i]
            for j, r in enumerate(rules):
                ax.hist(draws[sc][r][key], bins=40, histtype="step", color=f"C{j}", label=r)
            ax.set(title=f"{sc}: {key.replace('_pp_deg', ' P-P')}", xlabel="deg", ylabel="draws")
            i += 1
    axes[0].legend(fontsize=7)
    return _png(fig)


def section51_figure(res, trends) -> str:
    plt = _plt()
    masses = np.unique(res.params["telescope_mass"])
    speeds = np.unique(res.params["telescope_speed_deg_s"])
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2), constrained_layout=True)
    for ax, key in zip(axes[:2], ("start_pp_deg", "stop_pp_deg")):
        y = res.metrics[key].reshape(len(masses), len(speeds))
        for j, s in enumerate(speeds):
            fitl = trends["vs_mass"][key][f"{s:g}"]
            ax.plot(masses, y[:, j], "o", color=f"C{j}")
            ax.plot(
                masses,
                fitl["intercept"] + fitl["slope"] * masses,
                "-",
                color=f"C{j}",
                lw=0.8,
                label=f"{s:g} deg/s: R^2 = {fitl['r2']:.4f}",
            )
        ax.set(
            xlabel="telescope mass (kg)",
            ylabel=f"{key.replace('_pp_deg', '')} P-P (deg)",
            title=f"section 5.1: {key.replace('_pp_deg', '')} P-P vs mass",
        )
        ax.legend(fontsize=7)
    ax = axes[2]
    for key, c in (("start_pp_deg", "C0"), ("stop_pp_deg", "C1")):
        y = res.metrics[key].reshape(len(masses), len(speeds))
        i = int(np.argmin(np.abs(masses - 202.74)))
        fitl = trends["vs_speed"][key][f"{masses[i]:g}"]
        ax.plot(speeds, y[i], "o", color=c)
        ax.plot(
            speeds,
            fitl["intercept"] + fitl["slope"] * speeds,
            "-",
            color=c,
            lw=0.8,
            label=f"{key.replace('_pp_deg', '')}: R^2 = {fitl['r2']:.4f}",
        )
    ax.set(
        xlabel="motor speed (deg/s, before the 1:100 gear)",
        ylabel="P-P (deg)",
        title="202.74 kg telescope vs speed",
    )
    ax.legend(fontsize=7)
    return _png(fig)


def k_sweep_figure(rows: dict, rule_k: dict) -> str:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4), constrained_layout=True)
    for ax, sc in zip(axes, SCENARIOS):
        r = rows[sc]
        ax.plot(r["rayleigh_k"], r["start_pp_deg"], "-", label="start P-P")
        ax.plot(r["rayleigh_k"], r["stop_pp_deg"], "-", label="stop P-P")
        ax.plot(r["rayleigh_k"], r["max_abs_pitch_deg"], "--", label="max |pitch|")
        for j, (rule, k) in enumerate(rule_k.items()):
            ax.axvline(k, color=f"C{j + 3}", lw=0.8, ls=":", label=f"{rule} (k = {k:.3g})")
        ax.set(
            xscale="log",
            xlabel="SPB2 Rayleigh k (N m s)",
            ylabel="deg",
            title=f"SPB2 {sc}: sensitivity to k (calibrated torque factor)",
        )
        ax.legend(fontsize=7)
    return _png(fig)


# ----------------------------------------------------------------------------- the build


def _nominal_trajectories(target, scenarios, transfers, dt_full=0.1, dt_zoom=0.01):
    """Pitch/roll/yaw (deg) at the calibrated values, per scenario and rule (linear)."""
    import jax
    import jax.numpy as jnp

    from .linear import linear_response

    @jax.jit
    def angles(system, scenario, ts):
        q, _ = linear_response(system, scenario, ts)
        return q

    out = {}
    for sc_name, sc in scenarios.items():
        scaled = {r: sc.scale_torque(tr.torque_factor) for r, tr in transfers.items()}
        t_end = float(sc.t_end)
        t = np.arange(0.0, t_end, dt_full)
        t_on, t_off = float(sc.t_on[0]), float(sc.motor_off[-1])
        tz = np.concatenate(
            [np.arange(t_on - 5, t_on + 25, dt_zoom), np.arange(t_off - 5, t_off + 25, dt_zoom)]
        )
        n_z = len(tz) // 2
        out[sc_name] = {}
        for r, tr in transfers.items():
            s = tr.system
            q = np.rad2deg(np.asarray(angles(s, scaled[r], jnp.asarray(t))))
            qz = np.rad2deg(np.asarray(angles(s, scaled[r], jnp.asarray(tz))))
            p = s.pitch_index
            out[sc_name][r] = dict(
                t=t,
                pitch=q[:, p],
                roll=q[:, s.roll_index],
                yaw=q[:, s.yaw_index] if s.yaw_index is not None else 0 * t,
                tz=tz,
                pitch_zoom_0=np.where(np.arange(len(tz)) < n_z, qz[:, p], np.nan),
                pitch_zoom_1=np.where(np.arange(len(tz)) >= n_z, qz[:, p], np.nan),
            )
    return out


def build_report(
    data_dir: str | Path,
    out: str | Path,
    *,
    recipe=None,
    engine: str | None = None,
    n_draws: int = 1000,
    seed: int = 20251214,
    diagnose: bool = True,
    profile: bool = True,
    check: bool = True,
    sweeps: bool = True,
    run_figures: bool = True,
    pp_table: str | Path | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    status: Callable[[str], None] | None = None,
    dataset=None,
    diagnose_args: Sequence[str] = (),
    designs: Sequence[str | Path] = (),
) -> dict:
    """Run every stage and write ``report.json``, ``report.html`` and their companions.

    **Arguments:** `data_dir` the IMU folder; `out` the output folder (never inside the
    data folder); `recipe` a fit recipe (default per-suspension); `engine` the fit's
    last stage (default the recipe's, ``diffrax``); `n_draws` parameter draws (at least
    1000 for the report proper); `seed` of the draws; `diagnose`, `profile`, `check`
    (the nonlinear check of the linear fast path), `sweeps`, `run_figures` (a fit figure
    per run): stages that can be left out (the page says so); `pp_table` a published
    start/stop P-P table (CSV, `flighttrain.fit.measured_table`): a second, real-data
    calibration source (`flighttrain.pptable.pp_table_calibration`) carried to SPB2
    beside the folder's, and the answer's source when the folder is synthetic;
    `progress(stage, i, n)` and `status(text)` callbacks; `dataset` the folder already
    loaded (with the CLI's column, unit, suspension and outlier options), `diagnose_args`
    those options for the diagnosis subprocess; `designs` folders written by
    ``flighttrain design`` (each with ``design.json`` and ``design.png``): their move-design
    sections go on the page (`load_designs`).

    **Returns:** the content of ``report.json``.
    """
    from . import fit as fitmod
    from . import linear, pptable, sweep, torque, transfer, uncertainty
    from . import answer as answer_mod
    from .imu import load_folder
    from .outputs import prepare_out_dir, write_csv, write_json, write_text
    from .plots import fit_overview_figure, fit_run_figure
    from .provenance import data_provenance
    from .systems import load_system

    say = status or (lambda s: None)
    data_dir = Path(data_dir)
    design_json, design_figs = load_designs(designs)
    pp_frame = fitmod.measured_table(pp_table) if pp_table is not None else None
    out = prepare_out_dir(out, inputs=(data_dir,))
    stages = Stages()
    load_start = _loadavg()
    figures: dict[str, str] = {}

    diag_handle = None
    if diagnose:
        diag_handle = start_diagnosis(data_dir, out / "diagnosis", diagnose_args)
        if diag_handle is not None:
            say("diagnosis started in a subprocess (flighttrain diagnose)")

    say("loading the data")
    if dataset is None:
        dataset = stages.run("load", load_folder, data_dir)
    prov = data_provenance(data_dir, dataset.runs, dataset.fingerprint())
    say("fitting k and the torque factor (flighttrain.fit)")
    rec = recipe or fitmod.default_recipe()
    result = stages.run("fit", fitmod.fit, dataset, rec, engine=engine, progress=progress)
    cal = fitmod.calibration_dict(result, dataset)
    pp_rows = stages.run("fit", fitmod.pp_comparison, result)
    cal["pp_comparison"] = pp_rows
    write_json(out / "calibration.json", cal)
    suspensions = list(result.layout.suspensions)
    main_susp = (
        transfer.DEFAULT_SUSPENSION
        if transfer.DEFAULT_SUSPENSION in suspensions
        else suspensions[0]
    )
    laplace = uncertainty.laplace_table(cal["parameters"])

    profiles = {}
    if profile:
        say(f"profile likelihoods of k and the torque factor ({main_susp})")
        profiles[main_susp] = stages.run(
            "profile", uncertainty.profile_likelihood, dataset, result, main_susp, progress=progress
        )

    say("transfer to SPB2")
    target = load_system("spb2")
    cals = {
        s: transfer.calibrated(cal, s, source=f"fit of {data_dir} ({s} rope)") for s in suspensions
    }
    pp_cal = {}
    if pp_frame is not None:
        say(f"calibrating on the published P-P table {pp_table}")
        pp_cal = stages.run(
            "pp_table", pptable.pp_table_calibration, pp_frame, source=str(pp_table)
        )
    all_susp = list(dict.fromkeys([*suspensions, *pp_cal]))
    modes_by_susp = stages.run(
        "transfer",
        lambda: {
            s: (transfer.pitch_mode(load_system(s)), transfer.pitch_mode(target))
            for s in all_susp
        },
    )
    sources = _calibration_sources(
        data_dir, prov, cals[main_susp], pp_table, pp_cal, main_susp
    )
    primary = next(src for src in sources if src["used_for_answer"])
    p_cal = primary["calibrated"]
    transfers = {
        r: transfer.transfer(p_cal, target, r, modes=modes_by_susp[p_cal.suspension])
        for r in transfer.RULES
    }
    rules = list(transfer.RULES)
    scenarios = {n: torque.spb2_scenario(n) for n in SCENARIOS}
    torque_variants = _torque_variants(cals, pp_cal, n_draws, seed)

    src_preds = {}
    for src in sources:
        cal_s = src["calibrated"]
        say(f"propagating {n_draws} parameter draws of {src['id']} to SPB2 (vmapped)")
        src_preds[src["id"]] = stages.run(
            "uncertainty",
            uncertainty.propagate,
            cal_s,
            target,
            scenarios,
            modes_by_susp[cal_s.suspension],
            rules=rules,
            n_draws=n_draws,
            seed=seed,
            check=check and src is primary,
            progress=progress,
            torque_variants=torque_variants,
        )
    pred = src_preds[primary["id"]]
    air = transfer.float_air_inputs(
        target,
        modes_by_susp[p_cal.suspension][1],
        p_cal.f * transfer.predicted_amplitude_rad(target),
    )

    say("structural variants")
    uncal = transfer.Calibrated(
        suspension=main_susp,
        k=9.0,
        f=1.0,
        cov=np.zeros((2, 2)),
        source="thesis values: k = 9 (Table 5.3), torque factor 1",
    )
    nominal_f = transfer.Calibrated(
        suspension=main_susp,
        k=cals[main_susp].k,
        f=1.0,
        cov=np.diag([cals[main_susp].cov[0, 0], 0.0]),
        source="calibrated k, nominal torque (factor 1)",
    )
    variants = {}
    for s in suspensions:
        if s != main_susp:
            for r in rules:
                variants[f"calibrated ({s}), {r}"] = (cals[s], r, "exact")
    variants[f"thesis model, calibrated ({main_susp}), same_k"] = (
        cals[main_susp],
        "same_k",
        "thesis",
    )
    variants["nominal torque (f = 1), calibrated k, same_k"] = (nominal_f, "same_k", "exact")
    variants["uncalibrated exact model: k = 9, f = 1"] = (uncal, "same_k", "exact")
    variants["uncalibrated thesis model: k = 9, f = 1 (Table 5.4)"] = (uncal, "same_k", "thesis")
    struct = stages.run(
        "uncertainty",
        uncertainty.structural,
        variants,
        target,
        scenarios,
        modes_by_susp,
        n_draws=n_draws,
        seed=seed,
    )

    sweep_json: dict[str, Any] = {}
    if sweeps:
        say("sweeps: section 5.1 (telescope mass x speed) and SPB2 k")
        s51, trends = stages.run(
            "sweeps",
            sweep.section51,
            target,
            progress=((lambda d, n: progress("sweep 5.1", d, n)) if progress else None),
        )
        write_csv(out / "sweep_section51.csv", s51.columns())
        k_vals = np.logspace(0, np.log10(5000.0), 60)
        k_rows = {}
        for sc_name, sc in scenarios.items():
            r = stages.run(
                "sweeps",
                sweep.run_sweep,
                target,
                sc.scale_torque(p_cal.f),
                [("rayleigh_k", k_vals)],
            )
            k_rows[sc_name] = r.columns()
            write_csv(out / f"sweep_rayleigh_k_{sc_name}.csv", r.columns())
        start_r2 = min(v["r2"] for v in trends["vs_mass"]["start_pp_deg"].values())
        stop_r2 = min(v["r2"] for v in trends["vs_mass"]["stop_pp_deg"].values())
        speed_r2 = min(v["r2"] for v in trends["vs_speed"]["start_pp_deg"].values())
        sweep_json = dict(
            section51=dict(
                masses_kg=list(sweep.SECTION51_MASSES),
                speeds_deg_s=list(sweep.SECTION51_SPEEDS),
                rows={k: v.tolist() for k, v in s51.columns().items()},
                trends=trends,
                min_r2_start_vs_mass=start_r2,
                min_r2_stop_vs_mass=stop_r2,
                min_r2_start_vs_speed=speed_r2,
                telescope=dict(
                    (k, np.asarray(v).tolist()) for k, v in sweep.telescope_check().items()
                ),
                n_devices=s51.n_devices,
                rayleigh_k=float(target.rayleigh_k),
                torque_factor=1.0,
                csv="sweep_section51.csv",
            ),
            rayleigh_k={
                sc: dict(
                    csv=f"sweep_rayleigh_k_{sc}.csv",
                    torque_factor=p_cal.f,
                    rows={k: v.tolist() for k, v in rows.items()},
                )
                for sc, rows in k_rows.items()
            },
        )
        if run_figures:
            figures["section51"] = stages.run("figures", section51_figure, s51, trends)
            figures["k_sweep"] = stages.run(
                "figures", k_sweep_figure, k_rows, {r: t.k_target for r, t in transfers.items()}
            )

    say("modes")
    modes_json = dict(
        rig={
            s: linear.mode_table(load_system(s).replace(rayleigh_k=cals[s].k)) for s in suspensions
        },
        spb2={r: linear.mode_table(t.system) for r, t in transfers.items()},
    )

    say("figures")
    if run_figures:
        figures["data"] = stages.run("figures", data_figure, dataset)
        figures["fit_overview"] = stages.run(
            "figures",
            lambda: _png_saved(fit_overview_figure(result.runs, pp_rows, result.parameters)),
        )
        preds = result.predictions()
        for s in suspensions:
            b = result.batches[s]
            for i, run in enumerate(b.runs):
                if run.trial != min(r.trial for r in b.runs):
                    continue
                figures[f"fit_{run.run_id}"] = stages.run(
                    "figures",
                    lambda: _png_saved(
                        fit_run_figure(
                            b.t[i],
                            b.y[i],
                            preds[s][i],
                            b.mask[i],
                            run.run_id,
                            run.motor_on_s,
                            run.motor_off_s,
                            float(b.sigma[i]),
                        )
                    ),
                )
        if profiles:
            figures["profile"] = stages.run("figures", profile_figure, profiles)
        trajs = stages.run("figures", _nominal_trajectories, target, scenarios, transfers)
        for sc_name, sc in scenarios.items():
            figures[f"trajectory_{sc_name}"] = stages.run(
                "figures",
                trajectory_figure,
                trajs[sc_name],
                float(sc.t_on[0]),
                float(sc.motor_off[-1]),
                f"SPB2 {sc_name}: payload pitch at the calibrated values, by transfer rule",
            )
        figures["draws"] = stages.run("figures", draws_figure, pred.draws, rules)

    say("waiting for the diagnosis" if diag_handle else "no diagnosis module")
    t_wait = time.perf_counter()
    diag = (
        finish_diagnosis(diag_handle)
        if diagnose
        else dict(available=False, note="diagnosis left out (--no-diagnose)")
    )
    stages.times["diagnosis_wait"] = time.perf_counter() - t_wait
    if "wall_s" in diag:
        stages.times["diagnosis"] = diag["wall_s"]
    dcal, dname = diagnosed_calibration(diag, main_susp, cals[main_susp])
    if dcal is not None:
        more = {f"diagnosed effect ({dname}) refit, same_k": (dcal, "same_k", "exact")}
        extra = stages.run(
            "uncertainty",
            uncertainty.structural,
            more,
            target,
            scenarios,
            modes_by_susp,
            n_draws=n_draws,
            seed=seed,
        )
        for sc in SCENARIOS:
            struct[sc].update(extra[sc])
    elif diag.get("available") and dname not in (None, "none"):
        diag["note"] = (
            f"the diagnosis selects {dname!r} but reports no refitted k and "
            "torque factor; its effect on SPB2 is not propagated"
        )
    elif diag.get("available"):
        diag["note"] = (
            "the diagnosis selects no effect (none passes its held-out test): the "
            "calibration stands as fitted"
        )

    spb2_json = {sc: {r: _clean_summary(pred.summary[sc][r]) for r in rules} for sc in SCENARIOS}
    for sc in SCENARIOS:
        env = {}
        for key in ("start_pp_deg", "stop_pp_deg", "max_abs_pitch_deg"):
            env[key] = dict(
                lo90=min(spb2_json[sc][r][key]["lo90"] for r in rules),
                hi90=max(spb2_json[sc][r][key]["hi90"] for r in rules),
            )
        env["p_exceed_0p1deg"] = max(spb2_json[sc][r]["p_exceed_0p1deg"] for r in rules)
        spb2_json[sc]["all_rules"] = env
        for key in ("stop_pp_envelope_deg", "max_abs_pitch_envelope_deg"):
            env[key] = dict(
                lo90=min(spb2_json[sc][r][key]["lo90"] for r in rules),
                hi90=max(spb2_json[sc][r][key]["hi90"] for r in rules),
                set_by=max(rules, key=lambda r: spb2_json[sc][r][key]["hi90"]),
            )
    _worst_phase_settle(spb2_json, modes_by_susp[p_cal.suspension][1], rules)
    sources_json = [
        _source_json(src, src_preds[src["id"]], rules) for src in sources
    ]
    for src in sources_json:  # the primary's predictions are the top-level ``spb2``
        if src["used_for_answer"]:
            src["spb2"] = {sc: {r: spb2_json[sc][r] for r in rules} for sc in SCENARIOS}
    answer_json = answer_mod.build_answer(
        next(s for s in sources_json if s["used_for_answer"]), sources_json, rules
    )
    struct_json = {
        sc: {lab: _clean_summary(s) for lab, s in struct[sc].items()} for sc in SCENARIOS
    }
    if run_figures:
        figures["prediction"] = stages.run(
            "figures", prediction_figure, spb2_json, struct_json, rules
        )

    report = dict(
        meta=dict(
            title="EUSO-SPB2 pitch from the telescope's rotation: prediction and uncertainty",
            created=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            data_dir=str(data_dir),
            data_sha256=dataset.fingerprint(),
            pp_table=str(pp_table) if pp_table is not None else None,
            versions=fitmod.versions(),
            n_draws=n_draws,
            seed=seed,
            threshold_deg=THRESHOLD_DEG,
            settle_threshold_deg=sweep.DEFAULT_SETTLE_DEG,
            transferred_suspension=p_cal.suspension,
            rules=rules,
            stages_skipped=[
                n
                for n, on in (
                    ("diagnosis", diagnose),
                    ("profile", profile),
                    ("nonlinear check", check),
                    ("sweeps", sweeps),
                )
                if not on
            ],
        ),
        data_provenance=prov,
        calibration_sources=sources_json,
        pp_table_calibration=_pp_table_json(pp_cal),
        data=_data_json(dataset, result),
        calibration=dict(
            parameters=laplace,
            converged=result.converged,
            loss=result.loss,
            engine=result.engine,
            identifiability=result.identifiability,
            pp_comparison=pp_rows,
            profile=profiles,
            correlation=result.correlation,
            wall_s=result.wall_s,
        ),
        diagnosis={k: v for k, v in diag.items() if k != "raw"},
        transfer={r: t.as_dict() for r, t in transfers.items()},
        float_air=air,
        spb2=spb2_json,
        checks=dict(nonlinear=pred.checks),
        structural=struct_json,
        finding3=_finding3(spb2_json, struct_json, main_susp),
        sweeps=sweep_json,
        modes=modes_json,
        assumptions=_assumptions(spb2_json, struct_json, pred.checks, diag, main_susp, rules),
        answer=dict(_answer(spb2_json, struct_json, rules), **answer_json),
        answer_table=answer_mod.answer_rows(sources_json, rules),
        design=design_json,
    )
    figures.update(design_figs)
    stages.times["total"] = stages.total
    report["stages_s"] = dict(stages.times)
    report["machine"] = dict(
        cpu_count=os.cpu_count(), loadavg_start=load_start, loadavg_end=_loadavg()
    )
    write_json(out / "report.json", report)
    t = time.perf_counter()
    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    for name, b64 in figures.items():  # the page embeds them; copies for other uses
        (fig_dir / f"{name}.png").write_bytes(base64.b64decode(b64))
    page = render_html(json.loads((out / "report.json").read_text(encoding="utf-8")), figures)
    write_text(out / "report.html", page)
    report["stages_s"]["html"] = time.perf_counter() - t
    report["stages_s"]["total"] = stages.total
    write_json(out / "report.json", report)
    return report


def load_designs(folders: Sequence[str | Path]) -> tuple[list[dict], dict[str, str]]:
    """Read the results of ``flighttrain design`` runs for the page: per folder its
    absolute path and ``design.json`` (checked by `DesignResult.from_json`), and
    ``design.png`` as a base64 figure ``design_<i>``. A folder without them raises
    `FlightTrainError` naming it, before any other stage runs."""
    from .design.result import DesignResult

    entries, figs = [], {}
    for i, folder in enumerate(folders):
        folder = Path(folder).resolve()
        path = folder / "design.json"
        try:
            d = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as err:
            raise FlightTrainError(f"--design {folder}: cannot read design.json ({err})")
        DesignResult.from_json(d, source=str(path))
        entries.append(dict(folder=str(folder), result=d))
        png = folder / "design.png"
        if png.is_file():
            figs[f"design_{i}"] = base64.b64encode(png.read_bytes()).decode()
    return entries, figs


def _design_html(designs: list[dict], figures: dict[str, str]) -> list[str]:
    """The move-design sections (`flighttrain.design.report_section`), one per run."""
    if not designs:
        return []
    from .design.render import report_section
    from .design.result import DesignResult

    parts = []
    for i, entry in enumerate(designs):
        png = figures.get(f"design_{i}")
        parts.append(report_section(DesignResult.from_json(entry["result"]),
                                    base64.b64decode(png) if png else None))
        parts.append(f"<p class='note'>From <code>{html.escape(entry['folder'])}</code> "
                     "(<code>flighttrain design</code>; its profile CSVs are there).</p>")
    return parts


def _worst_phase_settle(spb2_json, mode, rules, threshold_deg=None) -> None:
    r"""Add ``settle_time_worst_phase_s`` per scenario and rule: the time for a swing of
    half the stop-phase envelope to decay below 10% of the budget at the dominant pitch
    mode's rate, $t = \ln(A/\theta_\mathrm{thr}) / (\zeta\omega)$ with $\zeta$ at the
    rule's median k (an estimate: one mode, the envelope's median/lo90/hi90 as $A$; the
    nominal timing's ``settle_time_abs_s`` can be 0 where the stop happens to cancel the
    start's swing)."""
    from .sweep import DEFAULT_SETTLE_DEG

    thr = DEFAULT_SETTLE_DEG if threshold_deg is None else threshold_deg
    for by_rule in spb2_json.values():
        for r in rules:
            s = by_rule[r]
            rate = float(mode.zeta(s["k_spb2"]["median"])) * mode.omega
            s["settle_time_worst_phase_s"] = {
                q: (max(0.0, float(np.log(s["stop_pp_envelope_deg"][q] / 2 / thr))) / rate)
                for q in SUMMARY_KEYS
            }


def _calibration_sources(data_dir, prov, folder_cal, pp_table, pp_cal, main_susp) -> list[dict]:
    """The calibration sources, the one the answer uses marked ``used_for_answer``.

    The folder's fit of ``main_susp``; with a P-P table, its calibration of the quad rope
    when identified there, else of the single rope. The answer comes from the table when
    the folder is synthetic (its truth is not data), else from the folder.
    """
    folder = dict(
        id="folder",
        kind="imu_folder",
        label=f"fit of {data_dir} ({prov['label']})",
        path=str(data_dir),
        synthetic=prov["synthetic"],
        calibrated=folder_cal,
        transferred_suspension=main_susp,
    )
    sources = [folder]
    usable = [s for s in ("quad", "single") if pp_cal.get(s, {}).get("identified")]
    if usable:
        pick = usable[0]
        sources.append(
            dict(
                id="pp_table",
                kind="published_thesis_table",
                label=f"published thesis table {pp_table} (Tables 4.6/4.8), {pick} rope",
                path=str(pp_table),
                synthetic=False,
                calibrated=pp_cal[pick]["calibrated"],
                transferred_suspension=pick,
                why_suspension=(
                    f"k is identified on the table's {pick} rows"
                    + ("" if pick == "quad" else "; the quad rows do not identify k (its profile "
                       "stays within the 90% threshold over the whole grid)")
                ),
            )
        )
    table = sources[-1] if len(sources) > 1 else None
    if prov["synthetic"] and table is not None:
        table["used_for_answer"] = True
        table["why"] = (
            "the folder is synthetic (" + "; ".join(prov["decided_by"][:1]) + "): its "
            "calibration recovers the generator's truth, not the rig; the published table is "
            "the only real data"
        )
        folder["used_for_answer"] = False
    else:
        folder["used_for_answer"] = True
        folder["why"] = (
            "the folder is not marked synthetic: its own traces calibrate the rig"
            if not prov["synthetic"]
            else "no real-data source was given (--pp-table): the answer rests on SYNTHETIC data"
        )
        if table is not None:
            table["used_for_answer"] = False
    for src in sources:
        src.setdefault("why", "shown beside the answer's source")
    return sources


def _torque_variants(cals, pp_cal, n_draws, seed) -> dict:
    """Torque-transfer variants: f = 1, f of each folder suspension, f of each table
    suspension (draws from each calibration's Laplace approximation)."""
    from .uncertainty import draw_calibrated

    out: dict[str, Any] = {"f = 1 (Euler-equation torque)": 1.0}
    for s, c in cals.items():
        out[f"f of the folder fit ({s})"] = draw_calibrated(c, n_draws, seed + 1)[1]
    for s, d in pp_cal.items():
        tag = "" if d["identified"] else ", k not identified"
        out[f"f of the published thesis table ({s}{tag})"] = draw_calibrated(
            d["calibrated"], n_draws, seed + 2
        )[1]
    return out


def _source_json(src: dict, pred, rules) -> dict:
    c = src["calibrated"]
    out = {k: v for k, v in src.items() if k != "calibrated"}
    lo_k, hi_k = uncertainty_interval(c.k, c.stderr[0])
    lo_f, hi_f = uncertainty_interval(c.f, c.stderr[1])
    out["calibration"] = dict(
        suspension=c.suspension,
        rayleigh_k=c.k,
        rayleigh_k_interval90=[lo_k, hi_k],
        torque_factor=c.f,
        torque_factor_interval90=[lo_f, hi_f],
        covariance=np.asarray(c.cov).tolist(),
        source=c.source,
    )
    out["spb2"] = {
        sc: {r: _clean_summary(pred.summary[sc][r]) for r in rules} for sc in pred.summary
    }
    return out


def uncertainty_interval(value, stderr):
    from .uncertainty import interval

    return interval(value, stderr)


def _pp_table_json(pp_cal: dict) -> dict:
    return {
        s: {k: v for k, v in d.items() if k not in ("calibrated", "profile")}
        for s, d in pp_cal.items()
    }


def _loadavg() -> list[float] | None:
    """The 1, 5 and 15 minute load averages (None where the OS has none)."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def _png_saved(fig) -> str:
    return _png(fig)


def _data_json(dataset, result) -> dict:
    noise = {}
    for r in result.runs:
        noise.setdefault(r["suspension"], []).append(r["noise_deg"])
    return dict(
        folder=str(dataset.folder),
        n_runs=len(dataset.runs),
        runs=[
            dict(
                run_id=r["run_id"],
                suspension=r["suspension"],
                rpm=r["rpm"],
                trial=r["trial"],
                n_samples=r["n_samples"],
                noise_deg=r["noise_deg"],
                residual_rms_deg=r["residual_rms_deg"],
                lag1_autocorrelation=r["lag1_autocorrelation"],
            )
            for r in result.runs
        ],
        noise_deg={
            s: dict(median=float(np.median(v)), min=float(np.min(v)), max=float(np.max(v)))
            for s, v in noise.items()
        },
        messages=list(dataset.messages),
    )


def _finding3(spb2, struct, susp) -> dict:
    """Thesis model against the exact model, with the calibrated uncertainty."""
    out = {}
    for sc in SCENARIOS:
        exact = spb2[sc]["same_k"]
        thesis = struct[sc].get(f"thesis model, calibrated ({susp}), same_k")
        un_e = struct[sc]["uncalibrated exact model: k = 9, f = 1"]
        un_t = struct[sc]["uncalibrated thesis model: k = 9, f = 1 (Table 5.4)"]
        out[sc] = dict(
            exact_calibrated_start_pp_deg=exact["start_pp_deg"],
            thesis_calibrated_start_pp_deg=thesis["start_pp_deg"] if thesis else None,
            exact_uncalibrated_start_pp_deg=un_e["start_pp_deg"]["median"],
            thesis_uncalibrated_start_pp_deg=un_t["start_pp_deg"]["median"],
            exact_uncalibrated_stop_pp_deg=un_e["stop_pp_deg"]["median"],
            thesis_uncalibrated_stop_pp_deg=un_t["stop_pp_deg"]["median"],
            ratio_start_exact_over_thesis=un_e["start_pp_deg"]["median"]
            / un_t["start_pp_deg"]["median"],
            table54_start_deg=0.004,
            table54_stop_deg={"pm6": 0.008, "p6m90": 0.005}[sc],
        )
    return out


def _answer(spb2, struct, rules) -> dict:
    """The bottom line over rules and scenarios (the stop P-P as its phase envelope
    where computed) and over the structural variants (nominal timing)."""
    has_env = "stop_pp_envelope_deg" in spb2[SCENARIOS[0]][rules[0]]
    stop_key = "stop_pp_envelope_deg" if has_env else "stop_pp_deg"
    worst = max(spb2[sc][r][stop_key]["hi90"] for sc in SCENARIOS for r in rules)
    worst_start = max(spb2[sc][r]["start_pp_deg"]["hi90"] for sc in SCENARIOS for r in rules)
    p = max(spb2[sc][r]["p_exceed_0p1deg"] for sc in SCENARIOS for r in rules)
    p_key = "p_pp_envelope_exceed_0p1deg" if stop_key != "stop_pp_deg" else "p_pp_exceed_0p1deg"
    p_pp = max(spb2[sc][r][p_key] for sc in SCENARIOS for r in rules)
    worst_struct = max(v["stop_pp_deg"]["hi90"] for sc in SCENARIOS for v in struct[sc].values())
    worst_struct_start = max(
        v["start_pp_deg"]["hi90"] for sc in SCENARIOS for v in struct[sc].values()
    )
    hi = max(worst, worst_start)
    if p == 0 and p_pp == 0 and hi < THRESHOLD_DEG:
        verdict = "No"
    elif p >= 0.5 or p_pp >= 0.5:
        verdict = "Yes, more likely than not"
    else:
        verdict = "Possibly"
    return dict(
        verdict=verdict,
        max_hi90_pp_deg=max(worst, worst_start),
        max_p_exceed_0p1deg=p,
        max_p_pp_exceed_0p1deg=p_pp,
        max_hi90_pp_structural_deg=max(worst_struct, worst_struct_start),
        margin_factor=THRESHOLD_DEG / max(worst, worst_start),
    )


def _assumptions(spb2, struct, checks, diag, susp, rules) -> list[dict]:
    def med(sc, key, src):
        return src[key]["median"]

    sc = "pm6"
    base = spb2[sc]["same_k"]
    rows = []
    stops = {r: spb2[sc][r]["stop_pp_deg"]["median"] for r in rules}
    rows.append(
        dict(
            assumption="damping transfer rule (same_k: the thesis's; same_zeta; inertia_scaled)",
            effect=f"pm6 stop P-P median {min(stops.values()):.4f} to "
            f"{max(stops.values()):.4f} deg "
            "across rules; start P-P is set by the torque and barely changes",
            values=stops,
        )
    )
    nf = struct[sc]["nominal torque (f = 1), calibrated k, same_k"]
    rows.append(
        dict(
            assumption="the rig's torque factor carries over to SPB2's Euler-equation torques",
            effect=f"with the nominal torque (f = 1) the pm6 start P-P is "
            f"{med(sc, 'start_pp_deg', nf):.4f} deg instead of {med(sc, 'start_pp_deg', base):.4f}"
            " (P-P is proportional to the torque)",
            values=dict(
                nominal=med(sc, "start_pp_deg", nf), calibrated=med(sc, "start_pp_deg", base)
            ),
        )
    )
    others = {k: v for k, v in struct[sc].items() if k.startswith("calibrated (")}
    if others:
        vals = {k: v["start_pp_deg"]["median"] for k, v in others.items()}
        rows.append(
            dict(
                assumption=f"the {susp} rope's calibration transfers (its four ropes are the "
                "analogue "
                "of SPB2's four cables)",
                effect="with the other suspension's calibration the pm6 start P-P median is "
                + ", ".join(f"{v:.4f}" for v in sorted(set(vals.values())))
                + f" deg against {med(sc, 'start_pp_deg', base):.4f}",
                values=vals,
            )
        )
    th = struct[sc].get(f"thesis model, calibrated ({susp}), same_k")
    un_t = struct[sc]["uncalibrated thesis model: k = 9, f = 1 (Table 5.4)"]
    un_e = struct[sc]["uncalibrated exact model: k = 9, f = 1"]
    rows.append(
        dict(
            assumption="the exact rigid-body model, torque about the payload's pitch axis (not the "
            "thesis's Listing A.1 energy and Listing A.3 torque order)",
            effect=f"thesis model: start P-P {med(sc, 'start_pp_deg', un_t):.4f} deg at k = 9, "
            "f = 1 "
            f"(Table 5.4: 0.004) against {med(sc, 'start_pp_deg', un_e):.4f} in the exact model, "
            f"{med(sc, 'start_pp_deg', un_e) / med(sc, 'start_pp_deg', un_t):.1f}x; calibrated: "
            f"{med(sc, 'start_pp_deg', th):.4f} against {med(sc, 'start_pp_deg', base):.4f}",
            values=dict(thesis=med(sc, "start_pp_deg", un_t), exact=med(sc, "start_pp_deg", un_e)),
        )
    )
    chk = max((c["max_rel_diff"] for c in checks.values()), default=None)
    rows.append(
        dict(
            assumption="the linear fast path for the parameter draws",
            effect=(
                "largest P-P difference from the nonlinear solve on the checked draws: "
                f"{chk:.1e} (allowed: 1e-2)"
            )
            if chk is not None
            else "not checked in this run",
            values=dict(max_rel_diff=chk),
        )
    )
    diag_keys = [k for k in struct[sc] if k.startswith("diagnosed effect")]
    if diag_keys:
        d = struct[sc][diag_keys[0]]
        rows.append(
            dict(
                assumption="no unmodelled effect in the calibration",
                effect=f"refitted with the diagnosed effect: pm6 start P-P "
                f"{med(sc, 'start_pp_deg', d):.4f} deg",
                values=dict(diagnosed=med(sc, "start_pp_deg", d)),
            )
        )
    else:
        rows.append(
            dict(
                assumption="no unmodelled effect in the calibration",
                effect=diag.get(
                    "note", "the diagnosis gives no refitted calibration; not propagated"
                ),
                values={},
            )
        )
    rows.append(
        dict(
            assumption="Table 5.1's torque: Euler's equation (eq. 3.10) with the acceleration "
            "'motor speed over 1 s' for 0.5 s, a pure torque on the payload",
            effect="not varied here; P-P scales with it (the section 5.1 sweep shows the torque's "
            "effect through the telescope's mass and speed)",
            values={},
        )
    )
    rows.append(
        dict(
            assumption="the gondola is at rest before the move (as the thesis assumes)",
            effect="residual motion adds or subtracts at the stop depending on its phase; the stop "
            "P-P here is at the nominal timing",
            values={},
        )
    )
    return rows


# ----------------------------------------------------------------------------- HTML


CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1180px;
margin:2em auto;padding:0 1em;color:#222;line-height:1.4}
h1{font-size:1.6em}h2{border-bottom:2px solid #ddd;padding-bottom:.2em;margin-top:2em}
table{border-collapse:collapse;margin:.8em 0;font-size:.88em}
th,td{border:1px solid #ccc;padding:.25em .5em;text-align:right}
th{background:#f3f3f3}td.l,th.l{text-align:left}
img{max-width:100%;border:1px solid #eee;margin:.5em 0}
.answer{background:#eef6ee;border:1px solid #9c9;padding:.8em 1em;border-radius:6px}
.warn{background:#fff6e6;border:1px solid #e9b949;padding:.6em 1em;border-radius:6px}
.note{color:#555;font-size:.9em}
"""


def _f(x, digits=4) -> str:
    if x is None:
        return "-"
    if isinstance(x, str):
        return html.escape(x)
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    x = float(x)
    if not np.isfinite(x):
        return "-"
    if x == 0:
        return "0"
    if abs(x) >= 1e4 or abs(x) < 1e-3:
        return f"{x:.{max(digits - 1, 1)}e}"
    return f"{x:.{digits}g}"


def _iv(d: dict, digits=4) -> str:
    return f"{_f(d['median'], digits)} [{_f(d['lo90'], digits)}, {_f(d['hi90'], digits)}]"


def _table(header, rows, left=(0,)) -> str:
    h = "".join(
        f"<th class='{'l' if i in left else ''}'>{html.escape(str(c))}</th>"
        for i, c in enumerate(header)
    )
    body = "".join(
        "<tr>"
        + "".join(f"<td class='{'l' if i in left else ''}'>{c}</td>" for i, c in enumerate(r))
        + "</tr>"
        for r in rows
    )
    return f"<table><tr>{h}</tr>{body}</table>"


def _img(figures: dict, key: str, alt: str) -> str:
    if key not in figures:
        return ""
    return f"<img alt='{html.escape(alt)}' src='data:image/png;base64,{figures[key]}'>"


def render_html(rep: dict, figures: dict[str, str]) -> str:
    """The page, from the content of ``report.json`` alone (and the figures)."""
    m = rep["meta"]
    rules = m["rules"]
    ans = rep["answer"]
    parts = [
        f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
        f"<title>{html.escape(m['title'])}</title><style>{CSS}</style></head><body>",
        f"<h1>{html.escape(m['title'])}</h1>",
        f"<p class='note'>Data: <code>{html.escape(m['data_dir'])}</code> (sha256 "
        f"{m['data_sha256'][:16]}...), created {m['created']}, flighttrain "
        f"{html.escape(m['versions'].get('flighttrain', '?'))}, {m['n_draws']} parameter draws "
        f"(seed {m['seed']}). Every number on this page is in <code>report.json</code>.</p>",
    ]
    parts.append(_provenance_html(rep))
    parts.append(_answer_html(rep))
    parts.append(_answer_table_html(rep))
    parts.append(_sources_html(rep))
    # prediction table
    parts.append("<h2>SPB2 prediction per scenario and transfer rule</h2>")
    parts.append(
        f"<p>Source: {html.escape(rep['answer'].get('source_label', ''))}. "
        f"Calibration of the <b>{m['transferred_suspension']}</b> rope transferred; "
        "median [90% interval] over the parameter draws (Laplace, HAC covariance). "
        f"Settle time: after the last motor-off until |pitch| stays below 10% of its "
        f"maximum; and until below {m['settle_threshold_deg']} deg (a tenth of the "
        "requirement; 0 when never above it).</p>"
    )
    rows = []
    for sc in SCENARIOS:
        for r in rules:
            s = rep["spb2"][sc][r]
            rows.append(
                [
                    f"{sc}",
                    r,
                    _iv(s["rayleigh_k"]),
                    _iv(s["start_pp_deg"]),
                    _iv(s["stop_pp_deg"]),
                    _iv(s["stop_pp_envelope_deg"]) if "stop_pp_envelope_deg" in s else "-",
                    _iv(s["max_abs_pitch_deg"]),
                    _f(s["p_exceed_0p1deg"]),
                    _f(s.get("p_pp_envelope_exceed_0p1deg", s["p_pp_exceed_0p1deg"])),
                    _iv(s["settle_time_s"], 3),
                    _settle_text(s["settle_time_abs_s"]),
                    _settle_text(s["settle_time_worst_phase_s"])
                    if "settle_time_worst_phase_s" in s
                    else "-",
                ]
            )
    parts.append(
        _table(
            [
                "scenario",
                "rule",
                "SPB2 k (N m s)",
                "start P-P (deg)",
                "stop P-P, nominal timing (deg)",
                "stop P-P, phase envelope (deg)",
                "max |pitch| (deg)",
                "P(|pitch| > 0.1)",
                "P(P-P envelope > 0.1)",
                "settle to 10% (s)",
                f"settle to {m['settle_threshold_deg']} deg (10% of the budget), nominal timing",
                "the same at the worst stop phase (estimate)",
            ],
            rows,
            left=(0, 1),
        )
    )
    parts.append(_img(figures, "prediction", "prediction intervals"))
    parts.append(_img(figures, "draws", "draw histograms"))
    for sc in SCENARIOS:
        parts.append(_img(figures, f"trajectory_{sc}", f"trajectory {sc}"))
    chk = rep["checks"]["nonlinear"]
    if chk:
        crow = [
            [
                sc,
                _f(c["max_rel_diff"], 2),
                ", ".join(_f(k, 3) for k in c["k"]),
                "ok" if c["ok"] else "FAILED",
            ]
            for sc, c in chk.items()
        ]
        parts.append(
            "<p>Linear fast path against the nonlinear diffrax solve on a sample of "
            "draws (rtol 1e-8):</p>"
            + _table(
                ["scenario", "largest relative P-P difference", "k of the draws", "within 1%"],
                crow,
                left=(0, 2),
            )
        )
    else:
        parts.append(
            "<p class='warn'>The nonlinear check of the linear fast path was left out "
            "of this run.</p>"
        )
    # finding 3 and structural
    parts.append(
        "<h2>The thesis's model against the exact model (finding 3), and other "
        "structural uncertainty</h2>"
    )
    parts.append(
        "<p>The thesis (Listing A.3) puts Table 5.1's (pitch, roll, yaw) torque triple "
        "in listing order onto (phi2, tht2, psi1), so its reported pitch responds to the "
        "-4.22 N m roll component, and its energy counts the payload's M d^2 twice. The "
        "rows below carry the same parameter uncertainty through each variant.</p>"
    )
    srows = []
    for sc in SCENARIOS:
        for lab, s in rep["structural"][sc].items():
            srows.append(
                [
                    sc,
                    html.escape(lab),
                    _iv(s["rayleigh_k"]),
                    _iv(s["torque_factor"], 3),
                    _iv(s["start_pp_deg"]),
                    _iv(s["stop_pp_deg"]),
                    _f(s["p_exceed_0p1deg"]),
                ]
            )
    parts.append(
        _table(
            [
                "scenario",
                "variant",
                "SPB2 k",
                "torque factor",
                "start P-P (deg)",
                "stop P-P (deg)",
                "P(|pitch| > 0.1)",
            ],
            srows,
            left=(0, 1),
        )
    )
    frows = [
        [
            sc,
            _f(f["thesis_uncalibrated_start_pp_deg"]),
            _f(f["table54_start_deg"]),
            _f(f["exact_uncalibrated_start_pp_deg"]),
            _f(f["ratio_start_exact_over_thesis"], 3),
            _iv(f["exact_calibrated_start_pp_deg"]),
            _iv(f["thesis_calibrated_start_pp_deg"])
            if f["thesis_calibrated_start_pp_deg"]
            else "-",
        ]
        for sc, f in rep["finding3"].items()
    ]
    parts.append(
        _table(
            [
                "scenario",
                "thesis model, k = 9, f = 1",
                "Table 5.4",
                "exact model, k = 9, f = 1",
                "exact / thesis",
                "exact, calibrated",
                "thesis model, calibrated",
            ],
            frows,
        )
    )
    # data
    d = rep["data"]
    parts.append("<h2>The data</h2>")
    parts.append(
        f"<p>{d['n_runs']} runs from <code>{html.escape(d['folder'])}</code>. Noise "
        "(rms, measured on the quiet seconds before motor-on): "
        + "; ".join(
            f"{s}: median {_f(v['median'], 3)} deg ({_f(v['min'], 3)} to {_f(v['max'], 3)})"
            for s, v in d["noise_deg"].items()
        )
        + ".</p>"
    )
    parts.append(
        _table(
            [
                "run",
                "suspension",
                "rpm",
                "trial",
                "samples",
                "noise (deg)",
                "residual rms (deg)",
                "lag-1 autocorrelation",
            ],
            [
                [
                    r["run_id"],
                    r["suspension"],
                    _f(r["rpm"]),
                    r["trial"],
                    r["n_samples"],
                    _f(r["noise_deg"], 3),
                    _f(r["residual_rms_deg"], 3),
                    _f(r["lag1_autocorrelation"], 3),
                ]
                for r in d["runs"]
            ],
            left=(0, 1),
        )
    )
    for msg in d["messages"]:
        parts.append(f"<p class='note'>{html.escape(msg)}</p>")
    parts.append(_img(figures, "data", "the runs"))
    # calibration
    c = rep["calibration"]
    parts.append("<h2>The calibration</h2>")
    parts.append(
        f"<p>Fit engine {html.escape(c['engine'])}; converged: {_f(c['converged'])}; "
        "90% Laplace intervals (log-normal; HAC: Newey-West, for autocorrelated "
        "residuals; white: Gauss-Newton assuming white noise). On synthetic data from known "
        "parameters (50 seeds) the HAC intervals, with Andrews' AR(1) plug-in bandwidth, "
        "cover the truth 88-90% of the time on the single rope and 84-90% on the quad rope, "
        "whose recorder low-passes the noise "
        "(<code>experiments/results/coverage.md</code>).</p>"
    )
    parts.append(
        _table(
            ["parameter", "value", "stderr (HAC)", "90% (HAC)", "stderr (white)", "90% (white)"],
            [
                [
                    n,
                    _f(p["value"]),
                    _f(p["stderr"], 3),
                    f"[{_f(p['lo90'])}, {_f(p['hi90'])}]",
                    _f(p["stderr_white"], 3),
                    f"[{_f(p['lo90_white'])}, {_f(p['hi90_white'])}]",
                ]
                for n, p in c["parameters"].items()
            ],
        )
    )
    if c["profile"]:
        prow = []
        for s, dd in c["profile"].items():
            for n, p in dd.items():
                prow.append(
                    [
                        p["parameter"],
                        _f(p["estimate"]),
                        f"[{_f(p['interval'][0])}, {_f(p['interval'][1])}]",
                        f"[{_f(p['laplace_interval'][0])}, {_f(p['laplace_interval'][1])}]",
                        f"[{_f(p['interval_white'][0])}, {_f(p['interval_white'][1])}]",
                        _f(p["adjustment"], 3),
                        "yes" if p["identified"] else "NO",
                    ]
                )
        parts.append(
            "<p>Profile likelihood (everything else re-optimised at each point). The "
            "adjusted profile scales the white-noise likelihood ratio by "
            "stderr_white^2 / stderr_HAC^2; a parameter whose adjusted profile does not "
            "reach the 90% threshold on both sides is poorly identified.</p>"
        )
        parts.append(
            _table(
                [
                    "parameter",
                    "estimate",
                    "90% profile (adjusted)",
                    "90% Laplace",
                    "90% profile (white)",
                    "adjustment",
                    "identified",
                ],
                prow,
            )
        )
        parts.append(_img(figures, "profile", "profile likelihoods"))
    else:
        parts.append("<p class='warn'>Profile likelihoods were left out of this run.</p>")
    ident = c["identifiability"]
    notes = [
        f"{k}: {html.escape(str(v))}"
        for k, v in ident.items()
        if k in ("no_effect", "flat_directions", "correlated_pairs", "at_bound") and v
    ]
    if notes:
        parts.append(
            "<p class='note'>Identifiability notes (nuisance parameters): "
            + "; ".join(notes)
            + "</p>"
        )
    if c["pp_comparison"]:
        parts.append(_pp_comparison_note(rep))
        parts.append(
            _table(
                [
                    "suspension",
                    "rpm",
                    "peak",
                    "published thesis table (deg)",
                    "error",
                    "measured in this folder (deg)",
                    "uncalibrated",
                    "calibrated",
                ],
                [
                    [
                        r["suspension"],
                        _f(r["rpm"]),
                        r["peak"],
                        _f(r["measured_deg"], 3),
                        _f(r["measured_err_deg"], 3),
                        _f(r.get("folder_measured_deg"), 3),
                        _f(r["uncalibrated_deg"]),
                        _f(r["calibrated_deg"]),
                    ]
                    for r in c["pp_comparison"]
                ],
                left=(0, 2),
            )
        )
    parts.append(_img(figures, "fit_overview", "fit overview"))
    for k in sorted(figures):
        if k.startswith("fit_") and k != "fit_overview":
            parts.append(_img(figures, k, k))
    # diagnosis
    dg = rep["diagnosis"]
    parts.append("<h2>The sim-to-real diagnosis</h2>")
    if dg.get("available"):
        parts.append(
            f"<p><b>Verdict:</b> {html.escape(str(dg.get('verdict')))} (effects selected: "
            f"{html.escape(', '.join(dg.get('selected') or []) or 'none')}; the diagnosis took "
            f"{_f(dg.get('wall_s'), 3)} s in its own process; details in "
            "<code>diagnosis/diagnosis.md</code>)</p>"
        )
        rk = dg.get("ranking") or []
        if rk and isinstance(rk, list) and isinstance(rk[0], dict):
            keys = [k for k in RANKING_KEYS if k in rk[0]] or [
                k for k in rk[0] if not isinstance(rk[0][k], (dict, list))
            ][:8]
            parts.append(
                _table(
                    keys,
                    [
                        [
                            _f(r.get(k)) if not isinstance(r.get(k), str) else html.escape(r.get(k))
                            for k in keys
                        ]
                        for r in rk
                    ],
                    left=(0,),
                )
            )
        elif rk:
            parts.append(f"<p>{html.escape(json.dumps(rk)[:2000])}</p>")
        if dg.get("note"):
            parts.append(f"<p class='note'>{html.escape(dg['note'])}</p>")
    else:
        parts.append(f"<p class='warn'>{html.escape(dg.get('note', 'not available'))}</p>")
    # transfer rules
    parts.append("<h2>Transfer rules</h2>")
    parts.append(
        _table(
            [
                "rule",
                "formula",
                "assumption",
                "rig k",
                "SPB2 k",
                "rig zeta",
                "SPB2 zeta",
                "torque factor",
            ],
            [
                [
                    r,
                    html.escape(t["formula"]),
                    html.escape(t["assumption"]),
                    _f(t["rig_rayleigh_k"]),
                    _f(t["rayleigh_k"]),
                    _f(t["rig_pitch_mode"]["damping_ratio"], 3),
                    _f(t["target_pitch_mode"]["damping_ratio"], 3),
                    _f(t["torque_factor"]),
                ]
                for r, t in rep["transfer"].items()
            ],
            left=(0, 1, 2),
        )
    )
    t0 = next(iter(rep["transfer"].values()))
    parts.append(
        f"<p class='note'>Pitch modes: rig ({t0['rig_pitch_mode']['system']}) period "
        f"{_f(t0['rig_pitch_mode']['period_s'])} s, pitch-mode inertia "
        f"{_f(t0['rig_pitch_mode']['inertia_kgm2'])} kg m^2; SPB2 period "
        f"{_f(t0['target_pitch_mode']['period_s'])} s, inertia "
        f"{_f(t0['target_pitch_mode']['inertia_kgm2'])} kg m^2.</p>"
    )
    parts.append(_float_air_html(rep))
    # sweeps
    parts.append("<h2>Sweeps</h2>")
    sw = rep.get("sweeps") or {}
    if sw:
        s51 = sw["section51"]
        parts.append(
            "<p>Section 5.1 of the thesis: four telescope masses x three motor speeds, 12 deg "
            "moves, the telescope torque from its inertia by Euler's equation (eq. 3.10; the "
            "inertia recovered from Table 5.1), the payload's mass and pitch inertia changing "
            f"with the telescope's, at the thesis's SPB2 k = {_f(s51['rayleigh_k'])} N m s and the "
            f"nominal torque (factor {_f(s51['torque_factor'])}), as in the thesis (evaluated on "
            f"{s51['n_devices']} jax device(s)). Start P-P is "
            f"{_trend_word(s51['min_r2_start_vs_speed'])} in speed (R^2 >= "
            f"{_f(s51['min_r2_start_vs_speed'], 6)}) and {_trend_word(s51['min_r2_start_vs_mass'])}"
            f" in mass (R^2 >= {_f(s51['min_r2_start_vs_mass'], 6)}: the payload's pitch inertia "
            "grows with the telescope's mass); the stop P-P is "
            f"<b>{_trend_word(s51['min_r2_stop_vs_mass'])}</b> in mass (R^2 down to "
            f"{_f(s51['min_r2_stop_vs_mass'], 4)}; the thesis reports R^2 >= 0.999): the stop "
            "P-P depends on the phase of the residual swing when the deceleration starts, and "
            "the move's duration changes with speed.</p>"
        )
        rows = s51["rows"]
        parts.append(
            _table(
                [
                    "telescope mass (kg)",
                    "motor speed (deg/s)",
                    "start P-P (deg)",
                    "stop P-P (deg)",
                    "max |pitch| (deg)",
                    "settle to 10% (s)",
                ],
                [
                    [
                        _f(rows["telescope_mass"][i]),
                        _f(rows["telescope_speed_deg_s"][i]),
                        _f(rows["start_pp_deg"][i]),
                        _f(rows["stop_pp_deg"][i]),
                        _f(rows["max_abs_pitch_deg"][i]),
                        _f(rows["settle_time_s"][i], 3),
                    ]
                    for i in range(len(rows["telescope_mass"]))
                ],
            )
        )
        parts.append(_img(figures, "section51", "section 5.1 sweep"))
        parts.append(_img(figures, "k_sweep", "k sweep"))
        parts.append(
            f"<p class='note'>CSV: {s51['csv']}, "
            + ", ".join(v["csv"] for v in sw["rayleigh_k"].values())
            + "</p>"
        )
    else:
        parts.append("<p class='warn'>Sweeps were left out of this run.</p>")
    # modes
    parts.append("<h2>Modes</h2>")
    for r, table in rep["modes"]["spb2"].items():
        parts.append(f"<p>SPB2 with the {html.escape(r)} k:</p>")
        parts.append(_modes_table(table))
    for s, table in rep["modes"]["rig"].items():
        parts.append(f"<p>Rig, {html.escape(s)} rope, calibrated k:</p>")
        parts.append(_modes_table(table))
    # assumptions
    parts.append("<h2>Assumptions and their effect on the answer</h2>")
    parts.append(
        _table(
            ["assumption", "effect on the answer"],
            [[html.escape(a["assumption"]), html.escape(a["effect"])] for a in rep["assumptions"]],
            left=(0, 1),
        )
    )
    parts.extend(_design_html(rep.get("design", []), figures))
    st = rep["stages_s"]
    parts.append(
        "<p class='note'>Stage times (s): "
        + ", ".join(f"{k} {_f(v, 3)}" for k, v in st.items())
        + "</p>"
    )
    parts.append("</body></html>")
    return "\n".join(p for p in parts if p)


SETTLE_HORIZON_S = 1e6  # a settle time beyond this is "does not settle"


def _settle_text(st: dict) -> str:
    """Settle time summary in s, or hours when long; "does not settle" past the horizon."""
    if st["median"] >= SETTLE_HORIZON_S:
        return f"{_f(st['median'] / 3600, 3)} h: does not settle within days"
    if st["hi90"] >= 3600:
        return (
            f"{_f(st['median'] / 3600, 3)} h [{_f(st['lo90'] / 3600, 3)}, "
            f"{_f(st['hi90'] / 3600, 3) if st['hi90'] < SETTLE_HORIZON_S else 'never'} h]"
        )
    return _iv(st, 3)


def _provenance_html(rep: dict) -> str:
    pv = rep["data_provenance"]
    tab = rep["meta"].get("pp_table")
    cls = "warn" if pv["synthetic"] else "note"
    text = (
        f"<p class='{cls}'><b>Data:</b> <code>{html.escape(pv['folder'])}</code> is "
        f"<b>{html.escape(pv['label'])}</b>; decided by: "
        + "; ".join(html.escape(e) for e in pv["decided_by"])
        + "."
    )
    if pv.get("truth_file"):
        text += f" Its hidden truth: <code>{html.escape(pv['truth_file'])}</code>."
    if pv["tuned_to_published_table"]:
        text += (
            " The folder's truth was <b>tuned to the published thesis table</b> (its README: "
            f"&ldquo;{html.escape(pv['tuned_evidence'] or '')}&rdquo;): the comparison of this "
            "fit with that table is not evidence."
        )
    text += (
        f" Real-data source: the published thesis table <code>{html.escape(tab)}</code> "
        "(Tables 4.6/4.8)."
        if tab
        else " No real-data source was given (<code>--pp-table</code>)."
    )
    return text + "</p>"


def _answer_html(rep: dict) -> str:
    a, m = rep["answer"], rep["meta"]
    env = a["envelope"]
    f3 = rep["finding3"]["pm6"]
    b = env["budget"]
    variants = "; ".join(
        f"{html.escape(n)}: {_f(w['hi90_deg'])} deg ({_f(w['margin_factor'], 3)}x, "
        f"{html.escape(w['rule'])}, {w['scenario']})"
        for n, w in a["torque_variants"].items()
        if w
    )
    over = a.get("worst_over_everything") or {}
    settle = [r for r in a["settle"] if not r["settles"]]
    return (
        "<div class='answer'><b>Will the telescope's rotation push EUSO-SPB2's pitch past "
        f"{m['threshold_deg']} deg?</b> {html.escape(a['verdict'])}. Source: "
        f"{html.escape(a['source_label'])} ({html.escape(_source_why(rep))}). Over both "
        f"scenarios and all {len(m['rules'])} damping-transfer rules, the upper 90% bound "
        "of the larger of the start P-P and the stop P-P <i>envelope over the stop phase</i> "
        f"is <b>{_f(env['hi90_deg'])} deg</b> (median {_f(env['median_deg'])}), set by "
        f"<b>{html.escape(env['rule'])}</b> in {env['scenario']}: a margin of "
        f"{_f(env['margin_factor'], 3)}x; P(&gt; 0.1 deg) = {_f(env['max_p_exceed_0p1deg'])} "
        f"in {m['n_draws']} draws.<br><b>Torque transfer</b> (upper 90% bound, margin, rule "
        f"that sets it): {variants}. Worst over every source and torque variant: "
        f"{_f(over.get('hi90_deg'))} deg ({html.escape(str(over.get('source')))}, "
        f"{html.escape(str(over.get('torque_variant')))}, {html.escape(str(over.get('rule')))})."
        f"<br><b>Budget as thesis section 5.2 frames it</b> (plus about "
        f"{_f(b['float_pitch_deg'])} deg of measured float pitch motion, its reference [28]; the "
        f"thesis: 0.008 + 0.06 = 0.068 deg): linear sum {_f(b['linear_sum_deg'])} deg "
        f"(margin {_f(b['margin_linear_deg'])} deg, {_f(b['margin_linear_factor'], 3)}x), RSS "
        f"{_f(b['rss_deg'])} deg (margin {_f(b['margin_rss_deg'])} deg, "
        f"{_f(b['margin_rss_factor'], 3)}x)."
        + "<br><b>Settling</b> below 10% of the budget (0.01 deg) after the move, at the worst "
        "stop phase (median, slower scenario): "
        + _settle_summary(a["settle"])
        + (
            ". Under "
            + ", ".join(sorted({html.escape(r["rule"]) for r in settle}))
            + " the pitch does not settle within days: with (nearly) no damping the residual "
            "swing rings on."
            if settle
            else "."
        )
        + f"<br>Finding 3: the thesis's model gives a start P-P of "
        f"{_f(f3['thesis_uncalibrated_start_pp_deg'])} deg (Table 5.4: 0.004), the exact "
        f"model {_f(f3['exact_uncalibrated_start_pp_deg'])} deg at k = 9, f = 1 "
        f"({_f(f3['ratio_start_exact_over_thesis'], 3)}x).</div>"
    )


def _settle_summary(rows) -> str:
    by_rule: dict[str, float] = {}
    for r in rows:
        by_rule[r["rule"]] = max(by_rule.get(r["rule"], 0.0), r["settle_s"]["median"])
    return "; ".join(
        f"{html.escape(rule)} "
        + f"{_f(t / 3600, 3)} h"
        for rule, t in by_rule.items()
    )


def _source_why(rep: dict) -> str:
    src = next((s for s in rep["calibration_sources"] if s["used_for_answer"]), {})
    return src.get("why", "")


def _answer_table_html(rep: dict) -> str:
    rows = [
        [
            r["scenario"],
            html.escape(r["rule"]),
            html.escape(r["source"]),
            html.escape(r["torque_variant"]),
            _iv(r["k_spb2"], 3),
            _iv(r["torque_factor"], 3),
            _iv(r["start_pp_deg"]),
            _iv(r["stop_pp_envelope_deg"]),
            _f(r["p_exceed_0p1deg"]),
            _f(r["margin_factor"], 3),
        ]
        for r in rep["answer_table"]
    ]
    return (
        "<h2>Answer table: scenario x rule x calibration source x torque variant</h2>"
        "<p>Median [90% interval] over the parameter draws. Stop P-P: the envelope over the "
        "stop phase (one period of the slowest mode still ringing at motor-off). P: "
        "P(max(start P-P, stop envelope) &gt; 0.1 deg); margin: 0.1 deg over its upper 90% "
        "bound. Torque variants scale the P-P of each draw (exact for the linear response); "
        "'calibrated' is the source's own factor, drawn jointly with its k; float_air's k stays "
        "linearised at that factor's amplitude (at k of a few 1e-3 N m s the P-P moves by "
        "less than 0.1 % with k).</p>"
        + _table(
            [
                "scenario",
                "rule",
                "source",
                "torque variant",
                "SPB2 k (N m s)",
                "torque factor",
                "start P-P (deg)",
                "stop P-P envelope (deg)",
                "P(> 0.1)",
                "margin",
            ],
            rows,
            left=(0, 1, 2, 3),
        )
    )


def _sources_html(rep: dict) -> str:
    rows = []
    for s in rep["calibration_sources"]:
        c = s["calibration"]
        rows.append(
            [
                html.escape(s["id"]),
                html.escape(s["label"]),
                "yes" if s["synthetic"] else "no",
                html.escape(c["suspension"]),
                f"{_f(c['rayleigh_k'])} [{_f(c['rayleigh_k_interval90'][0])}, "
                f"{_f(c['rayleigh_k_interval90'][1])}]",
                f"{_f(c['torque_factor'])} [{_f(c['torque_factor_interval90'][0])}, "
                f"{_f(c['torque_factor_interval90'][1])}]",
                "<b>answer</b>" if s["used_for_answer"] else "beside",
                html.escape(s.get("why", "")),
            ]
        )
    out = "<h2>Calibration sources</h2>" + _table(
        ["id", "source", "synthetic", "suspension", "k (N m s) [90%]", "torque factor [90%]",
         "role", "why"],
        rows,
        left=(0, 1, 3, 6, 7),
    )
    pp = rep.get("pp_table_calibration") or {}
    if pp:
        out += (
            "<p>The published thesis table (Tables 4.6/4.8) fitted per suspension: weighted "
            "least squares of the noise-free exact model's start/stop P-P from rest, k on a "
            "log grid with the factor in closed form; 90% profile interval of k "
            "(delta chi^2 = 2.706), Laplace interval of the factor.</p>"
            + _table(
                ["suspension", "k (N m s)", "k 90% (profile)", "torque factor", "f 90%",
                 "chi^2 / dof", "k identified"],
                [
                    [
                        s,
                        _f(d["k"]),
                        f"[{_f(d['k_interval90'][0])}, {_f(d['k_interval90'][1])}]",
                        _f(d["f"]),
                        f"[{_f(d['f_interval90'][0])}, {_f(d['f_interval90'][1])}]",
                        f"{_f(d['chi2'], 3)} / {d['dof']}",
                        "yes" if d["identified"] else "NO (profile open)",
                    ]
                    for s, d in pp.items()
                ],
            )
        )
    return out


def _pp_comparison_note(rep: dict) -> str:
    pv = rep["data_provenance"]
    text = (
        "<p class='note'>P-P per suspension, rpm and peak: the <b>published thesis table</b> "
        "(Tables 4.6/4.8, mean of 3 trials of the thesis's rig), the P-P <b>measured in this "
        "folder's own traces</b> (mean over its runs, one damped dominant period after the "
        "noted motor-on/off, noise included), and the model.</p>"
    )
    if pv["tuned_to_published_table"]:
        text += (
            "<p class='warn'>This folder's synthetic truth was tuned to the published table: "
            "agreement of the fit with the table is not evidence.</p>"
        )
    return text


def _float_air_html(rep: dict) -> str:
    fa = rep.get("float_air")
    if not fa:
        return ""
    return (
        f"<p><b>float_air inputs</b>: air density {_f(fa['density_kg_m3'])} kg/m^3 (US "
        "Standard Atmosphere 1976, 33 km); linearised at the predicted pitch amplitude "
        f"{_f(fa['amplitude_deg'])} deg (half the start P-P at the calibrated torque factor); "
        f"damping ratio {_f(fa['damping_ratio'])}, k = {_f(fa['rayleigh_k'])} N m s.</p>"
        + _table(
            ["strip", "extent (m)", "width (m)", "Cd", "largest speed (m/s)", "Reynolds",
             "drag integral", "source"],
            [
                [
                    html.escape(st["name"]),
                    f"{_f(st['top_m'])} to {_f(st['bottom_m'])} (link {st['link'] + 1})",
                    _f(st["width_m"]),
                    _f(st["cd"]),
                    _f(st["max_speed_m_s"]),
                    _f(st["reynolds"], 3),
                    _f(st["drag_integral"]),
                    html.escape(st["source"]),
                ]
                for st in fa["strips"]
            ],
            left=(0, 1, 7),
        )
        + "<p class='note'>At these Reynolds numbers drag is no longer quadratic with the "
        "high-Re coefficients used here; Stokes-Oseen drag would be several times larger, "
        "which still leaves k orders of magnitude below the rig rules. zero_damping bounds "
        "the case from below.</p>"
    )


def _trend_word(r2: float) -> str:
    """How linear a trend with coefficient of determination ``r2`` is (0.999: the
    thesis's criterion)."""
    if r2 >= 0.999:
        return "linear"
    if r2 >= 0.99:
        return "nearly linear"
    return "not linear"


def _modes_table(rows) -> str:
    return _table(
        ["mode", "f (Hz)", "period (s)", "zeta", "tau (s)", "main", "dominant pitch"],
        [
            [
                r["mode"],
                _f(r["frequency_hz"]),
                _f(r["period_s"]),
                _f(r["damping_ratio"], 3),
                _f(r["time_constant_s"], 4),
                r["dominant_coordinate"],
                "yes" if r["dominant_pitch_mode"] else "",
            ]
            for r in rows
        ],
    )
