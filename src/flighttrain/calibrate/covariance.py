"""Uncertainty of a fit: residual autocorrelation, the Newey-West (HAC) sandwich with
Bartlett weights and Andrews' bandwidth, and the helpers of the identifiability report."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import scipy.fft

from .params import Layout


def _acf(x: np.ndarray, max_lag: int) -> np.ndarray:
    x = x - x.mean()
    denom = float(np.dot(x, x))
    if denom <= 0:
        return np.zeros(max_lag + 1)
    return np.array([1.0] + [float(np.dot(x[:-k], x[k:])) / denom for k in range(1, max_lag + 1)])


def _bartlett_long_run(scores: np.ndarray, big_l: int) -> np.ndarray:
    """``sum_{|l| <= L} (1 - |l|/(L+1)) sum_t s_{t+l} s_t^T`` of a score series (N, P):
    the lagged cross-products by FFT (exact: zero-padded to at least N + L, so no lag up
    to L wraps around), the weighted sum over lags taken in the frequency domain,
    ``sum_k F_k F_k^H u_k`` with ``u`` the inverse FFT of the weights, instead of
    transforming back the (n, P, P) cross-spectrum."""
    n_t = scores.shape[0]
    big_l = int(min(big_l, n_t - 1))
    m = scores.T @ scores
    if big_l < 1:
        return m
    if big_l <= 32:
        for lag in range(1, big_l + 1):
            c = scores[lag:].T @ scores[:-lag]
            m += (1.0 - lag / (big_l + 1.0)) * (c + c.T)
        return m
    n_fft = scipy.fft.next_fast_len(n_t + big_l)
    spec = np.fft.fft(scores, n=n_fft, axis=0)  # (n, P)
    weights = np.zeros(n_fft)
    weights[1 : big_l + 1] = 1.0 - np.arange(1, big_l + 1) / (big_l + 1.0)
    # sum_l w_l c[l]_ab, c[l]_ab = sum_t s_a[t+l] s_b[t] = ifft(F_a conj(F_b))[l]
    c = np.real((spec * np.fft.ifft(weights)[:, None]).T @ np.conj(spec))
    return m + c + c.T


def andrews_bandwidth(rho: float, n_samples: int) -> int:
    """Bartlett-kernel bandwidth (samples) by Andrews' (1991) AR(1) plug-in rule,
    ``1.1447 (alpha N)^(1/3)`` with ``alpha = 4 rho^2 / ((1 - rho)^2 (1 + rho)^2)``,
    ``rho`` the lag-1 autocorrelation of the residuals; at least 1, at most N/4."""
    rho = float(np.clip(rho, -0.99, 0.99))
    alpha = 4 * rho**2 / ((1 - rho) ** 2 * (1 + rho) ** 2)
    s_t = 1.1447 * (alpha * max(n_samples, 1)) ** (1.0 / 3.0)
    return int(min(max(math.ceil(s_t), 1), max(n_samples // 4, 1)))


def hac_covariance(blocks: dict, layout: Layout, jtj_inv: np.ndarray, lags: dict[str, int]):
    """Newey-West sandwich ``H^-1 S H^-1`` with Bartlett weights, per-run score series.

    ``S = sum_runs sum_{|l| <= L} w_l sum_t s_t s_{t-l}^T`` with ``s_t = J_t r_t``; for
    white residuals (L = 0) it reduces to the Gauss-Newton covariance in expectation.
    """
    ng = layout.n_global
    meat = np.zeros_like(jtj_inv)
    for s, sl in layout.slices().items():
        r, j = blocks[s]
        p = layout.n_nuisance(s)
        big_l = lags[s]
        for i in range(layout.n_runs[s]):
            idx = np.r_[np.arange(ng), sl.start + i * p + np.arange(p)]
            scores = j[i] * r[i][:, None]  # (N, G+P)
            meat[np.ix_(idx, idx)] += _bartlett_long_run(scores, big_l)
    return jtj_inv @ meat @ jtj_inv


def _describe_direction(vec: np.ndarray, names: Sequence[str], top: int = 4) -> str:
    order = np.argsort(-np.abs(vec))[:top]
    return " ".join(f"{vec[i]:+.2f}*{names[i]}" for i in order if abs(vec[i]) > 0.05)


def _same_run(a: str, b: str) -> bool:
    return "." in a and "." in b and a.split(".")[0] == b.split(".")[0]
