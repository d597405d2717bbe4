"""The pre-registered blind benchmark of `flighttrain diagnose` (issue 13).

    python experiments/blind_benchmark.py --registry experiments/blind/registry.toml \\
        [--family a|b] [--dev SEED] [--part headline|curve] [--limit N] [--workers 2]

Plans every set of the registry (`experiments/blind/registry.toml`) from its master
seed (the registered one, or a dev seed with ``--dev``), then per set, in a process
pool: draws the truth, measures the effect's size in noise units (scaling it to the
level on the detection curve), writes the folder (SYNTHETIC, no family label) and runs
`diagnose` on the folder alone. Each finished set is appended to a partial file
(``<name>.partial.jsonl``): a rerun of the same command resumes. When all planned sets
are done it writes ``<name>.{json,md,png}``, ``name`` = ``blind_registered`` (or
``blind_dev_<seed>`` with ``--dev``; a dev run never writes the registered name;
a supplement registry, whose ``[supplement] cells`` list the curve cells it draws anew
for the registration it completes, writes ``blind_registered_supplement``, pooled with
its base by `experiments/blind_pooled.py`),
scored by `experiments/blind_scoring.py`. A set the generator cannot make is dropped
with its reason, a folder the method refuses is scored as the verdict ``refused``
(`run_one`); a run resumes in any checkout whose method tree (``src/``) is the run's
(`method_tree`). ``--family``/``--part``/``--limit`` select
from the full plan (set ids and seeds do not change). Exit 2 on bad input.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import multiprocessing
import os
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from experiments import blind_scoring as scoring  # noqa: E402
from experiments.blind_registry import Registry, RegistryError, load_registry  # noqa: E402

RESULTS = ROOT / "experiments" / "results"
REF_RPM = 20


def plan(reg: Registry, master_seed: int) -> list[dict]:
    """Every set of the registration: ``dict(set_id, family, effect, part, level, seed)``,
    in a shuffled order (ids reveal neither family nor effect)."""
    rng = np.random.default_rng([master_seed, reg.version])
    if reg.cells:  # a supplement: only the registry's listed curve cells
        specs = [
            dict(family=fam, effect=eff, part="curve", level=lvl)
            for eff, lvl, fam, n in reg.cells
            for _ in range(n)
        ]
        return _shuffled(specs, rng, "sup")
    specs = []
    for fam in reg.sets.families:
        for eff in reg.sets.effects:
            specs += [
                dict(family=fam, effect=eff, part="headline", level=None)
            ] * reg.sets.per_effect
        specs += [dict(family=fam, effect="none", part="headline", level=None)] * reg.sets.n_none
    fams = reg.sets.families
    for eff in reg.sets.effects:
        for lvl in reg.curve.levels_noise:
            specs += [
                dict(family=fams[k % len(fams)], effect=eff, part="curve", level=lvl)
                for k in range(reg.curve.per_level)
            ]
    return _shuffled(specs, rng, "set")


def _shuffled(specs: list[dict], rng, prefix: str) -> list[dict]:
    """``specs`` in a shuffled order with ids ``<prefix>_NNN`` and a seed each."""
    order = rng.permutation(len(specs))
    seeds = rng.integers(1, 2**31 - 1, size=len(specs))
    return [
        dict(specs[j], set_id=f"{prefix}_{i + 1:03d}", seed=int(seeds[i]))
        for i, j in enumerate(order)
    ]


def _records(family: str):
    from experiments import generators as gen
    from experiments import generators_b as gb

    if family == "a":
        return gen.record_run, lambda name, p: p
    return gb.record_run, gb.make_effect


def draw_set(spec: dict, reg: Registry) -> dict:
    """The set's truth before scaling: base draws (k, torque factor, run seed) as the
    family-a benchmark, the family's effect parameters, the magnitude parameter drawn in
    its physical range (log-uniform when registered so), the motor-time error."""
    from experiments import blind_benchmark as bb
    from experiments import generators_b as gb

    rng = np.random.default_rng(spec["seed"])
    truth = bb.draw_truth(spec["effect"], rng)
    if spec["family"] == "b":
        truth["effect_params"] = gb.draw_params(spec["effect"], rng)
    truth["motor_time_error_s"] = float(rng.choice(reg.motor_time_error_s))
    if spec["effect"] != "none":
        pr = reg.physical[spec["effect"]]
        lo, hi = pr.lo, pr.hi
        mag = math.exp(rng.uniform(math.log(lo), math.log(hi))) if pr.log else rng.uniform(lo, hi)
        if spec["part"] == "curve":
            mag = math.sqrt(lo * hi)  # the scaling's start
        old = truth["effect_params"].get(pr.param, 1.0)
        truth["effect_params"][pr.param] = math.copysign(mag, old)
    return truth


def _reference_record(truth: dict, with_effect: bool, systems: dict, reg: Registry, family: str):
    """The noise-free 20 rpm reference-suspension record (deg), trial 1, the set's seed."""
    from experiments import blind_benchmark as bb

    record, make = _records(family)
    name = truth["effect"]
    effects = {name: make(name, truth["effect_params"])} if with_effect else {}
    return bb.noise_free_record(
        truth,
        systems,
        reg.noise_reference,
        REF_RPM,
        bb.LAYOUTS[reg.layout]["after_off_s"],
        effects,
        with_effect,
        record=record,
        motor_time_error_s=truth["motor_time_error_s"],
    )


def effect_size_noise(truth: dict, systems: dict, reg: Registry, family: str, base=None) -> float:
    """The effect's largest change of the reference record in noise rms (drift: its
    largest excursion over that record, drawn with the set's seed)."""
    from experiments import blind_benchmark as bb
    from experiments import generators as gen

    noise = bb.NOISE[reg.noise_reference]
    if truth["effect"] == "none":
        return float("nan")
    if truth["effect"] == "gyro_drift":
        _, make = _records(family)
        t = np.arange(0, gen.MOTOR_OFF_S[REF_RPM] + bb.LAYOUTS[reg.layout]["after_off_s"], 0.01)
        d = make("gyro_drift", truth["effect_params"])
        if isinstance(d, dict):
            d = gen.GyroDrift(**d)
        return float(np.max(np.abs(d.sample(t, np.random.default_rng(truth["seed"]))))) / noise
    if base is None:
        base = _reference_record(truth, False, systems, reg, family)
    with_eff = _reference_record(truth, True, systems, reg, family)
    return float(np.max(np.abs(with_eff - base))) / noise


def _base_record(truth: dict, systems: dict, reg: Registry, family: str):
    """The reference record without the effect, made once per set for its sizing (None
    for the drift, sized without a solve)."""
    if truth["effect"] == "gyro_drift":
        return None
    return _reference_record(truth, False, systems, reg, family)


def scale_to_level(truth, systems, reg, family, level: float, max_tries: int = 8):
    """Scale the magnitude parameter until the size is within the registry's tolerance
    of ``level`` (noise units); secant in log-log. Returns (size, tries)."""
    pr = reg.physical[truth["effect"]]
    p = truth["effect_params"]
    base = _base_record(truth, systems, reg, family)
    slope = -1.0 if pr.inverse else 1.0
    prev = None
    size = effect_size_noise(truth, systems, reg, family, base)
    for tries in range(1, max_tries + 1):
        if size > 0 and abs(size / level - 1) <= reg.curve.scale_tolerance:
            return size, tries
        val = abs(p[pr.param])
        if prev is not None and prev[1] > 0 and size > 0 and prev[0] != val:
            est = math.log(size / prev[1]) / math.log(val / prev[0])
            if math.isfinite(est) and abs(est) > 0.1:
                slope = math.copysign(min(abs(est), 5.0), est)
        step = (level / max(size, 1e-9)) ** (1.0 / slope)
        new = val * min(max(step, 0.05), 20.0)
        if pr.param == "cutoff_hz":
            new = min(new, 45.0)
        prev = (val, size)
        p[pr.param] = math.copysign(new, p[pr.param])
        size = effect_size_noise(truth, systems, reg, family, base)
    return size, max_tries


#: `bracket_to_level`'s coarse grid: the start value times these factors (log10)
BRACKET_DECADES = (-3.0, -2.0, -1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0, 3.0)


def _set_magnitude(p: dict, param: str, co_scaled, value: float, start: dict) -> None:
    """``p[param]`` set to ``value`` (the draw's sign kept), each ``co_scaled`` parameter
    scaled by the same factor from its ``start`` value."""
    factor = value / abs(start[param])
    p[param] = math.copysign(value, start[param])
    for name in co_scaled:
        if name in start:  # a family's form may not have it
            p[name] = start[name] * factor


def _good(x: float) -> bool:
    return math.isfinite(x) and x > 0


def _candidates(pts: dict, level: float, tol: float, centre: float) -> list:
    """Grid points within the tolerance ``(dist, v, None)`` and grid intervals holding the
    level ``(dist, a, b)``, nearest the physical range's centre (log distance) first."""
    g = sorted(pts)
    out = [
        (abs(math.log(v / centre)), v, None)
        for v in g
        if _good(pts[v]) and abs(pts[v] / level - 1) <= tol
    ]
    out += [
        (abs(math.log(math.sqrt(a * b) / centre)), a, b)
        for a, b in zip(g, g[1:])
        if _good(pts[a]) and _good(pts[b]) and (pts[a] - level) * (pts[b] - level) < 0
    ]
    return sorted(out, key=lambda c: c[0])


def _extend(pts: dict, size_at, level: float, found, cap: float, decades: int = 8) -> None:
    """Grow the grid by a decade at an end where the size still moves towards the level,
    until ``found()`` or ``decades`` steps."""
    for _ in range(decades):
        if found():
            return
        g = sorted(pts)
        grew = False
        for end, nxt, f in ((g[-1], g[-2], 10.0), (g[0], g[1], 0.1)):
            toward = (pts[end] - pts[nxt]) * (level - pts[end]) > 0
            if _good(pts[end]) and _good(pts[nxt]) and end * f <= cap and toward:
                pts[end * f] = size_at(end * f)
                grew = True
        if not grew:
            return


def _dip(pts: dict, size_at, level: float, steps: int = 6) -> None:
    """Golden-section search (log value) of the grid's deepest interior dip above the
    level, adding its points, until one lies below the level."""
    g = sorted(pts)
    dips = [
        (pts[m], a, b)
        for a, m, b in zip(g, g[1:], g[2:])
        if _good(pts[m]) and pts[m] < min(pts[a], pts[b]) and pts[m] > level
    ]
    for _, a, b in sorted(dips)[:1]:
        lo_x, hi_x = math.log(a), math.log(b)
        for _ in range(steps):
            x1 = hi_x - 0.618 * (hi_x - lo_x)
            x2 = lo_x + 0.618 * (hi_x - lo_x)
            s1, s2 = size_at(math.exp(x1)), size_at(math.exp(x2))
            pts[math.exp(x1)], pts[math.exp(x2)] = s1, s2
            if not (_good(s1) and _good(s2)) or min(s1, s2) < level:
                return
            lo_x, hi_x = (lo_x, x2) if s1 < s2 else (x1, hi_x)


def _regula_falsi(size_at, a: tuple, b: tuple, level: float, tol: float, steps: int):
    """Illinois regula falsi on log size against log value from the bracket ``a``,
    ``b`` (value, size); returns ``(size, steps taken)``."""
    (xa, fa), (xb, fb) = ((math.log(v), math.log(sz / level)) for v, sz in (a, b))
    size, taken = b[1], 0
    for _ in range(steps):
        x = xb - fb * (xb - xa) / (fb - fa)
        size = size_at(math.exp(x))
        taken += 1
        if not _good(size) or abs(size / level - 1) <= tol:
            break
        fx = math.log(size / level)
        if fx * fb < 0:
            xa, fa = xb, fb
        else:
            fa /= 2.0
        xb, fb = x, fx
    return size, taken


def _size_probe(truth, systems, reg, family, start: dict):
    """``size_at(value)``: the set's size (noise units) with its magnitude parameter at
    ``value`` (NaN where the generator cannot make the truth)."""
    from flighttrain.errors import FlightTrainError

    pr = reg.physical[truth["effect"]]
    co = reg.curve.co_scaled.get(truth["effect"], ())
    base = _base_record(truth, systems, reg, family)

    def size_at(value):
        _set_magnitude(truth["effect_params"], pr.param, co, value, start)
        try:
            return effect_size_noise(truth, systems, reg, family, base)
        except FlightTrainError:  # a truth solve the generator cannot make at this value
            return math.nan

    return size_at


def bracket_to_level(truth, systems, reg, family, level: float, max_refine: int = 8):
    """Size the set to ``level`` (noise units) by a bracket search on the magnitude
    parameter (the registry's ``sizing = "bracket"``): the size on a coarse grid of
    the start value times 10^`BRACKET_DECADES`, the grid interval holding the level
    that lies nearest the physical range, then regula falsi in log-log (Illinois) to
    within the registry's tolerance. Unlike the secant of `scale_to_level` it copes
    with sizes that saturate or pass through zero (a stop impulse that equals the
    nominal one). ``co_scaled`` parameters of the registry (e.g. the COM offset's
    other component) scale with it. A size still moving towards the level at an end of
    the grid extends it by decades (8 at most); a level below an interior dip of the
    grid is looked for by a golden-section search of the deepest dip (6 steps: a
    minimum is resolved to ~5 % of its interval in log value, so a level below a narrow
    dip's resolved depth stays out of reach). Returns ``(size, tries, reachable)``:
    ``reachable`` the (min, max) size met (the level was not reached outside it)."""
    pr = reg.physical[truth["effect"]]
    co = reg.curve.co_scaled.get(truth["effect"], ())
    start = dict(truth["effect_params"])
    v0 = abs(start[pr.param])
    size_at = _size_probe(truth, systems, reg, family, start)
    cap = 45.0 if pr.param == "cutoff_hz" else math.inf
    pts = {v: size_at(v) for v in {min(v0 * 10.0**d, cap) for d in BRACKET_DECADES}}
    tol, centre = reg.curve.scale_tolerance, math.sqrt(pr.lo * pr.hi)
    found = lambda: _candidates(pts, level, tol, centre)  # noqa: E731
    _extend(pts, size_at, level, found, cap)
    if not found():  # a dip between grid points (a stop equal to the nominal one)
        _dip(pts, size_at, level)
    ok = [x for x in pts.values() if _good(x)]
    reachable = (min(ok), max(ok)) if ok else (math.nan, math.nan)
    tries, cands = len(pts), found()
    if not cands or cands[0][2] is None:  # a grid point, or out of reach: the nearest
        near = (
            cands[0][1]
            if cands
            else min(
                (v for v in pts if _good(pts[v])),
                key=lambda v: abs(math.log(pts[v] / level)),
                default=v0,
            )
        )
        _set_magnitude(truth["effect_params"], pr.param, co, near, start)
        return pts.get(near, math.nan), tries, reachable
    _, va, vb = cands[0]
    size, taken = _regula_falsi(size_at, (va, pts[va]), (vb, pts[vb]), level, tol, max_refine)
    return size, tries + taken, reachable


def run_one(spec: dict, reg_path: str, data_dir: str) -> dict:
    """Worker: draw, size (and scale), write and diagnose one set; returns its row
    (with the truth, which stays out of the data folder).

    Two outcomes are rows, not failures, since a rerun would only repeat them: a set the
    generator cannot make (a `FlightTrainError` while drawing, sizing or writing it, e.g.
    a truth solve past its step limit) is ``dropped`` with its ``drop_reason``, as a set
    whose size misses its level; a set whose folder the method refuses (a
    `FlightTrainError` of `load_folder` or `diagnose`, e.g. its outlier screen) has the
    verdict ``refused`` and the one-line ``refusal`` (scored as its own outcome:
    `experiments.blind_scoring.outcome`). Any other exception fails the set (retried on
    a rerun)."""
    from flighttrain.errors import FlightTrainError

    t0 = time.perf_counter()
    reg = load_registry(Path(reg_path))
    try:
        row, folder = _make(spec, reg, data_dir)
    except FlightTrainError as err:
        row = dict(
            spec,
            truth=spec["effect"],
            magnitude_noise=float("nan"),
            dropped=True,
            drop_reason=f"generator: {_one_line(err)}",
            verdict=None,
        )
        return dict(row, wall_s=time.perf_counter() - t0)
    if folder is None:
        return dict(row, wall_s=time.perf_counter() - t0)
    try:
        verdict = _diagnose(folder, reg.method)
    except FlightTrainError as err:
        verdict = dict(
            verdict="refused",
            refusal=_one_line(err),
            class_members=[],
            top=None,
            z_top=None,
            ranking=[],
        )
    return dict(row, **verdict, wall_s=time.perf_counter() - t0)


def _one_line(err: Exception, limit: int = 600) -> str:
    text = " ".join(str(err).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _make(spec: dict, reg: Registry, data_dir: str) -> tuple[dict, Path | None]:
    """The set's row before its verdict and its written folder (None when the set is
    dropped: its size off its level)."""
    from experiments import blind_benchmark as bb

    import flighttrain

    layout = bb.LAYOUTS[reg.layout]
    systems = {s: flighttrain.load_system(s) for s in ("quad", "single")}
    truth = draw_set(spec, reg)
    fam = spec["family"]
    dropped = False
    reachable = None
    if spec["part"] == "curve":
        if reg.curve.sizing == "bracket":
            size, _, reachable = bracket_to_level(truth, systems, reg, fam, spec["level"])
        else:
            size, _ = scale_to_level(truth, systems, reg, fam, spec["level"])
        dropped = not abs(size / spec["level"] - 1) <= reg.curve.scale_tolerance
    else:
        size = effect_size_noise(truth, systems, reg, fam)
    row = dict(
        spec,
        truth=spec["effect"],
        magnitude_noise=size,
        effect_params=truth["effect_params"],
        motor_time_error_s=truth["motor_time_error_s"],
        dropped=dropped,
        verdict=None,
    )
    if spec["effect"] != "none":
        row["beyond_physical"] = not reg.physical[spec["effect"]].contains(
            truth["effect_params"][reg.physical[spec["effect"]].param]
        )
    if dropped and reachable is not None:
        lo_s, hi_s = reachable
        return dict(
            row,
            drop_reason=f"size off its level (sizes {lo_s:.3g}-{hi_s:.3g} "
            f"noise units met on the bracket grid)",
            reachable_noise=list(reachable),
        ), None
    if dropped:
        return dict(row, drop_reason="size off its level"), None
    record, make = _records(fam)
    effects = (
        {}
        if spec["effect"] == "none"
        else {spec["effect"]: make(spec["effect"], truth["effect_params"])}
    )
    folder = Path(data_dir) / spec["set_id"]
    bb.make_set(
        folder,
        truth,
        layout,
        systems,
        record=record,
        effects=effects,
        motor_time_error_s=truth["motor_time_error_s"],
    )
    return row, folder


def _diagnose(folder: Path, method: dict) -> dict:
    """The method on the folder alone, with the registry's settings: the row's verdict
    fields."""
    from experiments import blind_benchmark as bb

    from flighttrain.diagnose import diagnose
    from flighttrain.imu import load_folder

    res = diagnose(
        load_folder(folder),
        candidates=None if method["candidates"] == "all" else method["candidates"],
        max_effects=int(method["max_effects"]),
        cv=method["cv"],
    ).to_json()
    bb.release_compiled()  # only when the worker's memory maps pile up
    top = res["ranking"][0]
    return dict(
        verdict=res["verdict"],  # one name, or a class 'a|b' (flighttrain.verdict)
        class_members=(res.get("verdict_class") or {}).get("members", []),
        top=top["effect"],
        z_top=top["z_min"],
        ranking=[
            dict(effect=e["effect"], z_min=e["z_min"], delta_bic=e["delta_bic"])
            for e in res["ranking"]
        ],
    )


def _worker_init() -> None:
    """A worker process is set up as a command's (`flighttrain.pipeline.configure_process`:
    the persistent compile cache, equinox's checks as NaN, freed memory kept): without it
    every worker compiled every program of every set afresh (~100-200 s of a set's
    179-838 s in the first registered subset)."""
    from flighttrain.pipeline import configure_process

    configure_process()


def _git(*args: str) -> str:
    return subprocess.run(
        ["git", *args], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout.strip()


def method_commit() -> str:
    """``git rev-parse HEAD`` of the checkout (``+dirty`` with uncommitted changes)."""
    try:
        head = _git("rev-parse", "HEAD")
        dirty = _git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def method_tree(commit: str | None = None) -> str:
    """The git tree of the method, ``src/`` (the package `diagnose` runs), at ``commit``
    (default the checkout, ``+dirty`` with uncommitted changes under ``src/``). Two
    checkouts with the same tree run the same method whatever else (this harness, the
    results) they change, so a run resumes across them."""
    try:
        if commit is not None:
            return _git("rev-parse", f"{commit.removesuffix('+dirty')}:src")
        dirty = _git("status", "--porcelain", "--untracked-files=no", "--", "src")
        return _git("rev-parse", "HEAD:src") + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _same_method(old: dict, header: dict) -> bool:
    if old.get("commit") == header["commit"]:
        return True
    tree = old.get("method_tree") or method_tree(str(old.get("commit")))
    return "unknown" not in tree and "+dirty" not in tree and tree == header.get("method_tree")


def read_partial(path: Path, header: dict, method: bool = True) -> tuple[dict | None, list[dict]]:
    """The partial file's header and the rows already done; `RegistryError` when the
    file belongs to another run (another registry, seed or, with ``method``, method:
    the same commit, or the same method tree, `method_tree`)."""
    if not path.exists():
        return None, []
    lines = path.read_text().splitlines()
    if not lines:
        return None, []
    old = json.loads(lines[0])
    for key in ("registry_sha256", "master_seed"):
        if old.get(key) != header[key]:
            raise RegistryError(
                f"{path}: partial results of another run ({key} {old.get(key)} != "
                f"{header[key]}); move it away to start afresh"
            )
    if method and not _same_method(old, header):
        raise RegistryError(
            f"{path}: partial results of another method (commit {old.get('commit')}, "
            f"its src/ tree differs from this checkout's {header.get('method_tree')}); "
            "move it away to start afresh"
        )
    rows = []
    for i, line in enumerate(lines[1:], start=2):
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            if i != len(lines):  # a torn last line (killed mid-write) is dropped
                raise RegistryError(f"{path}:{i}: unreadable line") from None
    return old, rows


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def finish(rows, reg, header, out: Path, wall_s: float, families, limits_out=None) -> dict:
    """Score the rows and write ``out``.json/.md/.png (and, for the complete registered
    run, ``limits_out``.json/.md/.png: the detection limits alone)."""
    from experiments import blind_report

    used = [r for r in rows if not r.get("dropped") and r.get("verdict") is not None]
    doc = dict(
        commit=header["commit"],
        method_tree=header.get("method_tree"),
        command=header["command"],
        registry=header["registry"],
        registry_sha256=header["registry_sha256"],
        master_seed=header["master_seed"],
        dev=header["dev"],
        resumed_sets=header.get("resumed_sets", 0),
        synthetic="SYNTHETIC sets: experiments/generators.py (a), "
        "experiments/generators_b.py (b), seeds per set below",
        n_sets=len(used),
        n_dropped=sum(bool(r.get("dropped")) for r in rows),
        **scoring.score(used, reg.sets.effects, families),
        wall_s=wall_s,
        sets=rows,
    )
    _write_atomic(out.with_suffix(".json"), json.dumps(doc, indent=1, default=float) + "\n")
    _write_atomic(out.with_suffix(".md"), blind_report.markdown(doc, reg))
    blind_report.figure(doc, out.with_suffix(".png"))
    if limits_out is not None:
        lim = limits_json(doc, reg)
        _write_atomic(limits_out.with_suffix(".json"), json.dumps(lim, indent=1) + "\n")
        _write_atomic(limits_out.with_suffix(".md"), blind_report.limits_markdown(doc, reg))
        blind_report.figure(doc, limits_out.with_suffix(".png"))
    return doc


def _rescore(partial: Path, header: dict, sel, reg: Registry, out: Path, args, tag) -> int:
    """``--rescore``: the finished partial file scored again (its header's commit and
    command: the method is the run's; the wall time and resumed count the last run's
    results file gave)."""
    if not partial.exists():
        raise RegistryError(f"--rescore: no partial results {partial}")
    old, rows = read_partial(partial, header, method=False)  # no set runs: any method
    if old is None:
        raise RegistryError(f"--rescore: {partial} is empty")
    done = {r["set_id"] for r in rows}
    missing = [s["set_id"] for s in sel if s["set_id"] not in done]
    if missing:
        raise RegistryError(f"--rescore: {len(missing)} planned set(s) not run yet in {partial}")
    prev = out.with_suffix(".json")
    last = json.loads(prev.read_text()) if prev.exists() else {}
    keep = {s["set_id"] for s in sel}
    families = [args.family] if args.family else list(reg.sets.families)
    limits_out = (
        args.results / "detection_limits"
        if (args.dev is None and not tag and not reg.cells)
        else None
    )
    tree = old.get("method_tree") or method_tree(old["commit"])
    head = dict(old, dev=header["dev"], method_tree=tree)
    if "resumed_sets" in last:  # the last invocation's, as its wall time
        head["resumed_sets"] = last["resumed_sets"]
    finish(
        [r for r in rows if r["set_id"] in keep],
        reg,
        head,
        out,
        last.get("wall_s"),
        families,
        limits_out=limits_out,
    )
    print(f"rescored {out}.json/.md/.png ({len(keep)} sets)")
    return 0


def limits_json(doc: dict, reg: Registry) -> dict:
    """``detection_limits.json`` (what the report's page reads,
    `flighttrain.report.detection`): the limits per effect with the largest magnitude of
    its headline (physical) sets, the reference noise, provenance."""
    from experiments import blind_benchmark as bb
    from experiments import blind_report

    keys = ("commit", "command", "registry_sha256", "master_seed", "synthetic")
    return dict(
        {k: doc[k] for k in keys},
        noise_reference=reg.noise_reference,
        noise_rms_deg=bb.NOISE[reg.noise_reference],
        detection_limits={
            e: dict(d, largest_physical_noise=blind_report.largest_physical(doc, e))
            for e, d in doc["detection_limits"].items()
        },
    )


def parse_args(argv):
    ap = argparse.ArgumentParser(description="the pre-registered blind benchmark (issue 13)")
    ap.add_argument("--registry", type=Path, required=True)
    ap.add_argument("--family", choices=("a", "b"), default=None)
    ap.add_argument("--dev", type=int, default=None, metavar="SEED", help="a dev master seed")
    ap.add_argument("--part", choices=("headline", "curve"), default=None)
    ap.add_argument("--limit", type=int, default=None, help="only the first N selected sets")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--results", type=Path, default=RESULTS)
    ap.add_argument("--data-dir", type=Path, default=ROOT / "out" / "blind_registered")
    ap.add_argument(
        "--rescore",
        action="store_true",
        help="run no set: score the finished partial file again with this checkout's scorer "
        "(the method commit stays the partial file's)",
    )
    return ap.parse_args(argv)


def main(argv=None) -> int:
    from flighttrain.runtime import one_blas_thread

    one_blas_thread()  # the workers' LAPACK on one thread each, as in a command's process
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse_args(argv)
    try:
        reg = load_registry(args.registry)
        if args.dev is not None:
            reg.seeds.check_dev(args.dev)
        if args.limit is not None and args.limit < 1:
            raise RegistryError("--limit must be >= 1")
        return _run(args, argv, reg)
    except RegistryError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            "interrupted: finished sets are in the partial file; rerun to resume", file=sys.stderr
        )
        return 130


def _run(args, argv, reg: Registry) -> int:
    seed = reg.seeds.registered if args.dev is None else args.dev
    stem = "blind_registered_supplement" if reg.cells else "blind_registered"
    name = stem if args.dev is None else f"{stem.replace('registered', 'dev')}_{seed}"
    sel = [
        s
        for s in plan(reg, seed)
        if (args.family is None or s["family"] == args.family)
        and (args.part is None or s["part"] == args.part)
    ]
    sel = sel[: args.limit] if args.limit else sel
    tag = "".join(
        f"_{k}{v}"
        for k, v in (("family", args.family), ("part", args.part), ("limit", args.limit))
        if v is not None
    )
    out = args.results / (name + tag)
    header = dict(
        registry=str(args.registry),
        master_seed=seed,
        dev=args.dev is not None,
        registry_sha256=hashlib.sha256(args.registry.read_bytes()).hexdigest(),
        commit=method_commit(),
        method_tree=method_tree(),
        command="python experiments/blind_benchmark.py " + " ".join(argv),
    )
    args.results.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(out.name + ".partial.jsonl")
    if args.rescore:
        return _rescore(partial, header, sel, reg, out, args, tag)
    old, rows = read_partial(partial, header)
    done = {r["set_id"] for r in rows}
    todo = [s for s in sel if s["set_id"] not in done]
    if old is None or not rows:
        partial.write_text(json.dumps(header) + "\n")
    elif old["commit"] != header["commit"]:
        print(f"resuming the run of {old['commit']} (the same method tree) at {header['commit']}")
    harness = header["commit"]
    header = dict(old or header, method_tree=header["method_tree"])
    data_dir = args.data_dir / f"seed_{seed}"
    print(f"{len(sel)} sets selected, {len(sel) - len(todo)} done, {len(todo)} to run", flush=True)
    t0 = time.perf_counter()
    ctx = multiprocessing.get_context("spawn")  # JAX does not survive a fork
    with ProcessPoolExecutor(
        max_workers=max(1, args.workers), mp_context=ctx, initializer=_worker_init
    ) as pool:
        futs = {pool.submit(run_one, s, str(args.registry), str(data_dir)): s for s in todo}
        failed = []
        try:
            for f in as_completed(futs):
                try:
                    row = f.result()
                except BrokenProcessPool:  # a worker was killed or crashed: none can go on
                    left = sum(not g.done() or g.exception() is not None for g in futs)
                    print(
                        f"error: a worker process died (killed or crashed); {left} set(s) not "
                        "run; the finished ones are in the partial file, a rerun of the same "
                        "command resumes",
                        file=sys.stderr,
                    )
                    return 1
                except Exception as err:  # one set's failure: reported, retried on a rerun
                    failed.append(futs[f]["set_id"])
                    print(f"{futs[f]['set_id']}: FAILED ({type(err).__name__}: {err})", flush=True)
                    continue
                row["harness_commit"] = harness  # the checkout that ran the set
                with partial.open("a") as fh:
                    fh.write(json.dumps(row, default=float) + "\n")
                rows.append(row)
                print(
                    f"{row['set_id']}: verdict {row['verdict']} ({row['magnitude_noise']:.2f} "
                    f"noise units) {row['wall_s']:.0f} s",
                    flush=True,
                )
        except BaseException:
            for f in futs:
                f.cancel()
            raise
    if failed:
        print(
            f"error: {len(failed)} set(s) failed ({', '.join(sorted(failed))}); no results "
            "written, a rerun of the same command retries them",
            file=sys.stderr,
        )
        return 1
    families = [args.family] if args.family else list(reg.sets.families)
    keep = {s["set_id"] for s in sel}
    header["resumed_sets"] = len(sel) - len(todo)  # wall_s is this invocation's only
    doc = finish(
        [r for r in rows if r["set_id"] in keep],
        reg,
        header,
        out,
        time.perf_counter() - t0,
        families,
        limits_out=args.results / "detection_limits"
        if (args.dev is None and not tag and not reg.cells)
        else None,
    )
    print(f"wrote {out}.json/.md/.png ({doc['n_sets']} sets scored)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
