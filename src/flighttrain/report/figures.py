"""The report's figures, each returned as PNG bytes (matplotlib, Agg); the page alone
encodes them (`flighttrain.report.format`)."""

from __future__ import annotations

import io

import numpy as np

from .serialize import SCENARIOS, THRESHOLD_DEG


def _png(fig) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return buf.getvalue()


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def data_figure(dataset) -> bytes:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4), constrained_layout=True)
    colours = {4: "C0", 10: "C1", 20: "C2"}
    for ax, susp in zip(axes, ("quad", "single")):
        runs = dataset.select(suspension=susp)
        for r in runs:
            ax.plot(
                r.t - r.motor_on_s,
                r.pitch_deg,
                lw=0.3,
                color=colours.get(int(r.advertised_rpm), "0.4"),
            )
        ax.set(
            title=f"{susp} rope: {len(runs)} runs (colour by rpm: 4, 10, 20)",
            xlabel="time after the noted motor-on (s)",
            ylabel="pitch (deg)",
        )
    return _png(fig)


def profile_figure(profiles: dict) -> bytes:
    plt = _plt()
    items = [(s, n, p) for s, d in profiles.items() for n, p in d.items()]
    fig, axes = plt.subplots(
        1, len(items), figsize=(4.2 * len(items), 3.6), constrained_layout=True, squeeze=False
    )
    for ax, (s, n, p) in zip(axes[0], items):
        g = np.asarray(p["grid"])
        ax.plot(g, p["delta_adjusted"], "o-", label="adjusted (HAC)")
        ax.plot(g, p["delta"], "s--", ms=3, lw=0.8, color="0.5", label="white noise")
        ax.axhline(p["threshold"], color="C3", lw=0.8, ls=":", label="90% threshold")
        for x in p["interval"]:
            ax.axvline(x, color="C0", lw=0.6)
        for x in p["laplace_interval"]:
            ax.axvline(x, color="C2", lw=0.6, ls="--")
        ax.set(
            xlabel=p["parameter"],
            ylabel="2 delta loss",
            title=f"{s}: {n}",
            ylim=(0, max(3 * p["threshold"], np.nanmax(p["delta_adjusted"]) * 1.05)),
        )
        ax.legend(fontsize=7)
    return _png(fig)


def prediction_figure(spb2: dict, structural: dict, rules) -> bytes:
    """Start and stop P-P with 90% intervals for every rule and structural variant."""
    plt = _plt()
    fig, axes = plt.subplots(
        1, 2, figsize=(13, 0.45 * (len(rules) + 12) + 1.5), constrained_layout=True, sharey=True
    )
    for ax, sc in zip(axes, SCENARIOS):
        labels, rows = [], []
        for r in rules:
            labels.append(f"calibrated (quad), {r}")
            rows.append(spb2[sc][r])
        for lab, s in structural[sc].items():
            labels.append(lab)
            rows.append(s)
        y = np.arange(len(rows))[::-1]
        for key, dy, c in (("start_pp_deg", 0.15, "C0"), ("stop_pp_deg", -0.15, "C1")):
            med = np.array([r[key]["median"] for r in rows])
            lo = np.array([r[key]["lo90"] for r in rows])
            hi = np.array([r[key]["hi90"] for r in rows])
            ax.errorbar(
                med,
                y + dy,
                xerr=[med - lo, hi - med],
                fmt="o",
                color=c,
                ms=4,
                capsize=2,
                label=key.replace("_pp_deg", " P-P"),
            )
        ax.axvline(THRESHOLD_DEG, color="C3", lw=1.2, label="0.1 deg requirement")
        ax.set_xscale("log")
        ax.set_yticks(y, labels, fontsize=7)
        ax.set(xlabel="pitch P-P (deg), median and 90% interval", title=f"SPB2 {sc}")
        ax.grid(axis="x", which="both", alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    return _png(fig)


def trajectory_figure(trajs: dict, t_on: float, t_off: float, title: str) -> bytes:
    plt = _plt()
    fig = plt.figure(figsize=(12, 9), constrained_layout=True)
    gs = fig.add_gridspec(3, 2)
    ax = fig.add_subplot(gs[0, :])
    for i, (rule, tr) in enumerate(trajs.items()):
        ax.plot(tr["t"], tr["pitch"], lw=0.5, color=f"C{i}", label=rule)
    ax.set(title=title, xlabel="time (s)", ylabel="payload pitch (deg)")
    ax.legend(fontsize=8)
    for col, (t0, name) in enumerate(((t_on, "motor on"), (t_off, "motor off"))):
        ax = fig.add_subplot(gs[1, col])
        for i, (rule, tr) in enumerate(trajs.items()):
            sel = (tr["tz"] >= t0 - 5) & (tr["tz"] <= t0 + 25)
            ax.plot(tr["tz"][sel], tr[f"pitch_zoom_{col}"][sel], lw=0.8, color=f"C{i}", label=rule)
        ax.axvline(t0, color="0.5", ls="--", lw=0.8)
        ax.set(title=f"zoom at {name} ({t0:g} s)", xlabel="time (s)", ylabel="pitch (deg)")
    ax = fig.add_subplot(gs[2, :])
    rule0, tr = next(iter(trajs.items()))
    for key, c in (("pitch", "C0"), ("roll", "C1"), ("yaw", "C2")):
        ax.plot(tr["t"], tr[key], lw=0.5, color=c, label=key)
    ax.set(title=f"pitch, roll and yaw ({rule0})", xlabel="time (s)", ylabel="angle (deg)")
    ax.legend(fontsize=8)
    return _png(fig)


def draws_figure(draws: dict, rules) -> bytes:
    plt = _plt()
    fig, axes = plt.subplots(1, 2 * len(SCENARIOS), figsize=(16, 3.4), constrained_layout=True)
    i = 0
    for sc in SCENARIOS:
        for key in ("start_pp_deg", "stop_pp_deg"):
            ax = axes[i]
            for j, r in enumerate(rules):
                ax.hist(draws[sc][r][key], bins=40, histtype="step", color=f"C{j}", label=r)
            ax.set(title=f"{sc}: {key.replace('_pp_deg', ' P-P')}", xlabel="deg", ylabel="draws")
            i += 1
    axes[0].legend(fontsize=7)
    return _png(fig)


def section51_plot(res, trends):
    """Section 5.1's sweep: start and stop P-P against the telescope's mass per speed,
    and against speed at 202.74 kg, with their linear fits (a matplotlib Figure)."""
    plt = _plt()
    masses = np.unique(res.params["telescope_mass"])
    speeds = np.unique(res.params["telescope_speed_deg_s"])
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2), constrained_layout=True)
    for ax, key in zip(axes[:2], ("start_pp_deg", "stop_pp_deg")):
        y = res.metrics[key].reshape(len(masses), len(speeds))
        for j, s in enumerate(speeds):
            fitl = trends["vs_mass"][key][f"{s:g}"]
            ax.plot(masses, y[:, j], "o", color=f"C{j}")
            ax.plot(
                masses,
                fitl["intercept"] + fitl["slope"] * masses,
                "-",
                color=f"C{j}",
                lw=0.8,
                label=f"{s:g} deg/s: R^2 = {fitl['r2']:.4f}",
            )
        ax.set(
            xlabel="telescope mass (kg)",
            ylabel=f"{key.replace('_pp_deg', '')} P-P (deg)",
            title=f"section 5.1: {key.replace('_pp_deg', '')} P-P vs mass",
        )
        ax.legend(fontsize=7)
    ax = axes[2]
    for key, c in (("start_pp_deg", "C0"), ("stop_pp_deg", "C1")):
        y = res.metrics[key].reshape(len(masses), len(speeds))
        i = int(np.argmin(np.abs(masses - 202.74)))
        fitl = trends["vs_speed"][key][f"{masses[i]:g}"]
        ax.plot(speeds, y[i], "o", color=c)
        ax.plot(
            speeds,
            fitl["intercept"] + fitl["slope"] * speeds,
            "-",
            color=c,
            lw=0.8,
            label=f"{key.replace('_pp_deg', '')}: R^2 = {fitl['r2']:.4f}",
        )
    ax.set(
        xlabel="motor speed (deg/s, before the 1:100 gear)",
        ylabel="P-P (deg)",
        title="202.74 kg telescope vs speed",
    )
    ax.legend(fontsize=7)
    return fig


def section51_figure(res, trends) -> bytes:
    """`section51_plot` as PNG bytes (the page's figure)."""
    return _png(section51_plot(res, trends))


def k_sweep_figure(rows: dict, rule_k: dict) -> bytes:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4), constrained_layout=True)
    for ax, sc in zip(axes, SCENARIOS):
        r = rows[sc]
        ax.plot(r["rayleigh_k"], r["start_pp_deg"], "-", label="start P-P")
        ax.plot(r["rayleigh_k"], r["stop_pp_deg"], "-", label="stop P-P")
        ax.plot(r["rayleigh_k"], r["max_abs_pitch_deg"], "--", label="max |pitch|")
        for j, (rule, k) in enumerate(rule_k.items()):
            ax.axvline(k, color=f"C{j + 3}", lw=0.8, ls=":", label=f"{rule} (k = {k:.3g})")
        ax.set(
            xscale="log",
            xlabel="SPB2 Rayleigh k (N m s)",
            ylabel="deg",
            title=f"SPB2 {sc}: sensitivity to k (calibrated torque factor)",
        )
        ax.legend(fontsize=7)
    return _png(fig)


def _nominal_trajectories(target, scenarios, transfers, dt_full=0.1, dt_zoom=0.01):
    """Pitch/roll/yaw (deg) at the calibrated values, per scenario and rule (linear)."""
    import jax
    import jax.numpy as jnp

    from ..linear import linear_response

    @jax.jit
    def angles(system, scenario, ts):
        q, _ = linear_response(system, scenario, ts)
        return q

    out = {}
    for sc_name, sc in scenarios.items():
        scaled = {r: sc.scale_torque(tr.torque_factor) for r, tr in transfers.items()}
        t_end = float(sc.t_end)
        t = np.arange(0.0, t_end, dt_full)
        t_on, t_off = float(sc.t_on[0]), float(sc.motor_off[-1])
        tz = np.concatenate(
            [np.arange(t_on - 5, t_on + 25, dt_zoom), np.arange(t_off - 5, t_off + 25, dt_zoom)]
        )
        n_z = len(tz) // 2
        out[sc_name] = {}
        for r, tr in transfers.items():
            s = tr.system
            q = np.rad2deg(np.asarray(angles(s, scaled[r], jnp.asarray(t))))
            qz = np.rad2deg(np.asarray(angles(s, scaled[r], jnp.asarray(tz))))
            p = s.pitch_index
            out[sc_name][r] = dict(
                t=t,
                pitch=q[:, p],
                roll=q[:, s.roll_index],
                yaw=q[:, s.yaw_index] if s.yaw_index is not None else 0 * t,
                tz=tz,
                pitch_zoom_0=np.where(np.arange(len(tz)) < n_z, qz[:, p], np.nan),
                pitch_zoom_1=np.where(np.arange(len(tz)) >= n_z, qz[:, p], np.nan),
            )
    return out


def report_figures(dataset, fitted, profiles: dict, pred, stages,
             figures: dict) -> None:
    """The data, fit, profile, trajectory and draw figures, added to ``figures`` (each
    timed as stage ``figures``): `fitted` a `pipeline.FitOutcome`, `pred` a
    `pipeline.SPB2Prediction`."""
    from ..plots import fit_overview_figure, fit_run_figure

    result = fitted.result
    figures["data"] = stages.run("figures", data_figure, dataset)
    figures["fit_overview"] = stages.run("figures", lambda: _png(
        fit_overview_figure(result.runs, fitted.pp_rows, result.parameters)))
    preds = result.predictions()
    for s in fitted.suspensions:
        b = result.batches[s]
        first = min(r.trial for r in b.runs)
        for i, run in enumerate(b.runs):
            if run.trial != first:
                continue
            figures[f"fit_{run.run_id}"] = stages.run("figures", lambda: _png(
                fit_run_figure(b.t[i], b.y[i], preds[s][i], b.mask[i], run.run_id,
                               run.motor_on_s, run.motor_off_s, float(b.sigma[i]))))
    if profiles:
        figures["profile"] = stages.run("figures", profile_figure, profiles)
    trajs = stages.run("figures", _nominal_trajectories, pred.target, pred.scenarios,
                       pred.transfers)
    for sc_name, sc in pred.scenarios.items():
        figures[f"trajectory_{sc_name}"] = stages.run(
            "figures", trajectory_figure, trajs[sc_name], float(sc.t_on[0]),
            float(sc.motor_off[-1]),
            f"SPB2 {sc_name}: payload pitch at the calibrated values, by transfer rule")
    figures["draws"] = stages.run("figures", draws_figure, pred.main.draws, pred.rules)
