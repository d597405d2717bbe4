r"""Calibration of k and the torque factor on a published start/stop P-P table.

The thesis published no recordings, only its peak-to-peak table (Tables 4.6/4.8,
``data/thesis/measured_pp.csv``): the only real data. `pp_table_calibration` fits each
suspension's Rayleigh k and torque factor to it (weighted least squares of the
noise-free exact linear model's start/stop P-P from rest), with a profile interval of k
that says whether the table identifies it, and a Laplace covariance for the propagation
to SPB2 (`flighttrain.uncertainty.propagate`).
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import FlightTrainError
from ..transfer import Calibrated
from ..uncertainty import CHI2_1_90, interval

#: k grid (N m s) of the P-P-table profile: log-spaced over every plausible rig damping
PP_K_GRID = np.logspace(-2, 3, 161)


def _pp_unit_rows(suspension: str, rows, k_grid) -> np.ndarray:
    """Start or stop P-P (deg) at torque factor 1 of each row (columns) at each k (rows),
    noise-free exact linear model from rest at the Table 4.3 motor times."""
    from ..drive import smallscale_scenario
    from ..linear import linear_trajectory
    from ..systems import load_system
    from ..trajectory import start_stop_pp_deg

    base = load_system(suspension)

    @jax.jit
    def pp_at(k, sc):
        tr = linear_trajectory(base.replace(rayleigh_k=k), sc, jnp.linspace(0.0, sc.t_end, 8))
        start, stop = start_stop_pp_deg(tr)
        return start[0], stop[0]

    out = np.zeros((len(k_grid), len(rows)))
    by_rpm: dict[int, tuple] = {}
    for j, r in enumerate(rows):
        if r["rpm"] not in by_rpm:
            sc = smallscale_scenario(r["rpm"], after_off_s=30.0)
            by_rpm[r["rpm"]] = jax.vmap(pp_at, in_axes=(0, None))(jnp.asarray(k_grid), sc)
        start, stop = by_rpm[r["rpm"]]
        out[:, j] = np.asarray(start if r["peak"] == "start" else stop)
    return out


def _pp_rows(table, suspension: str, source: str) -> list[dict]:
    from ..drive import SMALLSCALE_MOTORS

    rows = []
    for _, r in table[table["suspension"] == suspension].iterrows():
        rpm = int(round(float(r["advertised_rpm"])))
        err = float(r["measured_err_deg"])
        if rpm not in SMALLSCALE_MOTORS or not err > 0:
            raise FlightTrainError(
                f"{source}: row {suspension}/{r['advertised_rpm']}/{r['peak']}: needs a rig motor "
                f"({sorted(SMALLSCALE_MOTORS)} rpm) and measured_err_deg > 0"
            )
        rows.append(
            dict(rpm=rpm, peak=str(r["peak"]), value_deg=float(r["measured_deg"]), err_deg=err)
        )
    return rows


def pp_table_calibration(
    table, suspensions: Sequence[str] = ("quad", "single"), source: str = "P-P table"
) -> dict:
    r"""Calibrate ``(k, f)`` of each suspension on a published start/stop P-P table.

    Weighted least squares $\chi^2(k, f) = \sum_i ((f p_i(k) - m_i)/e_i)^2$ with $p_i(k)$
    the noise-free exact linear P-P at factor 1 from rest (Table 4.3 motor times), $m_i$
    the table's value and $e_i$ its error. For each $k$ of `PP_K_GRID` the factor is
    closed form; the profile $\chi^2_\mathrm{p}(k)$ gives the 90% interval of $k$
    ($\Delta\chi^2 = 2.706$; ``identified`` when it closes inside the grid) and the
    Laplace covariance of $(\log k, \log f)$ comes from the finite-difference Hessian of
    $\chi^2/2$ at the minimum, scaled by $\max(1, \chi^2/\mathrm{dof})$.

    **Returns:** ``{suspension: {"calibrated": Calibrated, "k", "f", "k_interval90",
    "f_interval90", "identified", "chi2", "dof", "rows", "profile"}}``.
    """
    out = {}
    for susp in suspensions:
        rows = _pp_rows(table, susp, source)
        if len(rows) < 3:
            continue
        p = _pp_unit_rows(susp, rows, PP_K_GRID)
        m = np.array([r["value_deg"] for r in rows])
        w = 1.0 / np.array([r["err_deg"] for r in rows]) ** 2
        f_k = (p * m * w).sum(1) / (p * p * w).sum(1)
        chi2 = (((f_k[:, None] * p - m) ** 2) * w).sum(1)
        j = int(np.argmin(chi2))
        out[susp] = _pp_estimate(susp, rows, p, m, w, f_k, chi2, j, source)
    return out


def _pp_estimate(susp, rows, p, m, w, f_k, chi2, j, source) -> dict:
    logk = np.log(PP_K_GRID)
    lo, hi, closed = _grid_interval(PP_K_GRID, chi2 - chi2.min(), CHI2_1_90)
    if 0 < j < len(logk) - 1:  # parabola through the minimum in log k
        y0, y1, y2 = chi2[j - 1 : j + 2]
        h = logk[1] - logk[0]
        den = y0 - 2 * y1 + y2
        step = 0.5 * (y0 - y2) / den if den > 0 else 0.0
        lk = logk[j] + h * float(np.clip(step, -1, 1))
    else:
        lk = logk[j]
    pk = np.array([np.interp(lk, logk, p[:, i]) for i in range(p.shape[1])])
    f = float((pk * m * w).sum() / (pk * pk * w).sum())
    k = float(np.exp(lk))
    dof = max(len(rows) - 2, 1)
    chi2_min = float((((f * pk - m) ** 2) * w).sum())

    def half_chi2(x):  # x = (log k, log f)
        pp = np.array([np.interp(x[0], logk, p[:, i]) for i in range(p.shape[1])])
        return 0.5 * float((((np.exp(x[1]) * pp - m) ** 2) * w).sum())

    hess = _fd_hessian(half_chi2, np.array([lk, np.log(f)]), 2 * (logk[1] - logk[0]))
    try:
        cov_log = np.linalg.inv(hess) * max(1.0, chi2_min / dof)
    except np.linalg.LinAlgError:
        cov_log = np.full((2, 2), np.nan)
    v = np.array([k, f])
    cov = cov_log * np.outer(v, v)
    se_f = float(np.sqrt(max(cov[1, 1], 0.0)))
    cal = Calibrated(
        suspension=susp, k=k, f=f, cov=cov,
        source=f"{source} ({susp} rope): published thesis table, Laplace on (log k, log f)",
    )
    return dict(
        calibrated=cal,
        k=k,
        f=f,
        k_stderr=float(np.sqrt(max(cov[0, 0], 0.0))),
        f_stderr=se_f,
        correlation=float(cov[0, 1] / np.sqrt(cov[0, 0] * cov[1, 1])),
        k_interval90=[lo, hi],
        k_interval90_laplace=list(interval(k, float(np.sqrt(max(cov[0, 0], 0.0))))),
        f_interval90=list(interval(f, se_f)),
        identified=bool(closed and np.all(np.isfinite(cov))),
        chi2=chi2_min,
        dof=dof,
        rows=[dict(r, fitted_deg=float(f * pk[i])) for i, r in enumerate(rows)],
        profile=dict(k=PP_K_GRID.tolist(), chi2=chi2.tolist(), f=f_k.tolist()),
    )


def _grid_interval(x, delta, thr):
    """``(lo, hi, closed)``: where ``delta`` (on the grid ``x``) stays below ``thr`` around
    its minimum, interpolated linearly in log x; an end that reaches the grid's edge is
    ``None`` (the interval is open there)."""
    lx = np.log(x)
    j = int(np.argmin(delta))
    below = delta <= thr
    a = j
    while a > 0 and below[a - 1]:
        a -= 1
    b = j
    while b < len(x) - 1 and below[b + 1]:
        b += 1
    lo = hi = None
    if a > 0:
        lo = float(np.exp(np.interp(thr, [delta[a], delta[a - 1]], [lx[a], lx[a - 1]])))
    if b < len(x) - 1:
        hi = float(np.exp(np.interp(thr, [delta[b], delta[b + 1]], [lx[b], lx[b + 1]])))
    return lo, hi, lo is not None and hi is not None


def _fd_hessian(fn, x, h) -> np.ndarray:
    """Central finite-difference Hessian of a scalar ``fn`` at ``x`` with step ``h``."""
    n = len(x)
    out = np.zeros((n, n))
    e = np.eye(n) * h
    for i in range(n):
        for j in range(n):
            out[i, j] = (
                fn(x + e[i] + e[j])
                - fn(x + e[i] - e[j])
                - fn(x - e[i] + e[j])
                + fn(x - e[i] - e[j])
            ) / (4 * h * h)
    return 0.5 * (out + out.T)
