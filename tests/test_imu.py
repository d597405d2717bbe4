"""Tests of the IMU data-folder loader (`flighttrain.imu`) against `imu-format.md`.

The example folder in `tests/data/imu_folder_example/` was written by an independent
implementation; its hidden parameters are in `tests/data/imu_folder_example_truth.json`.
Bad folders are built in `tmp_path` by copying the example and corrupting one thing.
"""

import hashlib
import json
import math
import shutil
import tempfile
from decimal import Decimal
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import example as hyp_example
from hypothesis import strategies as st

from flighttrain import imu
from flighttrain.errors import FlightTrainError
from flighttrain.imu import Dataset, Run, load_folder, mask_window, resample_uniform

DATA = Path(__file__).parent / "data"
EXAMPLE = DATA / "imu_folder_example"
TRUTH = DATA / "imu_folder_example_truth.json"
FIRST = "quad_04rpm_cw_t1.csv"  # the first run in the manifest: its errors come first


def _hash_tree(folder: Path) -> dict[str, str]:
    return {
        p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


@pytest.fixture
def folder(tmp_path) -> Path:
    """A writable copy of the example folder."""
    dst = tmp_path / "data"
    shutil.copytree(EXAMPLE, dst)
    for p in dst.iterdir():
        p.chmod(0o644)
    return dst


def _lines(path: Path) -> list[str]:
    return path.read_text(encoding="utf-8").split("\n")


def _write_lines(path: Path, lines: list[str]) -> None:
    path.write_text("\n".join(lines), encoding="utf-8")


def _set_manifest(folder: Path, lineno: int, column: str, value: str) -> None:
    """Set one cell of manifest.csv (`lineno` 1-based, header = 1)."""
    lines = _lines(folder / "manifest.csv")
    header = lines[0].split(",")
    cells = lines[lineno - 1].split(",")
    cells[header.index(column)] = value
    lines[lineno - 1] = ",".join(cells)
    _write_lines(folder / "manifest.csv", lines)


def _set_run_line(folder: Path, lineno: int, text: str, name: str = FIRST) -> None:
    lines = _lines(folder / name)
    lines[lineno - 1] = text
    _write_lines(folder / name, lines)


def _set_run_cell(folder: Path, lineno: int, column: str, value: str, name: str = FIRST) -> None:
    """Set one cell of a run file, keeping the rest of the line."""
    lines = _lines(folder / name)
    cells = lines[lineno - 1].split(",")
    cells[lines[0].split(",").index(column)] = value
    lines[lineno - 1] = ",".join(cells)
    _write_lines(folder / name, lines)


def _raises(folder, *fragments, **kwargs) -> str:
    with pytest.raises(FlightTrainError) as info:
        load_folder(folder, **kwargs)
    msg = str(info.value)
    for fragment in fragments:
        assert fragment in msg, f"{fragment!r} not in message: {msg}"
    return msg


# ---------------------------------------------------------------------------------------
# The example folder


@pytest.fixture(scope="module")
def example() -> Dataset:
    return load_folder(EXAMPLE)


def test_example_loads(example):
    assert isinstance(example, Dataset)
    assert len(example.runs) == 18
    assert all(isinstance(r, Run) for r in example.runs)
    assert example.messages == ()
    truth_ids = [r["run_id"] for r in json.loads(TRUTH.read_text())["cases"][0]["runs"]]
    assert [r.run_id for r in example.runs] == truth_ids
    for run in example.runs:
        suspension, rpm, direction, trial = run.run_id.split("_")
        assert run.suspension == suspension
        assert run.advertised_rpm == float(rpm.removesuffix("rpm"))
        assert run.direction == direction == "cw"
        assert run.trial == int(trial.removeprefix("t"))
        assert run.file == run.run_id + ".csv"
        assert run.lowpass_hz is None
        assert run.sample_rate_hz == 100.0
        assert run.notes == "" and run.metadata == {}
        assert run.roll_deg is None and run.yaw_deg is None and run.gyro_dps is None
        assert run.n_dropped_nan == 0
        assert run.t.dtype == np.float64 and run.t.shape == run.pitch_deg.shape
        assert np.all(np.diff(run.t) > 0)
        assert np.all(np.isfinite(run.pitch_deg))
        assert abs(1.0 / run.median_dt_s - 100.0) < 1.0, run.run_id
        # The generator records 60 s after motor off (truth json, "recorded_after_motor_off_s").
        assert abs(run.t[-1] - (run.motor_off_s + 60.0)) < 0.02, run.run_id
        assert run.n_samples == run.t.size
        assert math.isclose(run.duration_s, run.t[-1] - run.t[0])
    by_key = {(r.suspension, r.advertised_rpm): r.load_rpm for r in example.runs}
    assert by_key[("quad", 4.0)] == 3.65 and by_key[("single", 20.0)] == 18.99


def test_example_first_rows_exact(example):
    """The first data rows equal the file's text (no resampling, no sorting)."""
    run = example.by_id("quad_04rpm_cw_t1")
    assert run.t[:3].tolist() == [0.00065, 0.01041, 0.01997]
    assert run.pitch_deg[:3].tolist() == [-0.015, 0.016, -0.003]
    assert run.t[-1] == 184.99918
    n_lines = len((EXAMPLE / FIRST).read_text().strip().split("\n"))
    assert run.n_samples == n_lines - 1


def test_fingerprint_stable(example):
    again = load_folder(EXAMPLE)
    fp = example.fingerprint()
    assert len(fp) == 64 and int(fp, 16) >= 0
    assert again.fingerprint() == fp
    # Recomputed from disk (a Dataset built without the loader's digest) gives the same.
    assert Dataset(folder=EXAMPLE, runs=example.runs).fingerprint() == fp


def test_fingerprint_changes_with_one_byte(folder, example):
    _set_run_cell(folder, 2, "pitch_deg", "-0.016")
    assert load_folder(folder).fingerprint() != example.fingerprint()


def test_select_and_by_id(example):
    assert len(example.select()) == 18
    assert len(example.select(suspension="quad")) == 9
    assert len(example.select(rpm=10)) == 6
    assert len(example.select(trial=2)) == 6
    (run,) = example.select(suspension="single", rpm=20, trial=3)
    assert run.run_id == "single_20rpm_cw_t3"
    assert example.by_id("single_20rpm_cw_t3") is run
    assert example.select(rpm=7) == ()
    with pytest.raises(FlightTrainError, match="no_such_run"):
        example.by_id("no_such_run")


def test_arrays_read_only(example):
    run = example.runs[0]
    with pytest.raises(ValueError):
        run.t[0] = 1.0
    with pytest.raises(AttributeError):
        run.trial = 5


def test_loader_never_writes():
    before = _hash_tree(DATA)
    load_folder(EXAMPLE)
    load_folder(EXAMPLE, nan="error")
    assert _hash_tree(DATA) == before


def test_loader_never_writes_when_dropping(folder):
    _set_run_cell(folder, 17, "pitch_deg", "nan")
    before = _hash_tree(folder)
    ds = load_folder(folder)
    assert ds.runs[0].n_dropped_nan == 1
    assert _hash_tree(folder) == before


# ---------------------------------------------------------------------------------------
# Optional content: comments, extra and optional manifest columns, optional run columns


def test_comments_keep_row_numbers(folder):
    lines = _lines(folder / FIRST)
    lines[0:0] = ["# recorded by hand", "# second comment"]
    lines.insert(10, "# a comment in the middle")
    # Line 15 of the new file is a data row; corrupt it.
    lines[14] = lines[14].split(",")[0] + ",abc"
    _write_lines(folder / FIRST, lines)
    _raises(folder, FIRST, "row 15", "pitch_deg", "'abc'")


def test_comments_skipped(folder, example):
    lines = _lines(folder / FIRST)
    lines[0:0] = ["# a comment before the header"]
    lines.insert(5, "#another")
    _write_lines(folder / FIRST, lines)
    lines = _lines(folder / "manifest.csv")
    lines.insert(1, "# manifest comment")
    _write_lines(folder / "manifest.csv", lines)
    ds = load_folder(folder)
    np.testing.assert_array_equal(ds.runs[0].t, example.runs[0].t)
    np.testing.assert_array_equal(ds.runs[0].pitch_deg, example.runs[0].pitch_deg)


def test_extra_and_optional_manifest_columns(folder):
    lines = _lines(folder / "manifest.csv")
    lines[0] += ",notes,operator"
    for i in range(1, len(lines)):
        if lines[i]:
            lines[i] += ",windy day,Ana"
    lines[1] = lines[1].replace(",,100,", ",5.0,100,")
    _write_lines(folder / "manifest.csv", lines)
    ds = load_folder(folder)
    assert ds.runs[0].lowpass_hz == 5.0
    assert ds.runs[1].lowpass_hz is None
    assert ds.runs[0].notes == "windy day"
    assert ds.runs[0].metadata == {"operator": "Ana"}


def test_optional_run_columns(folder):
    lines = _lines(folder / FIRST)
    out = ["time_s,pitch_deg,roll_deg,yaw_deg,gyro_x_dps,gyro_y_dps,gyro_z_dps,temp_c"]
    for k, line in enumerate(lines[1:]):
        if line:
            out.append(f"{line},{0.1 * k},{-0.2 * k},1,2,3,25")
    _write_lines(folder / FIRST, out)
    ds = load_folder(folder)
    run = ds.runs[0]
    assert run.roll_deg.shape == run.t.shape and run.yaw_deg[1] == -0.2
    assert run.gyro_dps.shape == (run.n_samples, 3)
    np.testing.assert_array_equal(run.gyro_dps[0], [1.0, 2.0, 3.0])
    assert any("temp_c" in m and FIRST in m for m in ds.messages)


# ---------------------------------------------------------------------------------------
# NaN handling and column mapping


def _nan_folder(folder: Path) -> None:
    _set_run_cell(folder, 17, "pitch_deg", "nan")
    _set_run_cell(folder, 18, "pitch_deg", "")
    _set_run_cell(folder, 40, "pitch_deg", "NaN")


def test_nan_drop(folder, example):
    _nan_folder(folder)
    ds = load_folder(folder, nan="drop")
    run, ref = ds.runs[0], example.runs[0]
    assert run.n_dropped_nan == 3
    assert run.n_samples == ref.n_samples - 3
    keep = np.ones(ref.n_samples, bool)
    keep[[15, 16, 38]] = False  # file lines 17, 18, 40 are data rows 15, 16, 38 (0-based)
    np.testing.assert_array_equal(run.t, ref.t[keep])
    np.testing.assert_array_equal(run.pitch_deg, ref.pitch_deg[keep])
    assert ds.messages == (
        f"{FIRST}: dropped 3 rows with NaN pitch_deg (rows 17, 18, 40)",
    )
    assert all(r.n_dropped_nan == 0 for r in ds.runs[1:])


def test_nan_error(folder):
    _nan_folder(folder)
    _raises(folder, FIRST, "row 17", "NaN pitch_deg", "rows 17, 18, 40", nan="error")


def test_nan_time_dropped(folder):
    _set_run_cell(folder, 5, "time_s", "")
    ds = load_folder(folder)
    assert ds.runs[0].n_dropped_nan == 1
    assert ds.messages == (f"{FIRST}: dropped 1 rows with NaN time_s (row 5)",)


def test_all_nan_is_empty_run(folder):
    lines = _lines(folder / FIRST)
    _write_lines(folder / FIRST, [lines[0]] + [ln.split(",")[0] + ",nan" for ln in lines[1:] if ln])
    _raises(folder, FIRST, "empty run", "NaN")


def _ms(seconds: str) -> str:
    return format(Decimal(seconds).scaleb(3), "f")


def test_column_mapping_ms_clock(folder, example):
    for run in example.runs:
        lines = _lines(folder / run.file)
        out = ["# phone sensor app export", "pitch,timestamp_ms"]
        for line in lines[1:]:
            if line:
                t, p = line.split(",")
                out.append(f"{p},{_ms(t)}")
        _write_lines(folder / run.file, out)
    ds = load_folder(folder, time_col="timestamp_ms", pitch_col="pitch", time_unit="ms")
    assert len(ds.runs) == 18
    for run, ref in zip(ds.runs, example.runs):
        np.testing.assert_allclose(run.t, ref.t, rtol=0, atol=1e-12, err_msg=run.run_id)
        np.testing.assert_array_equal(run.pitch_deg, ref.pitch_deg, err_msg=run.run_id)
    assert ds.fingerprint() != example.fingerprint()
    # Without the mapping the same folder is rejected, pointing at the options.
    _raises(folder, FIRST, "time_s", "--time-col", "'timestamp_ms'")


def test_bad_options():
    with pytest.raises(FlightTrainError, match="time_unit"):
        load_folder(EXAMPLE, time_unit="min")
    with pytest.raises(FlightTrainError, match="nan"):
        load_folder(EXAMPLE, nan="keep")


# ---------------------------------------------------------------------------------------
# One test per error of the contract: folder and manifest


def test_folder_missing(tmp_path):
    _raises(tmp_path / "nope", "nope", "does not exist")


def test_folder_not_a_directory(tmp_path):
    f = tmp_path / "file.csv"
    f.write_text("x")
    _raises(f, "file.csv", "not a folder")


def test_manifest_missing(folder):
    (folder / "manifest.csv").unlink()
    _raises(folder, "manifest.csv", "missing")


@pytest.mark.parametrize("column", ["run_id", "file", "trial", "motor_off_s"])
def test_manifest_missing_column(folder, column):
    lines = _lines(folder / "manifest.csv")
    header = lines[0].split(",")
    j = header.index(column)
    lines = [",".join(c for i, c in enumerate(ln.split(",")) if i != j) for ln in lines]
    _write_lines(folder / "manifest.csv", lines)
    _raises(folder, "manifest.csv", "row 1", "missing required column", column)


@pytest.mark.parametrize(
    "column", ["run_id", "file", "suspension", "advertised_rpm", "direction", "trial", "motor_on_s"]
)
def test_manifest_empty_value(folder, column):
    _set_manifest(folder, 3, column, "")
    _raises(folder, "manifest.csv", "row 3", f"column {column}", "empty")


def test_manifest_bad_suspension(folder):
    _set_manifest(folder, 4, "suspension", "triple")
    _raises(folder, "manifest.csv", "row 4", "column suspension", "'triple'", "quad or single")


def test_manifest_bad_direction(folder):
    _set_manifest(folder, 2, "direction", "left")
    _raises(folder, "manifest.csv", "row 2", "column direction", "'left'", "cw or ccw")


@pytest.mark.parametrize("column", ["advertised_rpm", "load_rpm", "motor_on_s", "lowpass_hz"])
def test_manifest_non_numeric(folder, column):
    _set_manifest(folder, 5, column, "fast")
    _raises(folder, "manifest.csv", "row 5", f"column {column}", "'fast'", "not a number")


@pytest.mark.parametrize("value", ["1.5", "two"])
def test_manifest_non_integer_trial(folder, value):
    _set_manifest(folder, 3, "trial", value)
    _raises(folder, "manifest.csv", "row 3", "column trial", value)


def test_manifest_integral_float_trial_accepted(folder):
    _set_manifest(folder, 2, "trial", "1.0")
    assert load_folder(folder).runs[0].trial == 1


@pytest.mark.parametrize("column", ["advertised_rpm", "load_rpm"])
@pytest.mark.parametrize("value", ["0", "-4"])
def test_manifest_rpm_not_positive(folder, column, value):
    _set_manifest(folder, 6, column, value)
    _raises(folder, "manifest.csv", "row 6", f"column {column}", "positive")


def test_manifest_duplicate_run_id(folder):
    _set_manifest(folder, 7, "run_id", "quad_04rpm_cw_t2")
    _raises(folder, "manifest.csv", "row 7", "duplicate run_id", "quad_04rpm_cw_t2", "row 3")


def test_manifest_file_absent(folder):
    (folder / "single_10rpm_cw_t2.csv").unlink()
    _raises(
        folder, "manifest.csv", "row 15", "column file", "single_10rpm_cw_t2.csv", "does not exist"
    )


def test_manifest_file_outside_folder(folder):
    _set_manifest(folder, 2, "file", "../elsewhere.csv")
    _raises(folder, "manifest.csv", "row 2", "outside the data folder")


@pytest.mark.parametrize("off", ["20.0", "10"])
def test_manifest_motor_off_not_after_on(folder, off):
    _set_manifest(folder, 8, "motor_off_s", off)
    _raises(folder, "manifest.csv", "row 8", "motor_off_s", "not after motor_on_s")


def test_manifest_no_runs(folder):
    _write_lines(folder / "manifest.csv", _lines(folder / "manifest.csv")[:1])
    _raises(folder, "manifest.csv", "no runs")


def test_manifest_wrong_cell_count(folder):
    lines = _lines(folder / "manifest.csv")
    lines[2] += ",extra"
    _write_lines(folder / "manifest.csv", lines)
    _raises(folder, "manifest.csv", "row 3", "12 cells", "11 columns")


# ---------------------------------------------------------------------------------------
# One test per error of the contract: run files


def test_run_not_utf8(folder):
    data = bytearray((folder / FIRST).read_bytes())
    lines_before = data[:200].count(b"\n")
    data[200] = 0xFF
    (folder / FIRST).write_bytes(bytes(data))
    _raises(folder, FIRST, f"row {lines_before + 1}", "not UTF-8")


def test_manifest_not_utf8(folder):
    (folder / "manifest.csv").write_bytes("run_id,file\n\xe9t\xe9".encode("latin-1"))
    _raises(folder, "manifest.csv", "row 2", "not UTF-8")


def test_run_bad_csv_quotes(folder):
    _set_run_cell(folder, 12, "pitch_deg", '"0.014')
    _raises(folder, FIRST, "row 12", "not parseable as CSV")


def test_run_quoted_cells_accepted(folder, example):
    _set_run_line(folder, 12, '"0.09951","-0.012"')
    _set_run_line(folder, 13, " 0.10956 ,\t0.014 ")
    np.testing.assert_array_equal(load_folder(folder).runs[0].t, example.runs[0].t)


def test_run_wrong_cell_count(folder):
    _set_run_cell(folder, 9, "pitch_deg", "-0.018,5")
    _raises(folder, FIRST, "row 9", "3 cells", "2 columns")


def test_run_missing_time_column(folder):
    _set_run_line(folder, 1, "t,pitch_deg")
    _raises(folder, FIRST, "row 1", "'time_s'", "'t', 'pitch_deg'", "--time-col")


def test_run_missing_pitch_column(folder):
    _set_run_line(folder, 1, "time_s,theta")
    _raises(folder, FIRST, "row 1", "'pitch_deg'", "'time_s', 'theta'", "--pitch-col")


@pytest.mark.parametrize(
    ("column", "token"),
    [("pitch_deg", "0.0x16"), ("time_s", "abc"), ("pitch_deg", "inf"), ("pitch_deg", "1e999"),
     ("pitch_deg", "1_0"), ("time_s", "\u0661")],
)
def test_run_non_numeric(folder, column, token):
    _set_run_cell(folder, 7, column, token)
    _raises(folder, FIRST, "row 7", f"column {column}", repr(token))


@pytest.mark.parametrize("t", ["0.03", "0.03968"])  # goes back / repeats row 6's time
def test_run_time_not_increasing(folder, t):
    _set_run_cell(folder, 7, "time_s", t)
    _raises(folder, FIRST, "row 7", "time_s", "row 6", "strictly increasing")


def test_run_empty(folder):
    _write_lines(folder / FIRST, ["# nothing recorded", "time_s,pitch_deg", ""])
    _raises(folder, FIRST, "empty run", "no data rows")


def test_run_no_header(folder):
    (folder / FIRST).write_text("# only a comment\n\n")
    _raises(folder, FIRST, "no header")


def test_run_ends_before_motor_off(folder):
    lines = _lines(folder / FIRST)
    last = 1 + 12000  # keeps times up to ~120 s < motor_off_s = 125 s
    _write_lines(folder / FIRST, lines[:last] + [""])
    msg = _raises(folder, FIRST, f"row {last}", "before motor_off_s = 125.0 s")
    assert lines[last - 1].split(",")[0].rstrip("0") in msg


# ---------------------------------------------------------------------------------------
# Helpers used by the fit


def test_resample_uniform(example):
    run = example.runs[0]
    t_before, p_before = run.t.copy(), run.pitch_deg.copy()
    t, p, note = resample_uniform(run, 0.01)
    assert t[0] == run.t[0] and t[-1] <= run.t[-1] and run.t[-1] - t[-1] < 0.01
    np.testing.assert_allclose(np.diff(t), 0.01, rtol=0, atol=1e-12)
    np.testing.assert_allclose(p, np.interp(t, run.t, run.pitch_deg), rtol=0, atol=0)
    assert not np.shares_memory(t, run.t)
    np.testing.assert_array_equal(run.t, t_before)
    np.testing.assert_array_equal(run.pitch_deg, p_before)
    assert FIRST in note and "linear" in note and str(t.size) in note
    with pytest.raises(FlightTrainError):
        resample_uniform(run, 0.0)


def test_resample_uniform_exact_on_linear_signal():
    t = np.array([0.0, 0.3, 0.5, 1.0])
    run = Run(
        "r", "r.csv", "quad", 4.0, 3.65, "cw", 1, 0.1, 0.5, None, None, "", {}, t, 2.0 * t + 1
    )
    tt, pp, _ = resample_uniform(run, 0.25)
    np.testing.assert_allclose(tt, [0.0, 0.25, 0.5, 0.75, 1.0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(pp, 2.0 * tt + 1, rtol=0, atol=1e-14)


def test_mask_window(example):
    run = example.runs[0]
    mask, note = mask_window(run, 20.0, 30.0)
    assert mask.dtype == bool and mask.shape == run.t.shape
    assert np.all(run.t[mask] >= 20.0) and np.all(run.t[mask] <= 30.0)
    assert np.all((run.t[~mask] < 20.0) | (run.t[~mask] > 30.0))
    assert 990 <= mask.sum() <= 1010
    assert f"keeps {mask.sum()} of {run.n_samples}" in note
    with pytest.raises(FlightTrainError):
        mask_window(run, 30.0, 20.0)


# ---------------------------------------------------------------------------------------
# Outlier screen and clock checks (issue 16)


def test_clean_example_has_no_outliers(example):
    """The documented threshold leaves every sample of the example folder alone."""
    for run in example.runs:
        flagged, z = imu.outlier_samples(run.pitch_deg)
        assert flagged.size == 0 and z.max() < imu.OUTLIER_Z / 2, run.run_id


def test_wild_sample_refused_with_file_and_row(folder):
    _set_run_cell(folder, 3001, "pitch_deg", "1e6")
    _raises(folder, FIRST, "row 3001, column pitch_deg: 1e+06 deg is an outlier",
            "1 such row(s): row 3001", "--outliers mask")


def test_wild_sample_masked_with_a_note(folder, example):
    _set_run_cell(folder, 3001, "pitch_deg", "1e6")
    _set_run_cell(folder, 4001, "pitch_deg", "-250")
    ds = load_folder(folder, outliers="mask")
    run, ref = ds.runs[0], example.runs[0]
    assert run.n_outliers_masked == 2 and run.n_samples == ref.n_samples - 2
    keep = np.ones(ref.n_samples, bool)
    keep[[2999, 3999]] = False  # rows 3001, 4001 are samples 2999, 3999 (header = row 1)
    np.testing.assert_array_equal(run.t, ref.t[keep])
    assert any("masked 2 outlier sample(s) of pitch_deg (rows 3001, 4001" in m for m in ds.messages)
    kept = load_folder(folder, outliers="keep").runs[0]
    assert kept.pitch_deg[2999] == 1e6 and kept.n_outliers_masked == 0


def test_block_of_wild_samples_refused_by_the_level_test(folder):
    """Eight consecutive wild samples (more than half the 11-sample window; distinct
    values, so not a hold) pass the local test but not the level test."""
    for k, row in enumerate(range(3001, 3009)):
        _set_run_cell(folder, row, "pitch_deg", str(9999 - k))
    _raises(folder, FIRST, "column pitch_deg: 9999 deg is an outlier", "8 such row(s)")


def _record_wide_z(x):
    """The local test with the record-wide unit only (before the neighbourhood's spread
    and the holds were part of it)."""
    windows = np.lib.stride_tricks.sliding_window_view(np.pad(x, 5, mode="edge"), 11)
    dev = np.abs(x - np.median(windows, axis=1))
    lo, hi = np.percentile(x, [1, 99])
    return dev / max(1.4826 * np.median(dev), dev[dev > 0].min(), 0.01 * (hi - lo))


def test_low_passed_noise_is_not_an_outlier():
    """A quiet run through a phone's 4th-order 6 Hz low-pass (0.029 deg noise, 1e-3 deg
    resolution): its peaks depart from the running median by 24-27 record-wide units but
    by a few of their neighbourhood's spread; a wild sample in it is still flagged."""
    from scipy import signal

    b, a = signal.butter(4, 6.0 / 50.0)
    e = signal.lfilter(b, a, np.random.default_rng(0).standard_normal(18500))
    x = np.round(0.029 * e / np.std(e), 3)
    assert _record_wide_z(x).max() > imu.OUTLIER_Z
    flagged, z = imu.outlier_samples(x)
    assert flagged.size == 0 and z.max() < imu.OUTLIER_Z / 4
    wild = x.copy()
    wild[9000] += 0.5  # 17 noise rms
    assert imu.outlier_samples(wild)[0].tolist() == [9000]


def test_held_samples_count_once():
    """A recorder that averages 8 samples and updates every 4th (25 Hz written at 100 Hz,
    quantised to 1e-3 deg) holds each value for 4 rows: its noise is not an outlier
    (counted per row, most departures from the 11-row median are exactly zero and the
    noise scores 30 units), and a wild value, held or not, still is, every row of it
    flagged."""
    rng = np.random.default_rng(3)
    smooth = np.convolve(0.03 * rng.standard_normal(12000), np.ones(8) / 8)[:12000]
    held = np.round(smooth[(np.arange(12000) // 4) * 4], 3)
    flagged, z = imu.outlier_samples(held)
    assert flagged.size == 0 and z.max() < imu.OUTLIER_Z / 2
    assert _record_wide_z(held).max() > imu.OUTLIER_Z  # row by row: flagged
    wild = held.copy()
    wild[4000:4004] = 5.0  # one held wild value
    wild[8001] = -5.0  # a single wild row inside a hold
    flagged, _ = imu.outlier_samples(wild)
    assert flagged.tolist() == [4000, 4001, 4002, 4003, 8001]


def test_outlier_option_checked():
    _raises(EXAMPLE, "outliers must be one of refuse, mask, keep", outliers="drop")


def test_ms_clock_read_as_seconds_refused_with_hint(folder):
    lines = _lines(folder / FIRST)
    out = [lines[0]]
    for line in lines[1:]:
        if line:
            t, p = line.split(",")
            out.append(f"{_ms(t)},{p}")
    _write_lines(folder / FIRST, out)
    _raises(folder, "manifest.csv: row 2, column sample_rate_hz: 100 Hz", FIRST,
            "median sample rate of 0.1", "--time-unit ms")
    _set_manifest(folder, 2, "sample_rate_hz", "")
    _raises(folder, "manifest.csv: row 2, columns motor_on_s, motor_off_s: only", FIRST,
            "in the motor phase [20.0, 125.0] s", "if time_s is in ms, pass --time-unit ms")


def test_sample_rate_off_by_a_little_is_a_note(folder):
    _set_manifest(folder, 2, "sample_rate_hz", "150")
    ds = load_folder(folder)
    assert any("differs from sample_rate_hz = 150" in m for m in ds.messages)
    _set_manifest(folder, 2, "sample_rate_hz", "250")
    _raises(folder, "row 2, column sample_rate_hz: 250 Hz")


@pytest.mark.parametrize("value", ["-5", "-0.001"])
def test_manifest_negative_motor_on(folder, value):
    _set_manifest(folder, 2, "motor_on_s", value)
    _raises(folder, f"row 2, column motor_on_s: {value} s is negative")


# ---------------------------------------------------------------------------------------
# Malformed run files: only FlightTrainError, never another exception

_MANIFEST = (
    "run_id,file,suspension,advertised_rpm,load_rpm,direction,trial,motor_on_s,motor_off_s\n"
    "r1,run.csv,quad,4,3.65,cw,1,0.0,1.0\n"
)
# 120 samples, 101 of them in the motor phase [0, 1] s (the loader needs 100 there)
_VALID = "time_s,pitch_deg\n" + "".join(f"{0.01 * i:.2f},{(-1) ** i * 0.1}\n" for i in range(120))
_TOKENS = [
    "time_s", "pitch_deg", "0", "0.01", "-1.5", "1e3", "1e999", "nan", "NaN", "", " ",
    "abc", '"', '""', '"1"', ",", ";", "\t", "#", "\r", "\ufeff", "\x00", "é", "inf", "-", ".",
]


def _valid_with(times: list[float]) -> str:
    return "time_s,pitch_deg\n" + "".join(f"{t!r},0.0\n" for t in times)


_run_bytes = st.one_of(
    st.binary(max_size=200),
    st.text(max_size=200).map(str.encode),
    st.lists(
        st.lists(st.sampled_from(_TOKENS), max_size=5).map(",".join), max_size=8
    ).map(lambda rows: "\n".join(rows).encode()),
    st.integers(0, len(_VALID)).map(lambda n: _VALID[:n].encode()),
    st.just(b"pitch_deg,time_s\n0.1,0.0\n0.2,0.01\n0.3,0.02\n"),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=6).map(
        lambda ts: _valid_with(ts).encode()
    ),
    st.tuples(st.integers(0, len(_VALID)), st.sampled_from(['"', "'", ",", "\n", "#"])).map(
        lambda a: (_VALID[: a[0]] + a[1] + _VALID[a[0]:]).encode()
    ),
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=_run_bytes)
def test_malformed_run_file_only_flighttrain_error(data):
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        (folder / "manifest.csv").write_text(_MANIFEST)
        (folder / "run.csv").write_bytes(data)
        try:
            ds = load_folder(folder)
        except FlightTrainError as e:
            assert "run.csv" in str(e)
            return
        (run,) = ds.runs
        assert run.t.dtype == np.float64 and run.t.size >= 1
        assert np.all(np.isfinite(run.t)) and np.all(np.isfinite(run.pitch_deg))
        assert np.all(np.diff(run.t) > 0)
        assert run.t[-1] >= run.motor_off_s


# ---------------------------------------------------------------------------------------
# Malformed manifests: only FlightTrainError, never another exception

_MANIFEST_HEADER = list(
    "run_id,file,suspension,advertised_rpm,load_rpm,direction,trial,motor_on_s,motor_off_s"
    ",lowpass_hz,sample_rate_hz,notes".split(",")
)
_GOOD_ROW = ["r1", "run.csv", "quad", "4", "3.65", "cw", "1", "0.0", "1.0", "", "100", ""]
_CELLS = st.one_of(
    st.sampled_from([
        "", " ", "0", "-0", "-1", "1", "0.1", "1e308", "1e309", "-1e309", "9" * 400, "1e-400",
        "nan", "inf", "1_000", "0x10", "١٢", "4.0", "1e3", "run.csv", "../run.csv", "/run.csv",
        "run.csv\x00", "a" * 300, ".", "..", "quad", "single", "cw", "ccw", "QUAD", '"quad"',
        '"a,b"', '"', "é", "\ufeff", "#", "\t", "\x00", "\u2028", "r1", "r2",
    ]),
    st.text(max_size=12),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**30), 10**30).map(str),
)


def _manifest_text(rows, header, drop_col):
    cols = [c for i, c in enumerate(header) if i != drop_col]
    lines = [",".join(cols)]
    for row in rows:
        lines.append(",".join(c for i, c in enumerate(row) if i != drop_col))
    return "\n".join(lines) + "\n"


_manifest = st.builds(
    lambda edits, n_rows, drop_col, extra: _manifest_text(
        [
            [edits.get((r, i), c) for i, c in enumerate(_GOOD_ROW)] + ([extra] if extra else [])
            for r in range(n_rows)
        ],
        _MANIFEST_HEADER + (["extra"] if extra else []),
        drop_col,
    ),
    st.dictionaries(st.tuples(st.integers(0, 2), st.integers(0, 11)), _CELLS, max_size=4),
    st.integers(0, 3),
    st.one_of(st.none(), st.integers(0, 11)),
    st.one_of(st.none(), _CELLS),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(text=_manifest)
@hyp_example(text=_manifest_text([["r1", "a" * 300, *_GOOD_ROW[2:]]], _MANIFEST_HEADER, None))
@hyp_example(
    text=_manifest_text([["r1", "a/" * 3000 + "x", *_GOOD_ROW[2:]]], _MANIFEST_HEADER, None))
def test_malformed_manifest_only_flighttrain_error(text):
    """Manifests with wrong types, missing cells or columns, unicode, huge numbers, odd
    file names: the folder loads, or `FlightTrainError` names the manifest or a run file."""
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        (folder / "manifest.csv").write_text(text, encoding="utf-8")
        (folder / "run.csv").write_text(_VALID)
        before = _hash_tree(folder)
        try:
            ds = load_folder(folder)
        except FlightTrainError as e:
            assert "manifest.csv" in str(e) or "run.csv" in str(e), str(e)
            assert "\n" not in str(e).strip() or "\n" in text
        else:
            for run in ds.runs:
                assert run.suspension in ("quad", "single") and run.direction in ("cw", "ccw")
                assert math.isfinite(run.motor_on_s) and run.motor_off_s > run.motor_on_s >= 0
                assert run.advertised_rpm > 0 and run.load_rpm > 0
        assert _hash_tree(folder) == before


# ---------------------------------------------------------------------------------------
# The plain-table fast path reads what the row-by-row reader reads

_PLAIN_NUMBERS = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False).map(repr),
    st.integers(-(10**20), 10**20).map(str),
    st.sampled_from(["0", "-0", "+1", "1.", ".5", "-.5e-3", "1E5", "007", "1e308", "4.9e-324"]),
)
_CELL = st.one_of(
    _PLAIN_NUMBERS,
    st.sampled_from(["", " 1", "nan", "NA", "inf", "1e309", '"1"', "1_0", "x", "0x1", "١"]),
)


@st.composite
def _tables(draw):
    """CSV bytes: a header of 1-4 columns, 0-6 rows of plain numbers, and perhaps one
    thing only the row-by-row reader takes (an odd cell, a comment or blank line among
    the rows, CRLF, a quoted header, a byte-order mark, blank lines at the end)."""
    n_col = draw(st.integers(1, 4))
    header = ",".join(draw(st.sampled_from(["time_s", "pitch_deg", "a", "b", " c "]))
                      for _ in range(n_col))
    rows = [[draw(_PLAIN_NUMBERS) for _ in range(n_col)] for _ in range(draw(st.integers(0, 6)))]
    if rows and draw(st.booleans()):
        rows[draw(st.integers(0, len(rows) - 1))][draw(st.integers(0, n_col - 1))] = draw(_CELL)
    lines = [",".join(r) for r in rows]
    odd = draw(st.sampled_from(["", "comment", "blank", "crlf", "quote", "bom", "tail", "lead"]))
    if odd in ("comment", "blank") and lines:
        lines.insert(draw(st.integers(0, len(lines))), "# note" if odd == "comment" else "")
    text = "\n".join([header, *lines]) + draw(st.sampled_from(["", "\n"]))
    text = {"crlf": text.replace("\n", "\r\n"), "quote": '"t"' + text[1:] if n_col else text,
            "bom": "\ufeff" + text, "tail": text + "\n\n", "lead": "# SYNTHETIC\n\n" + text}.get(
        odd, text)
    return text.encode()


@settings(max_examples=300, deadline=None)
@given(data=_tables())
@hyp_example(data=b"time_s,pitch_deg\n0.0,1.5\n0.01,-2e-3\n")
def test_plain_table_fast_path_reads_as_the_strict_reader(data):
    """`read_numeric_table` gives `read_table` + `parse_numbers`'s header, header row,
    numbers (bit for bit) and row numbers, or declines (None); it declines only files
    that are not plain, and never raises where the strict reader reads."""
    from flighttrain.data.table import parse_numbers, read_numeric_table, read_table

    try:
        header, header_row, rows, linenos = read_table(data, "run.csv")
        strict = np.array(
            [parse_numbers([r[i] for r in rows], linenos, "run.csv", c) for i, c in
             enumerate(header)]).T.reshape(len(rows), len(header))
    except FlightTrainError:
        strict = None
    try:
        fast = read_numeric_table(data, "run.csv")
    except FlightTrainError:  # only what the strict reader refuses too (a duplicate name)
        assert strict is None
        return
    if fast is None:
        return
    assert strict is not None
    assert fast[0] == header and fast[1] == header_row and fast[3] == linenos
    assert fast[2].dtype == np.float64 and fast[2].shape == strict.shape
    assert np.array_equal(fast[2].view(np.int64), strict.view(np.int64))  # bit for bit


def test_plain_table_fast_path_taken_and_declined():
    """The fast path takes the bundled layout's files and declines those that need the
    row-by-row reader (a NaN token, a comment among the rows, CRLF)."""
    from flighttrain.data.table import read_numeric_table

    plain = b"# SYNTHETIC\ntime_s,pitch_deg\n0.00013,-0.013\n0.00966,-0.012\n"
    header, header_row, values, linenos = read_numeric_table(plain, "run.csv")
    assert header == ["time_s", "pitch_deg"] and header_row == 2 and linenos == [3, 4]
    assert values.tolist() == [[0.00013, -0.013], [0.00966, -0.012]]
    for other in (plain.replace(b"-0.012", b"nan"), plain + b"# end\n",
                  plain.replace(b"\n", b"\r\n"), plain.replace(b"-0.013", b"1e999")):
        assert read_numeric_table(other, "run.csv") is None
