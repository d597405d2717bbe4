r"""Profile likelihood of a calibrated parameter (k, the torque factor) of one suspension.

The loss with one parameter held at each point of a grid and everything else (the other
physical parameter, every run's offset, motor-time shifts and initial oscillation)
re-optimised. $\Delta = 2(\ell - \ell_{\min})$ is the white-noise profile; with
autocorrelated residuals it is too narrow, so the interval uses the *adjusted* profile
$\Delta\,s_\mathrm{white}^2/s_\mathrm{HAC}^2$ (Chandler & Bate 2007, a sandwich-scaled
likelihood ratio) against $\chi^2_{1,0.9} = 2.706$. A profile that does not reach the
threshold on a side within the grid, or is far from quadratic, shows a poorly identified
parameter. (`flighttrain.uncertainty` re-exports `profile_likelihood`.)
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from ..errors import FlightTrainError
from ..uncertainty import CHI2_1_90, interval
from .optimise import levenberg_marquardt
from .problem import prepare


def _theta_for(
    layout_names_full: Sequence[str],
    theta_full,
    nuisance_slices_full: dict,
    sub_layout,
    suspension: str,
) -> np.ndarray:
    """Map a joint fit's internal vector onto a one-suspension layout (same runs)."""
    theta = np.zeros(sub_layout.size)
    for i, spec in enumerate(sub_layout.global_specs):
        name = spec.name
        per = f"{name}_{suspension}"
        src = per if per in layout_names_full else name
        theta[i] = theta_full[list(layout_names_full).index(src)]
    sl = sub_layout.slices()[suspension]
    theta[sl] = np.asarray(theta_full)[nuisance_slices_full[suspension]]
    return theta


def profile_likelihood(
    dataset,
    result,
    suspension: str,
    names: Sequence[str] = ("rayleigh_k", "torque_factor"),
    *,
    n_points: int = 7,
    span: float = 2.5,
    engine: str = "linear",
    lm_iter: int = 3,
    progress: Callable[[str, int, int], None] | None = None,
) -> dict:
    """Profile likelihood of ``names`` (k, torque factor) of one suspension.

    **Arguments:** `dataset` the data the fit used; `result` the `FitResult` (its
    ``theta`` is the warm start, its errors set the grid and the adjustment);
    `suspension` whose runs to profile (the suspensions share no parameter in the
    per-suspension recipe, so its runs alone carry the profile); a log-spaced grid of
    ``n_points`` over +/- ``span`` HAC standard errors; each point re-optimised by
    ``lm_iter`` Levenberg-Marquardt steps from its neighbour (``engine`` ``linear``: the
    exact linear response, within 1e-5 deg of the nonlinear solve for the rig).

    **Returns:** per name: ``grid``, ``delta`` (white-noise $2\\Delta\\ell$),
    ``delta_adjusted``, the 90% ``interval`` (adjusted) and ``interval_white``, the
    Laplace interval for comparison, and ``identified`` (False when the adjusted profile
    does not reach the 90% threshold on both sides within the grid).
    """
    recipe = result.recipe
    if any(recipe.share.get(n) == "shared" for n in names):
        raise FlightTrainError("profile_likelihood: needs a per-suspension recipe")
    _, sub_layout, problem, _ = prepare(dataset, recipe, suspension, result.effects)
    slices_full = result.layout.slices()
    theta_best = _theta_for(
        result.layout.global_names, result.theta, slices_full, sub_layout, suspension
    )
    free_all = np.ones(sub_layout.size, bool)
    theta_best, loss_best, *_ = levenberg_marquardt(
        problem, theta_best, engine, recipe, max_iter=lm_iter + 2, free=free_all
    )
    out = {}
    n_total = len(names) * n_points
    done = [0]

    def tick():
        done[0] += 1
        if progress:
            progress("profile", done[0], n_total)

    for name in names:
        i = list(sub_layout.global_names).index(name)
        spec = sub_layout.global_specs[i]
        full_name = result.layout.physical_name(name, suspension)
        p = result.parameters[full_name]
        value, se, se_w = (
            float(spec.to_external(theta_best[i])),
            float(p["stderr"]),
            float(p["stderr_white"]),
        )
        steps = np.linspace(-span, span, n_points)
        grid_vals = value * np.exp(steps * se / value)
        fixed = dict(problem=problem, engine=engine, recipe=recipe, lm_iter=lm_iter)
        losses = _profile_losses(theta_best, i, spec, grid_vals, steps, tick, **fixed)
        loss_min = min(loss_best, float(np.nanmin(losses)))
        out[name] = _profile_entry(full_name, value, se, se_w, grid_vals, losses, loss_min)
    return out


def _profile_losses(theta_best, i, spec, grid_vals, steps, tick, *, problem, engine, recipe,
                    lm_iter):
    """The loss at each grid value of parameter ``i`` (held), the others re-optimised by
    ``lm_iter`` Levenberg-Marquardt steps, walking outwards from the centre of the grid,
    each point warm-started from its neighbour."""
    losses = np.full(len(grid_vals), np.nan)
    centre = int(np.argmin(np.abs(steps)))
    free = np.ones(theta_best.shape[0], bool)
    free[i] = False
    for order in (range(centre, len(grid_vals)), range(centre - 1, -1, -1)):
        theta = theta_best.copy()
        for j in order:
            theta[i] = spec.to_internal(grid_vals[j])
            theta, loss, *_ = levenberg_marquardt(
                problem, theta, engine, recipe, max_iter=lm_iter, free=free
            )
            losses[j] = loss
            tick()
    return losses


def _profile_entry(full_name, value, se, se_w, grid_vals, losses, loss_min) -> dict:
    """One parameter's profile: the white and adjusted $2\\Delta\\ell$, the 90 % intervals."""
    delta = 2 * (losses - loss_min)
    adj = delta * (se_w / se) ** 2 if se > 0 else delta
    lo, hi, closed = _crossings(grid_vals, adj, value, CHI2_1_90)
    lo_w, hi_w, _ = _crossings(grid_vals, delta, value, CHI2_1_90)
    curv = _quadratic_check(np.log(grid_vals), adj)
    return dict(
        parameter=full_name,
        estimate=value,
        grid=grid_vals.tolist(),
        delta=delta.tolist(),
        delta_adjusted=adj.tolist(),
        interval=[lo, hi],
        interval_white=[lo_w, hi_w],
        laplace_interval=list(interval(value, se)),
        threshold=CHI2_1_90,
        adjustment=float((se_w / se) ** 2) if se > 0 else 1.0,
        identified=bool(closed),
        asymmetry=curv,
    )


def _crossings(x, delta, centre, thr):
    """Where the profile ``delta`` crosses ``thr`` either side of its minimum: linear
    interpolation of the signed root ``sign(x - x_min) sqrt(delta)`` (exact for a
    quadratic profile), extrapolated from the outermost points when the grid stops
    short. ``closed`` says whether both crossings lie inside the grid."""
    x = np.log(np.asarray(x, float))
    d = np.maximum(np.asarray(delta, float), 0.0)
    j = int(np.nanargmin(d))
    r = np.sign(x - x[j]) * np.sqrt(d)
    target = math.sqrt(thr)
    closed = bool(r[0] <= -target and r[-1] >= target)
    try:
        lo = (
            float(np.interp(-target, r[: j + 1], x[: j + 1]))
            if r[0] <= -target
            else (x[0] + (-target - r[0]) * (x[1] - x[0]) / (r[1] - r[0]))
        )
        hi = (
            float(np.interp(target, r[j:], x[j:]))
            if r[-1] >= target
            else (x[-1] + (target - r[-1]) * (x[-1] - x[-2]) / (r[-1] - r[-2]))
        )
    except (ZeroDivisionError, FloatingPointError, IndexError):
        return float("nan"), float("nan"), False
    return float(np.exp(lo)), float(np.exp(hi)), closed


def _quadratic_check(logx, delta) -> float:
    """Relative size of the cubic term of the profile in log(x): 0 for a quadratic."""
    ok = np.isfinite(delta)
    if ok.sum() < 4:
        return float("nan")
    c = np.polyfit(logx[ok] - logx[ok].mean(), delta[ok], 3)
    span = (logx[ok].max() - logx[ok].min()) / 2
    quad = abs(c[1]) * span**2
    return float(abs(c[0]) * span**3 / quad) if quad > 0 else float("inf")
