"""The nonlinear (diffrax) solve as the final check of an exact-linear optimum: the
runs' residuals (`nonlinear_residuals`), Gauss-Newton corrections and the
`NonlinearCheck` record (`diffrax_final_check`)."""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..errors import FlightTrainError
from .optimise import GN_TOL, _gn_step
from .problem import Problem, _jt_vector, normal_equations


@eqx.filter_jit
def nonlinear_residuals(problem: Problem, theta):
    """Weighted residuals (R, N) per suspension from the nonlinear (diffrax) solve, one
    run after another (`jax.lax.map`): one compiled program, forward only (no tangents).

    Each run's adaptive solve steps at its own pace. A `jax.vmap` over the runs (groups of
    about equal record length, as before 2026-12-25) gives the same residuals to the
    solver's tolerance (bit for bit at the bundled folder's start) and runs ~10-20 %
    faster, but batching the solver's while loop costs in tracing and compilation: on the
    bundled folder (9 + 9 runs) tracing and lowering 6.3-6.4 -> 2.8-3.7 s, XLA's
    compilation 7.5-8.1 -> 6.2-7.8 s, the solve 0.76-0.87 -> 0.83-1.1 s
    (benchmarks/README.md, "Eighth stop"); a warm fit traces it every time."""
    return problem.residuals(theta, "diffrax", one_by_one=True)


@dataclasses.dataclass(frozen=True)
class NonlinearCheck:
    """The nonlinear solve at the exact-linear optimum, per suspension.

    ``max_abs_diff_deg`` / ``rms_diff_deg``: nonlinear minus linear model pitch over the
    fitted samples; ``rms_diff_over_noise``: that rms over the runs' median noise rms;
    ``first_step_over_stderr``: the largest shift of a free global parameter, in its
    (white) standard errors, that the nonlinear residuals ask of the linear optimum
    (one Gauss-Newton step); ``corrections``: Gauss-Newton steps applied (only while the
    predicted loss decrease is at least ``GN_TOL``, the fit's convergence criterion).
    """

    max_abs_diff_deg: dict[str, float]
    rms_diff_deg: dict[str, float]
    rms_diff_over_noise: dict[str, float]
    first_step_over_stderr: float
    corrections: int
    jacobian: str = (
        "exact-linear engine (differs from the nonlinear one at the size of the pitch "
        "difference above)"
    )

    def __check_init__(self):
        if self.corrections < 0:
            raise ValueError("corrections must be >= 0")


def _model_difference(problem: Problem, r_lin: dict, r_nl: dict) -> dict[str, np.ndarray]:
    """Nonlinear minus linear model pitch (deg) per suspension, (R, N), zero where the
    weight is zero (padding, excluded runs)."""
    out = {}
    for s in r_lin:
        w = np.asarray(problem.w[s])
        out[s] = np.where(w > 0, (r_nl[s] - r_lin[s]) / np.where(w > 0, w, 1.0), 0.0)
    return out


def diffrax_final_check(
    problem: Problem,
    theta,
    sigma: dict[str, np.ndarray],
    free: np.ndarray,
    progress=None,
    max_iter: int = 4,
    linear: tuple | None = None,
):
    """The nonlinear solve as the final check of an exact-linear optimum ``theta``.

    Residuals from the diffrax solve, Jacobian from the exact-linear engine (at these
    amplitudes the two models differ by ~1e-5 deg, three orders below the IMU noise; the
    difference is measured and reported): Gauss-Newton corrections are applied only
    while the predicted decrease of the nonlinear loss is at least ``GN_TOL``, the
    convergence criterion of `levenberg_marquardt`; none at all when the nonlinear
    residuals leave the linear optimum where it is. ``linear``: `normal_equations` on
    the exact-linear engine at ``theta`` when the caller has them (the last pass of
    `levenberg_marquardt`), so that they are not evaluated twice.

    **Returns:** ``(theta, loss, jtj, jtr, blocks, info, check)`` like
    `levenberg_marquardt`, ``blocks`` holding the nonlinear residuals and the linear
    Jacobians, ``check`` a `NonlinearCheck`.
    """
    f_idx = np.where(np.asarray(free, bool))[0]
    ng = problem.layout.n_global
    theta = np.asarray(theta, dtype=float)
    history, first_shift, it, converged = [], None, 0, False
    state = None
    for it in range(max_iter + 1):
        if progress:
            progress("diffrax_check", it, max_iter)
        lin = linear if it == 0 and linear is not None else None
        loss, jtj, jtr, blocks, r_lin, r_nl = _mixed_normal_equations(problem, theta, lin)
        if state is not None and loss > state[1]:  # a correction that does not help: undo
            theta, loss, jtj, jtr, blocks, r_lin, r_nl = state
            it -= 1
            break
        history.append(loss)
        step, predicted = _gn_step(jtj, jtr, f_idx)
        state = (theta, loss, jtj, jtr, blocks, r_lin, r_nl)
        if first_shift is None:
            first_shift = _step_over_stderr(jtj, step, f_idx, ng)
        if predicted < GN_TOL:
            converged = True
            break
        if it == max_iter:
            break
        full = np.zeros_like(theta)
        full[f_idx] = step
        theta = theta + full
    theta, loss, jtj, jtr, blocks, r_lin, r_nl = state
    check = _check_record(problem, r_lin, r_nl, sigma, first_shift, it)
    info = dict(
        lm_iterations=it,
        lm_history=history,
        lm_converged=converged,
        gn_predicted_decrease=predicted,
        final_stage="diffrax check at the exact-linear optimum (Jacobian: exact-linear engine)",
    )
    return theta, loss, jtj, jtr, blocks, info, check


def _mixed_normal_equations(problem: Problem, theta, linear: tuple | None):
    """The normal equations of the nonlinear residuals with the exact-linear Jacobian:
    ``(loss, jtj, jtr, blocks, r_lin, r_nl)``, ``blocks`` holding the nonlinear
    residuals and the linear Jacobians; ``linear`` the linear engine's normal equations
    at ``theta`` when the caller has them."""
    if linear is None:
        linear = normal_equations(problem, theta, "linear")
    loss_lin, jtj, jtr_lin, blocks_lin = linear
    r_lin = {s: r for s, (r, _) in blocks_lin.items()}
    r_nl = {s: np.asarray(r) for s, r in
            nonlinear_residuals(problem, jnp.asarray(theta)).items()}
    if not all(np.all(np.isfinite(r)) for r in r_nl.values()):
        raise FlightTrainError("the diffrax check of the fit: the nonlinear solve failed "
                               "(non-finite pitch); try tighter tolerances or --engine linear")
    jtr = jtr_lin + _jt_vector(problem.layout, blocks_lin,
                               {s: r_nl[s] - r_lin[s] for s in r_nl})
    loss = loss_lin + 0.5 * sum(float(np.sum(r_nl[s] ** 2 - r_lin[s] ** 2)) for s in r_nl)
    blocks = {s: (r_nl[s], blocks_lin[s][1]) for s in r_nl}
    return loss, jtj, jtr, blocks, r_lin, r_nl


def _step_over_stderr(jtj, step, f_idx, n_global: int) -> float:
    """The largest shift of a free global parameter in ``step``, in its (white)
    standard errors."""
    inv = np.linalg.pinv(jtj[np.ix_(f_idx, f_idx)], rcond=1e-13, hermitian=True)
    se = np.sqrt(np.maximum(np.diag(inv), 1e-300))
    glob = f_idx < n_global
    return float(np.max(np.abs(step[glob]) / se[glob])) if glob.any() else 0.0


def _check_record(problem: Problem, r_lin, r_nl, sigma, first_shift, corrections):
    """The `NonlinearCheck` of the nonlinear and linear residuals at the final theta."""
    diff = _model_difference(problem, r_lin, r_nl)
    return NonlinearCheck(
        max_abs_diff_deg={s: float(np.max(np.abs(d))) for s, d in diff.items()},
        rms_diff_deg={s: _rms_valid(d, problem.w[s]) for s, d in diff.items()},
        rms_diff_over_noise={
            s: _rms_valid(d, problem.w[s]) / float(np.median(sigma[s])) for s, d in diff.items()
        },
        first_step_over_stderr=first_shift,
        corrections=corrections,
    )


def _rms_valid(d: np.ndarray, w) -> float:
    sel = np.asarray(w) > 0
    return float(np.sqrt(np.mean(d[sel] ** 2))) if sel.any() else 0.0
