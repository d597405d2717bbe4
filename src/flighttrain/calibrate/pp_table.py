r"""A published start/stop P-P table (`flighttrain.data.pp_table`), fitted.

- `unit_pp_deg`: the model P-P of table rows, noise-free exact linear model from rest at
  torque factor 1 (Table 4.3 motor times, 30 s after motor-off; the P-P window of
  `flighttrain.metrics`, refined), at each Rayleigh k of a grid;
- `fit_rows`: the weighted least-squares fit of parameters to table rows (weights
  ``1/measured_err_deg^2``, scipy's trust-region reflective from each start point, the
  best; Gauss-Newton covariance), for any model of the rows' P-P: the summary mode, the
  calibration source and the P-P table diagnosis (`flighttrain.diagnose.pp_table`) use it;
- `fit_pp_table`: summary mode, the torque factor at a fixed k;
- `pp_table_calibration`: k and the torque factor of each suspension, with a profile
  interval of k that says whether the table identifies it, and a Laplace covariance for
  the propagation to SPB2 (`flighttrain.uncertainty.propagate`): the report's second
  calibration source.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..constants import SUSPENSIONS
from ..data.pp_table import PPRow, pp_rows
from ..transfer import Calibrated
from ..uncertainty import CHI2_1_90, interval
from .params import ParamKey
from .recipe import Recipe, default_recipe

#: k grid (N m s) of the P-P-table profile: log-spaced over every plausible rig damping
PP_K_GRID = np.logspace(-2, 3, 161)
#: s after motor-off that the model of a table row runs (the stop window fits in it)
PP_AFTER_OFF_S = 30.0


@eqx.filter_jit
def _unit_pp_at(system, k_grid, scenario):
    """Start and stop P-P (deg) of one move of ``scenario`` at each Rayleigh k."""
    from ..solve.closed_form import linear_trajectory
    from ..trajectory import start_stop_pp_deg

    def one(k):
        ts = jnp.linspace(0.0, scenario.t_end, 8)  # the P-P windows are sampled apart
        traj = linear_trajectory(system.replace(rayleigh_k=k), scenario, ts)
        start, stop = start_stop_pp_deg(traj)
        return start[0], stop[0]

    return jax.vmap(one)(k_grid)


def unit_pp_deg(suspension: str, rows: Sequence[PPRow], k_grid) -> np.ndarray:
    """Model P-P (deg) of each row (columns) at each k of ``k_grid`` (rows) at torque
    factor 1: the noise-free exact linear model of ``suspension`` from rest at the row's
    motor (Table 4.3 times, `PP_AFTER_OFF_S` after motor-off), its start or stop P-P
    (`flighttrain.trajectory.start_stop_pp_deg`). Proportional to the torque factor."""
    from ..drive import smallscale_scenario
    from ..systems import load_system

    system = load_system(suspension)
    k_grid = jnp.asarray(k_grid, dtype=float)
    out = np.zeros((len(k_grid), len(rows)))
    by_rpm: dict[int, tuple] = {}
    for j, r in enumerate(rows):
        if r.rpm not in by_rpm:
            sc = smallscale_scenario(r.rpm, after_off_s=PP_AFTER_OFF_S)
            by_rpm[r.rpm] = _unit_pp_at(system, k_grid, sc)
        start, stop = by_rpm[r.rpm]
        out[:, j] = np.asarray(start if r.peak == "start" else stop)
    return out


# ----------------------------------------------------------------------------- the fitter


@dataclasses.dataclass(frozen=True)
class RowsFit:
    """A weighted least-squares fit to P-P table rows: the parameters ``u`` (the model's
    coordinates), ``chi2`` = sum(((model - measured) / error)^2), the model P-P of each
    row ``fitted_deg``, the Gauss-Newton covariance ``cov`` of ``u`` (``pinv(J^T J)``, J
    the Jacobian of the weighted residuals; not scaled by chi2/dof) and the number of
    residual evaluations of the optimiser."""

    u: np.ndarray
    chi2: float
    fitted_deg: np.ndarray
    cov: np.ndarray
    n_evaluations: int


def fit_rows(
    predict: Callable[[np.ndarray], np.ndarray],
    rows: Sequence[PPRow],
    starts: Sequence[np.ndarray],
    max_nfev_per_parameter: int = 60,
) -> RowsFit:
    """Fit ``predict(u)`` (the model P-P of ``rows``, deg) to the rows' measured P-P,
    residuals ``(predict(u) - measured_deg) / measured_err_deg``: scipy's
    ``least_squares`` (trust-region reflective, two-point finite-difference Jacobian with
    relative step 1e-4, at most ``max_nfev_per_parameter`` evaluations per parameter)
    from each of ``starts``, the lowest chi2 kept; its covariance from the central
    finite-difference Jacobian (step 1e-5 in ``u``)."""
    from scipy.optimize import least_squares

    meas = np.array([r.measured_deg for r in rows])
    err = np.array([r.measured_err_deg for r in rows])
    n_eval = 0

    def resid(u):
        nonlocal n_eval
        n_eval += 1
        return (predict(u) - meas) / err

    best = None
    for u0 in starts:
        u0 = np.asarray(u0, dtype=float)
        sol = least_squares(resid, u0, method="trf", diff_step=1e-4, x_scale=1.0,
                            max_nfev=max_nfev_per_parameter * len(u0))
        chi2 = float(np.sum(sol.fun**2))
        if best is None or chi2 < best[0]:
            best = (chi2, sol.x)
    chi2, u = best
    fitted = predict(u)
    jac = np.empty((len(err), len(u)))
    h = 1e-5
    for j in range(len(u)):
        up, dn = u.copy(), u.copy()
        up[j] += h
        dn[j] -= h
        jac[:, j] = (predict(up) - predict(dn)) / (2 * h) / err
    cov = np.linalg.pinv(jac.T @ jac, rcond=1e-12)
    return RowsFit(u=u, chi2=chi2, fitted_deg=fitted, cov=cov, n_evaluations=n_eval)


def estimates(names: Sequence[str], specs, fit: RowsFit) -> dict[str, dict]:
    """The fitted parameters of a fit in a layout's internal coordinates (``specs``:
    their `ParamSpec`): value (external units), stderr (delta method), unit, at_bound."""
    return {
        n: dict(value=float(s.to_external(fit.u[j])),
                stderr=s.external_stderr(fit.u[j], fit.cov[j, j]),
                unit=s.unit, at_bound=s.at_bound(fit.u[j]))
        for j, (n, s) in enumerate(zip(names, specs))
    }


# ----------------------------------------------------------------------------- summary mode


def fit_pp_table(table, recipe: Recipe | None = None, rayleigh_k: float | None = None) -> dict:
    """Summary mode: fit the torque factor to a published P-P table instead of traces.

    P-P of the noise-free exact model from rest at the rows' motors (`unit_pp_deg`),
    which is proportional to the torque factor, so weighted least squares (`fit_rows`)
    reaches the closed form ``f = sum(p m / e^2) / sum(p^2 / e^2)``,
    ``stderr = 1/sqrt(sum(p^2 / e^2))`` with ``p`` the P-P at factor 1, ``m`` measured,
    ``e`` its error. One factor for all rows when the recipe shares it, else one per
    suspension. Stop peaks depend on the phase of the motion at motor-off: state that
    when quoting the result.
    """
    recipe = recipe or default_recipe()
    k = recipe.specs["rayleigh_k"].start if rayleigh_k is None else rayleigh_k
    checked = pp_rows(table)
    unit = np.empty(len(checked))
    for s in SUSPENSIONS:
        mine = [i for i, r in enumerate(checked) if r.suspension == s]
        if mine:
            unit[mine] = unit_pp_deg(s, [checked[i] for i in mine], [k])[0]
    if recipe.share["torque_factor"] == "shared":
        groups = {None: list(range(len(checked)))}
    else:
        groups = {s: [i for i, r in enumerate(checked) if r.suspension == s] for s in SUSPENSIONS}
    params = {}
    fitted = np.full(len(checked), np.nan)
    for s, grp in groups.items():
        if grp:
            name = str(ParamKey("torque_factor", s))
            params[name], fitted[grp] = _factor_fit(unit[grp], [checked[i] for i in grp])
    rows = [dict(suspension=r.suspension, rpm=r.rpm, peak=r.peak, unit_pp_deg=float(unit[i]),
                 measured_deg=r.measured_deg, measured_err_deg=r.measured_err_deg,
                 fitted_deg=float(fitted[i])) for i, r in enumerate(checked)]
    return dict(
        parameters=params,
        rayleigh_k_fixed=k,
        rows=rows,
        caveat="P-P values only: stop peaks depend on the phase of the residual swing at "
        "motor-off and the start/stop asymmetry is not in a rigid model with "
        "zero initial motion; the factor absorbs every unmodelled loss",
    )


def _factor_fit(unit_pp: np.ndarray, rows: Sequence[PPRow]) -> tuple[dict, np.ndarray]:
    """The torque factor f fitted to ``rows`` whose model P-P is ``f * unit_pp``
    (`fit_rows` in log f from f = 1: the closed form above, to the optimiser's
    tolerance): ``({value, stderr, stderr_scaled (by sqrt(chi2/dof) when above 1), chi2,
    dof}, the model P-P of each row)``."""
    fit = fit_rows(lambda u: np.exp(u[0]) * unit_pp, rows, [np.zeros(1)])
    f = float(np.exp(fit.u[0]))
    se = f * float(np.sqrt(fit.cov[0, 0]))  # the delta method from log f
    dof = len(rows) - 1
    scaled = se * max(1.0, np.sqrt(fit.chi2 / max(dof, 1)))
    return dict(value=f, stderr=se, stderr_scaled=scaled, chi2=fit.chi2, dof=dof), fit.fitted_deg


# ----------------------------------------------------------------------------- calibration source


def pp_table_calibration(
    table, suspensions: Sequence[str] = SUSPENSIONS, source: str = "P-P table"
) -> dict:
    r"""Calibrate ``(k, f)`` of each suspension on a published start/stop P-P table.

    Weighted least squares $\chi^2(k, f) = \sum_i ((f p_i(k) - m_i)/e_i)^2$ with $p_i(k)$
    the noise-free exact linear P-P at factor 1 from rest (`unit_pp_deg`), $m_i$
    the table's value and $e_i$ its error. For each $k$ of `PP_K_GRID` the factor is
    closed form; the profile $\chi^2_\mathrm{p}(k)$ gives the 90% interval of $k$
    ($\Delta\chi^2 = 2.706$; ``identified`` when it closes inside the grid). The fit
    (`fit_rows`, in $(\log k, \log f)$) starts from the profile's minimum; the Laplace
    covariance of $(\log k, \log f)$ comes from the finite-difference Hessian of
    $\chi^2/2$ at the fit (step two grid steps), scaled by $\max(1, \chi^2/\mathrm{dof})$.

    **Returns:** ``{suspension: {"calibrated": Calibrated, "k", "f", "k_interval90",
    "f_interval90", "identified", "chi2", "dof", "rows", "profile"}}``.
    """
    out = {}
    for susp in suspensions:
        rows = pp_rows(table, susp, table.attrs.get("source") or source)
        if len(rows) >= 3:
            out[susp] = _pp_estimate(susp, rows, source)
    return out


def _pp_estimate(susp: str, rows: Sequence[PPRow], source: str) -> dict:
    """`pp_table_calibration` of one suspension's rows."""
    m = np.array([r.measured_deg for r in rows])
    e = np.array([r.measured_err_deg for r in rows])
    p = unit_pp_deg(susp, rows, PP_K_GRID)
    w = 1.0 / e**2
    f_k = (p * m * w).sum(1) / (p * p * w).sum(1)
    chi2 = (((f_k[:, None] * p - m) ** 2) * w).sum(1)
    j = int(np.argmin(chi2))
    lo, hi, closed = _grid_interval(PP_K_GRID, chi2 - chi2.min(), CHI2_1_90)

    def predict(x):  # x = (log k, log f)
        return np.exp(x[1]) * unit_pp_deg(susp, rows, [np.exp(x[0])])[0]

    fit = fit_rows(predict, rows, [np.log([PP_K_GRID[j], f_k[j]])])
    k, f = (float(v) for v in np.exp(fit.u))
    dof = max(len(rows) - 2, 1)
    hess = _fd_hessian(lambda x: 0.5 * float((((predict(x) - m) / e) ** 2).sum()), fit.u,
                       2 * np.log(PP_K_GRID[1] / PP_K_GRID[0]))
    try:
        cov_log = np.linalg.inv(hess) * max(1.0, fit.chi2 / dof)
    except np.linalg.LinAlgError:
        cov_log = np.full((2, 2), np.nan)
    cov = cov_log * np.outer([k, f], [k, f])
    se_k, se_f = (float(np.sqrt(max(c, 0.0))) for c in np.diag(cov))
    cal = Calibrated(
        suspension=susp, k=k, f=f, cov=cov,
        source=f"{source} ({susp} rope): published thesis table, Laplace on (log k, log f)",
    )
    return dict(
        calibrated=cal,
        k=k,
        f=f,
        k_stderr=se_k,
        f_stderr=se_f,
        correlation=float(cov[0, 1] / np.sqrt(cov[0, 0] * cov[1, 1])),
        k_interval90=[lo, hi],
        k_interval90_laplace=list(interval(k, se_k)),
        f_interval90=list(interval(f, se_f)),
        identified=bool(closed and np.all(np.isfinite(cov))),
        chi2=fit.chi2,
        dof=dof,
        rows=[dict(rpm=r.rpm, peak=r.peak, value_deg=r.measured_deg, err_deg=r.measured_err_deg,
                   fitted_deg=float(fit.fitted_deg[i])) for i, r in enumerate(rows)],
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


def _pp_unit_rows(suspension: str, rows, k_grid) -> np.ndarray:
    """`unit_pp_deg` of rows given as dicts with ``rpm`` and ``peak`` (the older spelling)."""
    checked = [PPRow(suspension, int(r["rpm"]), str(r["peak"]), 0.0, 1.0) for r in rows]
    return unit_pp_deg(suspension, checked, k_grid)
