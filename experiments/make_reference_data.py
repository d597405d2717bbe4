"""Make the SYNTHETIC reference data set `data/imu/smallscale/` (seeded, deterministic).

    python experiments/make_reference_data.py          # generate (full nonlinear solves)
    python experiments/make_reference_data.py --tune   # re-run the fast tuning search

The thesis's experiment (chapter 4): quad- and single-rope suspension, 4/10/20 rpm at
the Table 4.2 load speeds, 3 clockwise trials each (18 runs), 100 Hz with +/-1 ms
jitter, recorded 60 s after motor-off, background noise per Table 4.4, quantised to
0.001 deg. Truth = the package's ``exact`` rigid-body model plus the unmodelled effects
the thesis reports (section 4.4): gear backlash at start, gradual stop, the quad data's
3 Hz low-pass, gyro drift, and the imbalance (telescope COM offset) that leaves the
single-rope 4 rpm run at about -0.05 deg. The generating models are in
`experiments/generators.py`; every truth parameter goes to
`data/imu/smallscale_truth.toml` (outside the data folder).

The truth values below were tuned (``--tune``, a fast linear search, then verified by
the nonlinear solve that makes the data) so that the mean over the 3 trials of the
noise-free recorded start and stop P-P matches Tables 4.6/4.8 (`measured_pp.csv`) within
the published error for all 12 rows. P-P = max - min of the recorded (noise-free) pitch
samples over one damped dominant-mode period after the manifest's (hand-noted)
motor-on / motor-off, as an analyst of the folder would measure it.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import flighttrain  # noqa: E402
from experiments import generators as gen  # noqa: E402

MASTER_SEED = 20251213
DATA_DIR = ROOT / "data" / "imu" / "smallscale"
TRUTH_FILE = ROOT / "data" / "imu" / "smallscale_truth.toml"
# the thesis's P-P table (Tables 4.6 / 4.8), part of the repository
THESIS_PP = ROOT / "data" / "thesis" / "measured_pp.csv"
RESULT_MD = ROOT / "experiments" / "results" / "reference_data_pp.md"

RPMS = (4, 10, 20)
TRIALS = (1, 2, 3)
AFTER_OFF_S = 60.0

# ---- the truth ---------------------------------------------------------------------------
# Per suspension: Rayleigh k (N m s), effective torque factor (x Table 4.3), Table 4.4
# background rms (deg, of the recorded data), the recorder's low-pass (Hz or None).
SUSPENSIONS = {
    "quad": dict(rayleigh_k=60.0, torque_factor=0.40, noise_rms_deg=0.012, lowpass_hz=3.0),
    "single": dict(rayleigh_k=9.0, torque_factor=0.50, noise_rms_deg=0.029, lowpass_hz=None),
}
# The drive, payload and phone are the same in both set-ups: one set of effect parameters.
EFFECTS = {
    "backlash": dict(gap_rad=0.1, contact_stiffness=600.0, restitution=0.5, load_decel=10.0,
                     n_impacts=10),
    "gradual_stop": dict(peak_brake_torque_nm=0.55, min_rundown_s=0.5),
    "com_shift": dict(offset_along_m=0.0018, offset_perp_m=0.0, elevation0_deg=84.0,
                      telescope_mass=16.33),
    "gyro_drift": dict(bias_deg_s=3e-5, random_walk_deg_sqrt_s=3e-4),
}


def run_id(suspension: str, rpm: int, trial: int) -> str:
    return f"{suspension}_{rpm:02d}rpm_cw_t{trial}"


def run_seed(suspension: str, rpm: int, trial: int, master: int = MASTER_SEED) -> int:
    """The per-run seed, derived from the master seed (order-independent)."""
    code = {"quad": 1, "single": 2}[suspension]
    return int(np.random.SeedSequence([master, code, rpm, trial]).generate_state(1)[0])


def run_specs():
    """The 18 runs in manifest order (quad first, then single; rpm ascending)."""
    for suspension in ("quad", "single"):
        for rpm in RPMS:
            for trial in TRIALS:
                yield suspension, rpm, trial


def make_run(suspension: str, rpm: int, trial: int, system=None):
    """Generate one run exactly as the reference data set does (full nonlinear solve).

    **Returns:** ``(file name, csv text, manifest row, info)``.
    """
    sus = SUSPENSIONS[suspension]
    system = flighttrain.load_system(suspension) if system is None else system
    t, rec, noise_free, info = gen.record_run(
        system, rpm, trial,
        rayleigh_k=sus["rayleigh_k"], torque_factor=sus["torque_factor"],
        effects=EFFECTS, seed=run_seed(suspension, rpm, trial),
        t_on=gen.MOTOR_ON_S[rpm], t_off=gen.MOTOR_OFF_S[rpm], after_off_s=AFTER_OFF_S,
        noise_rms_deg=sus["noise_rms_deg"], lowpass_hz=sus["lowpass_hz"],
    )
    rid = run_id(suspension, rpm, trial)
    fname = rid + ".csv"
    row = dict(
        run_id=rid, file=fname, suspension=suspension, advertised_rpm=rpm,
        load_rpm=gen.LOAD_RPM[rpm], direction="cw", trial=trial,
        motor_on_s=gen.MOTOR_ON_S[rpm], motor_off_s=gen.MOTOR_OFF_S[rpm],
        lowpass_hz=sus["lowpass_hz"], sample_rate_hz=int(gen.SAMPLE_RATE_HZ),
        notes="synthetic (experiments/make_reference_data.py); hand-noted motor times",
    )
    info = dict(info, run_id=rid, file=fname)
    return fname, gen.run_csv_text(t, rec), row, info


def read_measured(path: Path = THESIS_PP) -> dict:
    with open(path, encoding="utf-8") as fh:
        rows = list(csv.DictReader(line for line in fh if not line.startswith("#")))
    return {
        (r["suspension"], int(r["advertised_rpm"]), r["peak"]): r for r in rows
    }


def pp_table(infos: list[dict], measured: dict):
    """Rows (dicts) of the P-P comparison, in `measured_pp.csv` order."""
    out = []
    for (sus, rpm, peak), m in measured.items():
        runs = [i for i in infos if i["suspension"] == sus and i["rpm"] == rpm]
        key = f"{peak}_pp_deg"
        trials = [i[key] for i in runs]
        ours = float(np.mean(trials))
        meas, err = float(m["measured_deg"]), float(m["measured_err_deg"])
        out.append(dict(
            suspension=sus, rpm=rpm, peak=peak, measured=meas, err=err, ours=ours,
            trials=trials, within=abs(ours - meas) <= err,
            true_times=float(np.mean([i[f"{peak}_pp_true_times_deg"] for i in runs])),
            noisy=float(np.mean([i[f"{peak}_pp_recorded_deg"] for i in runs])),
        ))
    return out


def table_markdown(rows: list[dict]) -> str:
    head = (
        "| suspension | rpm | peak | measured (deg) | error (deg) | ours (deg, mean of 3) "
        "| ours per trial | within? | ours, true motor times | recorded incl. noise |\n"
        "|---|---|---|---|---|---|---|---|---|---|\n"
    )
    body = "".join(
        f"| {r['suspension']} | {r['rpm']} | {r['peak']} | {r['measured']:.3f} | {r['err']:.3f} "
        f"| {r['ours']:.4f} | {' / '.join(f'{x:.4f}' for x in r['trials'])} "
        f"| {'yes' if r['within'] else 'NO'} | {r['true_times']:.4f} | {r['noisy']:.4f} |\n"
        for r in rows
    )
    return head + body


# ---- truth file (a small TOML writer: numbers, strings, booleans, lists, tables) -------


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if not math.isfinite(v):
            return '"nan"'
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v)} to TOML")


def _toml_table(d: dict) -> list[str]:
    return [f"{k} = {_toml_value(v)}" for k, v in d.items() if v is not None]


def truth_toml(infos: list[dict]) -> str:
    lines = [
        "# TRUTH of the SYNTHETIC data set data/imu/smallscale/ (kept outside that folder).",
        "# Written by experiments/make_reference_data.py; models in experiments/generators.py.",
        "# SI units unless a name says otherwise (_deg, _deg_s, _hz). A null value (no",
        "# low-pass) is left out.",
        "",
    ]
    lines += _toml_table(dict(
        generator="experiments/make_reference_data.py",
        generator_models="experiments/generators.py",
        generator_version=gen.GENERATOR_VERSION,
        flighttrain_version=flighttrain.__version__,
        seed=MASTER_SEED,
        seed_derivation="per-run seed = numpy SeedSequence([seed, {quad: 1, single: 2}, rpm, trial]).generate_state(1)[0]",
        folder="data/imu/smallscale",
        model="flighttrain exact rigid-body model (mode='exact'), diffrax Dopri8 rtol 1e-10 atol 1e-12, with the truth effects as torque hooks",
        drive="nominal impulse H = 0.5 s x torque_factor x Table 4.3 torque (0.286/0.734/1.49 N m at 4/10/20 rpm) at the TRUE motor-on (+) and motor-off (-), reshaped by backlash (start) and gradual_stop (stop), total impulse kept",
        motor_times="true = manifest (hand-noted) + motor_clock_offset_s, one offset U(-0.3, 0.3) s per run for on and off",
        initial_state="free oscillation in the dominant linear pitch mode, pitch amplitude U(0, 0.3) x noise_rms_deg, phase U(0, 2 pi)",
        recorder="physical pitch + gyro drift + white noise, then the low-pass (quad, 3 Hz, 2nd-order Butterworth, noise included: pre-filter noise scaled so the recorded background rms = noise_rms_deg), then rounded to 0.001 deg",
        sampling="100 Hz nominal, uniform jitter +/-1 ms, time rounded to 1e-5 s; recorded until manifest motor-off + 60 s",
        pp_definition="max - min of the noise-free recorded pitch samples over one damped dominant-mode period (pp_window_s) after the manifest motor-on (start) / motor-off (stop)",
        recorded_after_motor_off_s=AFTER_OFF_S,
    ))
    for sus, params in SUSPENSIONS.items():
        lines += ["", f"[suspension.{sus}]"]
        lines += _toml_table(dict(params, system=f"flighttrain.load_system('{sus}')"))
    effects = gen.effect_params(gen.make_effects(EFFECTS))
    effects["sensor_lowpass"] = dict(cutoff_hz=3.0, applies_to="quad", order=2, kind="butterworth, bilinear with pre-warping; noise-free signal from its DC steady state, recorded signal after a 3 s pre-roll")
    for name, params in effects.items():
        lines += ["", f"[effects.{name}]"]
        lines += _toml_table(params)
    keys = (
        "run_id", "file", "suspension", "rpm", "trial", "seed", "rayleigh_k", "torque_factor",
        "torque_nm", "drive_impulse_nms", "backlash_gap_s", "backlash_contact_s",
        "stop_rundown_s", "motor_on_noted_s", "motor_on_true_s", "motor_off_noted_s",
        "motor_off_true_s", "motor_clock_offset_s", "init_pitch_amp_deg", "init_phase_rad",
        "init_q_rad", "init_qdot_rad_s", "noise_rms_deg", "noise_rms_prefilter_deg", "lowpass_hz",
        "pp_window_s", "start_pp_deg", "stop_pp_deg", "start_pp_true_times_deg",
        "stop_pp_true_times_deg", "start_pp_recorded_deg", "stop_pp_recorded_deg",
        "end_offset_deg", "drift_end_deg", "n_samples", "solver_steps",
    )
    for info in infos:
        lines += ["", "[[runs]]"]
        lines += _toml_table({k: info[k] for k in keys})
    return "\n".join(lines) + "\n"


README = """\
# SYNTHETIC data: not recordings

**These files are synthetic. They are not the thesis's IMU recordings.** They were made by
`experiments/make_reference_data.py` (models in `experiments/generators.py`, generator
version {version}) with master seed {seed}, and imitate the thesis's small-scale experiment
(chapter 4). Every hidden truth parameter is in `../smallscale_truth.toml`, kept outside
this folder so that a tool reading the folder cannot see it.

## What is in it

The layout of `imu-format.md`: `manifest.csv` and 18 run files, quad- and single-rope
suspension, advertised 4/10/20 rpm (load speeds 3.65/9.35/18.99 rpm, Table 4.2), 3
clockwise trials each. Motor on at 20 s, off at 125/61/41 s (Table 4.3) as *noted by
hand*: the true motor times of each trial differ from the manifest by one clock offset of
up to +/-0.3 s (in the truth file). 100 Hz with +/-1 ms uniform jitter (time rounded to
1e-5 s), recorded until 60 s after motor-off, pitch in degrees quantised to 0.001 deg. Each
run file starts with a `#` comment line saying it is synthetic.

## How it was made

- **Rigid-body model:** flighttrain's `exact` model (`load_system("quad")`: single
  pendulum, L = 4.11 m; `load_system("single")`: double pendulum, 3.20 m + 0.58 m), with
  Rayleigh k = {k_quad} N m s (quad) and {k_single} N m s (single), starting from a small
  free oscillation in the dominant pitch mode (amplitude U(0, 0.3) x the background rms).
- **Drive:** the Table 4.3 torque times an effective torque factor ({f_quad} quad,
  {f_single} single), i.e. a nominal angular impulse of 0.5 s x torque at motor-on and
  its reverse at motor-off, reshaped (total impulse kept) by
  - *gear backlash at start*: the motor crosses a {gap} rad dead zone unloaded, then
    engages through a {kc} N m/rad contact (impacts of ~0.05 s) and rebounds with
    restitution {e} against a {ag} rad/s^2 load deceleration (bounce train; the dead
    zone delays the first impact by {gaps});
  - *gradual stop*: a smooth half-sine braking run-down, friction-limited to {tpk} N m,
    never shorter than {tmin} s ({rundowns}).
- **Imbalance:** the telescope's COM sits {com} m along its boresight from its elevation
  axis; as the telescope turns from 84 deg the gravity torque grows and leaves a static
  pitch offset (about -0.05 deg on the single rope, about -0.007 deg on the quad).
- **Recorder:** gyro drift (bias {bias} deg/s plus a seeded random walk of {rw}
  deg/sqrt(s)), white sensor noise, on the quad runs the recorder's 3 Hz low-pass
  (causal 2nd-order Butterworth, `lowpass_hz = 3` in the manifest; noise passes through
  it, so the recorded background rms is Table 4.4's 0.012 deg quad / 0.029 deg single),
  then quantisation to 0.001 deg.

The truth was tuned so that the mean over the 3 trials of the noise-free recorded start
and stop peak-to-peak matches Tables 4.6/4.8 (`data/thesis/measured_pp.csv`) within the
published error for all 12 rows; the comparison is in
`experiments/results/reference_data_pp.md`.

## Why these values

- *Single rope, k = 9:* the thesis's own estimate of the observed single-rope dissipation
  (Table 4.7, section 4.4).
- *Torque factors < 1:* the thesis's simulations overpredict every measured peak
  (section 4.4: "both simulation models ... consistently predict higher than measured
  motion"). The single-rope start peaks, with backlash adding ~15-25 % by concentrating
  the start impulse, put the drive at 0.5 x Table 4.3. The quad-rope start peaks
  (0.020 deg at 20 rpm against 0.061 deg from the exact model at factor 1) need 0.40: the
  factor is an *effective* one, lumping what the rigid pendulum model of each suspension
  misses about how the impulse reaches the measured pitch (for the quad, the compliance
  and friction of the four-rope pyramid and its pulley); the thesis's own tables show
  the same split (measured/simulated start at 20 rpm: 0.45 quad, 0.71 single).
- *Quad, k = 60:* the quad rig's "greater resistance to motion" (section 4.4): at k = 9
  the quad's start swing would ring for ~200 s and, at 10 rpm (41 s = 10 periods of
  motor running), be cancelled by the stop pulse, while the thesis measured equal start
  and stop peaks; k = 60 (damping ratio ~0.02, decay time ~30 s) lets the start swing die
  out before the stop, consistent with Table 4.6.
- *Backlash / gradual stop:* section 4.4's explanation of the single rope's larger start
  than stop peaks.
- *Imbalance:* section 4.4's -0.05 deg end offset of Figure 4.18 (single rope, 4 rpm).
- *Gyro drift:* section 4.4 / Figure 4.12.
"""


def readme_text() -> str:
    b, gs = EFFECTS["backlash"], EFFECTS["gradual_stop"]
    stop = gen.GradualStop(**gs)
    rundowns = ", ".join(
        f"{rpm} rpm: " + " / ".join(
            f"{stop.duration(SUSPENSIONS[s]['torque_factor'] * gen.TABLE_TORQUE_NM[rpm] * 0.5):.2f}"
            for s in SUSPENSIONS) + " s"
        for rpm in RPMS) + " (quad / single)"
    gaps = ", ".join(
        f"{b['gap_rad'] / (2 * math.pi * gen.LOAD_RPM[rpm] / 60):.2f} s at {rpm} rpm"
        for rpm in RPMS
    )
    return README.format(
        rundowns=rundowns, gaps=gaps,
        version=gen.GENERATOR_VERSION, seed=MASTER_SEED,
        k_quad=SUSPENSIONS["quad"]["rayleigh_k"], k_single=SUSPENSIONS["single"]["rayleigh_k"],
        f_quad=SUSPENSIONS["quad"]["torque_factor"],
        f_single=SUSPENSIONS["single"]["torque_factor"],
        gap=b["gap_rad"], kc=b["contact_stiffness"], e=b["restitution"], ag=b["load_decel"],
        tpk=gs["peak_brake_torque_nm"], tmin=gs["min_rundown_s"],
        com=EFFECTS["com_shift"]["offset_along_m"],
        bias=EFFECTS["gyro_drift"]["bias_deg_s"],
        rw=EFFECTS["gyro_drift"]["random_walk_deg_sqrt_s"],
    )


def generate() -> list[dict]:
    t0 = time.time()
    systems = {s: flighttrain.load_system(s) for s in SUSPENSIONS}
    runs, rows, infos = {}, [], []
    for sus, rpm, trial in run_specs():
        t1 = time.time()
        fname, text, row, info = make_run(sus, rpm, trial, systems[sus])
        runs[fname] = text
        rows.append(row)
        infos.append(info)
        print(f"  {row['run_id']}: start {info['start_pp_deg']:.4f} stop {info['stop_pp_deg']:.4f} "
              f"deg, end {info['end_offset_deg']:+.4f} deg ({time.time() - t1:.1f} s)", flush=True)
    gen.write_folder(DATA_DIR, runs, rows, readme_text())
    seconds = time.time() - t0
    TRUTH_FILE.write_text(truth_toml(infos), encoding="utf-8")
    table = pp_table(infos, read_measured())
    md = table_markdown(table)
    n_ok = sum(r["within"] for r in table)
    RESULT_MD.parent.mkdir(parents=True, exist_ok=True)
    RESULT_MD.write_text(
        "# Synthetic reference data vs the thesis's measured P-P (Tables 4.6 / 4.8)\n\n"
        "Made by `python experiments/make_reference_data.py` (seed "
        f"{MASTER_SEED}, generator {gen.GENERATOR_VERSION}); data in `data/imu/smallscale/`, "
        "truth in `data/imu/smallscale_truth.toml`.\n\n"
        "*ours* = mean over the 3 trials of the noise-free recorded P-P (max - min over one "
        "damped dominant-mode period after the manifest motor-on / motor-off; quad after "
        "the 3 Hz low-pass). *true motor times*: the same with windows at the true motor "
        "times. *recorded incl. noise*: the same on the written (noisy, quantised) data, "
        "for information.\n\n"
        + md + f"\n{n_ok} of {len(table)} rows within the measured error.\n",
        encoding="utf-8",
    )
    print(md)
    print(f"{n_ok}/{len(table)} within error; generation {seconds:.1f} s")
    return table


# ---- fast tuning (linear, exact for piecewise-smooth torques on a fine grid) -------------


def _fast_model():
    import jax
    import jax.numpy as jnp

    from flighttrain.linear import linearise

    @jax.jit
    def scan(a, c, z0, u):
        def step(z, uk):
            z = a * z + c * uk
            return z, z

        _, zs = jax.lax.scan(step, z0, u)
        return jnp.concatenate([z0[None], zs])

    torque = jax.jit(jax.vmap(gen.pitch_torque, in_axes=(0, None)))

    def pitch_deg(system, prof, q0, qd0, t, dt=1e-3):
        """Linearised response (deg) at ``t`` to the truth torque: exact modal
        recurrence on a ``dt`` grid with the torque at mid-step, then interpolated."""
        a_mat, g_mat = (np.asarray(m) for m in linearise(system).state_matrices())
        lam, vecs = np.linalg.eig(a_mat)
        vinv = np.linalg.inv(vecs)
        n = int(math.ceil(t[-1] / dt)) + 1
        grid = np.arange(n) * dt
        prof_j = {k: jnp.asarray(v) for k, v in prof.items()}
        u = np.asarray(torque(jnp.asarray(grid[:-1] + dt / 2), prof_j))
        decay = np.exp(lam * dt)
        phi1 = np.where(np.abs(lam) * dt < 1e-12, dt, (decay - 1) / np.where(lam == 0, 1, lam))
        z0 = vinv @ np.concatenate([q0, qd0]).astype(complex)
        zs = np.asarray(scan(jnp.asarray(decay), jnp.asarray(phi1 * (vinv @ g_mat[:, 1])),
                             jnp.asarray(z0), jnp.asarray(u)))
        return np.rad2deg(np.interp(t, grid, np.real(zs @ vecs[system.pitch_index, :])))

    return pitch_deg


def fast_pp(suspension: str, rayleigh_k: float, torque_factor: float, effects: dict, cache: dict):
    """Mean start/stop P-P per rpm (deg) of the 3 trials, linear model, same draws."""
    from flighttrain.linear import dominant_pitch_period

    if "model" not in cache:
        cache["model"] = _fast_model()
    pitch_deg = cache["model"]
    sus = SUSPENSIONS[suspension]
    system = flighttrain.load_system(suspension).replace(rayleigh_k=rayleigh_k)
    period = float(dominant_pitch_period(system))
    eff = gen.make_effects(effects)
    lp = gen.SensorLowpass(sus["lowpass_hz"]) if sus["lowpass_hz"] else None
    out = {}
    for rpm in RPMS:
        pps = []
        for trial in TRIALS:
            key = (suspension, rpm, trial)
            if key not in cache:
                cache[key] = gen.draw_run(
                    system, rpm, run_seed(suspension, rpm, trial), t_on=gen.MOTOR_ON_S[rpm],
                    t_off=gen.MOTOR_OFF_S[rpm], after_off_s=AFTER_OFF_S,
                    noise_rms_deg=sus["noise_rms_deg"])
            d = cache[key]
            prof = gen.drive_profile(rpm, torque_factor, d["on_true"], d["off_true"], eff)
            y = pitch_deg(system, prof, d["q0"], d["qd0"], d["t"])
            y = lp.apply(y) if lp else y
            pps.append((gen.window_pp(d["t"], y, gen.MOTOR_ON_S[rpm], period),
                        gen.window_pp(d["t"], y, gen.MOTOR_OFF_S[rpm], period)))
        out[rpm] = np.mean(pps, axis=0)
    return out


def _score(suspension, out, measured):
    z = []
    for rpm in RPMS:
        for i, peak in enumerate(("start", "stop")):
            m = measured[(suspension, rpm, peak)]
            z.append((out[rpm][i] - float(m["measured_deg"])) / float(m["measured_err_deg"]))
    return np.asarray(z)


def tune() -> None:
    """The search that chose the truth values: with the shared drive effects fixed
    (backlash restitution/load, gradual-stop limit), grid the single rope's torque factor
    and brake limit, then the quad's torque factor and Rayleigh k; report the worst |z|
    (z = (ours - measured) / error) and the sum of z^2. Linear model, seconds per point."""
    measured = read_measured()
    cache: dict = {}
    print("single rope: torque factor x gradual-stop brake limit (k = 9)")
    results = []
    for f, tpk in itertools.product((0.45, 0.5, 0.55), (0.45, 0.55, 0.65)):
        eff = dict(EFFECTS, gradual_stop=dict(EFFECTS["gradual_stop"], peak_brake_torque_nm=tpk))
        z = _score("single", fast_pp("single", 9.0, f, eff, cache), measured)
        results.append((np.sum(z**2), f, tpk, z))
        print(f"  f={f:.3f} T_pk={tpk:.2f}: max|z|={np.max(np.abs(z)):.2f} "
              f"sum z^2={np.sum(z**2):.2f}")
    best = min(results, key=lambda r: r[0])
    print(f"  best: f={best[1]} T_pk={best[2]} z={np.round(best[3], 2)}")
    print("quad rope: torque factor x Rayleigh k (drive effects as above)")
    results = []
    for k, f in itertools.product((9.0, 30.0, 60.0, 90.0), (0.35, 0.40, 0.45)):
        z = _score("quad", fast_pp("quad", k, f, EFFECTS, cache), measured)
        results.append((np.sum(z**2), k, f, z))
        print(f"  k={k:4.0f} f={f:.2f}: max|z|={np.max(np.abs(z)):.2f} sum z^2={np.sum(z**2):.2f}")
    best = min(results, key=lambda r: r[0])
    print(f"  best: k={best[1]} f={best[2]} z={np.round(best[3], 2)}")
    print("  (the truth takes k = 60, f = 0.40: every row within 0.75 sigma with the least damping"
          " that lets the start swing die out before the 10 rpm stop)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tune", action="store_true", help="run the fast tuning search only")
    args = ap.parse_args(argv)
    if args.tune:
        tune()
        return 0
    table = generate()
    return 0 if all(r["within"] for r in table) else 1


if __name__ == "__main__":
    raise SystemExit(main())
