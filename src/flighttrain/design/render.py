"""design.png (profiles and pitch responses side by side, robustness, Pareto front) and the
report's HTML section of a design result."""

from __future__ import annotations

import base64
import html
import io
import math
from pathlib import Path

import numpy as np

from ..plots import plt, save_figure
from .pipeline import DesignRun
from .result import DesignResult

COLORS = dict(designed="C3", trapezoid="k", zv="C0", zvd="C1", ei="C2", scurve="C4")


def _phase_panels(run: DesignRun, axes, which: int):
    """Torque (pitch axis, N m) and pitch (deg) around the start (0) or stop (1) ramp."""
    ax_tau, ax_pitch = axes
    period = run.result.modes["dominant_period_s"]
    span = max(float(p.start.duration_s) for p in run.profiles) + 3 * period
    for prof, resp in zip(run.profiles, run.responses):
        times = [float(x) for x in prof.times()]
        t0 = times[0] if which == 0 else times[2]
        tt = np.linspace(t0 - 0.05 * span, t0 + span, 1500)
        _, _, alpha = prof.kinematics(tt)
        tau = np.asarray(alpha) * prof.move.inertia_col[1]
        c = COLORS.get(prof.name, None)
        lw = 1.8 if prof.name == "designed" else 0.9
        ax_tau.plot(tt - t0, tau, color=c, lw=lw, label=prof.name)
        sel = (resp.t >= t0 - 0.05 * span) & (resp.t <= t0 + span)
        ax_pitch.plot(resp.t[sel] - t0, np.degrees(resp.pitch_rad[sel]), color=c, lw=lw,
                      label=prof.name)
    name = "start" if which == 0 else "stop"
    ax_tau.set(xlabel=f"time since {name} ramp begins (s)", ylabel="pitch torque (N m)",
               title=f"{name} ramp: torque on the payload (body y)")
    ax_pitch.set(xlabel=f"time since {name} ramp begins (s)", ylabel="payload pitch (deg)",
                 title=f"{name}: payload pitch (nonlinear solve)")
    ax_tau.legend(fontsize=7)


def design_figure(run: DesignRun):
    """The figure of a design run (matplotlib Figure)."""
    res = run.result
    fig, axes = plt.subplots(3, 2, figsize=(12, 11), constrained_layout=True)
    _phase_panels(run, axes[0], 0)
    _phase_panels(run, axes[1], 1)
    ax = axes[2, 0]
    for name, curve in run.robustness.items():
        ax.semilogy(run.scales, np.maximum(curve, 1e-16), color=COLORS.get(name), label=name,
                    lw=1.8 if name == "designed" else 0.9)
    s = (res.spread or {}).get("freq_spread", 0.2)
    ax.axvspan(1 - s, 1 + s, color="0.9", zorder=0)
    ax.set(xlabel="pitch-mode frequency / nominal (through g)",
           ylabel="worst ring-down P-P (deg)", title="robustness (linear, nominal k)")
    ax.legend(fontsize=7)
    ax = axes[2, 1]
    if res.pareto:
        x = [p.extra_s for p in res.pareto]
        y = [p.worst_pp_deg for p in res.pareto]
        ax.semilogy(x, y, "o-", color="C3")
        for p in res.pareto:
            if p.one_period:
                ax.semilogy([p.extra_s], [p.worst_pp_deg], "*", ms=16, color="C1",
                            label="one extra period")
        ax.axvline(res.max_extra_s, color="0.5", ls="--", label="time budget")
        ax.set(xlabel="extra move time (s)", ylabel="worst-case ring-down P-P (deg)",
               title="Pareto front (robust designs, worst over the spread)")
        ax.legend(fontsize=7)
    else:
        names = [p.name for p in res.profiles]
        vals = [max(p.nominal_start_pp_deg, p.nominal_stop_pp_deg, 1e-16) for p in res.profiles]
        ax.bar(names, vals, color=[COLORS.get(n) for n in names])
        ax.set_yscale("log")
        ax.set(ylabel="worst of start/stop ring-down P-P (deg)", title="nominal (nonlinear)")
    kind = f"robust, {res.spread['draws']} draws" if res.spread else "nominal"
    fig.suptitle(f"{res.system} / {res.scenario}: move design ({kind})")
    return fig


def write_design_figure(run: DesignRun, path: Path) -> Path:
    return save_figure(design_figure(run), path)


def _g(x) -> str:
    if x is None:
        return "-"
    if isinstance(x, float) and (math.isinf(x) or x > 1e6):
        return f"{x:.2e}"
    return f"{x:.3g}"


def report_section(result: DesignResult, figure_png: bytes | None = None) -> str:
    """The report's section on a design run, as an HTML fragment (a ``<section>``): what
    was designed, the table of every profile, the targets, and the figure if given."""
    e = html.escape
    rows = []
    for p in result.profiles:
        rows.append(
            "<tr>" + "".join(f"<td>{c}</td>" for c in (
                e(p.name), _g(p.duration_s), _g(p.extra_s), _g(p.peak_torque_nm),
                _g(p.nominal_start_pp_deg), _g(p.nominal_stop_pp_deg),
                _g(p.spread_start_pp_deg), _g(p.spread_stop_pp_deg),
                _g(p.ratio_start), _g(p.ratio_stop), _g(p.spread_min_pointwise_ratio),
            )) + "</tr>"
        )
    head = ("profile", "duration (s)", "extra (s)", "peak torque (N m)", "start P-P (deg)",
            "stop P-P (deg)", "start P-P spread (deg)", "stop P-P spread (deg)",
            "ratio start", "ratio stop", "min ratio spread")
    t = result.targets
    lines = [f"nominal: the designed profile's ring-down P-P is {t['nominal_ratio']:.3g}x below "
             f"the trapezoid's (target {t['nominal_target']:g}x, "
             f"{'met' if t['nominal_met'] else 'not met'}) with {t['extra_s']:.3g} s of "
             f"extra time (budget {t['budget_s']:.3g} s)"]
    if "robust_met" in t:
        lines.append(f"robust: worst case over the spread {t['spread_ratio']:.3g}x below the "
                     f"trapezoid's worst, at least {t['spread_min_pointwise_ratio']:.3g}x at "
                     f"every grid point (target {t['robust_target']:g}x, "
                     f"{'met' if t['robust_met'] else 'not met'})")
    img = ""
    if figure_png:
        img = ('<img alt="move design" src="data:image/png;base64,'
               + base64.b64encode(figure_png).decode() + '">')
    return (
        f'<section id="design-{e(result.system)}-{e(result.scenario)}">'
        f"<h2>Move design: {e(result.system)} / {e(result.scenario)}</h2>"
        f"<p>Telescope slew profiles designed by gradient through the exact linear engine and "
        f"checked with the nonlinear solve. P-P: {e(result.definitions['start_pp_deg'])}; "
        f"spread: {e(result.definitions['spread'])}.</p>"
        + "".join(f"<p>{e(x)}</p>" for x in lines)
        + "<table><thead><tr>" + "".join(f"<th>{e(h)}</th>" for h in head)
        + "</tr></thead><tbody>" + "".join(rows) + "</tbody></table>" + img + "</section>"
    )


def figure_png_bytes(run: DesignRun) -> bytes:
    buf = io.BytesIO()
    fig = design_figure(run)
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return buf.getvalue()


def write_outputs(run: DesignRun, out: Path) -> list[Path]:
    """``profile.csv`` (designed), ``baseline_<name>.csv``, ``design.json``, ``design.png``
    into the existing folder ``out``; each file written under a temporary name, then renamed."""
    from ..outputs import write_json
    from .result import write_profile_csv

    paths = []
    for prof in run.profiles:
        name = "profile.csv" if prof.name == "designed" else f"baseline_{prof.name}.csv"
        paths.append(write_profile_csv(Path(out) / name, prof))
    paths.append(write_json(Path(out) / "design.json", run.result.to_json()))
    paths.append(write_design_figure(run, Path(out) / "design.png"))
    return paths
