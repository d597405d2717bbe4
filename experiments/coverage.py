"""Interval coverage: do the calibration's nominal 90% intervals cover the truth 90% of the time?

On synthetic data from known parameters (the exact rigid-body model, no unmodelled
effects, Table 4.4 noise: 0.012 deg through the quad recorder's 3 Hz low-pass, 0.029 deg
white on the single rope), for each of ``--seeds`` seeds: make the 18-run design of the
small-scale experiment (quad and single rope, 4/10/20 rpm, 3 trials, hand-noted motor
times +/-0.3 s, initial free oscillation, jittered 100 Hz sampling, 0.001 deg
quantisation: `experiments.generators`), fit it as `flighttrain fit` does, and check
whether the Laplace (HAC) 90% interval (`flighttrain.uncertainty.interval`) of each of
k and the torque factor contains the truth.

The truth response is the exact *linear* response of the exact model by default (the
rig's responses differ from the nonlinear solve by ~1e-5 deg, 1000x below the noise);
``--truth diffrax`` uses `generators.record_run` (the nonlinear solve) instead. The fit's
last stage uses the linear engine (``--engine``), which the report's fit refines with
the nonlinear solve; the statistics are those of the same estimator.

    python experiments/coverage.py --seeds 50  # writes experiments/results/coverage.{json,md,png}
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import flighttrain  # noqa: F401  (float64)
from flighttrain import fit as fitmod
from flighttrain import load_system
from flighttrain.imu import Dataset, Run
from flighttrain.linear import linear_trajectory
from flighttrain.torque import Scenario
from flighttrain.uncertainty import hac_stderr, interval

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from experiments import generators as gen  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
TRUTH = {
    "quad": dict(rayleigh_k=60.0, torque_factor=0.4, noise_rms_deg=0.012, lowpass_hz=3.0),
    "single": dict(rayleigh_k=9.0, torque_factor=0.5, noise_rms_deg=0.029, lowpass_hz=None),
}
#: the default recipe, with enough Levenberg-Marquardt steps to converge from any seed
RECIPE = dataclasses.replace(fitmod.default_recipe(), lm_maxiter=80)
RPMS = (4, 10, 20)
TRIALS = (1, 2, 3)


@jax.jit
def _pitch_linear(system, on, off, tau, y0, ts):
    """Exact linear pitch (rad) of one rig run: +tau for 0.5 s at ``on``, -tau at ``off``."""
    sc = Scenario(
        name="synthetic",
        t_on=on[None],
        accel_s=jnp.full((1,), 0.5),
        accel_torque=jnp.stack([0.0 * tau, tau, 0.0 * tau])[None],
        constant_s=(off - on - 0.5)[None],
        constant_torque=jnp.zeros((1, 3)),
        decel_s=jnp.full((1,), 0.5),
        motor_off=off[None],
        t_end=ts[-1] + 1.0,
    )
    return linear_trajectory(system, sc, ts, y0=y0).q[:, system.pitch_index]


def synthetic_run(
    suspension: str,
    rpm: int,
    trial: int,
    seed: int,
    *,
    rayleigh_k: float,
    torque_factor: float,
    noise_rms_deg: float,
    lowpass_hz: float | None,
    after_off_s: float = 60.0,
    truth: str = "linear",
) -> tuple[Run, dict]:
    """One synthetic run as an in-memory `Run` (no files), and its truth info."""
    system = load_system(suspension)
    t_on, t_off = gen.MOTOR_ON_S[rpm], gen.MOTOR_OFF_S[rpm]
    if truth == "diffrax":
        t, rec, _, info = gen.record_run(
            system,
            rpm,
            trial,
            rayleigh_k=rayleigh_k,
            torque_factor=torque_factor,
            effects={},
            seed=seed,
            t_on=t_on,
            t_off=t_off,
            after_off_s=after_off_s,
            noise_rms_deg=noise_rms_deg,
            lowpass_hz=lowpass_hz,
        )
    else:
        t, rec, info = _linear_record(
            system.replace(rayleigh_k=rayleigh_k), rpm, seed, torque_factor=torque_factor,
            noise_rms_deg=noise_rms_deg, lowpass_hz=lowpass_hz, after_off_s=after_off_s,
        )
    return _synthetic_as_run(suspension, rpm, trial, t, rec, lowpass_hz), info


def _linear_record(
    sys_k, rpm: int, seed: int, *, torque_factor: float, noise_rms_deg: float,
    lowpass_hz: float | None, after_off_s: float,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """``(t, recorded pitch (deg), info)`` of one run whose truth is the exact linear
    response of ``sys_k`` (the draws of `generators.draw_run`, then `_record`)."""
    draw = gen.draw_run(
        sys_k,
        rpm,
        seed,
        t_on=gen.MOTOR_ON_S[rpm],
        t_off=gen.MOTOR_OFF_S[rpm],
        after_off_s=after_off_s,
        noise_rms_deg=noise_rms_deg,
    )
    rng, t = draw["rng"], draw["t"]
    tau = torque_factor * gen.TABLE_TORQUE_NM[rpm]
    y0 = (jnp.asarray(draw["q0"]), jnp.asarray(draw["qd0"]))
    phys = np.rad2deg(
        np.asarray(
            _pitch_linear(
                sys_k,
                jnp.asarray(draw["on_true"]),
                jnp.asarray(draw["off_true"]),
                jnp.asarray(tau),
                y0,
                jnp.asarray(t),
            )
        )
    )
    rec = _record(phys, rng, t.size, noise_rms_deg, lowpass_hz)
    return t, rec, dict(motor_clock_offset_s=draw["offset"])


def _record(phys: np.ndarray, rng, n: int, noise_rms_deg: float,
            lowpass_hz: float | None) -> np.ndarray:
    """The recorder's output of the true pitch ``phys`` (deg, ``n`` samples): white noise
    (through the recorder's low-pass when ``lowpass_hz``, as `generators.record_run`
    does), then quantisation."""
    if lowpass_hz:  # the recorder's filter, noise included (as record_run does)
        lp = gen.SensorLowpass(cutoff_hz=float(lowpass_hz))
        noise = rng.standard_normal(gen.FILTER_PREROLL + n) * noise_rms_deg / lp.noise_gain()
        pre = np.full(gen.FILTER_PREROLL, phys[0])
        rec = lp.apply(np.concatenate([pre, phys]) + noise)[gen.FILTER_PREROLL :]
    else:
        rec = phys + rng.standard_normal(n) * noise_rms_deg
    return gen.quantise(rec)


def _synthetic_as_run(suspension: str, rpm: int, trial: int, t, rec,
                      lowpass_hz: float | None) -> Run:
    """The in-memory `Run` of a synthetic recording (Table 4.3's motor times, cw)."""
    return Run(
        run_id=f"{suspension}_{rpm:02d}rpm_cw_t{trial}",
        file="<synthetic>",
        suspension=suspension,
        advertised_rpm=float(rpm),
        load_rpm=gen.LOAD_RPM[rpm],
        direction="cw",
        trial=trial,
        motor_on_s=gen.MOTOR_ON_S[rpm],
        motor_off_s=gen.MOTOR_OFF_S[rpm],
        lowpass_hz=lowpass_hz,
        sample_rate_hz=100.0,
        notes="synthetic",
        metadata={},
        t=np.asarray(t, float),
        pitch_deg=np.asarray(rec, float),
    )


def synthetic_dataset(
    seed: int,
    suspensions=("quad", "single"),
    rpms=RPMS,
    trials=TRIALS,
    truth: str = "linear",
    truths: dict | None = None,
    after_off_s: float = 60.0,
) -> Dataset:
    """The small-scale design from known parameters (`TRUTH`), in memory."""
    truths = truths or TRUTH
    runs = []
    for code, s in enumerate(suspensions, start=1):
        for rpm in rpms:
            for trial in trials:
                run_seed = int(
                    np.random.SeedSequence([seed, code, rpm, trial]).generate_state(1)[0]
                )
                run, _ = synthetic_run(
                    s, rpm, trial, run_seed, truth=truth, after_off_s=after_off_s, **truths[s]
                )
                runs.append(run)
    return Dataset(
        folder=Path(f"<synthetic seed {seed}>"),
        runs=tuple(runs),
        digest=f"synthetic-{seed}-{truth}",
    )


def write_dataset(dataset: Dataset, folder: Path, readme: str = "SYNTHETIC data\n") -> Path:
    """Write an in-memory dataset as an IMU folder (`generators.write_folder`)."""
    rows, files = [], {}
    for r in dataset.runs:
        name = f"{r.run_id}.csv"
        files[name] = (r.t, r.pitch_deg)
        rows.append(
            dict(
                run_id=r.run_id,
                file=name,
                suspension=r.suspension,
                advertised_rpm=int(r.advertised_rpm),
                load_rpm=r.load_rpm,
                direction=r.direction,
                trial=r.trial,
                motor_on_s=r.motor_on_s,
                motor_off_s=r.motor_off_s,
                lowpass_hz=r.lowpass_hz,
                sample_rate_hz=100,
                notes="synthetic (experiments/coverage.py)",
            )
        )
    gen.write_folder(folder, files, rows, readme)
    return folder


def _split(name: str, suspensions) -> tuple[str, str]:
    """``rayleigh_k_quad`` -> (``rayleigh_k``, ``quad``); unsuffixed names belong to the
    only suspension of a one-suspension fit."""
    for s in suspensions:
        if name.endswith("_" + s):
            return name[: -len(s) - 1], s
    return name, suspensions[0]


def covered(result, truths=TRUTH, wide: dict | None = None) -> dict:
    """Per parameter: estimate, HAC and white stderr, the 90% interval, covered or not
    (and with ``wide``, stderr by name from a 3x HAC bandwidth, `hac_stderr`)."""
    out = {}
    for name, p in result.parameters.items():
        base, susp = _split(name, result.layout.suspensions)
        true = truths[susp][base]
        lo, hi = interval(p["value"], p["stderr"])
        lo_w, hi_w = interval(p["value"], p["stderr_white"])
        out[name] = dict(
            truth=true,
            value=p["value"],
            stderr=p["stderr"],
            stderr_white=p["stderr_white"],
            lo90=lo,
            hi90=hi,
            covered=bool(lo <= true <= hi),
            covered_white=bool(lo_w <= true <= hi_w),
        )
        if wide is not None:
            lo3, hi3 = interval(p["value"], wide[name])
            out[name].update(stderr_hac3=wide[name], covered_hac3=bool(lo3 <= true <= hi3))
    return out


def binomial_interval(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson 95% interval of a proportion."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return c - h, c + h


def truth_start(dataset: Dataset, truths=TRUTH) -> np.ndarray:
    """The fit's starting vector with k and the torque factor at the truth (nuisance at
    the fit's own defaults): the optimum is the same as from the robust default start,
    reached in fewer steps."""
    recipe = fitmod.default_recipe()
    _, layout, _, theta0 = fitmod.prepare(dataset, recipe)
    for i, spec in enumerate(layout.global_specs):
        base, susp = _split(spec.name, layout.suspensions)
        theta0[i] = spec.to_internal(truths[susp][base])
    return theta0


def assemble(rows, seeds, first_seed, truth, engine, start, wall_s, command=None) -> dict:
    """The coverage summary of per-seed ``rows`` (what `run` writes)."""
    names = list(rows[0]["parameters"]) if rows else []
    summary = {}
    for n in names:
        hits = sum(r["parameters"][n]["covered"] for r in rows)
        hits_w = sum(r["parameters"][n]["covered_white"] for r in rows)
        hits_3 = sum(r["parameters"][n].get("covered_hac3", False) for r in rows)
        vals = np.array([r["parameters"][n]["value"] for r in rows])
        ses = np.array([r["parameters"][n]["stderr"] for r in rows])
        true = rows[0]["parameters"][n]["truth"]
        summary[n] = dict(
            truth=true,
            coverage=hits / len(rows),
            coverage_white=hits_w / len(rows),
            coverage_hac3=hits_3 / len(rows),
            coverage_ci95=binomial_interval(hits, len(rows)),
            mean_estimate=float(vals.mean()),
            sd_estimate=float(vals.std(ddof=1)) if len(vals) > 1 else float("nan"),
            mean_stderr=float(ses.mean()),
            in_band=bool(0.80 <= hits / len(rows) <= 0.97),
        )
    result = dict(
        seeds=len(rows),
        first_seed=first_seed,
        truth=truth,
        engine=engine,
        start=start,
        lm_maxiter=RECIPE.lm_maxiter,
        nominal=0.90,
        band=[0.80, 0.97],
        summary=summary,
        rows=rows,
        wall_s=wall_s,
        interval="log-normal Laplace interval value*exp(+/-1.645 stderr/value), "
        "stderr = HAC (Newey-West) from flighttrain.fit",
    )
    result["command"] = command or (
        f"python experiments/coverage.py --seeds {seeds} --first-seed {first_seed}"
    )
    return result


def write(result: dict, out: Path | None) -> dict:
    """Write ``result`` as ``coverage.{json,md,png}`` into ``out`` (nothing when None)."""
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "coverage.json").write_text(json.dumps(result, indent=2) + "\n")
        (out / "coverage.md").write_text(markdown(result))
        figure(result, out / "coverage.png")
    return result


def merge(paths, out: Path | None) -> dict:
    """One result from several runs' ``coverage.json`` (e.g. seed ranges run in parallel)."""
    parts = [json.loads((Path(p) / "coverage.json").read_text()) for p in paths]
    rows = [r for part in parts for r in part["rows"]]
    first = parts[0]
    cmd = "; ".join(
        part.get("command")
        or f"python experiments/coverage.py --seeds {part['seeds']} --first-seed {part['first_seed']}"
        + f" --out {p}"
        for part, p in zip(parts, paths)
    ) + (
        " (in parallel), then python experiments/coverage.py --merge "
        + " ".join(str(p) for p in paths)
    )
    result = assemble(
        rows,
        len(rows),
        min(part["first_seed"] for part in parts),
        first["truth"],
        first["engine"],
        first["start"],
        sum(part["wall_s"] for part in parts),
        command=cmd,
    )
    result["wall_s_note"] = "sum of the parts' wall times (they ran in parallel)"
    return write(result, out)


def run(
    seeds: int,
    first_seed: int = 1000,
    truth: str = "linear",
    engine: str = "linear",
    out: Path = RESULTS,
    progress=print,
    start: str = "truth",
    suspensions=("quad", "single"),
) -> dict:
    rows = []
    t0 = time.perf_counter()
    for i in range(seeds):
        seed = first_seed + i
        ts = time.perf_counter()
        ds = synthetic_dataset(seed, suspensions=tuple(suspensions), truth=truth)
        res = fitmod.fit(
            ds,
            RECIPE,
            engine=engine,
            theta0=truth_start(ds) if start == "truth" else None,
            robust_start=start != "truth",
        )
        cov = covered(res, wide=hac_stderr(res, 3.0))
        rows.append(
            dict(
                seed=seed, converged=res.converged, parameters=cov, wall_s=time.perf_counter() - ts
            )
        )
        progress(
            f"seed {seed}: "
            + ", ".join(
                f"{n} {c['value']:.4g} [{c['lo90']:.4g}, {c['hi90']:.4g}] "
                f"{'ok' if c['covered'] else 'MISS'}"
                f"/{'ok' if c['covered_hac3'] else 'MISS'}"
                for n, c in cov.items()
            )
            + f" ({time.perf_counter() - ts:.0f} s)"
        )
    result = assemble(rows, seeds, first_seed, truth, engine, start, time.perf_counter() - t0)
    return write(result, out)


def markdown(result: dict) -> str:
    lines = [
        "# Interval coverage of the calibration (synthetic data, known parameters)",
        "",
        f"Generated by `{result.get('command', 'python experiments/coverage.py')}`: "
        f"{result['seeds']} seeds, each the 18-run small-scale design (quad + single rope, "
        "4/10/20 rpm x 3 trials) from the exact model with no unmodelled effects and Table 4.4 "
        f"noise (truth engine: {result['truth']}; fit's last stage: {result['engine']}; "
        f"start: {result.get('start', 'default')}). "
        f"Interval: {result['interval']}. Wall time {result['wall_s']:.0f} s"
        + (f" ({result['wall_s_note']})" if result.get("wall_s_note") else "")
        + ".",
        "",
        "| parameter | truth | coverage of the nominal 90% (HAC) | 95% CI of the coverage | "
        "white-noise GN coverage | HAC, 3x bandwidth | mean estimate | sd of estimates | "
        "mean HAC stderr | in [80%, 97%] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for n, s in result["summary"].items():
        lo, hi = s["coverage_ci95"]
        lines.append(
            f"| {n} | {s['truth']:g} | {s['coverage']:.0%} | [{lo:.0%}, {hi:.0%}] | "
            f"{s['coverage_white']:.0%} | {s['coverage_hac3']:.0%} | "
            f"{s['mean_estimate']:.4g} | "
            f"{s['sd_estimate']:.3g} | {s['mean_stderr']:.3g} | "
            f"{'yes' if s['in_band'] else 'NO'} |"
        )
    rows = result["rows"]
    conv = [r for r in rows if r["converged"]]
    lines += [
        "",
        f"Converged fits (the fit's own criterion within {result['lm_maxiter']} "
        f"Levenberg-Marquardt steps): {len(conv)} of {len(rows)}"
        + (
            " (not converged: seeds "
            + ", ".join(str(r["seed"]) for r in rows if not r["converged"])
            + "); coverage over the converged fits only: "
            + ", ".join(
                f"{n} {sum(r['parameters'][n]['covered'] for r in conv)}/{len(conv)}"
                for n in result["summary"]
            )
            if len(conv) < len(rows) and conv
            else ""
        )
        + ".",
        "",
        "The HAC (Newey-West) errors account for the autocorrelated residuals "
        "(the quad recorder's low-pass filters its noise); the white-noise Gauss-Newton "
        "errors do not, and under-cover on the quad.",
    ]
    low = [n for n, s in result["summary"].items() if s["coverage"] < result["band"][0]]
    if low:
        lines += [
            "",
            "**Below the accepted band:** "
            + ", ".join(
                f"{n} ({result['summary'][n]['coverage']:.0%}; the spread of the estimates is "
                f"{result['summary'][n]['sd_estimate'] / result['summary'][n]['mean_stderr']:.2f}x "
                "the mean HAC stderr)"
                for n in low
            )
            + ". This points to the fit's Newey-West bandwidth being too short for the "
            "low-passed noise: with 3x the bandwidth "
            "(`flighttrain.uncertainty.hac_stderr(result, 3.0)`) the "
            "coverage is "
            + ", ".join(f"{n} {result['summary'][n]['coverage_hac3']:.0%}" for n in low)
            + " on the same seeds (a choice made after seeing them: to be confirmed on "
            "fresh seeds before the report adopts it).",
        ]
    lines.append("")
    return "\n".join(lines)


def figure(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(result["summary"])
    fig, axes = plt.subplots(
        1, len(names) + 1, figsize=(4 * (len(names) + 1), 4), constrained_layout=True
    )
    for ax, n in zip(axes[:-1], names):
        rows = result["rows"]
        order = np.argsort([r["parameters"][n]["value"] for r in rows])
        for j, i in enumerate(order):
            c = rows[i]["parameters"][n]
            ax.plot([c["lo90"], c["hi90"]], [j, j], color="C0" if c["covered"] else "C3", lw=1.5)
            ax.plot(c["value"], j, ".", color="k", ms=3)
        ax.axvline(result["summary"][n]["truth"], color="k", lw=1, ls="--")
        ax.set(
            title=f"{n}: {result['summary'][n]['coverage']:.0%} cover",
            xlabel=n,
            ylabel="seed (sorted by estimate)",
        )
    ax = axes[-1]
    cov = [result["summary"][n]["coverage"] for n in names]
    ci = np.array([result["summary"][n]["coverage_ci95"] for n in names])
    x = np.arange(len(names))
    ax.errorbar(x, cov, yerr=[np.array(cov) - ci[:, 0], ci[:, 1] - np.array(cov)], fmt="o")
    ax.axhspan(0.80, 0.97, color="C2", alpha=0.15, label="accepted band")
    ax.axhline(0.90, color="k", lw=0.8, ls="--", label="nominal 90%")
    ax.set_xticks(x, names, rotation=30, fontsize=8)
    ax.set(ylim=(0.5, 1.02), ylabel="coverage", title=f"{result['seeds']} seeds")
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--first-seed", type=int, default=1000)
    ap.add_argument("--suspensions", default="quad,single")
    ap.add_argument("--truth", choices=("linear", "diffrax"), default="linear")
    ap.add_argument("--engine", choices=("linear", "diffrax"), default="linear")
    ap.add_argument(
        "--start",
        choices=("truth", "default"),
        default="truth",
        help="fit start: k and factor at the truth, or the robust default start",
    )
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--merge", nargs="+", type=Path, help="merge these runs' output folders")
    args = ap.parse_args(argv)
    if args.merge:
        res = merge(args.merge, args.out)
    else:
        res = run(
            args.seeds,
            args.first_seed,
            args.truth,
            args.engine,
            args.out,
            start=args.start,
            suspensions=args.suspensions.split(","),
        )
    for n, s in res["summary"].items():
        print(
            f"{n}: coverage {s['coverage']:.0%} (95% CI {s['coverage_ci95'][0]:.0%}-"
            f"{s['coverage_ci95'][1]:.0%}), white {s['coverage_white']:.0%}"
        )
    print(f"wrote {args.out}/coverage.json, coverage.md, coverage.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
