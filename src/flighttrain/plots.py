"""Figures of simulated runs (matplotlib, Agg backend; the library never shows windows)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def pitch_figure(t, pitch_deg, roll_deg, yaw_deg, t_on, t_off, window_s, title: str):
    """Full run plus zooms on the motor start and stop (thesis Figures 5.2 to 5.5).

    ``t`` s, angles deg; ``t_on``/``t_off`` the first motor-on and last motor-off (s);
    ``window_s`` the P-P window (the dominant pitch period).
    """
    t = np.asarray(t)
    fig = plt.figure(figsize=(11, 8.5), constrained_layout=True)
    grid = fig.add_gridspec(3, 2)
    ax_full = fig.add_subplot(grid[0, :])
    ax_full.plot(t, pitch_deg, lw=0.6, color="C0")
    for x in (t_on, t_off):
        ax_full.axvline(x, color="0.6", lw=0.8, ls="--")
    ax_full.set(xlabel="time (s)", ylabel="payload pitch (deg)", title=title)
    span = max(6 * window_s, 5.0)
    for col, (t0, label) in enumerate(((t_on, "motor on"), (t_off, "motor off"))):
        ax = fig.add_subplot(grid[1, col])
        sel = (t >= t0 - span / 3) & (t <= t0 + span)
        ax.plot(t[sel], np.asarray(pitch_deg)[sel], lw=0.9, color="C0")
        ax.axvspan(t0, t0 + window_s, color="C1", alpha=0.15, label="P-P window")
        ax.axvline(t0, color="0.5", lw=0.8, ls="--")
        ax.set(xlabel="time (s)", ylabel="pitch (deg)", title=f"zoom at {label} ({t0:g} s)")
        ax.legend(loc="upper right", fontsize=8)
    ax_all = fig.add_subplot(grid[2, :])
    ax_all.plot(t, pitch_deg, lw=0.6, label="pitch")
    ax_all.plot(t, roll_deg, lw=0.6, label="roll")
    ax_all.plot(t, yaw_deg, lw=0.6, label="yaw")
    ax_all.set(xlabel="time (s)", ylabel="angle (deg)", title="payload pitch, roll and yaw")
    ax_all.legend(loc="upper right", fontsize=8)
    return fig


def save_figure(fig, path: Path) -> Path:
    """Write ``fig`` as PNG via a temporary name, then rename (never a half-written file)."""
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path
