"""Peak-to-peak (P-P) amplitudes of a fit's runs: the model's and the recorded, against
a published P-P table (`pp_comparison`). What is fitted to a table itself (summary mode,
the calibration source) is `flighttrain.calibrate.pp_table`; reading one is
`flighttrain.data.pp_table`."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ..data.pp_table import pp_rows, read_pp_table
from ..metrics import window_pp
from .pp_table import _factor_fit, fit_pp_table  # noqa: F401  (their older home)
from .problem import residuals_jit
from .summary import FitResult

#: the thesis's measured P-P table (Tables 4.6 and 4.8), or the one at a path: the one
#: reader of a P-P table, `flighttrain.data.pp_table.read_pp_table`
measured_table = read_pp_table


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
    for row in pp_rows(table):
        sel = [
            i
            for i, r in enumerate(cal)
            if r["suspension"] == row.suspension and abs(r["rpm"] - row.rpm) < 1e-9
        ]
        if not sel:
            continue
        peak = row.peak
        c = float(np.mean([cal[i][peak] for i in sel]))
        u = float(np.mean([unc[i][peak] for i in sel]))
        folder = float(np.nanmean([rec[i][peak] for i in sel]))
        m, err = row.measured_deg, row.measured_err_deg
        out.append(
            dict(
                suspension=row.suspension,
                rpm=float(row.rpm),
                peak=peak,
                measured_deg=m,
                measured_err_deg=err,
                table_label="published thesis table",
                folder_measured_deg=folder,
                uncalibrated_deg=u,
                calibrated_deg=c,
                n_runs=len(sel),
                uncalibrated_z=(u - m) / err,
                calibrated_z=(c - m) / err,
            )
        )
    return out
