"""One run file of an IMU data folder, read and checked against its manifest row.

A run file is a CSV table (`flighttrain.data.table`) with a time column and a pitch
column (deg), optionally `roll_deg`, `yaw_deg` and the three gyro axes (deg/s). The
reader converts the clock to seconds, drops (or refuses) rows with NaN time or pitch,
applies the outlier screen and the clock checks of [`flighttrain.screen`][], and
requires strictly increasing times that cover the motor stop; every drop and every
column it ignores is a note. Used by [`flighttrain.data.imu.load_folder`][].
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import FlightTrainError
from ..screen import OUTLIER_LEVEL_Z, OUTLIER_WINDOW, OUTLIER_Z, check_clock, outlier_samples
from .table import parse_numbers, read_numeric_table, read_table, row_list

ANGLE_COLUMNS = ("roll_deg", "yaw_deg")
GYRO_COLUMNS = ("gyro_x_dps", "gyro_y_dps", "gyro_z_dps")
# Divisor that turns the time column into seconds. Division (not multiplication by
# 1e-3) keeps a millisecond clock within one rounding of the seconds value.
_TIME_DIVISOR = {"s": 1.0, "ms": 1e3, "us": 1e6}


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _read_run(
    row: dict,
    data: bytes,
    *,
    label: str,
    time_col: str,
    pitch_col: str,
    time_unit: str,
    nan: str,
    outliers: str = "refuse",
    manifest_row: str = "manifest.csv",
) -> tuple[dict, list[str]]:
    """Parse and validate one run file; returns the run's fields (those of
    [`flighttrain.data.imu.Run`][], manifest row included) and the loader's notes on it.

    `manifest_row` names the run's manifest row (``"FOLDER/manifest.csv: row N"``) for
    the clock errors that concern its columns.
    """
    row = {k: v for k, v in row.items() if k != "lineno"}
    rel = row["file"]
    header, header_row, column, linenos = _columns(data, label)
    _check_header(header, header_row, label, time_col, pitch_col)
    if not linenos:
        raise FlightTrainError(f"{label}: empty run: no data rows after the header")
    index = set(header)  # the columns present

    s = _Samples(column(time_col) / _TIME_DIVISOR[time_unit], column(pitch_col), linenos)
    notes: list[str] = []
    n_dropped = _drop_nan(s, label, rel, time_col, pitch_col, nan, notes)
    n_masked = _mask_outliers(s, label, rel, pitch_col, outliers, notes)
    _check_times(s, row, label, manifest_row, time_col, notes)
    optional, gyro = _optional_columns(index, column, s, rel, time_col, pitch_col, notes)
    used = {time_col, pitch_col, *ANGLE_COLUMNS, *GYRO_COLUMNS}
    ignored = [h for h in header if h not in used]
    if ignored:
        notes.append(f"{rel}: ignored column(s) {', '.join(repr(h) for h in ignored)}")

    fields = dict(
        **row,
        t=_readonly(np.ascontiguousarray(s.t, dtype=np.float64)),
        pitch_deg=_readonly(np.ascontiguousarray(s.pitch)),
        roll_deg=None if optional["roll_deg"] is None else _readonly(optional["roll_deg"]),
        yaw_deg=None if optional["yaw_deg"] is None else _readonly(optional["yaw_deg"]),
        gyro_dps=None if gyro is None else _readonly(gyro),
        n_dropped_nan=n_dropped,
        n_outliers_masked=n_masked,
    )
    t, sample_rate_hz = fields["t"], row["sample_rate_hz"]
    if sample_rate_hz is not None and t.size > 1:
        # 1 / Run.median_dt_s
        measured = 1.0 / float(np.median(np.diff(t)))
        if abs(measured - sample_rate_hz) > 0.05 * sample_rate_hz:
            notes.append(
                f"{rel}: median sample rate {measured:.4g} Hz differs from sample_rate_hz = "
                f"{sample_rate_hz:g} in the manifest"
            )
    return fields, notes


def _columns(data: bytes, label: str):
    """``(header, header_row, column, row_numbers)``: ``column(name)`` the named column
    as float64 (NaN for a missing cell). A plain numeric file is read at once
    (`read_numeric_table`), any other row by row (`read_table`, `parse_numbers`)."""
    fast = read_numeric_table(data, label)
    header, header_row, cells, linenos = fast if fast is not None else read_table(data, label)
    index = {name: i for i, name in enumerate(header)}

    def column(name: str) -> np.ndarray:
        if fast is not None:
            return cells[:, index[name]].copy()
        return parse_numbers([r[index[name]] for r in cells], linenos, label, name)

    return header, header_row, column, linenos


def _check_header(header, header_row: int, label: str, time_col: str, pitch_col: str) -> None:
    for col, flag in ((time_col, "--time-col"), (pitch_col, "--pitch-col")):
        if col not in header:
            raise FlightTrainError(
                f"{label}: row {header_row}: no column {col!r}; the columns are "
                f"{', '.join(repr(h) for h in header)}. If the file names it differently, "
                f"pass {flag} (and --time-unit for a ms or us clock)"
            )


@dataclass
class _Samples:
    """A run's kept samples while it is read: time (s), pitch (deg), their file line
    numbers, and ``keep`` (which of the file's data rows they are)."""

    t: np.ndarray
    pitch: np.ndarray
    linenos: list[int]
    keep: np.ndarray = field(init=False)

    def __post_init__(self):
        self.keep = np.ones(self.t.size, bool)

    def select(self, sel: np.ndarray) -> None:
        """Keep only the samples ``sel`` (a boolean array over the kept samples)."""
        self.t, self.pitch = self.t[sel], self.pitch[sel]
        self.linenos = [n for n, k in zip(self.linenos, sel) if k]
        keep_idx = np.flatnonzero(self.keep)[sel]
        self.keep = np.zeros(self.keep.size, bool)
        self.keep[keep_idx] = True


def _drop_nan(s: _Samples, label, rel, time_col, pitch_col, nan: str, notes) -> int:
    """Drop the rows with NaN time or pitch (or refuse them, ``nan="error"``)."""
    nan_t, nan_p = np.isnan(s.t), np.isnan(s.pitch)
    bad = nan_t | nan_p
    n_dropped = int(np.count_nonzero(bad))
    if not n_dropped:
        return 0
    what = " or ".join(c for c, m in ((time_col, nan_t), (pitch_col, nan_p)) if m.any())
    bad_rows = [s.linenos[i] for i in np.flatnonzero(bad)]
    if nan == "error":
        raise FlightTrainError(
            f"{label}: row {bad_rows[0]}: NaN {what} ({n_dropped} such row(s): "
            f"{row_list(bad_rows)}); fix or remove those rows, or load with nan='drop' "
            "to drop them"
        )
    if n_dropped == s.t.size:
        raise FlightTrainError(f"{label}: empty run: all {n_dropped} data rows have NaN {what}")
    notes.append(f"{rel}: dropped {n_dropped} rows with NaN {what} ({row_list(bad_rows)})")
    s.select(~bad)
    return n_dropped


def _mask_outliers(s: _Samples, label, rel, pitch_col, outliers: str, notes) -> int:
    """Refuse (``"refuse"``) or drop (``"mask"``) the samples the outlier screen flags
    (none screened with ``"keep"``); returns how many it dropped."""
    if outliers == "keep":
        return 0
    flagged, z = outlier_samples(s.pitch)
    if not flagged.size:
        return 0
    bad_rows = [s.linenos[i] for i in flagged]
    rule = (
        f"more than {OUTLIER_Z:g} robust units from the median of its "
        f"{OUTLIER_WINDOW} neighbours or {OUTLIER_LEVEL_Z:g} from the run's level"
    )
    if outliers == "refuse":
        i = int(flagged[np.argmax(z[flagged])])
        raise FlightTrainError(
            f"{label}: row {s.linenos[i]}, column {pitch_col}: {s.pitch[i]:.6g} deg is an "
            f"outlier ({z[i]:.3g} robust units; {rule}); {flagged.size} such row(s): "
            f"{row_list(bad_rows)}; fix or remove them, or pass --outliers mask to "
            "drop them"
        )
    keep_o = np.ones(s.t.size, bool)
    keep_o[flagged] = False
    notes.append(
        f"{rel}: masked {int(flagged.size)} outlier sample(s) of {pitch_col} "
        f"({row_list(bad_rows)}; {rule})"
    )
    s.select(keep_o)
    return int(flagged.size)


def _check_times(s: _Samples, row: dict, label, manifest_row, time_col, notes) -> None:
    """Strictly increasing time covering the motor stop, and the clock checks."""
    t, linenos = s.t, s.linenos
    # Strictly increasing time: the loader never sorts or deduplicates.
    step = np.diff(t)
    if step.size and not (step > 0).all():
        i = int(np.argmax(~(step > 0))) + 1
        raise FlightTrainError(
            f"{label}: row {linenos[i]}, column {time_col}: time {t[i]:.9g} s is not after "
            f"{t[i - 1]:.9g} s on row {linenos[i - 1]}; times must be strictly increasing "
            "(the loader does not sort or deduplicate)"
        )
    if t[-1] < row["motor_off_s"]:
        raise FlightTrainError(
            f"{label}: row {linenos[-1]}: the run ends at {t[-1]:.9g} s, before motor_off_s = "
            f"{row['motor_off_s']} s in the manifest; the recording must cover the motor stop "
            "(check motor_off_s and --time-unit)"
        )
    check_clock(row, t, label, manifest_row, time_col)
    if t[0] > row["motor_on_s"]:
        notes.append(
            f"{row['file']}: starts at {t[0]:.9g} s, after motor_on_s = {row['motor_on_s']} s "
            "(no rest before the motor start)"
        )


def _optional_columns(index, column, s: _Samples, rel, time_col, pitch_col, notes):
    """``(optional, gyro)``: the angle and gyro columns present (at the kept samples; None
    where absent) and the (N, 3) gyro when all three axes are there."""
    optional: dict[str, np.ndarray | None] = {}
    for name in ANGLE_COLUMNS + GYRO_COLUMNS:
        if name not in index or name in (time_col, pitch_col):
            optional[name] = None
            continue
        values = column(name)[s.keep]
        n_nan = int(np.count_nonzero(np.isnan(values)))
        if n_nan:
            rows_nan = [s.linenos[i] for i in np.flatnonzero(np.isnan(values))]
            notes.append(f"{rel}: {name} has {n_nan} NaN values, kept ({row_list(rows_nan)})")
        optional[name] = values
    gyro_present = [g for g in GYRO_COLUMNS if optional[g] is not None]
    gyro = None
    if len(gyro_present) == 3:
        gyro = np.stack([optional[g] for g in GYRO_COLUMNS], axis=1)
    elif gyro_present:
        absent = [g for g in GYRO_COLUMNS if g not in gyro_present]
        notes.append(
            f"{rel}: has {', '.join(gyro_present)} but not {', '.join(absent)}; gyro_dps left "
            "as None"
        )
    return optional, gyro
