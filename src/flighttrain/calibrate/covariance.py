"""Uncertainty of a fit: the Gauss-Newton inverse Hessian, residual autocorrelation, the
Newey-West (HAC) sandwich with Bartlett weights and Andrews' bandwidth, and the
identifiability report (`Identifiability`)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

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


def gn_inverse(jtj: np.ndarray, free: np.ndarray) -> np.ndarray:
    """Gauss-Newton covariance (internal units): the pseudo-inverse of ``J^T J`` over the
    ``free`` parameters, zero rows and columns for the held ones."""
    f_idx = np.where(free)[0]
    inv = np.zeros_like(jtj)
    inv[np.ix_(f_idx, f_idx)] = np.linalg.pinv(jtj[np.ix_(f_idx, f_idx)], rcond=1e-13,
                                               hermitian=True)
    return inv


def residual_autocorrelation(blocks: dict, batches: dict, layout: Layout, excluded=()):
    """Mean residual autocorrelation per suspension over its fitted runs (at lags 1, 10,
    50, 100 and 200 samples, with the lags in s) and the HAC bandwidth (samples) from
    its lag-1 value (`andrews_bandwidth`). **Returns:** ``(acf, lags)``."""
    acf, lags = {}, {}
    for s in layout.suspensions:
        r, _ = blocks[s]
        mask = batches[s].mask
        fitted = [i for i in range(len(mask)) if batches[s].runs[i].run_id not in set(excluded)]
        mean = np.mean([_acf(r[i][mask[i]], 200) for i in fitted] or [np.zeros(201)], axis=0)
        acf[s] = dict(
            lag_s=[float(k * np.median(batches[s].dt)) for k in (1, 10, 50, 100, 200)],
            acf=[float(mean[k]) for k in (1, 10, 50, 100, 200)],
        )
        n_valid = [int(mask[i].sum()) for i in fitted] or [1]
        lags[s] = andrews_bandwidth(mean[1], int(np.median(n_valid)))
    return acf, lags


@dataclasses.dataclass(frozen=True)
class Identifiability:
    """What the data cannot tell apart, over the free parameters: ``no_effect`` (columns
    of ``J`` ~ 0), ``flat_directions`` (near-null eigenvectors of the scaled ``J^T J``,
    as text), ``correlated_pairs`` (|correlation| > 0.95 involving a global or within a
    run: dicts ``a``, ``b``, ``correlation``), ``at_bound`` (global parameters and motor
    shifts at a bound), the smallest scaled eigenvalue and the HAC lags per suspension."""

    no_effect: tuple[str, ...]
    flat_directions: tuple[str, ...]
    correlated_pairs: tuple[dict, ...]
    at_bound: tuple[str, ...]
    min_scaled_hessian_eigenvalue: float
    hac_lag_samples: dict[str, int]

    def to_json(self) -> dict[str, Any]:
        return dict(
            no_effect=list(self.no_effect),
            flat_directions=list(self.flat_directions),
            correlated_pairs=[dict(p) for p in self.correlated_pairs],
            at_bound=list(self.at_bound),
            min_scaled_hessian_eigenvalue=self.min_scaled_hessian_eigenvalue,
            hac_lag_samples=dict(self.hac_lag_samples),
        )

    @classmethod
    def from_json(cls, d: dict) -> Identifiability:
        return cls(
            no_effect=tuple(d["no_effect"]),
            flat_directions=tuple(d["flat_directions"]),
            correlated_pairs=tuple(dict(p) for p in d["correlated_pairs"]),
            at_bound=tuple(d["at_bound"]),
            min_scaled_hessian_eigenvalue=float(d["min_scaled_hessian_eigenvalue"]),
            hac_lag_samples=dict(d["hac_lag_samples"]),
        )


def _correlated_pairs(corr: np.ndarray, names: Sequence[str], n_glob: int) -> list[dict]:
    """Pairs of free parameters with |correlation| > 0.95, where one is global (the first
    ``n_glob``) or both belong to one run."""
    out = []
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            glob = i < n_glob or j < n_glob
            if (glob or _same_run(names[i], names[j])) and abs(corr[i, j]) > 0.95:
                out.append(dict(a=names[i], b=names[j], correlation=float(corr[i, j])))
    return out


def identifiability(
    jtj: np.ndarray,
    jtj_inv: np.ndarray,
    free: np.ndarray,
    names: Sequence[str],
    n_global: int,
    at_bound: Sequence[str],
    lags: dict[str, int],
) -> Identifiability:
    """The `Identifiability` of a fit from its ``J^T J`` and Gauss-Newton covariance
    ``jtj_inv`` (`gn_inverse`), ``names`` of every parameter (globals first),
    ``at_bound`` the parameters already found at a bound."""
    f_idx = np.where(free)[0]
    fnames = [names[i] for i in f_idx]
    sub = jtj[np.ix_(f_idx, f_idx)]
    scale = np.sqrt(np.maximum(np.diag(sub), 1e-300))
    evals, evecs = np.linalg.eigh(sub / np.outer(scale, scale))
    flat = evals < 1e-10 * max(evals.max(), 1e-300)
    sd = np.sqrt(np.maximum(np.diag(jtj_inv), 1e-300))
    corr = (jtj_inv / np.outer(sd, sd))[np.ix_(f_idx, f_idx)]
    col_norm = np.sqrt(np.maximum(np.diag(sub), 0))
    return Identifiability(
        no_effect=tuple(
            fnames[i] for i in range(len(fnames)) if col_norm[i] <= 1e-9 * col_norm.max()
        ),
        flat_directions=tuple(_describe_direction(evecs[:, k], fnames) for k in np.where(flat)[0]),
        correlated_pairs=tuple(_correlated_pairs(corr, fnames, int(np.sum(free[:n_global])))),
        at_bound=tuple(at_bound),
        min_scaled_hessian_eigenvalue=float(evals.min()),
        hac_lag_samples=lags,
    )
