"""Blind check of `flighttrain diagnose`: synthetic data sets with ONE hidden effect each.

    python experiments/blind_benchmark.py                  # full: 3 sets per effect + 3 with none
    python experiments/blind_benchmark.py --render         # rewrite the .md/.png from the .json
    python experiments/blind_benchmark.py --layout ci --effects none,backlash,com_shift \\
        --per-effect 1 --none 1 --threshold-noise-rms 0 \\
        --write-only tests/data/blind_ci                    # the small sets the tests use

Family a (this table): `experiments/generators.py`. Family b, forms outside every
candidate (`experiments/generators_b.py`), and the pre-registered run:

    python experiments/blind_benchmark.py --registry experiments/blind/registry.toml \\
        [--family a|b] [--dev SEED] [--part headline|curve] [--limit N]

(`experiments/blind_registered.py`). Every set is made by `experiments/generators.py`
(the TRUTH side): the package's `exact`
rigid-body model (nonlinear solve) with a random Rayleigh k and torque factor per
suspension, and one hidden effect in its generator form, which differs from the form of
the candidate it should be found as (`flighttrain.effects`):

| hidden effect | truth form (generators.py) | candidate form (effects.py) |
|---|---|---|
| backlash | dead zone crossed at motor speed, contact impacts (half-sines), bounces | one engagement pulse after a delay (dead angle / telescope speed) |
| torque_ramp | raised-cosine edges | linear (trapezoid) edges |
| coulomb_friction | tanh(qdot / 1e-4), all joints, nonlinear M(q) | arctan(qdot / 2e-4), rest M |
| quadratic_drag | c w_y abs(w_y) on the payload's body pitch rate | c qdot_i abs(qdot_i) |
| sensor_lowpass | causal 2nd-order Butterworth (cutoff f_c) | 2nd-order low-pass, free tau, zeta |
| gyro_drift | bias + random walk | a linear drift per run |
| com_shift | exact COM geometry, cos/sin of the elevation | torque linear in the travel |

Each set is written in the `imu-format.md` layout (manifest + run CSVs, a README saying
it is synthetic) and its truth to a separate file; `diagnose` reads the folder only. The
magnitudes are drawn from the ranges below, chosen inside what the rig could show and
large enough to be seen above the IMU noise (the quadratic-drag range lumps the payload's
swing drag; a rotational drag of the 1 m face alone, ~0.05 N m s^2, moves nothing by
1e-4 deg). The report states, per set, the hidden effect's largest change of the
noise-free 20 rpm single-rope record; a draw whose change stays below 3 noise rms of the
single rope (0.087 deg) is scaled up until it reaches it (`scale_to_threshold`, the
protocol of the independent sample generator, whose truth files record
`effect_threshold_deg` and `magnitude_scaled_by`): below that, no diagnosis can tell an
effect from the noise, and a miss says nothing about the method.

Output: `experiments/results/blind_benchmark.{md,json,png}` (confusion matrix, top-1
accuracy, false effects on `none` sets, the median shrink of the excess residual and
the winner's margin over the runner-up per set).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from experiments import generators as gen  # noqa: E402

import flighttrain  # noqa: E402

RESULTS = ROOT / "experiments" / "results"
EFFECTS = (
    "backlash",
    "torque_ramp",
    "coulomb_friction",
    "quadratic_drag",
    "sensor_lowpass",
    "gyro_drift",
    "com_shift",
)
NOISE = {"quad": 0.012, "single": 0.029}  # Table 4.4
MANIFEST_LOWPASS = {"quad": 3.0, "single": None}  # thesis 4.3 (recorded in the manifest)

LAYOUTS = {
    # the thesis experiment with two trials per speed: 12 runs
    "full": dict(suspensions=("quad", "single"), rpms=(4, 10, 20), trials=(1, 2), after_off_s=60.0),
    # small sets for the test suite: single rope, 10 and 20 rpm, two trials, 40 s after off
    "ci": dict(suspensions=("single",), rpms=(10, 20), trials=(1, 2), after_off_s=40.0),
}


def loguniform(rng, lo, hi):
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def draw_effect(name: str, rng) -> dict:
    """Random magnitudes of one hidden effect (generator parameters)."""
    if name == "backlash":
        return dict(
            gap_rad=rng.uniform(0.05, 0.2),
            contact_stiffness=loguniform(rng, 200, 2000),
            restitution=rng.uniform(0.2, 0.7),
            load_decel=loguniform(rng, 3, 30),
            n_impacts=10,
        )
    if name == "torque_ramp":
        return dict(rise_s=rng.uniform(0.25, 0.8))
    if name == "coulomb_friction":
        return dict(torque_nm=loguniform(rng, 0.002, 0.02), rate_scale=1e-4)
    if name == "quadratic_drag":
        return dict(coefficient=loguniform(rng, 100.0, 1000.0))
    if name == "sensor_lowpass":
        return dict(cutoff_hz=rng.uniform(0.5, 1.5))
    if name == "gyro_drift":
        return dict(
            bias_deg_s=float(rng.choice([-1, 1])) * loguniform(rng, 1e-5, 1e-4),
            random_walk_deg_sqrt_s=loguniform(rng, 1e-4, 5e-4),
        )
    if name == "gradual_stop":
        return dict(
            peak_brake_torque_nm=loguniform(rng, 0.2, 3.0), min_rundown_s=rng.uniform(0.3, 0.7)
        )
    if name == "com_shift":
        return dict(
            offset_along_m=float(rng.choice([-1, 1])) * rng.uniform(0.001, 0.004),
            offset_perp_m=0.0,
            elevation0_deg=84.0,
            telescope_mass=16.33,
        )
    if name == "none":
        return {}
    raise ValueError(name)


def draw_truth(name: str, rng) -> dict:
    return dict(
        effect=name,
        effect_params=draw_effect(name, rng),
        rayleigh_k={"quad": loguniform(rng, 20.0, 100.0), "single": loguniform(rng, 5.0, 20.0)},
        torque_factor={"quad": rng.uniform(0.3, 1.0), "single": rng.uniform(0.3, 1.0)},
        seed=int(rng.integers(1, 2**31 - 1)),
    )


def make_set(
    folder: Path, truth: dict, layout: dict, systems: dict, noise_after_filter: bool = False,
    record=None, effects: dict | None = None, motor_time_error_s: float = gen.MOTOR_TIME_ERROR_S,
) -> dict:
    """Write one data set (imu-format layout); returns the per-run truth info.

    ``record``: the run generator (default `generators.record_run`; family b passes
    `generators_b.record_run` with its ``effects`` instances); the files written do not
    depend on which (no family label in the data)."""
    name = truth["effect"]
    record = gen.record_run if record is None else record
    if effects is None:
        effects = {} if name == "none" else {name: truth["effect_params"]}
    runs, rows, infos = {}, [], []
    for susp in layout["suspensions"]:
        for rpm in layout["rpms"]:
            for trial in layout["trials"]:
                seed = int(np.random.SeedSequence([truth["seed"], len(rows)]).generate_state(1)[0])
                lp = MANIFEST_LOWPASS[susp]
                if name == "sensor_lowpass":
                    lp = None  # the hidden filter is the recorder's only one, and unnamed
                t, rec, noise_free, info = record(
                    systems[susp],
                    rpm,
                    trial,
                    rayleigh_k=truth["rayleigh_k"][susp],
                    torque_factor=truth["torque_factor"][susp],
                    effects=effects,
                    seed=seed,
                    t_on=20.0,
                    t_off=gen.MOTOR_OFF_S[rpm],
                    after_off_s=layout["after_off_s"],
                    noise_rms_deg=NOISE[susp],
                    lowpass_hz=lp,
                    noise_after_filter=noise_after_filter,
                    motor_time_error_s=motor_time_error_s,
                )
                rid = f"{susp}_{rpm:02d}rpm_cw_t{trial}"
                runs[rid + ".csv"] = (t, rec)
                rows.append(
                    dict(
                        run_id=rid,
                        file=rid + ".csv",
                        suspension=susp,
                        advertised_rpm=rpm,
                        load_rpm=gen.LOAD_RPM[rpm],
                        direction="cw",
                        trial=trial,
                        motor_on_s=20.0,
                        motor_off_s=gen.MOTOR_OFF_S[rpm],
                        lowpass_hz=MANIFEST_LOWPASS[susp] if name != "sensor_lowpass" else None,
                        sample_rate_hz=100,
                        notes="synthetic blind-benchmark set",
                    )
                )
                infos.append(
                    dict(
                        run_id=rid,
                        start_pp_deg=info["start_pp_deg"],
                        stop_pp_deg=info["stop_pp_deg"],
                        end_offset_deg=info["end_offset_deg"],
                    )
                )
    readme = (
        "# SYNTHETIC data: not recordings\n\nA blind-benchmark set made by "
        "`experiments/blind_benchmark.py` (models in `experiments/generators.py`). What it "
        "hides is kept outside this folder.\n"
    )
    gen.write_folder(folder, runs, rows, readme)
    return dict(runs=infos)


def _fastest_record(truth: dict, layout: dict, systems: dict, with_effect: bool) -> np.ndarray:
    """The noise-free record (deg) of the 20 rpm (or fastest) single-rope (or first) run,
    with or without the hidden effect."""
    name = truth["effect"]
    susp = "single" if "single" in layout["suspensions"] else layout["suspensions"][0]
    effects = {name: truth["effect_params"]} if with_effect else {}
    return noise_free_record(
        truth, systems, susp, max(layout["rpms"]), layout["after_off_s"], effects, with_effect
    )


def noise_free_record(
    truth: dict,
    systems: dict,
    susp: str,
    rpm: int,
    after_off_s: float,
    effects: dict,
    with_effect: bool,
    record=None,
    **options,
) -> np.ndarray:
    """The noise-free record (deg) of trial 1 of ``susp`` at ``rpm`` with the set's k,
    torque factor and seed, the manifest's low-pass unless the hidden effect is that
    low-pass; ``record`` (default `generators.record_run`) and its further ``options``."""
    lp = None if (truth["effect"] == "sensor_lowpass" and with_effect) else MANIFEST_LOWPASS[susp]
    _, _, noise_free, _ = (gen.record_run if record is None else record)(
        systems[susp],
        rpm,
        1,
        rayleigh_k=truth["rayleigh_k"][susp],
        torque_factor=truth["torque_factor"][susp],
        effects=effects,
        seed=truth["seed"],
        t_on=20.0,
        t_off=gen.MOTOR_OFF_S[rpm],
        after_off_s=after_off_s,
        noise_rms_deg=NOISE[susp],
        lowpass_hz=lp,
        **options,
    )
    return noise_free


def effect_size(truth: dict, layout: dict, systems: dict, base: np.ndarray | None = None) -> float:
    """Largest change (deg) the hidden effect makes to the noise-free record of the
    20 rpm (or fastest) single-rope (or first) run; ``base``: that record without the
    effect, when already made."""
    if truth["effect"] in ("none", "gyro_drift"):
        return float("nan")
    if base is None:
        base = _fastest_record(truth, layout, systems, with_effect=False)
    return float(np.max(np.abs(_fastest_record(truth, layout, systems, True) - base)))


# an effect must change the noise-free record by at least 3 noise rms (of the single rope,
# the noisier set-up) to be diagnosable at all; a weaker draw is scaled up (the protocol
# of the independent sample generator: `effect_threshold_deg`, `magnitude_scaled_by`)
THRESHOLD_NOISE_RMS = 3.0
# the magnitude parameter of each effect, and the power of the scale it is multiplied by
# (sensor_lowpass: a lower cutoff is a larger effect)
MAGNITUDE = {
    "backlash": ("gap_rad", 1.0),
    "torque_ramp": ("rise_s", 1.0),
    "coulomb_friction": ("torque_nm", 1.0),
    "quadratic_drag": ("coefficient", 1.0),
    "sensor_lowpass": ("cutoff_hz", -1.0),
    "com_shift": ("offset_along_m", 1.0),
    "gradual_stop": ("peak_brake_torque_nm", -1.0),
}


def scale_to_threshold(truth: dict, layout: dict, systems: dict, threshold: float):
    """Scale ``truth``'s effect magnitude until its `effect_size` reaches ``threshold``
    (deg; at most 6 tries); returns (size, total scale)."""
    if truth["effect"] not in MAGNITUDE:
        return effect_size(truth, layout, systems), 1.0
    base = _fastest_record(truth, layout, systems, with_effect=False)  # scaling leaves it
    size = effect_size(truth, layout, systems, base)
    total = 1.0
    key, power = MAGNITUDE[truth["effect"]]
    for _ in range(6):
        if not (np.isfinite(size) and size < threshold):
            break
        factor = min(max(1.25 * threshold / max(size, 1e-6), 1.25), 10.0)
        truth["effect_params"][key] *= factor**power
        total *= factor
        size = effect_size(truth, layout, systems, base)
    return size, total


def generate(
    out_dir: Path,
    kinds: list[str],
    per_effect: int,
    n_none: int,
    layout_name: str,
    seed: int,
    noise_after_filter: bool = False,
    threshold_noise_rms: float = None,
) -> list[dict]:
    """Draw and write the sets; ``threshold_noise_rms`` (default `THRESHOLD_NOISE_RMS`):
    draws whose change stays below that many noise rms are scaled up (0: never)."""
    if threshold_noise_rms is None:
        threshold_noise_rms = THRESHOLD_NOISE_RMS
    layout = LAYOUTS[layout_name]
    rng = np.random.default_rng(seed)
    systems = {s: flighttrain.load_system(s) for s in layout["suspensions"]}
    susp = "single" if "single" in layout["suspensions"] else layout["suspensions"][0]
    threshold = threshold_noise_rms * NOISE[susp]
    sets = []
    for name in kinds:
        for k in range(n_none if name == "none" else per_effect):
            truth = draw_truth(name, rng)
            set_id = f"set_{len(sets) + 1:02d}"
            folder = out_dir / set_id
            t0 = time.perf_counter()
            size, scaled = scale_to_threshold(truth, layout, systems, threshold)
            info = make_set(folder, truth, layout, systems, noise_after_filter)
            sets.append(
                dict(
                    set_id=set_id,
                    folder=str(folder),
                    layout=layout_name,
                    **truth,
                    effect_max_change_deg=size,
                    effect_threshold_deg=threshold,
                    magnitude_scaled_by=scaled,
                    noise_after_filter=noise_after_filter,
                    generate_s=time.perf_counter() - t0,
                    **info,
                )
            )
            print(
                f"{set_id}: {name} {truth['effect_params']} (max change {size:.4f} deg)", flush=True
            )
    return sets


def run_diagnoses(
    sets: list[dict], candidates=None, max_effects: int = 1, cv: str = "linear", after_each=None
) -> list[dict]:
    """Diagnose every set blind (the folder only); ``after_each(results)`` is called after
    each set, so a long run leaves its results so far on disk."""
    from flighttrain.diagnose import diagnose
    from flighttrain.imu import load_folder

    out = []
    for s in sets:
        t0 = time.perf_counter()
        ds = load_folder(s["folder"])
        res = diagnose(ds, candidates=candidates, max_effects=max_effects, cv=cv).to_json()
        rank = res["ranking"]
        winner, runner = (rank[0], rank[1]) if len(rank) > 1 else (rank[0], None)
        margin = res["rounds"][0]["margin"]
        out.append(
            dict(
                set_id=s["set_id"],
                truth=s["effect"],
                verdict=res["verdict"],
                top=winner["effect"],
                runner_up=runner["effect"] if runner else None,
                score_top=winner["score"],
                score_runner_up=runner["score"] if runner else None,
                z_top=winner["z_min"],
                z_runner_up=runner["z_min"] if runner else None,
                margin=margin,
                shrink_fraction=winner["shrink_fraction"] if res["verdict"] != "none" else None,
                gap_before=winner["gap_before"],
                gap_after=winner["gap_after"],
                truth_rank=next((e["rank"] for e in rank if e["effect"] == s["effect"]), None),
                ranking=[
                    dict(
                        effect=e["effect"],
                        score=e["score"],
                        z_min=e["z_min"],
                        passes=e["passes"],
                        delta_bic=e["delta_bic"],
                        shrink=e["shrink_fraction"],
                    )
                    for e in rank
                ],
                base_parameters=res["base"]["parameters"],
                wall_s=time.perf_counter() - t0,
                timing=res["timing"],
            )
        )
        print(
            f"{s['set_id']}: truth {s['effect']:16s} verdict {res['verdict']:16s} "
            f"(top {winner['effect']} z {winner['z_min']:.1f}; runner-up "
            f"{runner['effect'] if runner else '-'} z "
            f"{runner['z_min'] if runner else float('nan'):.1f}) "
            f"{time.perf_counter() - t0:.0f} s",
            flush=True,
        )
        if after_each is not None:
            after_each(out)
        release_compiled()
    return out


#: a worker drops jax's compiled programs when it holds more memory maps than this
MAX_MAPS = 40_000


def release_compiled(max_maps: int = MAX_MAPS) -> bool:
    """Drop jax's compiled programs after a set if the process holds more than
    ``max_maps`` memory maps (Linux's limit is 65530, vm.max_map_count). Every live XLA
    CPU program holds ~3 maps; a process that compiled new programs for every set (sets
    of different shapes) passed the limit within a few sets and died in the next
    compilation (a segmentation fault). Sets of one layout share their shapes, so the
    programs are kept (measured: ~10.6k maps, steady over 4 sets; the second set onwards
    reuses every compilation, 40 s -> 25 s per set). Returns whether it dropped them.
    Where ``/proc/self/maps`` cannot be read it always drops them."""
    import jax

    try:
        with open("/proc/self/maps") as fh:
            n_maps = sum(1 for _ in fh)
    except OSError:
        n_maps = None
    if n_maps is not None and n_maps <= max_maps:
        return False
    jax.clear_caches()
    return True


def summarise(results: list[dict], kinds: list[str]) -> dict:
    labels = list(kinds)
    verdicts = labels + [v for v in sorted({r["verdict"] for r in results}) if v not in labels]
    matrix = {t: {v: 0 for v in verdicts} for t in labels}
    for r in results:
        matrix[r["truth"]][r["verdict"]] += 1
    eff = [r for r in results if r["truth"] != "none"]
    none = [r for r in results if r["truth"] == "none"]
    shrinks = [r["shrink_fraction"] for r in eff if r["verdict"] == r["truth"]]
    return dict(
        confusion=matrix,
        top1_accuracy=float(np.mean([r["verdict"] == r["truth"] for r in results]))
        if results
        else None,
        top1_accuracy_effect_sets=float(np.mean([r["verdict"] == r["truth"] for r in eff]))
        if eff
        else None,
        top_ranked_accuracy_effect_sets=float(np.mean([r["top"] == r["truth"] for r in eff]))
        if eff
        else None,
        false_effect_rate_none=float(np.mean([r["verdict"] != "none" for r in none]))
        if none
        else None,
        none_sets_without_false_effect=int(sum(r["verdict"] == "none" for r in none)),
        n_none_sets=len(none),
        median_shrink_correct=float(np.median(shrinks)) if shrinks else None,
        n_sets=len(results),
    )


def markdown(sets, results, summ, wall_s, args) -> str:
    verdicts = list(next(iter(summ["confusion"].values())))
    lines = [
        "# Blind benchmark of `flighttrain diagnose`",
        "",
        f"{summ['n_sets']} synthetic sets ({args.layout} layout: "
        f"{LAYOUTS[args.layout]}), seed {args.seed}, one hidden effect each "
        "(generator forms, see `experiments/blind_benchmark.py`); `diagnose` saw only the "
        f"folders. Total wall time {wall_s / 60:.1f} min on this machine."
        + (
            " Recorders add their white noise AFTER their low-pass (`--noise-after-filter`): "
            "the noise spectrum carries no trace of a filter."
            if getattr(args, "noise_after_filter", False)
            else ""
        ),
        "",
        "## Summary",
        "",
        *_summary_lines(summ),
        "",
        "## Confusion matrix (rows: hidden effect, columns: verdict)",
        "",
        "| hidden \\ verdict | " + " | ".join(verdicts) + " |",
        "|---|" + "---|" * len(verdicts),
    ]
    for t in summ["confusion"]:
        lines.append(
            f"| {t} | " + " | ".join(str(summ["confusion"][t][v]) or "" for v in verdicts) + " |"
        )
    lines += [
        "",
        "## Per set",
        "",
        "| set | hidden | magnitude | scaled by | max change (deg) | verdict | top (z) | "
        "runner-up (z) | margin (held-out chi2, z by scheme) | shrink | truth's rank | "
        "time (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    lines += [_set_row(s, r) for s, r in zip(sets, results)]
    lines += [
        "",
        "z: the held-out test statistic (the smaller of the two schemes); a verdict needs "
        "z > 3 in both schemes and delta BIC < 0. Margin: the winner's mean held-out chi2 gain "
        "minus the runner-up's, and per scheme its z against the noise. Scaled by: the factor "
        "a draw below the threshold (3 noise rms of the single rope) was scaled up by (1: "
        "as drawn).",
        "",
    ]
    return "\n".join(lines) + "\n"


def _summary_lines(summ: dict) -> list[str]:
    """The bullets of the markdown's summary: accuracies, false effects, shrink."""
    return [
        f"- top-1 accuracy (verdict = truth, all sets): **{summ['top1_accuracy']:.0%}**",
        f"- top-1 accuracy on the effect sets: {summ['top1_accuracy_effect_sets']:.0%} "
        f"(top-ranked candidate = truth: {summ['top_ranked_accuracy_effect_sets']:.0%})"
        if summ["top1_accuracy_effect_sets"] is not None
        else "- no effect sets",
        f"- `none` sets without a false effect: **{summ['none_sets_without_false_effect']} of "
        f"{summ['n_none_sets']}** (false-effect rate {summ['false_effect_rate_none']:.0%})"
        if summ["n_none_sets"]
        else "- no `none` sets",
        f"- median shrink of the held-out excess residual (correct verdicts): "
        f"{summ['median_shrink_correct']:.0%}"
        if summ["median_shrink_correct"] is not None
        else "",
    ]


def _set_row(s: dict, r: dict) -> str:
    """One set's row of the markdown's per-set table (``s``: the set, ``r``: its result)."""
    mag = ", ".join(
        f"{k}={v:.3g}"
        for k, v in s["effect_params"].items()
        if k
        not in ("n_impacts", "rate_scale", "offset_perp_m", "elevation0_deg", "telescope_mass")
    )
    m = r["margin"]
    mtxt = (
        (
            f"{m['score_difference']:.0f} ("
            + ", ".join(f"{v['z']:.1f}" for v in m["by_scheme"].values())
            + ")"
        )
        if m
        else "-"
    )
    shrink = f"{r['shrink_fraction']:.0%}" if r["shrink_fraction"] is not None else "-"
    return (
        f"| {r['set_id']} | {r['truth']} | {mag or '-'} | "
        f"{s.get('magnitude_scaled_by', 1.0):.3g} | {s['effect_max_change_deg']:.4f} | "
        f"**{r['verdict']}** | {r['top']} ({r['z_top']:.1f}) | {r['runner_up']} "
        f"({r['z_runner_up']:.1f}) | {mtxt} | {shrink} | {r['truth_rank']} | "
        f"{r['wall_s']:.0f} |"
    )


def figure(summ, results, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = list(summ["confusion"])
    verdicts = list(next(iter(summ["confusion"].values())))
    mat = np.array([[summ["confusion"][t][v] for v in verdicts] for t in kinds])
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(13, 5.5), constrained_layout=True)
    ax.imshow(mat, cmap="Blues")
    ax.set_xticks(range(len(verdicts)), verdicts, rotation=45, ha="right")
    ax.set_yticks(range(len(kinds)), kinds)
    for i in range(len(kinds)):
        for j in range(len(verdicts)):
            if mat[i, j]:
                ax.text(
                    j,
                    i,
                    str(mat[i, j]),
                    ha="center",
                    va="center",
                    color="white" if mat[i, j] > mat.max() / 2 else "black",
                )
    ax.set(
        xlabel="verdict",
        ylabel="hidden effect",
        title=f"blind confusion matrix (top-1 {summ['top1_accuracy']:.0%})",
    )
    zs = [max(r["z_top"], 0.1) for r in results]
    zr = [max(r["z_runner_up"] or 0.1, 0.1) for r in results]
    x = np.arange(len(results))
    ax2.scatter(x, zs, label="top candidate", color="C0")
    ax2.scatter(x, zr, label="runner-up", color="C1", marker="x")
    ax2.axhline(3.0, color="0.5", ls="--", lw=0.8, label="z_crit = 3")
    ax2.set_yscale("log")
    ax2.set_xticks(
        x, [f"{r['set_id'][-2:]} {r['truth'][:8]}" for r in results], rotation=90, fontsize=7
    )
    ax2.set(ylabel="held-out z (min over schemes)", title="winner vs runner-up per set")
    ax2.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if any(a == "--registry" or a.startswith("--registry=") for a in argv):
        from experiments import blind_registered

        return blind_registered.main(argv)
    args = _parser().parse_args(argv)
    kinds = args.effects.split(",")
    if args.render:
        return _render(args, kinds)
    from flighttrain.pipeline import configure_process

    configure_process()  # the persistent compile cache, as for a command
    t0 = time.perf_counter()
    data_dir = args.write_only or args.data_dir
    sets = generate(
        data_dir, kinds, args.per_effect, args.n_none, args.layout, args.seed,
        args.noise_after_filter, args.threshold_noise_rms,
    )
    truth_file = data_dir.parent / f"{data_dir.name}_truth.json"
    truth_file.write_text(
        json.dumps(dict(layout=args.layout, seed=args.seed, sets=sets), indent=1) + "\n"
    )
    if args.write_only:
        print(f"wrote {len(sets)} sets to {data_dir} and the truth to {truth_file}")
        return 0
    cands = args.candidates.split(",") if args.candidates else None
    labels = [k for k in ("none",) + EFFECTS if k in kinds]
    args.results.mkdir(parents=True, exist_ok=True)

    def write(results, final=False):
        return _write_results(args, sets, labels, t0, results, final)

    results = run_diagnoses(sets, cands, after_each=write)
    print(write(results, final=True))
    return 0


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--layout", choices=sorted(LAYOUTS), default="full")
    ap.add_argument("--effects", default=",".join(("none",) + EFFECTS))
    ap.add_argument("--per-effect", type=int, default=3)
    ap.add_argument("--none", type=int, default=3, dest="n_none")
    ap.add_argument("--seed", type=int, default=20251214)
    ap.add_argument("--data-dir", type=Path, default=ROOT / "out" / "blind_benchmark")
    ap.add_argument(
        "--write-only",
        type=Path,
        default=None,
        help="only write the sets (and their truth file next to the folder)",
    )
    ap.add_argument("--candidates", default=None, help="comma-separated candidate effects")
    ap.add_argument("--results", type=Path, default=RESULTS)
    ap.add_argument(
        "--noise-after-filter",
        action="store_true",
        help="recorders add their white noise after their low-pass (declared or hidden): "
        "the noise spectrum then shows no filter",
    )
    ap.add_argument(
        "--threshold-noise-rms",
        type=float,
        default=THRESHOLD_NOISE_RMS,
        help="scale draws whose largest change is below this many noise rms up to it "
        "(0: keep every draw as drawn; the CI sets were made so)",
    )
    ap.add_argument(
        "--render",
        action="store_true",
        help="only rewrite blind_benchmark.{md,png} from the results' blind_benchmark.json",
    )
    return ap


def _render(args, kinds: list[str]) -> int:
    """``--render``: rewrite blind_benchmark.{md,png} from the saved results."""
    saved = json.loads((args.results / "blind_benchmark.json").read_text())
    labels = [k for k in ("none",) + EFFECTS if k in kinds]
    summ = summarise(saved["results"], labels)
    md = markdown(saved["sets"], saved["results"], summ, saved["wall_s"], args)
    if not saved["complete"]:
        md = md.replace("## Summary", "**PARTIAL.**\n\n## Summary", 1)
    (args.results / "blind_benchmark.md").write_text(md)
    figure(summ, saved["results"], args.results / "blind_benchmark.png")
    print(md)
    return 0


def _write_results(args, sets: list[dict], labels: list[str], t0: float, results: list[dict],
                   final: bool = False) -> str:
    """Write blind_benchmark.{json,md,png} of the ``results`` so far (the first
    ``len(results)`` of ``sets``; PARTIAL unless ``final``); returns the markdown."""
    done = sets[: len(results)]
    summ = summarise(results, labels)
    wall = time.perf_counter() - t0
    (args.results / "blind_benchmark.json").write_text(
        json.dumps(
            dict(
                summary=summ,
                sets=done,
                results=results,
                wall_s=wall,
                complete=final,
                n_sets_planned=len(sets),
            ),
            indent=1,
            default=float,
        )
        + "\n"
    )
    md = markdown(done, results, summ, wall, args)
    if not final:
        md = md.replace(
            "## Summary",
            f"**PARTIAL: {len(results)} of {len(sets)} sets done.**\n\n## Summary",
            1,
        )
    (args.results / "blind_benchmark.md").write_text(md)
    figure(summ, results, args.results / "blind_benchmark.png")
    return md


if __name__ == "__main__":
    sys.exit(main())
