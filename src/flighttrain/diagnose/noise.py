"""Binning of the data and the noise model of the diagnosis: the residual's autocovariance
before motor-on and the quadratic forms it defines."""

from __future__ import annotations

import dataclasses

import numpy as np

from ..data.imu import Dataset, Run
from .workspace import Workspace

# ----------------------------------------------------------------------------- data


def bin_dataset(dataset: Dataset, factor: int) -> Dataset:
    """The runs averaged in consecutive bins of ``factor`` samples (time and pitch).

    For signals far below the new Nyquist frequency the bin average equals a point
    sample at the bin's mean time to ``(pi f T)^2 / 6`` (1e-3 for the single rope's
    0.67 Hz mode at T = 0.04 s); white noise drops by sqrt(factor), which the fit measures
    again before motor-on.
    """
    if factor <= 1:
        return dataset

    def one(run: Run) -> Run:
        n = (run.n_samples // factor) * factor
        t = run.t[:n].reshape(-1, factor).mean(axis=1)
        y = run.pitch_deg[:n].reshape(-1, factor).mean(axis=1)
        rate = None if run.sample_rate_hz is None else run.sample_rate_hz / factor
        return dataclasses.replace(
            run, t=t, pitch_deg=y, roll_deg=None, yaw_deg=None, gyro_dps=None, sample_rate_hz=rate
        )

    return dataclasses.replace(dataset, runs=tuple(one(r) for r in dataset.runs))


# ----------------------------------------------------------------------------- noise


def noise_autocovariance(ws: Workspace, blocks: dict, max_lag: int = 60) -> dict[str, np.ndarray]:
    """Autocovariance (noise units) of the residual before motor-on, pooled per
    suspension, Bartlett-tapered to the first lag where it falls below 0.05."""
    out = {}
    for s in ws.layout.suspensions:
        b = ws.batches[s]
        r, _ = blocks[s]
        acc, cnt = np.zeros(max_lag + 1), np.zeros(max_lag + 1)
        for i, run in enumerate(b.runs):
            sel = b.mask[i] & (b.t[i] < run.motor_on_s - ws.recipe.noise_guard_s)
            x = r[i][sel]
            x = x - x.mean()
            for k in range(min(max_lag + 1, len(x))):
                acc[k] += float(np.dot(x[: len(x) - k], x[k:]))
                cnt[k] += len(x) - k
        gam = acc / np.maximum(cnt, 1)
        rho = gam / gam[0]
        below = np.where(rho < 0.05)[0]
        cut = int(below[0]) if len(below) else max_lag
        taper = np.clip(1 - np.arange(max_lag + 1) / (cut + 1), 0, None)
        out[s] = gam * taper
    return out


def quad_form(x: np.ndarray, gam: np.ndarray) -> float:
    """``x^T C x`` for a stationary covariance with autocovariance ``gam``."""
    total = gam[0] * float(np.dot(x, x))
    for k in range(1, len(gam)):
        if gam[k] == 0:
            continue
        total += 2 * gam[k] * float(np.dot(x[:-k], x[k:]))
    return total
