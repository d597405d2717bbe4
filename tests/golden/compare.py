"""Comparison of the golden case's outputs with the committed goldens (see case.py).

`normalise` puts the run's temporary folders and the repository's root as placeholders
into every string and drops the fields that legitimately differ from run to run
(`RUN_DEPENDENT`); `differences` lists every number that differs by more than `RTOL`
relative and `ATOL` absolute, every other value that differs, and every key or list
entry missing on one side.

**Why not bit for bit.** The same code, packages and XLA setting give the same bits run to
run on one machine, but not on another kind of CPU: XLA compiles for the host's
instruction set, and numpy's OpenBLAS picks its kernels by CPU, so sums run in another
order. Measured on 2026-12-24, this machine (AMD EPYC, family 23 model 49: AVX2, no
AVX-512) against the goldens written on 2026-12-20 on another machine of the project:
diagnosis.json bit for bit; calibration.json 31 numbers differ, at most 4.0e-11 relative
(a covariance entry), the structural zeros (cross-suspension correlations of ~1e-13) by
up to 4.7e-14 absolute; report.json 2419 numbers, 130 of them above 1e-9 relative, at most
1.7e-8 (the single rope's fit of the published P-P table, whose k the three numbers do not
identify, and the SPB2 quantiles drawn from it). `RTOL` sits 60x above that largest
difference, `ATOL` above the structural zeros' spread; a change of results moves these
numbers by far more (a new optimiser, another P-P definition, a changed draw).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

#: output file -> where the golden report writes it, relative to its output folder (None:
#: not a file of the report, `case.diagnosis`)
OUTPUTS = {
    "calibration.json": "calibration.json",
    "diagnosis.json": None,
    "report.json": "report.json",
}
RTOL = 1e-6
ATOL = 1e-12  # structural zeros (~1e-13) differ between CPUs by their own size

#: fields that legitimately differ between runs: wall times, timestamps, versions, the
#: machine's load; dotted paths, ``*`` for any key or list index. Paths to the run's
#: temporary folders are not dropped but replaced by placeholders (`normalise`).
RUN_DEPENDENT = {
    "calibration.json": ("versions", "wall_time_s"),
    "diagnosis.json": (
        "timing",
        "ranking.*.fit_wall_s",
        "rounds.*.ranking.*.fit_wall_s",
    ),
    "report.json": (
        "meta.created",
        "meta.versions",
        "stages_s",
        "machine",
        "calibration.wall_s",
    ),
}


def _match(path: tuple[str, ...], pattern: str) -> bool:
    parts = pattern.split(".")
    return len(parts) == len(path) and all(p in ("*", q) for p, q in zip(parts, path))


def normalise(obj: Any, name: str, subs: dict[str, str], path: tuple[str, ...] = ()) -> Any:
    """``obj`` with the run-dependent fields of output ``name`` dropped and each key of
    ``subs`` (a folder path) replaced by its value in every string."""
    if isinstance(obj, dict):
        return {
            k: normalise(v, name, subs, (*path, str(k)))
            for k, v in obj.items()
            if not any(_match((*path, str(k)), p) for p in RUN_DEPENDENT[name])
        }
    if isinstance(obj, list):
        return [normalise(v, name, subs, (*path, str(i))) for i, v in enumerate(obj)]
    if isinstance(obj, str):
        for old, new in subs.items():
            obj = obj.replace(old, new)
        return obj
    return obj


def load_outputs(out: Path, subs: dict[str, str], diagnosis: dict) -> dict[str, Any]:
    """The golden case's three outputs normalised: calibration.json and report.json read
    from the report's output folder, ``diagnosis`` the content of diagnosis.json."""
    outputs = {name: json.loads((out / rel).read_text(encoding="utf-8"))
               for name, rel in OUTPUTS.items() if rel is not None}
    outputs["diagnosis.json"] = json.loads(json.dumps(diagnosis))
    return {name: normalise(obj, name, subs) for name, obj in outputs.items()}


def differences(got: Any, want: Any, where: str = "", limit: int = 20) -> list[str]:
    """Where ``got`` and ``want`` differ (at most ``limit`` lines)."""
    out: list[str] = []
    _diff(got, want, where, out, limit)
    return out


def _diff(got, want, where, out, limit) -> None:
    if len(out) >= limit:
        return
    if isinstance(want, dict) and isinstance(got, dict):
        for k in want.keys() - got.keys():
            out.append(f"{where}.{k}: missing")
        for k in got.keys() - want.keys():
            out.append(f"{where}.{k}: not in the golden")
        for k in want.keys() & got.keys():
            _diff(got[k], want[k], f"{where}.{k}", out, limit)
    elif isinstance(want, list) and isinstance(got, list):
        if len(want) != len(got):
            out.append(f"{where}: {len(got)} entries, the golden {len(want)}")
        for i, (g, w) in enumerate(zip(got, want)):
            _diff(g, w, f"{where}[{i}]", out, limit)
    elif _is_number(want) and _is_number(got):
        if not _close(float(got), float(want)):
            rel = abs(got - want) / max(abs(want), 1e-300)
            out.append(f"{where}: {got!r}, the golden {want!r} (relative {rel:.1e})")
    elif got != want or type(got) is not type(want):
        out.append(f"{where}: {str(got)[:120]!r}, the golden {str(want)[:120]!r}")


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _close(a: float, b: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return math.isclose(a, b, rel_tol=RTOL, abs_tol=ATOL)
