"""Peak-to-peak (P-P) amplitudes: the thesis's measured table, the model's P-P of a
fit's runs against it, and the summary-mode fit of the torque factor to a P-P table."""

from __future__ import annotations

from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..constants import SUSPENSIONS
from ..errors import FlightTrainError
from ..metrics import window_pp
from ..systems import load_system
from ..torque import SMALLSCALE_MOTORS
from .params import ParamKey
from .problem import residuals_jit
from .recipe import Recipe, default_recipe
from .summary import FitResult


def measured_table(path: str | Path | None = None):
    """The thesis's measured P-P table (Tables 4.6 and 4.8): rows of
    ``suspension, advertised_rpm, load_rpm, peak, sim_deg, measured_deg, measured_err_deg``."""
    from importlib import resources

    import pandas as pd

    if path is None:
        path = Path(str(resources.files("flighttrain") / "data" / "measured_pp.csv"))
    path = Path(path)
    try:
        table = pd.read_csv(path, comment="#")
    except (OSError, ValueError) as exc:
        raise FlightTrainError(f"{path}: cannot read the P-P table ({exc})") from None
    need = {"suspension", "advertised_rpm", "peak", "measured_deg", "measured_err_deg"}
    missing = need - set(table.columns)
    if missing:
        raise FlightTrainError(f"{path}: P-P table lacks columns {sorted(missing)}")
    if not set(table["peak"]) <= {"start", "stop"}:
        raise FlightTrainError(f"{path}: column peak must hold 'start' or 'stop'")
    return table


def masked_window_pp(t, y, mask, t0, length):
    """`flighttrain.metrics.window_pp` with the mask third (its older spelling)."""
    return window_pp(t, y, t0, length, mask)


def model_pp(
    result: FitResult, theta=None, engine: str = "linear", recorded: bool = False
) -> list[dict]:
    """Noise-free model P-P (deg) of every run: the predicted recording (with the
    recorder filter) over one damped dominant period after the recorded motor-on
    (start) and motor-off (stop). ``recorded``: the same windows on the folder's own
    recorded traces instead (measured P-P, noise included)."""
    from ..linear import dominant_pitch_period

    theta = result.theta if theta is None else theta
    res = None if recorded else residuals_jit(result.problem, jnp.asarray(theta), engine)
    rows = []
    g, _ = result.layout.split(np.asarray(theta))
    ext = {
        spec.name: float(spec.to_external(g[i]))
        for i, spec in enumerate(result.layout.global_specs)
    }
    for s in result.layout.suspensions:
        b = result.batches[s]
        w = np.asarray(result.problem.w[s])
        pred = b.y if recorded else np.asarray(res[s]) / np.where(w > 0, w, np.inf) + b.y
        k = ext[result.layout.physical_name("rayleigh_k", s)]
        period = float(dominant_pitch_period(result.problem.models[s].system.replace(rayleigh_k=k)))
        for i, run in enumerate(b.runs):
            rows.append(
                dict(
                    run_id=run.run_id,
                    suspension=s,
                    rpm=float(run.advertised_rpm),
                    start=masked_window_pp(b.t[i], pred[i], b.mask[i], run.motor_on_s, period),
                    stop=masked_window_pp(b.t[i], pred[i], b.mask[i], run.motor_off_s, period),
                )
            )
    return rows


def uncalibrated_theta(result: FitResult, k: float = 9.0, factor: float = 1.0) -> np.ndarray:
    """The thesis's starting model (k = 9, factor 1) with the fitted offsets, no initial
    motion and no motor-time shifts: the reference the calibration must beat."""
    theta = np.array(result.theta, dtype=float)
    for i, (key, spec) in enumerate(zip(result.layout.global_keys, result.layout.global_specs)):
        if key.base == "rayleigh_k":
            theta[i] = spec.to_internal(k)
        elif key.base == "torque_factor":
            theta[i] = spec.to_internal(factor)
        else:
            theta[i] = spec.to_internal(spec.start)
    _, nus = result.layout.split(np.arange(result.layout.size))
    for s in result.layout.suspensions:
        for j, name in enumerate(result.layout.nuisance_names[s]):
            if name != "offset_deg":
                theta[nus[s][:, j]] = 0.0
    return theta


def pp_comparison(result: FitResult, table=None) -> list[dict]:
    """The published thesis table's P-P (``measured_deg``: Tables 4.6/4.8, the thesis's
    rig, not this folder) against the uncalibrated and the calibrated model and the P-P
    measured in the fitted folder's own traces (``folder_measured_deg``, mean over its
    runs), per suspension, rpm and peak, for the rows of ``table`` that have runs."""
    table = measured_table() if table is None else table
    cal = model_pp(result)
    unc = model_pp(result, uncalibrated_theta(result))
    rec = model_pp(result, recorded=True)
    out = []
    for _, row in table.iterrows():
        sel = [
            i
            for i, r in enumerate(cal)
            if r["suspension"] == row["suspension"]
            and abs(r["rpm"] - float(row["advertised_rpm"])) < 1e-9
        ]
        if not sel:
            continue
        peak = row["peak"]
        c = float(np.mean([cal[i][peak] for i in sel]))
        u = float(np.mean([unc[i][peak] for i in sel]))
        folder = float(np.nanmean([rec[i][peak] for i in sel]))
        err = float(row["measured_err_deg"])
        out.append(
            dict(
                suspension=row["suspension"],
                rpm=float(row["advertised_rpm"]),
                peak=peak,
                measured_deg=float(row["measured_deg"]),
                measured_err_deg=err,
                table_label="published thesis table",
                folder_measured_deg=folder,
                uncalibrated_deg=u,
                calibrated_deg=c,
                n_runs=len(sel),
                uncalibrated_z=(u - float(row["measured_deg"])) / err,
                calibrated_z=(c - float(row["measured_deg"])) / err,
            )
        )
    return out


def fit_pp_table(table, recipe: Recipe | None = None, rayleigh_k: float | None = None) -> dict:
    """Summary mode: fit the torque factor to a published P-P table instead of traces.

    P-P of the noise-free exact model from rest at the rows' motors (Table 4.3 times),
    which is proportional to the torque factor, so weighted least squares is closed
    form: ``f = sum(p m / e^2) / sum(p^2 / e^2)``, ``stderr = 1/sqrt(sum(p^2 / e^2))``
    with ``p`` the P-P at factor 1, ``m`` measured, ``e`` its error. Stop peaks depend
    on the phase of the motion at motor-off: state that when quoting the result.
    """
    recipe = recipe or default_recipe()
    k = recipe.specs["rayleigh_k"].start if rayleigh_k is None else rayleigh_k
    rows = _unit_pp_rows(table, k)
    groups = (
        {"all": rows}
        if recipe.share["torque_factor"] == "shared"
        else {s: [r for r in rows if r["suspension"] == s] for s in SUSPENSIONS}
    )
    params = {}
    for key, grp in groups.items():
        if not grp:
            continue
        name = str(ParamKey("torque_factor", None if key == "all" else key))
        params[name] = _factor_fit(grp)
        for r in grp:
            r["fitted_deg"] = params[name]["value"] * r["unit_pp_deg"]
    return dict(
        parameters=params,
        rayleigh_k_fixed=k,
        rows=rows,
        caveat="P-P values only: stop peaks depend on the phase of the residual swing at "
        "motor-off and the start/stop asymmetry is not in a rigid model with "
        "zero initial motion; the factor absorbs every unmodelled loss",
    )


def _unit_pp_rows(table, k: float) -> list[dict]:
    """The rows of a P-P table with ``unit_pp_deg``: the noise-free exact-linear P-P from
    rest at factor 1 and Rayleigh ``k`` (Table 4.3 times, 30 s after motor-off)."""
    from ..linear import linear_trajectory
    from ..torque import smallscale_scenario
    from ..trajectory import start_stop_pp_deg

    rows = []
    pp_of = eqx.filter_jit(
        lambda system, sc: start_stop_pp_deg(
            linear_trajectory(system, sc, jnp.linspace(0.0, sc.t_end, 64))
        )
    )
    for _, row in table.iterrows():
        susp, rpm = row["suspension"], int(round(float(row["advertised_rpm"])))
        if susp not in SUSPENSIONS or rpm not in SMALLSCALE_MOTORS:
            raise FlightTrainError(
                f"P-P table row {susp}/{row['advertised_rpm']}: summary mode knows the rig's "
                "quad/single suspensions and 4/10/20 rpm motors only"
            )
        system = load_system(susp).replace(rayleigh_k=k)
        start, stop = pp_of(system, smallscale_scenario(rpm, after_off_s=30.0))
        rows.append(
            dict(
                suspension=susp,
                rpm=rpm,
                peak=row["peak"],
                unit_pp_deg=float(start[0] if row["peak"] == "start" else stop[0]),
                measured_deg=float(row["measured_deg"]),
                measured_err_deg=float(row["measured_err_deg"]),
            )
        )
    return rows


def _factor_fit(grp: list[dict]) -> dict:
    """Closed-form weighted least squares of the factor on rows with ``unit_pp_deg``:
    value, stderr, stderr scaled by sqrt(chi2/dof) when above 1, chi2, dof."""
    p = np.array([r["unit_pp_deg"] for r in grp])
    m = np.array([r["measured_deg"] for r in grp])
    e = np.array([r["measured_err_deg"] for r in grp])
    f = float(np.sum(p * m / e**2) / np.sum(p**2 / e**2))
    se = float(1 / np.sqrt(np.sum(p**2 / e**2)))
    chi2 = float(np.sum(((f * p - m) / e) ** 2))
    return dict(
        value=f,
        stderr=se,
        stderr_scaled=se * max(1.0, np.sqrt(chi2 / max(len(grp) - 1, 1))),
        chi2=chi2,
        dof=len(grp) - 1,
    )
