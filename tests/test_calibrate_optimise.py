"""The one Levenberg-Marquardt (`flighttrain.calibrate.optimise.minimise_lm`): with the
fit's options it retraces the fit's former loop step for step, with the diagnosis
workspace's options that workspace's loop (both loops copied here as references)."""

import dataclasses

import numpy as np
import pytest

from flighttrain.calibrate.optimise import FIT_LM, LMOptions, minimise_lm

T = np.linspace(0.0, 4.0, 40)
Y = 2.5 * np.exp(-0.7 * T) * np.cos(3.1 * T + 0.3) + 0.01 * np.sin(17 * T)
START = np.array([1.0, 0.3, 2.8, 0.0])


def residuals(theta):
    a, k, w, p = theta
    return a * np.exp(-k * T) * np.cos(w * T + p) - Y


def normal_eq(theta):
    r = residuals(theta)
    h = 1e-7
    jac = np.stack(
        [(residuals(theta + h * e) - residuals(theta - h * e)) / (2 * h) for e in np.eye(4)],
        axis=1,
    )
    return 0.5 * float(r @ r), jac.T @ jac, jac.T @ r, r


def loss(theta):
    r = residuals(theta)
    return 0.5 * float(r @ r)


def fit_reference(theta, free, max_iter, tol):
    """fit.levenberg_marquardt's loop before the move (commit 63edeea)."""
    f_idx = np.where(free)[0]
    lam = 1e-3
    loss_, jtj, jtr, _ = normal_eq(theta)
    history, converged, it, predicted = [loss_], False, 0, np.inf

    def gn_decrease(jtj, jtr):
        a, b = jtj[np.ix_(f_idx, f_idx)], jtr[f_idx]
        step = np.linalg.lstsq(a, -b, rcond=1e-14)[0]
        return -float(step @ b + 0.5 * step @ a @ step)

    for it in range(1, max_iter + 1):
        predicted = gn_decrease(jtj, jtr)
        if predicted < tol:
            converged = True
            it -= 1
            break
        a, b = jtj[np.ix_(f_idx, f_idx)], jtr[f_idx]
        diag = np.diag(a).copy()
        diag[diag <= 0] = 1.0
        for _ in range(12):
            step = np.zeros_like(theta)
            step[f_idx] = np.linalg.solve(a + lam * np.diag(diag), -b)
            trial = theta + step
            new_loss = loss(trial)
            if np.isfinite(new_loss) and new_loss <= loss_:
                lam = max(lam / 3, 1e-9)
                break
            lam *= 4
        else:
            break
        theta = trial
        loss_, jtj, jtr, _ = normal_eq(theta)
        history.append(loss_)
    else:
        predicted = gn_decrease(jtj, jtr)
        converged = predicted < tol
    return theta, history, it, converged, predicted


def workspace_reference(theta, free, max_iter, tol):
    """workspace.Workspace.solve's loop (commit 63edeea)."""
    f_idx = np.where(free)[0]
    loss_, jtj, jtr, _ = normal_eq(theta)
    lam, it = 1e-3, 0
    for it in range(1, max_iter + 1):
        a, b = jtj[np.ix_(f_idx, f_idx)], jtr[f_idx]
        diag = np.diag(a).copy()
        diag[diag <= 0] = 1.0
        accepted = False
        for _ in range(10):
            step = np.zeros_like(theta)
            try:
                step[f_idx] = np.linalg.solve(a + lam * np.diag(diag), -b)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            trial = theta + step
            new = loss(trial)
            if np.isfinite(new) and new <= loss_:
                lam = max(lam / 5, 1e-9)
                accepted = True
                break
            lam *= 6
        if not accepted:
            break
        theta = trial
        gain = loss_ - new
        loss_, jtj, jtr, _ = normal_eq(theta)
        if 2 * gain < tol:
            break
    return theta, 2 * loss_, it


WORKSPACE_LM = LMOptions(
    max_iter=25, lam_decrease=5.0, lam_increase=6.0, tries=10, singular_increase=10.0,
    stop="chi2_gain", tol=0.05,
)


@pytest.mark.parametrize("max_iter", [0, 1, 3, 20])
@pytest.mark.parametrize("free", [(1, 1, 1, 1), (1, 0, 1, 1)])
def test_fit_options_retrace_the_fit_loop(max_iter, free):
    free = np.array(free, bool)
    theta, history, it, converged, predicted = fit_reference(START.copy(), free, max_iter, 1e-12)
    opts = dataclasses.replace(FIT_LM, max_iter=max_iter, tol=1e-12)
    sol = minimise_lm(normal_eq, loss, START, free, opts)
    np.testing.assert_array_equal(sol.theta, theta)
    assert sol.history == history
    assert (sol.iterations, sol.converged, sol.predicted_decrease) == (it, converged, predicted)
    if max_iter == 20 and free.all():
        assert sol.converged and sol.theta[0] == pytest.approx(2.5, rel=1e-2)


@pytest.mark.parametrize("max_iter", [1, 3, 25])
@pytest.mark.parametrize("free", [(1, 1, 1, 1), (1, 1, 0, 1)])
def test_workspace_options_retrace_the_workspace_loop(max_iter, free):
    free = np.array(free, bool)
    theta, chi2, it = workspace_reference(START.copy(), free, max_iter, 0.05)
    opts = dataclasses.replace(WORKSPACE_LM, max_iter=max_iter)
    sol = minimise_lm(normal_eq, loss, START, free, opts)
    np.testing.assert_array_equal(sol.theta, theta)
    assert 2 * sol.loss == chi2 and sol.iterations == it
    assert np.isnan(sol.predicted_decrease)


def test_progress_and_options_validation():
    calls = []
    opts = dataclasses.replace(FIT_LM, max_iter=3)
    minimise_lm(normal_eq, loss, START, None, opts, lambda i, n: calls.append((i, n)))
    assert calls[0] == (0, 3) and all(n == 3 for _, n in calls)
    with pytest.raises(ValueError, match="stop"):
        LMOptions(stop="chi2")
    with pytest.raises(ValueError, match="lam_decrease"):
        LMOptions(lam_decrease=1.0)
