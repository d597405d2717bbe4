"""Independent replay of the rig's design CSVs: scipy, not flighttrain.

The quad-rope rig driven by a pure pitch torque moves in its pitch plane: a rigid
pendulum about the pulley, (I_yy + m L^2) th'' = tau_y(t) - m g L sin(th) - k th'
(I_yy 19.666 kg m^2, m 51 kg, L 4.11 m, g 9.8, k 9 N m s: src/flighttrain/systems/quad.toml).
Each CSV's torque is interpolated linearly between its rows (a row repeated at one time is
a step), integrated with scipy's DOP853 segment by segment, and the ring-down P-P (one
damped period after each ramp, 401 samples, as design.json) compared with design.json.

Usage: python experiments/design_replay_check.py RUN_DIR   (a quad `flighttrain design` run)
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.integrate import solve_ivp

I_YY, M, L, G, K = 19.666, 51.0, 4.11, 9.8, 9.0


def replay(csv: Path, windows: list[tuple[float, float]]) -> list[float]:
    df = pd.read_csv(csv)
    t, tau = df["time_s"].to_numpy(), df["torque_y_nm"].to_numpy()
    inertia = I_YY + M * L**2
    y = np.zeros(2)
    samples = {i: np.linspace(a, a + w, 401) for i, (a, w) in enumerate(windows)}
    all_t = np.sort(np.concatenate(list(samples.values())))
    out = np.full(all_t.shape, np.nan)
    for i in range(len(t) - 1):
        t0, t1 = t[i], t[i + 1]
        if t1 <= t0:
            continue
        slope = (tau[i + 1] - tau[i]) / (t1 - t0)

        def rhs(s, x, t0=t0, tau0=tau[i], slope=slope):
            torque = tau0 + slope * (s - t0)
            return [x[1], (torque - M * G * L * np.sin(x[0]) - K * x[1]) / inertia]

        sel = (all_t >= t0) & (all_t <= t1)
        sol = solve_ivp(rhs, (t0, t1), y, method="DOP853", rtol=1e-12, atol=1e-18,
                        dense_output=bool(sel.any()))
        if sel.any():
            out[sel] = sol.sol(all_t[sel])[0]
        y = sol.y[:, -1]
    pps = []
    for (a, w) in windows:
        v = np.interp(np.linspace(a, a + w, 401), all_t, out)
        pps.append(float(np.degrees(v.max() - v.min())))
    return pps


def main(run: Path) -> None:
    d = json.loads((run / "design.json").read_text())
    period = d["modes"]["dominant_period_s"]
    t_on = d["move"]["t_on_s"]
    for name, p in d["profiles"].items():
        csv = run / ("profile.csv" if name == "designed" else f"baseline_{name}.csv")
        df = pd.read_csv(csv, usecols=["time_s", "telescope_rate_deg_s"])
        rate = df["telescope_rate_deg_s"].to_numpy()
        tt = df["time_s"].to_numpy()
        moving = tt[rate > 1e-9 * rate.max()]
        start_end = tt[np.argmax(rate >= rate.max() * (1 - 1e-12))]
        stop_end = moving[-1] if len(moving) else t_on
        stop_end = tt[np.searchsorted(tt, stop_end, side="right")] if stop_end < tt[-1] else stop_end
        got = replay(csv, [(start_end, period), (stop_end, period)])
        want = (p["nominal_start_pp_deg"], p["nominal_stop_pp_deg"])
        rel = [abs(g - w) / w for g, w in zip(got, want)]
        print(f"{name:10s} scipy start {got[0]:.6g} stop {got[1]:.6g} deg | design.json "
              f"{want[0]:.6g} {want[1]:.6g} | rel diff {rel[0]:.2g} {rel[1]:.2g}")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
