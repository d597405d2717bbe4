"""Where the data came from: recorded or synthetic, and how that was decided.

`data_provenance` reads an IMU folder's own markers, never its hidden truth: the
manifest's ``notes`` column, a README in the folder, and a ``#`` comment line at the top
of a run file. Any of them saying "synthetic" marks the folder synthetic; the generator
and seed come from the README (or from a ``<folder>_truth.toml`` beside the folder, the
layout of ``data/imu/smallscale``). A folder with none of these markers is reported as
not marked synthetic ("recorded, as far as the folder says"). Where the folder's
README says its truth was tuned to the published P-P table (Tables 4.6/4.8), a
comparison of the fit against that table is not evidence, and ``tuned_to_published_table``
says so.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

SYNTHETIC = re.compile(r"synthetic", re.IGNORECASE)
_SEED = re.compile(r"seed\s*(?:=|:)?\s*(\d+)", re.IGNORECASE)
_MADE_BY = re.compile(r"made by\s+`([^`]+)`", re.IGNORECASE)
_TUNED = re.compile(r"tuned[^.]*?(Tables?\s*4\.6|measured_pp\.csv)", re.IGNORECASE | re.DOTALL)


def _first_line(path: Path) -> str:
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            return fh.readline().strip()
    except OSError:
        return ""


def _readme(folder: Path) -> tuple[Path | None, str]:
    for path in sorted(folder.glob("README*")):
        try:
            return path, path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            continue
    return None, ""


def _truth_file(folder: Path) -> dict:
    path = folder.parent / f"{folder.name}_truth.toml"
    if not path.is_file():
        return {}
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return dict(path=str(path), **{k: data[k] for k in ("generator", "seed") if k in data})


def data_provenance(folder: str | Path, runs, fingerprint: str) -> dict:
    """Provenance of an IMU folder (``runs``: the loaded `flighttrain.imu.Run`\\ s).

    **Returns:** ``{"folder", "fingerprint", "synthetic", "decided_by" (one line per
    marker found, or the markers looked for when none), "generator", "seed",
    "tuned_to_published_table", "tuned_evidence", "label"}``.
    """
    folder = Path(folder)
    evidence = []
    notes = sorted({r.notes for r in runs if SYNTHETIC.search(r.notes or "")})
    if notes:
        evidence.append(f"manifest notes: {notes[0]!r}")
    readme_path, readme = _readme(folder)
    if readme_path is not None and SYNTHETIC.search(readme):
        evidence.append(f"{readme_path.name}: {readme.strip().splitlines()[0][:120]!r}")
    headers = [r.file for r in runs if _first_line(folder / r.file).startswith("#")]
    marked = [f for f in headers if SYNTHETIC.search(_first_line(folder / f))]
    if marked:
        evidence.append(
            f"{len(marked)} of {len(runs)} run files start with a '#' line saying synthetic "
            f"({_first_line(folder / marked[0])[:100]!r})"
        )
    synthetic = bool(evidence)
    truth = _truth_file(folder)
    generator = truth.get("generator") or (_MADE_BY.search(readme) or [None, None])[1]
    seed = truth.get("seed")
    if seed is None and synthetic:
        m = _SEED.search(readme)
        seed = int(m.group(1)) if m else None
    tuned = _TUNED.search(readme) if synthetic else None
    return dict(
        folder=str(folder),
        fingerprint=fingerprint,
        synthetic=synthetic,
        decided_by=evidence
        or ["no synthetic marker in the manifest notes, a README or the run files' headers"],
        generator=generator if synthetic else None,
        seed=seed if synthetic else None,
        truth_file=truth.get("path") if synthetic else None,
        tuned_to_published_table=bool(tuned),
        tuned_evidence=" ".join(tuned.group(0).split()) if tuned else None,
        label=(
            f"SYNTHETIC (generator {generator or 'not stated'}, seed "
            f"{seed if seed is not None else 'not stated'})"
            if synthetic
            else "recorded (no synthetic marker found)"
        ),
    )
