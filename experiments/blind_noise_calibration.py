"""Calibration of the diagnosis's noise-spectrum evidence and combined z on none sets
(issue 13, item 4). DEV seeds only; everything here is SYNTHETIC.

Two parts:

``--part noise`` (seconds): the null of one held-out noise test
(`flighttrain.noise_evidence`). For each dev seed, the quiet seconds before motor-on
of a none set's runs (the generator's noise: white sensor noise, quantised, through the
manifest's declared filter where it names one) are split as a leave-one-trial-out fold
would split them, and the held-out half's spectrum is scored at a filter that does
NOT act (a candidate low-pass of time constant ``--tau-s``); the deviances should
follow 1/2 chi2_0 + 1/2 chi2_1: mean 1/2, variance 5/4, P(dev > 9) = 0.00135.

``--part diagnose`` (minutes per set): ``diagnose`` on whole none sets of both
families (the registry's layout, per-set dev seeds ``--seed0 ..``); per set the
largest round-1 held-out ``z_min`` and whether any candidate passed; the fraction above
z_crit (target <= 1 % over >= 100 sets). Rows are appended to ``--out`` (JSON lines,
resumable); the summary prints the fraction with its count. Labelled DEV.

    nice -n 5 .venv/bin/python experiments/blind_noise_calibration.py --part noise --n 400
    nice -n 5 .venv/bin/python experiments/blind_noise_calibration.py --part diagnose \\
        --n 4 --seed0 1100 --out out/noise_calibration/diagnose_dev.jsonl
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from experiments.blind_registry import RegistryError, load_registry  # noqa: E402

REGISTRY = ROOT / "experiments" / "blind" / "registry.toml"
QUIET_S = 20.0  # seconds before motor-on in the registry's layout (t_on = 20 s)


def _dev_check(seed: int) -> None:
    lo, hi = load_registry(REGISTRY).seeds.dev_range
    if not lo <= seed <= hi:
        raise RegistryError(f"seed {seed}: not in the dev range [{lo}, {hi}]")


def quiet_dataset(seed: int, n_runs: int = 6, suspension: str = "quad"):
    """``n_runs`` runs of the generator's quiet noise before motor-on (SYNTHETIC, seed
    ``seed``): white noise of the suspension's rms (Table 4.4) through the manifest's
    declared filter (quad: 3 Hz Butterworth), quantised like the recorder."""
    import dataclasses

    from experiments import blind_benchmark as bb
    from experiments import generators as gen

    from flighttrain.imu import Dataset, Run

    rng = np.random.default_rng(seed)
    t = np.arange(int(QUIET_S * gen.SAMPLE_RATE_HZ) + 50) / gen.SAMPLE_RATE_HZ
    lp = bb.MANIFEST_LOWPASS[suspension]
    runs = []
    for i in range(n_runs):
        x = rng.standard_normal(t.size + gen.FILTER_PREROLL) * bb.NOISE[suspension]
        if lp is not None:
            rec = gen.SensorLowpass(cutoff_hz=float(lp))
            x = rec.apply(x / rec.noise_gain())
        x = gen.quantise(x[gen.FILTER_PREROLL :])
        runs.append(
            Run(
                run_id=f"r{i}", file=f"r{i}.csv", suspension=suspension, advertised_rpm=10,
                load_rpm=10, direction="cw", trial=i % 2 + 1, motor_on_s=QUIET_S,
                motor_off_s=QUIET_S + 20, lowpass_hz=lp, sample_rate_hz=100, notes="",
                metadata={}, t=t, pitch_deg=x,
            )
        )
    return dataclasses.replace(Dataset(folder=Path("synthetic"), runs=()), runs=tuple(runs))


def noise_null(seeds, tau_s: float, suspension: str = "quad") -> np.ndarray:
    """Held-out noise deviances (one per seed and trial fold) at a candidate second-order
    low-pass of ``tau_s`` (zeta 1/sqrt 2) that the noise did not go through."""
    from flighttrain.filters import second_order_gain
    from flighttrain.noise_evidence import noise_spectra, recorder_noise_evidence

    out = []
    for seed in seeds:
        ds = quiet_dataset(int(seed), suspension=suspension)
        for trial in (1, 2):
            held = {r.run_id for r in ds.runs if r.trial == trial}
            for spec in noise_spectra(ds, 0.5, run_ids=held):
                gain = second_order_gain(spec["freqs_hz"], tau_s, 1 / math.sqrt(2))
                out.append(recorder_noise_evidence(spec, gain)["deviance"])
    return np.asarray(out)


def diagnose_none(seed: int, family: str, data_dir: Path) -> dict:
    """``diagnose`` on one none set (family ``family``, per-set dev seed ``seed``)."""
    from experiments import blind_devcheck as dc

    row = dc.run_case(seed, family, "none", None, 0.0, data_dir / f"none_{family}_{seed}")
    zs = [e["z_min"] for e in row["ranking"]]
    return dict(
        label="DEV none set (synthetic)",
        seed=seed,
        family=family,
        verdict=row["verdict"],
        z_max=max(zs),
        top=row["ranking"][0]["effect"],
        wall_s=row["wall_s"],
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="noise-evidence / combined-z calibration (DEV)")
    ap.add_argument("--part", choices=("noise", "diagnose"), required=True)
    ap.add_argument("--n", type=int, default=400)
    ap.add_argument("--seed0", type=int, default=1000)
    ap.add_argument("--tau-s", type=float, default=0.05)
    ap.add_argument("--z-crit", type=float, default=3.0)
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "noise_calibration" / "dev.jsonl")
    a = ap.parse_args(argv)
    seeds = list(range(a.seed0, a.seed0 + a.n))
    try:
        for s in (seeds[0], seeds[-1]):
            _dev_check(s)
    except RegistryError as exc:
        print(f"blind_noise_calibration: {exc}", file=sys.stderr)
        return 2
    if a.part == "noise":
        d = noise_null(seeds, a.tau_s)
        print(
            f"DEV noise null ({len(d)} held-out tests, seeds {seeds[0]}-{seeds[-1]}, tau "
            f"{a.tau_s} s): mean {d.mean():.3f} (1/2), var {d.var():.3f} (5/4), "
            f"P(dev > 2.71) {np.mean(d > 2.71):.3f} (0.05), P(dev > 9) {np.mean(d > 9):.4f} (0.0013)"
        )
        return 0
    a.out.parent.mkdir(parents=True, exist_ok=True)
    done = set()
    if a.out.exists():
        done = {(r["seed"], r["family"]) for r in map(json.loads, a.out.read_text().splitlines())}
    for k, seed in enumerate(seeds):
        fam = "ab"[k % 2]
        if (seed, fam) in done:
            continue
        row = diagnose_none(seed, fam, a.out.parent / "data")
        with a.out.open("a") as f:
            f.write(json.dumps(row, default=float) + "\n")
    rows = [json.loads(x) for x in a.out.read_text().splitlines()]
    above = [r["z_max"] > a.z_crit for r in rows]
    false = [r["verdict"] != "none" for r in rows]
    print(
        f"DEV none sets: {len(rows)}; max round-1 z above {a.z_crit}: {sum(above)} "
        f"({np.mean(above):.1%}); a named verdict: {sum(false)} ({np.mean(false):.1%})"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
