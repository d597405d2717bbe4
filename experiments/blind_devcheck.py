"""DEV check of `flighttrain diagnose` on chosen blind-benchmark cases (issue 13).

    nice -n 5 .venv/bin/python experiments/blind_devcheck.py --seed 1001 --family b \\
        --effect torque_ramp --form lag --level 8 --out out/devcheck/lag_1001.json

Development only: the per-set seed must lie in the registry's dev range
(`experiments/blind/registry.toml` [seeds] dev_range), never a registered one. One set
of the registry's layout is drawn (`blind_registered.draw_set`), its effect's generator
form fixed with ``--form`` (family b's torque_ramp ``lag``/``scurve``, sensor_lowpass
``butterworth4``/``moving_average``) and scaled to ``--level`` noise units
(`blind_registered.scale_to_level`), written (SYNTHETIC) and diagnosed; the row
(truth, verdict, class verdict, ranking, wall time) goes to ``--out`` as JSON. A
before/after comparison runs the same command with the old code first on PYTHONPATH.
Exit 2 on bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from flighttrain.runtime import one_blas_thread  # noqa: E402

one_blas_thread()  # before numpy loads OpenBLAS, as in a command's process

from experiments import blind_registered as br  # noqa: E402
from experiments.blind_registry import RegistryError, load_registry  # noqa: E402

REGISTRY = ROOT / "experiments" / "blind" / "registry.toml"


def run_case(seed: int, family: str, effect: str, form: str | None, level: float, folder: Path):
    """Draw, scale, write and diagnose one dev case; returns its row (a dict)."""
    from experiments import blind_benchmark as bb

    import flighttrain
    from flighttrain.diagnose import diagnose
    from flighttrain.imu import load_folder

    reg = load_registry(REGISTRY)
    lo, hi = reg.seeds.dev_range
    if not lo <= seed <= hi:
        raise RegistryError(f"--seed {seed}: not in the dev range [{lo}, {hi}]")
    t0 = time.perf_counter()
    systems = {s: flighttrain.load_system(s) for s in ("quad", "single")}
    spec = dict(family=family, effect=effect, part="curve" if level else "headline", seed=seed)
    truth = br.draw_set(spec, reg)
    if form is not None:
        truth["effect_params"]["form"] = form
    size = float("nan")
    if effect != "none":
        if level:
            size, _ = br.scale_to_level(truth, systems, reg, family, level)
        else:
            size = br.effect_size_noise(truth, systems, reg, family)
    record, make = br._records(family)
    effects = {} if effect == "none" else {effect: make(effect, truth["effect_params"])}
    bb.make_set(
        folder,
        truth,
        bb.LAYOUTS[reg.layout],
        systems,
        record=record,
        effects=effects,
        motor_time_error_s=truth["motor_time_error_s"],
    )
    res = diagnose(load_folder(folder), max_effects=1).to_json()
    return dict(
        label="DEV (synthetic, dev seed; not a result)",
        seed=seed,
        family=family,
        truth=effect,
        form=form,
        level=level,
        magnitude_noise=size,
        effect_params=truth["effect_params"],
        motor_time_error_s=truth["motor_time_error_s"],
        verdict=res["verdict"],
        verdict_class=res.get("verdict_class"),
        ranking=[
            dict(effect=e["effect"], z_min=e["z_min"], score=e["score"], passes=e["passes"])
            for e in res["ranking"]
        ],
        margin=res["rounds"][0]["margin"] if res["rounds"] else None,
        wall_s=time.perf_counter() - t0,
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="DEV check of diagnose on one chosen case")
    ap.add_argument("--seed", type=int, required=True, help="per-set seed in the dev range")
    ap.add_argument("--family", choices=("a", "b"), required=True)
    ap.add_argument("--effect", required=True)
    ap.add_argument("--form", default=None)
    ap.add_argument("--level", type=float, default=8.0, help="noise units; 0: physical draw")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    try:
        row = run_case(
            a.seed, a.family, a.effect, a.form, a.level, a.out.with_suffix("").with_name(
                a.out.stem + "_data"
            )
        )
    except (RegistryError, ValueError, KeyError) as exc:
        print(f"blind_devcheck: {exc}", file=sys.stderr)
        return 2
    a.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = a.out.with_suffix(".tmp")
    tmp.write_text(json.dumps(row, indent=1, default=float) + "\n")
    tmp.replace(a.out)
    print(f"{a.out}: verdict {row['verdict']} class {row['verdict_class']} ({row['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
