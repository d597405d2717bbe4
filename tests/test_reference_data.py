"""The bundled SYNTHETIC reference data set `data/imu/smallscale/` and its truth file."""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FOLDER = ROOT / "data" / "imu" / "smallscale"
TRUTH = ROOT / "data" / "imu" / "smallscale_truth.toml"


@pytest.fixture(scope="module")
def dataset():
    from flighttrain.imu import load_folder

    return load_folder(FOLDER)


def test_folder_loads_with_18_runs(dataset):
    assert len(dataset) == 18
    sus = sorted({(r.suspension, int(r.advertised_rpm)) for r in dataset})
    assert sus == [(s, rpm) for s in ("quad", "single") for rpm in (4, 10, 20)]
    for run in dataset:
        assert run.direction == "cw"
        assert run.n_dropped_nan == 0
        assert run.t[-1] >= run.motor_off_s + 59.9
        assert run.lowpass_hz == (3.0 if run.suspension == "quad" else None)
        assert run.sample_rate_hz == 100


def test_readme_says_synthetic_first():
    head = (FOLDER / "README.md").read_text(encoding="utf-8").splitlines()[:3]
    text = " ".join(head).lower()
    assert "synthetic" in text and "not recordings" in text
    assert "make_reference_data.py" in (FOLDER / "README.md").read_text(encoding="utf-8")


def test_truth_file_is_outside_the_folder():
    assert TRUTH.is_file()
    assert FOLDER.resolve() not in TRUTH.resolve().parents
    assert not any("truth" in p.name.lower() for p in FOLDER.iterdir())
    truth = tomllib.loads(TRUTH.read_text(encoding="utf-8"))
    assert len(truth["runs"]) == 18
    assert {"quad", "single"} <= set(truth["suspension"])
    for run in truth["runs"]:
        assert abs(run["motor_on_true_s"] - run["motor_on_noted_s"]) <= 0.3


def test_thesis_table_copied_verbatim():
    src = Path("/work/shared/thesis/measured_pp.csv")
    copy = ROOT / "data" / "thesis" / "measured_pp.csv"
    assert copy.is_file()
    if src.is_file():
        assert copy.read_bytes() == src.read_bytes()


def test_one_run_regenerates_byte_for_byte():
    sys.path.insert(0, str(ROOT))
    from experiments import make_reference_data as mrd

    fname, text, row, info = mrd.make_run("quad", 20, 1)
    assert fname == "quad_20rpm_cw_t1.csv"
    assert text.encode("utf-8") == (FOLDER / fname).read_bytes()
