"""The golden case: the outputs of a small folder, built by tests/golden/regenerate.py
(in a subprocess of the suite, tests/conftest.py `golden_run`) for tests/test_golden.py
and tests/test_report.py.

`build` is the reduced report tests/test_report.py checks: the first trial of each run
of tests/data/imu_folder_example (three rpm per suspension, six runs), the linear fit
engine, 64 parameter draws (seed 7), the published thesis P-P table as second source,
no profile, no nonlinear check, no sweeps, no diagnosis. It writes ``calibration.json``
and ``report.json``. `diagnosis` is the diagnosis of tests/data/blind_ci/set_01
(SYNTHETIC, experiments/blind_benchmark.py, seed 20251214; four single-rope runs, two
speeds, two trials) with two candidates (backlash, com_shift) and one round: the
content of its ``diagnosis.json`` (about 15 s). The goldens in this folder hold these
three files.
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
BLIND_SET = ROOT / "tests" / "data" / "blind_ci" / "set_01"
PP_TABLE = ROOT / "data" / "thesis" / "measured_pp.csv"
GOLDEN = Path(__file__).resolve().parent
N_DRAWS = 64
SEED = 7
CANDIDATES = ("backlash", "com_shift")
MAX_EFFECTS = 1


def small_folder(dst: Path) -> Path:
    """Three runs per suspension (4, 10, 20 rpm, first trial) of the reference folder."""
    dst.mkdir(parents=True)
    man = pd.read_csv(EXAMPLE / "manifest.csv")
    man = man[man.trial == 1]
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
        diagnose=False,
        profile=False,
        check=False,
        sweeps=False,
        pp_table=PP_TABLE,
    )
    return rep, out, data


@functools.cache
def diagnosis() -> dict:
    """The content of diagnosis.json for `BLIND_SET` (JSON-ready). Built once per process:
    `flighttrain.pipeline.diagnosis_stage` (what `flighttrain diagnose` runs), or on the
    code before the pipeline (issue 11) the same calls by hand, so that regenerate.py
    runs on both for an A/B of the goldens."""
    from flighttrain.imu import load_folder

    dataset = load_folder(BLIND_SET)
    try:
        from flighttrain.pipeline import DiagnosisOptions, diagnosis_stage
    except ImportError:
        from flighttrain import diagnose as diag
        from flighttrain.outputs import _jsonable

        result = diag.diagnose(dataset, candidates=list(CANDIDATES), max_effects=MAX_EFFECTS)
        payload = diag.to_json(result)
        payload["load_messages"] = list(dataset.messages)
        return _jsonable(payload)
    options = DiagnosisOptions(candidates=CANDIDATES, max_effects=MAX_EFFECTS)
    return diagnosis_stage(dataset, options).payload
