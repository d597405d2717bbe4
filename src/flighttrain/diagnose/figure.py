"""The diagnosis's four-panel figure: where the gap lies (per phase, and the residual
spectrum against the noise floor), which effect (round 1's held-out z), how far the gap
shrinks."""

from __future__ import annotations

import numpy as np

from .settings import FOLD_SCHEMES, PHASES
from .types import Diagnosis


def _phase_panel(ax, w: dict) -> None:
    susps = list(w["by_suspension"])
    x = np.arange(len(PHASES))
    for k, s in enumerate(susps):
        vals = [w["by_suspension"][s]["phases"][p]["gap"] for p in PHASES]
        ax.bar(x + (k - (len(susps) - 1) / 2) * 0.38, vals, 0.38, label=s)
    ax.set_xticks(x, [p.replace("_", " ") for p in PHASES])
    ax.set(ylabel="gap, sqrt(chi2/N - 1) (noise units)", title="where: base-model gap per phase")
    ax.legend()


def _spectrum_panel(ax, w: dict) -> None:
    for k, s in enumerate(w["by_suspension"]):
        sp = w["spectrum"][s]
        f = np.asarray(sp["freqs_hz"])
        sel = f > 0
        ax.loglog(f[sel], np.asarray(sp["residual_psd"])[sel], lw=0.7, color=f"C{k}",
                  label=f"{s} residual")
        ax.loglog(f[sel], np.asarray(sp["noise_psd"])[sel], lw=1.2, ls="--", color=f"C{k}",
                  label=f"{s} noise floor")
        for fm in sp["mode_freqs_hz"]:
            ax.axvspan(fm * 0.88, fm * 1.12, color=f"C{k}", alpha=0.12)
    ax.set(
        xlabel="frequency (Hz)",
        ylabel="PSD (noise units^2 / Hz)",
        title="where: residual spectrum vs noise floor (bands: pitch modes)",
    )
    ax.legend(fontsize=8)


def _ranking_panel(ax, diagnosis: Diagnosis) -> None:
    rk = diagnosis.ranking
    names = [e.effect for e in rk]
    y = np.arange(len(names))
    for k, sch in enumerate(FOLD_SCHEMES):
        zs = [e.heldout[sch]["z"] if sch in e.heldout else 0 for e in rk]
        ax.barh(y + (k - 0.5) * 0.38, zs, 0.38, label=sch.replace("_", " "))
    ax.axvline(diagnosis.test["z_crit"], color="k", ls="--", lw=0.8, label="z_crit")
    ax.set_xscale("symlog", linthresh=3)
    ax.set_yticks(y, names)
    ax.invert_yaxis()
    ax.set(xlabel="held-out z (vs base)", title=f"which: round 1, verdict {diagnosis.verdict}")
    ax.legend(fontsize=8)


def _how_far_panel(ax, hf: dict) -> None:
    b = [hf["before"]["phases"][p]["gap"] for p in PHASES] + [hf["before"]["gap"]]
    a = [hf["after"]["phases"][p]["gap"] for p in PHASES] + [hf["after"]["gap"]]
    x = np.arange(len(b))
    ax.bar(x - 0.2, b, 0.4, label="base")
    ax.bar(x + 0.2, a, 0.4, label=" + ".join(hf["model"]))
    ax.set_xticks(x, [p.replace("_", " ") for p in PHASES] + ["all"])
    ax.set(
        ylabel="held-out gap (noise units)", title=f"how far: shrink {hf['shrink_fraction']:.0%}"
    )
    ax.legend(fontsize=8)


def figure(diagnosis: Diagnosis, path) -> None:
    """Four panels of ``diagnosis`` (in memory: the residual spectra are not in
    diagnosis.json): gap per phase (base, in-sample), residual spectrum against the noise
    floor, the candidates' held-out z, and the gap before/after the selected model."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(13, 9), constrained_layout=True)
    _phase_panel(axes[0, 0], diagnosis.where)
    _spectrum_panel(axes[0, 1], diagnosis.where)
    _ranking_panel(axes[1, 0], diagnosis)
    _how_far_panel(axes[1, 1], diagnosis.how_far)
    fig.savefig(path, dpi=110)
    plt.close(fig)
