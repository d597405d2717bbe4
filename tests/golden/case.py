"""The golden case: one reduced report of a small folder, with the diagnosis, built once
per test process and shared by tests/test_report.py and tests/test_golden.py.

The folder is six runs of tests/data/imu_folder_example: per suspension the first trial
at 10 and 20 rpm and the second at 20 rpm (the diagnosis's leave-one-rpm-out needs two
speeds, its leave-one-trial-out two trials; the 4 rpm runs, the longest, are left out
to keep the suite fast); the report uses the linear fit engine, 64 parameter draws (seed 7),
the published thesis P-P table as second source, no profile, no nonlinear check, no
sweeps, and a diagnosis restricted to two candidates (backlash, com_shift) and one round.
It writes ``calibration.json``, ``diagnosis/diagnosis.json`` and ``report.json``: the
three files the goldens in this folder hold.
"""

from __future__ import annotations

import atexit
import functools
import shutil
import tempfile
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "tests" / "data" / "imu_folder_example"
PP_TABLE = ROOT / "data" / "thesis" / "measured_pp.csv"
GOLDEN = Path(__file__).resolve().parent
N_DRAWS = 64
SEED = 7
CANDIDATES = ("backlash", "com_shift")
MAX_EFFECTS = 1


def small_folder(dst: Path) -> Path:
    """Three runs per suspension of the reference folder: 10 and 20 rpm of the first
    trial, 20 rpm of the second."""
    dst.mkdir(parents=True)
    man = pd.read_csv(EXAMPLE / "manifest.csv")
    first = (man.trial == 1) & (man.advertised_rpm != 4)
    man = man[first | ((man.trial == 2) & (man.advertised_rpm == 20))]
    for f in man.file:
        shutil.copy(EXAMPLE / f, dst / f)
    man.to_csv(dst / "manifest.csv", index=False)
    return dst


@functools.cache
def build() -> tuple[dict, Path, Path]:
    """``(report, out, data)``: the content of report.json, the output folder and the data
    folder (in a temporary folder removed at exit). Built once per process."""
    from flighttrain import report as rp

    root = Path(tempfile.mkdtemp(prefix="flighttrain-golden-"))
    atexit.register(shutil.rmtree, root, ignore_errors=True)
    data = small_folder(root / "data")
    out = root / "out"
    rep = rp.build_report(
        data,
        out,
        engine="linear",
        n_draws=N_DRAWS,
        seed=SEED,
        diagnose=True,
        **_diagnosis_options(),
        profile=False,
        check=False,
        sweeps=False,
        pp_table=PP_TABLE,
    )
    return rep, out, data


def _diagnosis_options() -> dict:
    """The diagnosis's options as `build_report` takes them: `DiagnosisOptions` since
    the pipeline (issue 11), command-line arguments of the diagnosis subprocess before
    (so that regenerate.py also runs on the code before it, for an A/B of the goldens)."""
    try:
        from flighttrain.pipeline import DiagnosisOptions
    except ImportError:
        args = ("--effects", ",".join(CANDIDATES), "--max-effects", str(MAX_EFFECTS))
        return dict(diagnose_args=args)
    return dict(diagnosis=DiagnosisOptions(candidates=CANDIDATES, max_effects=MAX_EFFECTS))
