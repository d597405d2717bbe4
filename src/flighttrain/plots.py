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


def _save_run_figure(path: Path, args: tuple) -> Path:
    """`fit_run_figure` of ``args`` written to ``path`` (a worker's job)."""
    return save_figure(fit_run_figure(*args), path)


def save_run_figures(jobs: list[tuple[Path, tuple]], meanwhile=None, workers: int = 2) -> None:
    """Each job ``(path, args)``: `fit_run_figure` ``(*args)`` written to ``path``, in
    ``workers`` spawned processes (matplotlib draws on one core; the fit's 18 run
    figures took ~8 s in one process); ``meanwhile()`` runs in this process while they
    draw. Fewer than four jobs, or ``workers`` below 2: all here, in order. A worker's
    error is raised here; Ctrl-C stops the workers (they share the terminal's signal)."""
    if len(jobs) < 4 or workers < 2:
        for path, args in jobs:
            _save_run_figure(path, args)
        if meanwhile is not None:
            meanwhile()
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"))
    try:
        futures = [pool.submit(_save_run_figure, path, args) for path, args in jobs]
        if meanwhile is not None:
            meanwhile()
        for fut in futures:
            fut.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def fit_run_figure(t, y, model, mask, title: str, t_on: float, t_off: float, noise: float):
    """One run: data and fit (top), residual with the +/-1 sigma band (bottom)."""
    t, y, model, mask = (np.asarray(a) for a in (t, y, model, mask))
    t, y, model = t[mask], y[mask], model[mask]
    fig, (ax, ax_r) = plt.subplots(
        2,
        1,
        figsize=(10, 5.5),
        sharex=True,
        gridspec_kw=dict(height_ratios=[2, 1]),
        constrained_layout=True,
    )
    ax.plot(t, y, lw=0.4, color="0.6", label="data")
    ax.plot(t, model, lw=0.9, color="C0", label="fit")
    for x in (t_on, t_off):
        ax.axvline(x, color="C3", lw=0.7, ls="--")
    ax.set(ylabel="pitch (deg)", title=title)
    ax.legend(loc="upper right", fontsize=8)
    ax_r.plot(t, y - model, lw=0.4, color="0.3")
    ax_r.axhspan(-noise, noise, color="C1", alpha=0.2, label="noise rms")
    ax_r.set(xlabel="time (s)", ylabel="residual (deg)")
    ax_r.legend(loc="upper right", fontsize=8)
    return fig


def fit_overview_figure(rows: list[dict], pp_rows: list[dict], params: dict):
    """Overview: residual rms over noise per run, and P-P of the published thesis table,
    of this folder's traces (measured) and of the model."""
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.5), constrained_layout=True)
    ids = [r["run_id"] for r in rows]
    ratio = [r["residual_rms_deg"] / r["noise_deg"] for r in rows]
    colors = ["C0" if r["suspension"] == "quad" else "C2" for r in rows]
    ax1.bar(range(len(ids)), ratio, color=colors)
    ax1.axhline(1.0, color="0.3", lw=0.8, ls="--")
    ax1.set_xticks(range(len(ids)), ids, rotation=90, fontsize=7)
    ax1.set(ylabel="residual rms / noise rms", title="fit quality per run")
    if pp_rows:
        x = np.arange(len(pp_rows))
        ax2.errorbar(
            x,
            [r["measured_deg"] for r in pp_rows],
            yerr=[r["measured_err_deg"] for r in pp_rows],
            fmt="ko",
            label="published thesis table",
        )
        if all("folder_measured_deg" in r for r in pp_rows):
            ax2.plot(x, [r["folder_measured_deg"] for r in pp_rows], "D", color="C1", ms=4,
                     label="measured in this folder")
        ax2.plot(x, [r["uncalibrated_deg"] for r in pp_rows], "s", color="C3", label="uncalibrated")
        ax2.plot(x, [r["calibrated_deg"] for r in pp_rows], "^", color="C0", label="calibrated")
        labels = [f"{r['suspension']} {r['rpm']:g} {r['peak']}" for r in pp_rows]
        ax2.set_xticks(x, labels, rotation=90, fontsize=7)
        ax2.set(
            ylabel="P-P pitch (deg)", yscale="log", title="P-P: published table, this folder, model"
        )
        ax2.legend(fontsize=8)
    text = ", ".join(f"{n} = {p['value']:.4g} ± {p['stderr']:.2g}" for n, p in params.items())
    fig.suptitle(text, fontsize=9)
    return fig
