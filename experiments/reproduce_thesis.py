#!/usr/bin/env python
"""Reproduce the thesis's simulated peak-to-peak tables (4.6, 4.8, 5.4).

Run from the repository root::

    python experiments/reproduce_thesis.py [--thesis-dir /work/shared/thesis]

Prints a markdown report and writes it to ``experiments/results/reproduce_thesis.md``.

What it does
------------
* Every number in the report's tables comes from the **nonlinear** solve
  (`flighttrain.simulate.simulate`); the exact linear response
  (`flighttrain.linear.linear_response`, closed form) is used only to explore: the
  inertia fit, and the scans of the motor-off phase. The largest linear/nonlinear
  difference over all verified runs is printed in the report.
* P-P definitions (all max - min of the payload pitch, deg, in a window starting at the
  event: motor-on for start peaks, the start of the deceleration torque for stop peaks):
  ``1P`` one damped period of the dominant pitch mode (the package's
  `start_stop_pp_deg`), ``2P`` two periods, ``2|max|`` twice the largest |pitch| in
  one period; longer fixed windows for the start-peak definition study.
* Stop peaks depend on the phase of the motion at the deceleration. The scan moves the
  deceleration by delta in [-T/2, T/2] (T the dominant period; the motor-on time is kept)
  and reports the envelope: its minimum (deceleration against the residual swing) and
  maximum (the "additive" worst case), and the delta nearest 0 that reproduces the
  thesis's value.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import sys
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import flighttrain as ft
from flighttrain.linear import dominant_pitch_period, linear_response
from flighttrain.simulate import simulate
from flighttrain.torque import smallscale_scenario, spb2_scenario

T_START = time.time()
REPO = Path(__file__).resolve().parents[1]
OUT_MD = REPO / "experiments" / "results" / "reproduce_thesis.md"

# Thesis values, used if the CSVs are not found (and checked against them if they are).
# Tables 4.6 / 4.8: (suspension, rpm, peak) -> (sim_deg, measured_deg, measured_err_deg)
SMALL = {
    ("quad", 20, "start"): (0.044, 0.020, 0.008),
    ("quad", 10, "start"): (0.022, 0.016, 0.009),
    ("quad", 4, "start"): (0.008, 0.006, 0.009),
    ("quad", 20, "stop"): (0.079, 0.021, 0.008),
    ("quad", 10, "stop"): (0.022, 0.016, 0.010),
    ("quad", 4, "stop"): (0.015, 0.007, 0.009),
    ("single", 20, "start"): (0.565, 0.399, 0.066),
    ("single", 10, "start"): (0.277, 0.194, 0.029),
    ("single", 4, "start"): (0.108, 0.072, 0.032),
    ("single", 20, "stop"): (0.507, 0.178, 0.032),
    ("single", 10, "stop"): (0.259, 0.132, 0.034),
    ("single", 4, "stop"): (0.109, 0.047, 0.029),
}
# Table 5.4: (scenario, peak) -> sim_deg
SPB2 = {("pm6", "start"): 0.004, ("pm6", "stop"): 0.008, ("p6m90", "start"): 0.004, ("p6m90", "stop"): 0.005}
RPMS = (20, 10, 4)

K = 2401  # samples per 2P window (the 1P window is its first half, 1201 samples)
N_SCAN = 121  # deceleration shifts in [-T/2, T/2]


def stage(name: str) -> None:
    """Progress on stderr: wall and CPU seconds so far."""
    print(f"[{time.time() - T_START:6.1f} s wall, {time.process_time():6.1f} s cpu] {name}", file=sys.stderr, flush=True)


def read_thesis_tables(thesis_dir: Path) -> str:
    """Check the embedded thesis values against the CSVs; returns a provenance line."""
    mp, sp = thesis_dir / "measured_pp.csv", thesis_dir / "spb2_results.csv"
    if not (mp.exists() and sp.exists()):
        return f"thesis CSVs not found under {thesis_dir}; embedded copies of Tables 4.6/4.8/5.4 used"
    rows = [r for r in csv.DictReader(line for line in mp.open() if not line.startswith("#"))]
    for r in rows:
        key = (r["suspension"], int(r["advertised_rpm"]), r["peak"])
        got = (float(r["sim_deg"]), float(r["measured_deg"]), float(r["measured_err_deg"]))
        if SMALL.get(key) != got:
            raise SystemExit(f"{mp}: row {key} = {got} differs from the embedded {SMALL.get(key)}")
    rows = [r for r in csv.DictReader(line for line in sp.open() if not line.startswith("#"))]
    for r in rows:
        key = (r["scenario"], r["peak"])
        if SPB2.get(key) != float(r["sim_deg"]):
            raise SystemExit(f"{sp}: row {key} differs from the embedded {SPB2.get(key)}")
    return f"thesis values read from {mp} and {sp}"


# ----------------------------------------------------------------------------- helpers


def strong(tree):
    """Every array leaf as a strongly typed float64 array: a weak-typed leaf (from a Python float)
    changes the jitted functions' signature and would trigger a recompile."""
    return jax.tree_util.tree_map(lambda x: jnp.asarray(np.asarray(x, dtype=float)), tree)


def common(sc):
    """Same static name and leaf types for every scenario, so the jitted solves compile once
    per system and mode."""
    return strong(dataclasses.replace(sc, name="run"))


def decel_start(sc) -> float:
    return float(sc.edges()[3])  # single move: 0, on, accel end, constant end (= decel start), ...


def shift_decel(sc, d: float):
    """Deceleration (and the recorded motor-off) ``d`` s later; motor-on unchanged."""
    return eqx.tree_at(
        lambda s: (s.constant_s, s.motor_off, s.t_end),
        sc,
        (sc.constant_s + d, sc.motor_off + d, sc.t_end + d),
    )


def window_ts(sc, T: float) -> np.ndarray:
    """2P windows after motor-on and after the deceleration start, concatenated."""
    frac = np.linspace(0.0, 1.0, K)
    on = float(sc.t_on[0])
    return np.concatenate([on + 2 * T * frac, decel_start(sc) + 2 * T * frac])


def metrics(pitch_deg: np.ndarray) -> dict:
    p = np.asarray(pitch_deg)
    half = K // 2 + 1
    out = {}
    for label, w in (("start", p[:K]), ("stop", p[K:])):
        out[f"{label}_1P"] = float(np.ptp(w[:half]))
        out[f"{label}_2P"] = float(np.ptp(w))
        out[f"{label}_A2"] = float(2 * np.max(np.abs(w[:half])))
    return out


@eqx.filter_jit
def _lin_pitch(system, sc, ts, mode):
    q, _ = linear_response(system, sc, ts, mode=mode)
    return jnp.rad2deg(q[:, system.pitch_index])


_period_jit = eqx.filter_jit(dominant_pitch_period)


def period(system, mode) -> float:
    """Damped period (s) of the dominant pitch mode."""
    return float(_period_jit(system, mode))


def lin_case(system, sc, mode) -> dict:
    T = period(system, mode)
    return metrics(_lin_pitch(system, common(sc), jnp.asarray(window_ts(sc, T)), mode))


VERIFY: list[tuple[float, str]] = []  # relative linear/nonlinear differences of every nonlinear run
N_NONLINEAR = [0]


def nl_case(system, sc, mode) -> dict:
    """Nonlinear solve, P-P metrics on the windows; also records the linear difference."""
    T = period(system, mode)
    ts = window_ts(sc, T)
    traj = simulate(system, common(sc), mode=mode, ts=ts)
    N_NONLINEAR[0] += 1
    out = metrics(traj.pitch_deg)
    lin = lin_case(system, sc, mode)
    VERIFY.extend((abs(out[k] - lin[k]) / out[k], f"{system.name}/{mode}/{k}") for k in ("start_2P", "stop_2P"))
    return out


@eqx.filter_jit
def _scan(system, sc, ds, T, mode):
    frac = jnp.linspace(0.0, 1.0, K)

    def one(d):
        shifted = shift_decel(sc, d)
        ts = shifted.edges()[3] + 2 * T * frac
        q, _ = linear_response(system, shifted, ts, mode=mode)
        return jnp.ptp(jnp.rad2deg(q[:, system.pitch_index]))

    return jax.vmap(one)(ds)


def scan_stop(system, sc, mode, half_width=0.5):
    """Stop P-P (2P, linear closed form) over deceleration shifts in [-h T, h T]."""
    T = period(system, mode)
    n = N_SCAN if half_width <= 0.5 else 2 * N_SCAN - 1
    ds = np.linspace(-half_width * T, half_width * T, n)
    vals = np.asarray(_scan(system, common(sc), jnp.asarray(ds), jnp.asarray(T), mode))
    return ds, vals


def crossings(ds, vals, target):
    out = []
    for i in range(len(ds) - 1):
        a, b = vals[i] - target, vals[i + 1] - target
        if a == 0 or a * b < 0:
            out.append(ds[i] + (ds[i + 1] - ds[i]) * a / (a - b))
    return out


def bisect(f, lo, hi, tol=1e-4):
    """Root of ``f`` in [lo, hi] (sign change required): Illinois regula falsi."""
    flo, fhi = f(lo), f(hi)
    if flo * fhi > 0:
        raise SystemExit(f"no root in [{lo}, {hi}]")
    side = 0
    x = lo
    for _ in range(60):
        x = (lo * fhi - hi * flo) / (fhi - flo)
        fx = f(x)
        if abs(fx) < 1e-7 or hi - lo < tol:
            break
        if fx * fhi > 0:
            hi, fhi = x, fx
            if side == -1:
                flo /= 2
            side = -1
        else:
            lo, flo = x, fx
            if side == 1:
                fhi /= 2
            side = 1
    return x


def with_iyy(system, iyy):
    inertia = np.asarray(system.inertia_com).copy()
    inertia[1, 1] = iyy
    return strong(system.replace(inertia_com=inertia))


def match(ours, thesis):
    """'match' if ours rounds to the thesis's 3-decimal value, 'near' within 1.5 in the last digit."""
    d = abs(ours - thesis)
    if d <= 0.0005 + 1e-12:
        return "match"
    if d <= 0.0015:
        return "near"
    return "no"


def f4(x):
    return f"{x:.4f}"


# ----------------------------------------------------------------------------- the study


@dataclasses.dataclass(frozen=True)
class Systems:
    """The study's systems (strongly typed) and scenarios: the small-scale rig's Table 4.3
    and Listing A.3 timings per rpm, SPB2's scenarios with 60 s of free motion, and the
    single rope's box-estimate I_yy (kg m^2)."""

    quad: object
    single: object
    spb2: object
    iyy0: float
    sc_small: dict
    sc_list: dict
    sc_spb2: dict


def load_systems() -> Systems:
    """The systems and scenarios of the study."""
    quad = strong(ft.load_system("quad"))
    single = strong(ft.load_system("single"))
    spb2 = strong(ft.load_system("spb2"))
    iyy0 = float(single.inertia_com[1, 1])
    sc_small = {rpm: smallscale_scenario(rpm) for rpm in RPMS}
    sc_list = {rpm: smallscale_scenario(rpm, decel="listing") for rpm in RPMS}
    sc_spb2 = {n: spb2_scenario(n, free_s=60.0) for n in ("pm6", "p6m90")}
    return Systems(quad, single, spb2, iyy0, sc_small, sc_list, sc_spb2)


# --- 1. start-peak P-P definition study (linear, closed form) -------------------------


def start_windows(system, sc, mode):
    """Start P-P (*linear*) over windows of 1P, 2P, 10 s, 20 s and up to the deceleration
    (NaN where longer than that), and 2|max| over 1P."""
    T = period(system, mode)
    on = float(sc.t_on[0])
    span = decel_start(sc) - on
    ts = on + np.linspace(0.0, span, 40001)
    p = np.asarray(_lin_pitch(system, common(sc), jnp.asarray(ts), mode))
    rel = ts - on
    res = {}
    for label, w in (("1P", T), ("2P", 2 * T), ("10 s", 10.0), ("20 s", 20.0), ("to decel", span)):
        res[label] = float(np.ptp(p[rel <= w])) if w <= span + 1e-9 else float("nan")
    res["2\\|max\\| (1P)"] = float(2 * np.max(np.abs(p[rel <= T])))
    return res

def start_def(system, sc, mode, label):
    """The start P-P (*linear*) under definition ``label`` (1P, 2P, A2 or a window of
    `start_windows`)."""
    if label == "A2":
        return lin_case(system, sc, mode)["start_A2"]
    if label in ("1P", "2P"):
        return lin_case(system, sc, mode)[f"start_{label}"]
    return start_windows(system, sc, mode)[label]


@dataclasses.dataclass(frozen=True)
class InertiaFit:
    """The single rope's I_yy (kg m^2) that reproduces the 20 rpm start peak (0.565) under
    each P-P definition (``fits``: 1P, 2P, A2), the 2P value's rounding range
    ``[iyy_lo, iyy_hi]`` and the single rope with the 2P value (``single_fit``)."""

    fits: dict
    iyy_lo: float
    iyy_hi: float
    single_fit: object

    @property
    def iyy_fit(self) -> float:
        """The 2P definition's I_yy (the one the study uses)."""
        return self.fits["2P"]


def fit_inertia(sy: Systems) -> InertiaFit:
    """The inertia fit (linear): bisection of I_yy per definition."""
    single, sc_small = sy.single, sy.sc_small
    target = SMALL[("single", 20, "start")][0]
    fits = {}
    for label in ("1P", "2P", "A2"):  # the 10 s window gives the 2P value (table below)
        g = lambda iyy, label=label: start_def(with_iyy(single, iyy), sc_small[20], "thesis", label) - target  # noqa: E731
        fits[label] = bisect(g, 5.0, 60.0)
    iyy_fit = fits["2P"]
    g2 = lambda iyy, t: start_def(with_iyy(single, iyy), sc_small[20], "thesis", "2P") - t  # noqa: E731
    iyy_lo = bisect(lambda i: g2(i, target + 0.0005), 10.0, 30.0)
    iyy_hi = bisect(lambda i: g2(i, target - 0.0005), 10.0, 30.0)
    single_fit = with_iyy(single, iyy_fit)
    return InertiaFit(fits, iyy_lo, iyy_hi, single_fit)


def definition_table(sy: Systems, fit: InertiaFit) -> list:
    """Section 2's rows: the start P-P of each window (`start_windows`) per case."""
    quad, single, spb2, iyy0, sc_small, sc_spb2 = (sy.quad, sy.single, sy.spb2, sy.iyy0,
                                                   sy.sc_small, sy.sc_spb2)
    iyy_fit, single_fit = fit.iyy_fit, fit.single_fit
    def_rows = [
        ("quad 20 rpm start (Table 4.6: 0.044)", quad, sc_small[20]),
        (f"single 20 rpm start, I_yy = {iyy0:.2f} (Table 4.8: 0.565)", single, sc_small[20]),
        (f"single 20 rpm start, I_yy = {iyy_fit:.2f} (Table 4.8: 0.565)", single_fit, sc_small[20]),
        ("SPB2 start (Table 5.4: 0.004)", spb2, sc_spb2["pm6"]),
    ]
    return [(name, start_windows(s, sc, "thesis")) for name, s, sc in def_rows]


# --- 2. nonlinear runs for the main table ---------------------------------------------


def nonlinear_runs(sy: Systems, fit: InertiaFit) -> dict:
    """The nonlinear solves of the main table: ``{(case, rpm or scenario, mode): metrics}``."""
    quad, single, spb2, sc_small, sc_list, sc_spb2 = (sy.quad, sy.single, sy.spb2, sy.sc_small,
                                                      sy.sc_list, sy.sc_spb2)
    single_fit = fit.single_fit
    nl = {}
    for rpm in RPMS:
        nl["quad", rpm, "thesis"] = nl_case(quad, sc_small[rpm], "thesis")
        nl["quad", rpm, "exact"] = nl_case(quad, sc_small[rpm], "exact")
        nl["quad", rpm, "listing"] = nl_case(quad, sc_list[rpm], "thesis")
        nl["single", rpm, "thesis"] = nl_case(single, sc_small[rpm], "thesis")
        nl["single", rpm, "exact"] = nl_case(single, sc_small[rpm], "exact")
        nl["singlefit", rpm, "thesis"] = nl_case(single_fit, sc_small[rpm], "thesis")
        nl["singlefit", rpm, "listing"] = nl_case(single_fit, sc_list[rpm], "thesis")
    for n, sc in sc_spb2.items():
        nl["spb2", n, "thesis"] = nl_case(spb2, sc, "thesis")
        nl["spb2", n, "exact"] = nl_case(spb2, sc, "exact")
    return nl


# --- 3. stop-phase scans (linear), the extremes verified nonlinear --------------------


def phase_case(phase, key, system, sc, mode, thesis_value, listing_value=None, verify=True, extra=None):
    """Phase scan (linear) into ``phase[key]``; the additive maximum re-solved nonlinearly
    when ``verify``."""
    ds, vals = scan_stop(system, sc, mode)
    i_max, i_min = int(np.argmax(vals)), int(np.argmin(vals))
    vmax = nl_case(system, shift_decel(sc, ds[i_max]), mode)["stop_2P"] if verify else float(vals[i_max])
    cross = crossings(ds, vals, thesis_value) if thesis_value is not None else []
    d_star = min(cross, key=abs) if cross else None
    phase[key] = dict(T=period(system, mode), d_max=ds[i_max], vmax=vmax, d_min=ds[i_min],
                      vmin=float(vals[i_min]), d_star=d_star, listing=listing_value, **(extra or {}))
    if key[0] == "single":
        # the single rope's second pitch mode (~4.0 s) needs a full dominant period either side
        dw, vw = scan_stop(system, sc, mode, half_width=1.0)
        phase[key].update(vmax_wide=float(vw.max()), d_max_wide=float(dw[np.argmax(vw)]),
                          vmin_wide=float(vw.min()))


def phase_scans(sy: Systems, fit: InertiaFit, nl: dict) -> dict:
    """The stop-phase scans of every case: ``{case key: envelope and its deltas}``."""
    quad, spb2, sc_small, sc_spb2 = sy.quad, sy.spb2, sy.sc_small, sy.sc_spb2
    single_fit = fit.single_fit
    phase = {}
    for rpm in RPMS:
        phase_case(phase, ("quad", rpm), quad, sc_small[rpm], "thesis",
                   SMALL["quad", rpm, "stop"][0], nl["quad", rpm, "listing"]["stop_2P"])
        phase_case(phase, ("single", rpm), single_fit, sc_small[rpm], "thesis", SMALL["single", rpm, "stop"][0],
                   nl["singlefit", rpm, "listing"]["stop_2P"])
    spb2_k3 = strong(spb2.replace(rayleigh_k=3.0))
    for n, sc in sc_spb2.items():
        phase_case(phase, ("spb2", n), spb2, sc, "thesis", SPB2[n, "stop"])
        phase_case(phase, ("spb2exact", n), spb2, sc, "exact", None)
        # Listing A.3's k = 3 (linear closed form only)
        phase_case(phase, ("spb2k3", n), spb2_k3, sc, "thesis", SPB2[n, "stop"], verify=False,
                   extra=dict(nominal=lin_case(spb2_k3, sc, "thesis")["stop_2P"]))
        phase_case(phase, ("spb2exactk3", n), spb2_k3, sc, "exact", None, verify=False,
                   extra=dict(nominal=lin_case(spb2_k3, sc, "exact")))
        # the tables' rounded constant-velocity times (666 s, 5333 s) instead of 666.67 / 5333.33
        d_tab = {"pm6": -0.67, "p6m90": -0.33}[n]
        phase["spb2", n]["table_rounded"] = lin_case(spb2, shift_decel(sc, d_tab), "thesis")["stop_2P"]
    return phase


def axis_torque_start(sy: Systems) -> float:
    """SPB2 torque-mapping decomposition: listing order -> torque on the pitch axis -> exact
    energy; the pm6 start P-P (1P, *linear*) with the torque on the pitch axis."""
    spb2_axis = dataclasses.replace(sy.spb2, thesis_torque_order="axis")
    return lin_case(spb2_axis, sy.sc_spb2["pm6"], "thesis")["start_1P"]  # linear


@dataclasses.dataclass(frozen=True)
class Study:
    """Every number the report shows: the steps' results."""

    provenance: str
    sy: Systems
    fit: InertiaFit
    def_table: list
    nl: dict
    phase: dict
    spb2_axis_start: float


# ----------------------------------------------------------------------------- report


def write_intro(w, st: Study) -> None:
    """The title, the provenance, the P-P definitions and the timings."""
    quad, single, spb2, iyy0 = st.sy.quad, st.sy.single, st.sy.spb2, st.sy.iyy0
    provenance, single_fit, iyy_fit = st.provenance, st.fit.single_fit, st.fit.iyy_fit
    w("# Reproducing the thesis's simulated peak-to-peak pitch (Tables 4.6, 4.8, 5.4)")
    w("")
    w("Generated by `python experiments/reproduce_thesis.py`. All values are payload pitch "
      "peak-to-peak in degrees from the **nonlinear** solve (`flighttrain.simulate.simulate`, Dopri8, "
      "rtol 1e-10) unless marked *linear*: the exact linear closed form (`flighttrain.linear`) was used to "
      "explore (inertia fit, P-P definitions, phase scans; the scans' maxima are re-solved nonlinearly) and "
      "for the k = 3 variants. "
      f"{provenance}.")
    w("")
    w("**P-P definitions.** All are max - min of the payload pitch in a window that starts at the event "
      "(motor-on for start peaks; the start of the deceleration torque for stop peaks). "
      "**1P**: one damped period of the dominant pitch mode (the package's `start_stop_pp_deg`); "
      "**2P**: two periods; **2|max|**: twice the largest |pitch| within one period. "
      "Dominant periods (thesis mode): quad %.3f s, single %.3f s (I_yy %.2f) / %.3f s (I_yy %.2f), SPB2 %.3f s; "
      "exact mode: quad %.3f s, single %.3f s, SPB2 %.3f s."
      % (period(quad, "thesis"), period(single, "thesis"), iyy0, period(single_fit, "thesis"), iyy_fit,
         period(spb2, "thesis"), period(quad, "exact"), period(single, "exact"), period(spb2, "exact")))
    w("")
    w("**Timings.** *Table 4.3*: motor on 20 s, deceleration over [off, off + 0.5] with off = 41 / 61 / 125 s "
      "(20 / 10 / 4 rpm); *Listing A.3*: deceleration over [off + 0.5, off + 1]; SPB2: motor on 20 s, "
      "0.5 s acceleration, 666.67 s (pm6) or 5333.33 s (p6m90) constant velocity, 0.5 s deceleration "
      "(Listing A.3's segment logic). *Phase scan*: the deceleration moved by delta in [-T/2, T/2]; "
      "**additive max** / **min** are the largest / smallest stop P-P over the scan.")
    w("")


def write_main_table(w, st: Study) -> dict:
    """Section 1, the main table; returns ``stop_rule``: per case the timing rule that
    reproduces the thesis's stop value (None: only a fitted phase)."""
    iyy0 = st.sy.iyy0
    w("## 1. Main table")
    w("")
    w("Thesis mode = Listing A.1's energy (payload M d^2 counted twice), small-scale torque on tht, "
      "SPB2's (pitch, roll, yaw) triple on (phi2, tht2, psi1) as in Listing A.3. "
      f"*Default*: I_yy = {iyy0:.2f} kg m^2 (box estimate), Table 4.3 timing, 1P. "
      "*Exact*: correct rigid-body energy, torque about the payload's pitch (y) axis, default inertia, "
      "Table 4.3 timing, 1P.")
    w("")
    w("| case | thesis | ours, thesis mode, default | ours, thesis mode, adjusted | adjustment | ours, exact mode | measured ± err | note |")
    w("|---|---|---|---|---|---|---|---|")
    stop_rule = {}  # case -> rule that reproduces the thesis's stop value (None: only a fitted phase)
    write_small_rows(w, st, stop_rule)
    write_spb2_rows(w, st, stop_rule)
    w("")
    return stop_rule


def write_small_rows(w, st: Study, stop_rule: dict) -> None:
    """The main table's small-scale rows (Tables 4.6, 4.8)."""
    nl, phase = st.nl, st.phase
    iyy_fit, iyy_lo, iyy_hi = st.fit.iyy_fit, st.fit.iyy_lo, st.fit.iyy_hi
    for susp in ("quad", "single"):
        for peak in ("start", "stop"):
            for rpm in RPMS:
                th, meas, err = SMALL[susp, rpm, peak]
                dflt = nl[susp, rpm, "thesis"][f"{peak}_1P"]
                exact = nl[susp, rpm, "exact"][f"{peak}_1P"]
                if peak == "start":
                    if susp == "quad":
                        adj, how = nl["quad", rpm, "thesis"]["start_2P"], "none (2P; = 1P here)"
                    else:
                        adj, how = nl["singlefit", rpm, "thesis"]["start_2P"], f"I_yy = {iyy_fit:.2f}, 2P"
                    m = match(adj, th)
                    note = {"match": "reproduced", "near": "reproduced to 1 in the last digit", "no": "not reproduced"}[m]
                    if susp == "single":
                        note += (f"; default inertia gives {f4(dflt)} ({match(dflt, th)}); the 20 rpm value fixes "
                                 f"I_yy = {iyy_fit:.2f} (rounding range {iyy_lo:.2f}-{iyy_hi:.2f})")
                else:
                    ph = phase[susp, rpm]
                    base = nl["quad" if susp == "quad" else "singlefit", rpm, "thesis"]
                    prefix = "" if susp == "quad" else f"I_yy = {iyy_fit:.2f}, 2P, "
                    cands = [("Table 4.3 timing", base["stop_2P"]), ("Listing A.3 timing", ph["listing"]),
                             ("additive max", ph["vmax"])]
                    hit = next(((n_, v) for n_, v in cands if match(v, th) == "match"), None) or \
                        next(((n_, v) for n_, v in cands if match(v, th) == "near"), None)
                    rule = hit[0] if hit else None
                    if rule == "additive max" and "vmax_wide" in ph and match(ph["vmax_wide"], th) == "no":
                        rule = "additive max within +/-T/2 only (not over +/-T)"
                    stop_rule[f"{susp} {rpm} rpm"] = rule
                    if hit:
                        adj, how = hit[1], prefix + hit[0]
                        note = ("reproduced" if match(hit[1], th) == "match" else "reproduced to 1 in the last digit")
                        if hit[0] == "additive max":
                            note += f" (delta = {ph['d_max']:+.2f} s)"
                            if "vmax_wide" in ph and match(ph["vmax_wide"], th) == "no":
                                note += (f"; but over +/-T (a full period of the 4.0 s mode) the maximum is "
                                         f"{f4(ph['vmax_wide'])} (*linear*), so this is a phase inside the envelope, "
                                         "not its maximum")
                    else:
                        adj, how = ph["vmax"], prefix + "additive max"
                        note = ("no timing rule reproduces it; inside our phase envelope "
                                f"[{f4(ph['vmin'])}, {f4(ph['vmax'])}], reached at delta = {ph['d_star']:+.2f} s"
                                if ph["d_star"] is not None else "outside our phase envelope")
                        if "vmax_wide" in ph:
                            note += f"; over +/-T the envelope is [{f4(ph['vmin_wide'])}, {f4(ph['vmax_wide'])}] (*linear*)"
                        if ph["d_star"] is not None and th < base["start_2P"]:
                            note += " (a counteracting, not additive, phase)"
                w(f"| {susp} {rpm} rpm {peak} | {th:.3f} | {f4(dflt)} | {f4(adj)} | {how} | {f4(exact)} | "
                  f"{meas:.3f} ± {err:.3f} | {note} |")


def write_spb2_rows(w, st: Study, stop_rule: dict) -> None:
    """The main table's SPB2 rows (Table 5.4)."""
    nl, phase = st.nl, st.phase
    for n in ("pm6", "p6m90"):
        for peak in ("start", "stop"):
            th = SPB2[n, peak]
            dflt = nl["spb2", n, "thesis"][f"{peak}_1P"]
            exact = nl["spb2", n, "exact"][f"{peak}_1P"]
            if peak == "start":
                adj, how = nl["spb2", n, "thesis"]["start_2P"], "none (2P)"
                note = "reproduced" if match(adj, th) == "match" else "not reproduced"
                note += f"; exact/thesis = {exact / dflt:.1f}"
            else:
                ph = phase["spb2", n]
                v2 = nl["spb2", n, "thesis"]["stop_2P"]
                stop_rule[f"SPB2 {n}"] = ("Table 5.1/5.2 timing" + (" (= additive max)" if abs(ph["d_max"]) < 0.15 else "")
                                          if match(v2, th) == "match" else None)
                if match(v2, th) == "match":
                    adj, how = v2, "none (2P)"
                    note = (f"reproduced at the nominal timing, which is already the additive maximum "
                            f"({f4(ph['vmax'])}, delta = {ph['d_max']:+.2f} s)"
                            if abs(ph["d_max"]) < 0.15 else "reproduced at the nominal timing")
                else:
                    adj, how = ph["vmax"], "2P, additive max"
                    note = (f"not reproduced by a timing rule; inside our phase envelope "
                            f"[{f4(ph['vmin'])}, {f4(ph['vmax'])}], reached at delta = {ph['d_star']:+.2f} s; "
                            "the phase after 5333 s moves by 0.1 period for a 8e-5 relative change of the period (section 3)")
                note += f"; exact-mode additive max {f4(phase['spb2exact', n]['vmax'])}"
            w(f"| SPB2 {n} {peak} | {th:.3f} | {f4(dflt)} | {f4(adj)} | {how} | {f4(exact)} | - | {note} |")


def write_definitions(w, st: Study) -> None:
    """Section 2: which P-P definition reproduces the start peaks."""
    def_table, fits, iyy0, single_fit = st.def_table, st.fit.fits, st.sy.iyy0, st.fit.single_fit
    w("## 2. Which P-P definition: start peaks (thesis mode, *linear*)")
    w("")
    cols = list(def_table[0][1].keys())
    w("| start peak | " + " | ".join(cols) + " |")
    w("|---|" + "---|" * len(cols))
    for name, res in def_table:
        w(f"| {name} | " + " | ".join("-" if np.isnan(res[c]) else f4(res[c]) for c in cols) + " |")
    w("")
    w(f"I_yy that reproduces the single-rope 20 rpm start (0.565) under each definition: "
      f"1P {fits['1P']:.2f}, 2P {fits['2P']:.2f} (and any longer window), 2|max| {fits['A2']:.2f} kg m^2 "
      f"(box estimate {iyy0:.2f}). The single rope has two pitch-participating modes "
      f"(~{period(single_fit, 'thesis'):.1f} s and ~4.0 s); a one-period window misses the beat between them. "
      "Every window from 2P up to the deceleration gives the same single-rope value, and the SPB2 start stays 0.004 only for "
      "windows up to ~10 s: 20 s or more give 0.0045-0.0058 (the 17.9 s pendulum mode enters).")
    w("")


def write_phase_table(w, st: Study) -> None:
    """Section 3: the stop peaks against the phase at the deceleration."""
    nl, phase, iyy_fit, quad, spb2 = st.nl, st.phase, st.fit.iyy_fit, st.sy.quad, st.sy.spb2
    sc_small, sc_spb2 = st.sy.sc_small, st.sy.sc_spb2
    w("## 3. Stop peaks and the phase at the deceleration (thesis mode)")
    w("")
    w(f"Single rope with I_yy = {iyy_fit:.2f}. Values 2P unless marked (the quad's single mode makes 1P = 2P); "
      "nominal and Listing timings and the additive max nonlinear, the min and delta* from the *linear* scan "
      f"({N_SCAN} shifts over +/-T/2; for the single rope, whose second pitch mode has a ~4.0 s period, also over "
      "+/-T). "
      "delta*: the shift of the deceleration, nearest 0, at which our stop P-P equals the thesis's value.")
    w("")
    w("| case | thesis | Table 4.3 timing (1P / 2P / 2\\|max\\|) | Listing A.3 timing | min (delta) | additive max (delta) | delta* | verdict |")
    w("|---|---|---|---|---|---|---|---|")
    for susp in ("quad", "single"):
        for rpm in RPMS:
            th = SMALL[susp, rpm, "stop"][0]
            ph = phase[susp, rpm]
            base = nl["quad" if susp == "quad" else "singlefit", rpm, "thesis"]
            rules = {"Table 4.3": base["stop_2P"], "Listing A.3": ph["listing"], "additive max": ph["vmax"]}
            ok = [k for k, v in rules.items() if match(v, th) != "no"]
            verdict = ("reproduced by: " + ", ".join(f"{k} ({match(rules[k], th)})" for k in ok)) if ok else \
                "phase-dependent, inside the envelope" if ph["vmin"] <= th + 0.0005 and th - 0.0005 <= ph["vmax"] else "outside"
            if "vmax_wide" in ph:
                verdict += f"; over +/-T: [{f4(ph['vmin_wide'])}, {f4(ph['vmax_wide'])}] (max at {ph['d_max_wide']:+.2f} s)"
            ds = "-" if ph["d_star"] is None else f"{ph['d_star']:+.2f} s"
            w(f"| {susp} {rpm} rpm | {th:.3f} | {f4(base['stop_1P'])} / {f4(base['stop_2P'])} / {f4(base['stop_A2'])} | "
              f"{f4(ph['listing'])} | {f4(ph['vmin'])} ({ph['d_min']:+.2f} s) | {f4(ph['vmax'])} ({ph['d_max']:+.2f} s) | {ds} | {verdict} |")
    for n in ("pm6", "p6m90"):
        th = SPB2[n, "stop"]
        ph = phase["spb2", n]
        base = nl["spb2", n, "thesis"]
        ok = match(base["stop_2P"], th)
        verdict = "reproduced at the nominal timing" if ok == "match" else "phase-dependent, inside the envelope"
        ds = "-" if ph["d_star"] is None else f"{ph['d_star']:+.2f} s"
        w(f"| SPB2 {n} | {th:.3f} | {f4(base['stop_1P'])} / {f4(base['stop_2P'])} / {f4(base['stop_A2'])} | "
          f"(same as nominal) | {f4(ph['vmin'])} ({ph['d_min']:+.2f} s) | {f4(ph['vmax'])} ({ph['d_max']:+.2f} s) | {ds} | {verdict} |")
    w("")
    n_per = {n: (decel_start(sc) - float(sc.t_on[0])) / period(spb2, "thesis") for n, sc in sc_spb2.items()}
    n_q4 = (decel_start(sc_small[4]) - 20.0) / period(quad, "thesis")
    w("Phase sensitivity: between motor-on and the deceleration there are "
      f"{n_q4:.0f} dominant periods for the quad at 4 rpm, {n_per['pm6']:.0f} for SPB2 pm6 and "
      f"{n_per['p6m90']:.0f} for SPB2 p6m90. Moving the stop phase by 0.1 period takes a relative period change of "
      f"{0.1 / n_q4:.1e} (quad 4 rpm) but only {0.1 / n_per['p6m90']:.1e} for p6m90: g = 9.81 instead of 9.8 alone "
      f"shifts the p6m90 phase by {0.5 * 0.01 / 9.8 * n_per['p6m90']:.2f} period. "
      "The tables' rounded constant-velocity times (666 s, 5333 s) give "
      f"{f4(phase['spb2', 'pm6']['table_rounded'])} (pm6) and {f4(phase['spb2', 'p6m90']['table_rounded'])} (p6m90) "
      "(*linear*). With Listing A.3's k = 3 instead of Table 5.3's 9 (thesis mode, *linear*): pm6 stop "
      f"{f4(phase['spb2k3', 'pm6']['nominal'])}, p6m90 stop {f4(phase['spb2k3', 'p6m90']['nominal'])}, envelope "
      f"[{f4(phase['spb2k3', 'p6m90']['vmin'])}, {f4(phase['spb2k3', 'p6m90']['vmax'])}] for p6m90.")
    w("")


def write_budget(w, st: Study) -> None:
    """Section 4: SPB2 in exact mode against the 0.1 deg budget."""
    nl, phase = st.nl, st.phase
    w("## 4. SPB2 in exact mode against the 0.1 deg budget")
    w("")
    w("k = 9 rows nonlinear (envelope minimum *linear*); k = 3 rows *linear*.")
    w("")
    w("| scenario | k (N m s) | start 1P | stop, nominal timing (2P) | stop envelope over phase (2P) |")
    w("|---|---|---|---|---|")
    for n in ("pm6", "p6m90"):
        e9 = nl["spb2", n, "exact"]
        ph9 = phase["spb2exact", n]
        w(f"| {n} | 9 (Table 5.3) | {f4(e9['start_1P'])} | {f4(e9['stop_2P'])} | [{f4(ph9['vmin'])}, {f4(ph9['vmax'])}] |")
        ph3 = phase["spb2exactk3", n]
        e3 = ph3["nominal"]
        w(f"| {n} | 3 (Listing A.3) | {f4(e3['start_1P'])} | {f4(e3['stop_2P'])} | [{f4(ph3['vmin'])}, {f4(ph3['vmax'])}] |")
    w("")


def write_conclusions(w, st: Study, stop_rule: dict) -> None:
    """Section 5: the conclusions."""
    nl, phase, fits, iyy0, iyy_fit = st.nl, st.phase, st.fit.fits, st.sy.iyy0, st.fit.iyy_fit
    spb2_axis_start = st.spb2_axis_start
    q_ratio = np.mean([nl["quad", r, "exact"]["start_1P"] / nl["quad", r, "thesis"]["start_1P"] for r in RPMS])
    s_ratio = np.mean([nl["single", r, "exact"]["start_1P"] / nl["single", r, "thesis"]["start_1P"] for r in RPMS])
    sp_th = nl["spb2", "pm6", "thesis"]["start_1P"]
    sp_ex = nl["spb2", "pm6", "exact"]["start_1P"]
    worst_exact = max(phase[k, n]["vmax"] for k in ("spb2exact", "spb2exactk3") for n in ("pm6", "p6m90"))
    worst_exact = max(worst_exact, sp_ex)
    worst_thesis = max(phase["spb2", n]["vmax"] for n in ("pm6", "p6m90"))
    meas_over_th = [SMALL[s, r, "start"][1] / nl[("quad" if s == "quad" else "singlefit"), r, "thesis"]["start_2P"]
                    for s in ("quad", "single") for r in RPMS]
    meas_over_ex = [SMALL[s, r, "start"][1] / nl[s, r, "exact"]["start_1P"] for s in ("quad", "single") for r in RPMS]
    w("## 5. Conclusions")
    w("")
    w(f"* **Torque mapping.** The small-scale rig's torque acts on pitch (tht) and reproduces Tables 4.6/4.8's start "
      f"peaks; SPB2's Table 5.4 is reproduced only with Listing A.3's order, the (pitch, roll, yaw) triple on "
      f"(phi2, tht2, psi1), so the reported pitch tht2 responds to the -4.22 N m component: start {f4(sp_th)} "
      f"(Table 5.4: 0.004). Putting the 16.3 N m on tht2 in the same (thesis) energy gives {f4(spb2_axis_start)} "
      "(*linear*) "
      f"({spb2_axis_start / sp_th:.2f}x), and the correct rigid-body energy with the torque about the payload's "
      f"pitch axis gives {f4(sp_ex)} (another {sp_ex / spb2_axis_start:.2f}x): **exact/thesis = {sp_ex / sp_th:.1f}** "
      f"for SPB2, against {q_ratio:.2f} (quad) and {s_ratio:.2f} (single rope, default inertia) for the small-scale "
      "rig, where only the double-counted M d^2 differs.")
    w(f"* **P-P definition.** Max - min of the pitch over the burst of induced motion, a few dominant periods long "
      f"(2P reproduces every start peak): with it the single-rope starts need I_yy = {iyy_fit:.2f} kg m^2 "
      f"({100 * (iyy_fit / iyy0 - 1):+.0f}% on our box estimate, a plausible stand-in for the lost CAD value); a one-period "
      f"window would need {fits['1P']:.2f} ({100 * (fits['1P'] / iyy0 - 1):+.0f}%) and 2|max| {fits['A2']:.2f} "
      f"({100 * (fits['A2'] / iyy0 - 1):+.0f}%). Windows of 20 s or more are ruled out by the SPB2 start "
      "(0.0045-0.0058 instead of 0.004).")
    inside = [(phase[susp, rpm], SMALL[susp, rpm, "stop"][0]) for susp in ("quad", "single") for rpm in RPMS]
    inside += [(phase["spb2", n], SPB2[n, "stop"]) for n in ("pm6", "p6m90")]
    by_rule = {}
    for case, rule in stop_rule.items():
        by_rule.setdefault(rule, []).append(case)
    parts = [f"{', '.join(cases)}: {rule}" for rule, cases in by_rule.items() if rule is not None]
    unmatched = by_rule.get(None, [])
    w("* **Stop peaks.** They depend on the phase of the residual swing when the deceleration starts, and no single "
      "timing rule reproduces all of them. Reproduced (to the printed digit, or 1 in the last digit) by: "
      + "; ".join(parts) + ". "
      + (f"Not reproduced by any rule: {', '.join(unmatched)}; each lies inside our phase envelope and is matched only "
         "by fitting the shift delta (section 3)" + (", the single-rope ones at a phase that counteracts the "
                                                     "residual swing (stop below start)" if any(c.startswith("single") for c in unmatched) else "")
         + ". " if unmatched else "")
      + "The thesis's \"instances of additive motion\" (the additive maximum) thus explains some stop values, "
      "not all; "
      + ("every one of them lies between our envelope's minimum and maximum (to rounding)."
         if all(ph["vmin"] - 0.0005 <= th <= ph["vmax"] + 0.0005 for ph, th in inside) else
         "some lie outside our envelope (section 3)."))
    w(f"* **Consequence for SPB2.** Thesis mode predicts {f4(sp_th)} deg start and at most "
      f"{f4(worst_thesis)} deg stop (additive worst case): {0.1 / worst_thesis:.0f}x under the 0.1 deg budget. "
      f"The corrected model gives {f4(sp_ex)} deg start and up to {f4(worst_exact)} deg stop "
      f"(additive worst case over phase, k = 9 or 3): still under 0.1 deg, but with a margin of "
      f"{0.1 / worst_exact:.1f}x instead of {0.1 / worst_thesis:.0f}x. The margin depends on the 16.3 N m "
      "torque estimate and on the "
      "pure-torque model; on the small-scale rig the measured start peaks were "
      f"{min(meas_over_th):.2f}-{max(meas_over_th):.2f} of the thesis-mode values and "
      f"{min(meas_over_ex):.2f}-{max(meas_over_ex):.2f} of the exact-mode values, i.e. both models over-predicted there.")
    w("")


def write_checks(w) -> float:
    """The nonlinear-solve count, the largest linear/nonlinear difference and the runtime;
    returns the runtime (s)."""
    elapsed = time.time() - T_START
    worst = max(VERIFY)
    small_worst = max(v for v in VERIFY if not v[1].startswith("spb2"))
    w(f"*Checks*: {N_NONLINEAR[0]} nonlinear solves; largest relative difference between nonlinear and linear "
      f"P-P over them {worst[0]:.1e} ({worst[1]}; small-scale rig at most {small_worst[0]:.1e}). Runtime "
      f"{elapsed:.0f} s wall.")
    return elapsed


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--thesis-dir", type=Path, default=Path("/work/shared/thesis"))
    ap.add_argument("--out", type=Path, default=OUT_MD)
    args = ap.parse_args(argv)
    provenance = read_thesis_tables(args.thesis_dir)
    sy = load_systems()

    stage("start-peak definitions and inertia fit")
    fit = fit_inertia(sy)
    def_table = definition_table(sy, fit)
    stage("definition table")

    stage("nonlinear runs")
    nl = nonlinear_runs(sy, fit)

    stage("phase scans")
    phase = phase_scans(sy, fit, nl)
    st = Study(provenance, sy, fit, def_table, nl, phase, axis_torque_start(sy))

    stage("report")
    L = []
    w = L.append
    write_intro(w, st)
    stop_rule = write_main_table(w, st)
    write_definitions(w, st)
    write_phase_table(w, st)
    write_budget(w, st)
    write_conclusions(w, st, stop_rule)
    elapsed = write_checks(w)
    text = "\n".join(L) + "\n"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text, encoding="utf-8")
    print(text)
    print(f"wrote {args.out} in {elapsed:.0f} s", file=sys.stderr)


if __name__ == "__main__":
    main()
