"""IMU data folders: load, validate, resample.

A data folder holds `manifest.csv` (one row per run) and one CSV file per run, in the
layout of `imu-format.md` (the on-disk contract shared by fit, diagnose and report).
[`load_folder`][] reads such a folder into a [`Dataset`][] of [`Run`][]s and checks
every rule of that contract; any bad input raises [`flighttrain.FlightTrainError`][]
with a message naming the file, the row and the problem.

Row numbers in messages are line numbers of the file as an editor shows them
(1-based, header and `#` comment lines counted), so `row 17` is line 17.

The loader never writes to the folder and never alters data silently: it does not
resample, sort or deduplicate. The one thing it may drop is a row with NaN time or
pitch (`nan="drop"`), and every such drop is reported in `Dataset.messages` and
`Run.n_dropped_nan`; with `outliers="mask"` it also drops the samples the outlier
screen flags (below), reported the same way. Resampling and windowing are separate, explicit helpers
([`resample_uniform`][], [`mask_window`][]) that return new arrays and a note of what
they did.

The outlier screen (`outliers=`) and the clock checks (motor times, samples in the motor
phase, sample rate against the manifest) are those of [`flighttrain.screen`][].
"""

from __future__ import annotations

import hashlib
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..constants import SUSPENSIONS
from ..errors import FlightTrainError
from ..screen import (
    OUTLIER_LEVEL_Z,
    OUTLIER_MODES,
    OUTLIER_WINDOW,
    OUTLIER_Z,
    check_clock,
    outlier_samples,
)
from .table import NUMBER_RE, parse_numbers, read_bytes, read_table, row_list, short

__all__ = ["Dataset", "Run", "load_folder", "mask_window", "resample_uniform"]

MANIFEST = "manifest.csv"
REQUIRED_MANIFEST_COLUMNS = (
    "run_id",
    "file",
    "suspension",
    "advertised_rpm",
    "load_rpm",
    "direction",
    "trial",
    "motor_on_s",
    "motor_off_s",
)
OPTIONAL_MANIFEST_COLUMNS = ("lowpass_hz", "sample_rate_hz", "notes")
DIRECTIONS = ("cw", "ccw")
ANGLE_COLUMNS = ("roll_deg", "yaw_deg")
GYRO_COLUMNS = ("gyro_x_dps", "gyro_y_dps", "gyro_z_dps")
# Divisor that turns the time column into seconds. Division (not multiplication by
# 1e-3) keeps a millisecond clock within one rounding of the seconds value.
_TIME_DIVISOR = {"s": 1.0, "ms": 1e3, "us": 1e6}


@dataclass(frozen=True, eq=False)
class Run:
    """One IMU recording and its manifest row.

    Arrays are read-only views; helpers return new arrays.

    **Fields:**

    - `run_id`: unique name within the folder.
    - `file`: the run's CSV path relative to the folder, as written in the manifest.
    - `suspension`: `"quad"` or `"single"` (thesis section 3.4).
    - `advertised_rpm`, `load_rpm`: motor speed nominal / under load (rpm).
    - `direction`: `"cw"` or `"ccw"`.
    - `trial`: trial number.
    - `motor_on_s`, `motor_off_s`: motor start / stop on the run's own clock (s).
    - `lowpass_hz`: a filter the recorder already applied (Hz), or `None`.
    - `sample_rate_hz`: nominal sample rate from the manifest (Hz), or `None`.
    - `notes`: free text from the manifest (`""` if none).
    - `metadata`: extra manifest columns, name -> text.
    - `t`: sample times (s), float64, shape `(N,)`, strictly increasing.
    - `pitch_deg`: payload pitch (deg), shape `(N,)`.
    - `roll_deg`, `yaw_deg`: (deg), shape `(N,)`, or `None` if not recorded.
    - `gyro_dps`: angular rate (deg/s), shape `(N, 3)` as x, y, z, or `None`.
    - `n_dropped_nan`: rows dropped for NaN time or pitch.
    - `n_outliers_masked`: rows dropped by the outlier screen (`outliers="mask"`).
    """

    run_id: str
    file: str
    suspension: str
    advertised_rpm: float
    load_rpm: float
    direction: str
    trial: int
    motor_on_s: float
    motor_off_s: float
    lowpass_hz: float | None
    sample_rate_hz: float | None
    notes: str
    metadata: dict
    t: np.ndarray
    pitch_deg: np.ndarray
    roll_deg: np.ndarray | None = None
    yaw_deg: np.ndarray | None = None
    gyro_dps: np.ndarray | None = None
    n_dropped_nan: int = 0
    n_outliers_masked: int = 0

    @property
    def duration_s(self) -> float:
        """Time from the first to the last sample (s)."""
        return float(self.t[-1] - self.t[0]) if self.t.size else 0.0

    @property
    def n_samples(self) -> int:
        """Number of samples."""
        return int(self.t.size)

    @property
    def median_dt_s(self) -> float:
        """Median sample spacing (s); NaN for fewer than two samples."""
        return float(np.median(np.diff(self.t))) if self.t.size > 1 else math.nan


@dataclass(frozen=True, eq=False)
class Dataset:
    """The runs of one data folder, in manifest order.

    **Fields:**

    - `folder`: the folder as passed to [`load_folder`][].
    - `runs`: the runs, in manifest order.
    - `messages`: human-readable notes of everything the loader dropped or noticed.
    """

    folder: Path
    runs: tuple[Run, ...]
    messages: tuple[str, ...] = ()
    # sha256 of the bytes the loader actually read; see `fingerprint`.
    digest: str = field(default="", repr=False)

    def __len__(self) -> int:
        return len(self.runs)

    def __iter__(self):
        return iter(self.runs)

    def select(
        self,
        suspension: str | None = None,
        rpm: float | None = None,
        trial: int | None = None,
    ) -> tuple[Run, ...]:
        """The runs matching every given filter (`None` matches all), in manifest order.

        `rpm` is compared with `advertised_rpm`.
        """
        out = []
        for run in self.runs:
            if suspension is not None and run.suspension != suspension:
                continue
            if rpm is not None and not math.isclose(run.advertised_rpm, rpm, abs_tol=1e-9):
                continue
            if trial is not None and run.trial != trial:
                continue
            out.append(run)
        return tuple(out)

    def by_id(self, run_id: str) -> Run:
        """The run called `run_id`; raises `FlightTrainError` if there is none."""
        for run in self.runs:
            if run.run_id == run_id:
                return run
        ids = [r.run_id for r in self.runs]
        shown = ", ".join(ids[:10]) + (f", ... ({len(ids)} runs)" if len(ids) > 10 else "")
        raise FlightTrainError(
            f"{self.folder}: no run with run_id {run_id!r}; the manifest has: {shown}"
        )

    def fingerprint(self) -> str:
        """sha256 hex digest of the data folder: `manifest.csv` and every run file.

        Files are taken in sorted order of their path relative to the folder; each
        contributes its path, its length and its bytes. The digest is of the bytes the
        loader read, so it identifies exactly the data that was loaded.
        """
        if self.digest:
            return self.digest
        folder = Path(self.folder)
        files = {MANIFEST: read_bytes(folder / MANIFEST)}
        for run in self.runs:
            files[_posix(run.file)] = read_bytes(folder / run.file)
        return _digest(files)


def load_folder(
    folder: str | os.PathLike,
    *,
    time_col: str = "time_s",
    pitch_col: str = "pitch_deg",
    time_unit: str = "s",
    nan: str = "drop",
    outliers: str = "refuse",
) -> Dataset:
    """Load and validate an IMU data folder (layout of `imu-format.md`).

    **Arguments:**

    - `folder`: the data folder, holding `manifest.csv` and the run files.
    - `time_col`: name of the time column in the run files (for other exports).
    - `pitch_col`: name of the pitch column (deg) in the run files.
    - `time_unit`: unit of the time column, `"s"`, `"ms"` or `"us"`; converted to s.
    - `nan`: `"drop"` drops rows with NaN time or pitch and reports them in
      `Dataset.messages` and `Run.n_dropped_nan`; `"error"` rejects such a run.
    - `outliers`: `"refuse"` rejects a run with outlier samples (the module docstring
      gives the rule), naming the file and rows; `"mask"` drops them and reports them in
      `Dataset.messages` and `Run.n_outliers_masked`; `"keep"` does not screen.

    **Returns:**

    A [`Dataset`][] with the runs in manifest order.

    **Raises:**

    `FlightTrainError` naming the file, row and problem for any input that breaks
    the contract. Nothing in the folder is written.
    """
    _check_options(time_unit, nan, outliers, time_col, pitch_col)
    folder = Path(folder)
    manifest_path = _manifest_path(folder)
    manifest_bytes = read_bytes(manifest_path)
    rows = _read_manifest(folder, manifest_bytes)

    messages: list[str] = []
    files = {MANIFEST: manifest_bytes}
    runs = []
    for row in rows:
        data = read_bytes(folder / row["file"])
        files[_posix(row["file"])] = data
        run, notes = _read_run(
            row,
            data,
            label=str(folder / row["file"]),
            time_col=time_col,
            pitch_col=pitch_col,
            time_unit=time_unit,
            nan=nan,
            outliers=outliers,
            manifest_row=f"{folder / MANIFEST}: row {row['lineno']}",
        )
        runs.append(run)
        messages.extend(notes)
    return Dataset(folder=folder, runs=tuple(runs), messages=tuple(messages), digest=_digest(files))


def _check_options(time_unit: str, nan: str, outliers: str, time_col: str, pitch_col: str):
    """The loader's options (before anything is read)."""
    if time_unit not in _TIME_DIVISOR:
        raise FlightTrainError(
            f"time_unit must be one of {', '.join(_TIME_DIVISOR)}, not {time_unit!r}"
        )
    if nan not in ("drop", "error"):
        raise FlightTrainError(f"nan must be 'drop' or 'error', not {nan!r}")
    if outliers not in OUTLIER_MODES:
        raise FlightTrainError(
            f"outliers must be one of {', '.join(OUTLIER_MODES)}, not {outliers!r}"
        )
    if time_col == pitch_col:
        raise FlightTrainError(
            f"time column and pitch column are both {time_col!r}; "
            "pass different --time-col and --pitch-col"
        )


def _manifest_path(folder: Path) -> Path:
    """The folder's manifest, which must exist."""
    if not folder.exists():
        raise FlightTrainError(f"{folder}: data folder does not exist")
    if not folder.is_dir():
        raise FlightTrainError(
            f"{folder}: is not a folder; pass the data folder that holds {MANIFEST}"
        )
    manifest_path = folder / MANIFEST
    if not manifest_path.is_file():
        raise FlightTrainError(
            f"{manifest_path}: missing; a data folder needs a {MANIFEST} with one row per "
            f"run (columns {', '.join(REQUIRED_MANIFEST_COLUMNS)})"
        )
    return manifest_path


def resample_uniform(run: Run, dt: float) -> tuple[np.ndarray, np.ndarray, str]:
    """Linearly interpolate the pitch of `run` onto a uniform time grid.

    **Arguments:**

    - `run`: the run.
    - `dt`: grid spacing (s), positive.

    **Returns:**

    `(t, pitch_deg, note)`: new arrays with `t = t0 + k dt` for every `k` with
    `t <= t_end` of the run (s), the interpolated pitch (deg), and a one-line note
    of what was done (including the largest gap interpolated across).
    """
    if not (math.isfinite(dt) and dt > 0):
        raise FlightTrainError(
            f"resample_uniform: dt must be a positive number of seconds, not {dt}"
        )
    if run.n_samples < 2:
        raise FlightTrainError(
            f"{run.file}: cannot resample a run with {run.n_samples} sample(s); it needs two"
        )
    t0, t1 = float(run.t[0]), float(run.t[-1])
    # Index grid rather than np.arange(t0, t1, dt): no accumulated rounding, exact count.
    n = int(math.floor((t1 - t0) / dt * (1 + 1e-12))) + 1
    t = t0 + dt * np.arange(n, dtype=np.float64)
    pitch = np.interp(t, run.t, run.pitch_deg)
    max_gap = float(np.max(np.diff(run.t)))
    note = (
        f"{run.file}: resampled {run.n_samples} samples (median dt {run.median_dt_s:.6g} s, "
        f"largest gap {max_gap:.6g} s) onto {n} samples at dt {dt:.6g} s by linear "
        "interpolation"
    )
    return t, pitch, note


def mask_window(run: Run, t0: float, t1: float) -> tuple[np.ndarray, str]:
    """Boolean mask of the samples of `run` with `t0 <= t <= t1`.

    **Arguments:**

    - `run`: the run.
    - `t0`, `t1`: window edges on the run's clock (s), `t0 < t1`.

    **Returns:**

    `(mask, note)`: a new boolean array of shape `(N,)` and a one-line note of how
    many samples the window keeps.
    """
    if not (math.isfinite(t0) and math.isfinite(t1) and t0 < t1):
        raise FlightTrainError(
            f"mask_window: need finite t0 < t1 (s), got t0={t0}, t1={t1}"
        )
    mask = (run.t >= t0) & (run.t <= t1)
    k = int(np.count_nonzero(mask))
    note = f"{run.file}: window [{t0:.6g}, {t1:.6g}] s keeps {k} of {run.n_samples} samples"
    if k == 0 and run.n_samples:
        note += f" (the run spans [{run.t[0]:.6g}, {run.t[-1]:.6g}] s)"
    return mask, note


# ---------------------------------------------------------------------------------------
# Internals


def _posix(rel: str) -> str:
    return Path(rel).as_posix()


def _digest(files: dict[str, bytes]) -> str:
    h = hashlib.sha256()
    for name in sorted(files):
        data = files[name]
        encoded = name.encode("utf-8")
        h.update(len(encoded).to_bytes(8, "little"))
        h.update(encoded)
        h.update(len(data).to_bytes(8, "little"))
        h.update(data)
    return h.hexdigest()


def _read_manifest(folder: Path, data: bytes) -> list[dict]:
    """Validate `manifest.csv`; returns one dict of typed values per run."""
    label = str(folder / MANIFEST)
    header, header_row, rows, linenos = read_table(data, label)
    missing = [c for c in REQUIRED_MANIFEST_COLUMNS if c not in header]
    if missing:
        raise FlightTrainError(
            f"{label}: row {header_row}: missing required column(s) {', '.join(missing)}; "
            f"the header has: {', '.join(header)}"
        )
    if not rows:
        raise FlightTrainError(f"{label}: lists no runs (no rows after the header)")
    index = {name: i for i, name in enumerate(header)}
    known = set(REQUIRED_MANIFEST_COLUMNS) | set(OPTIONAL_MANIFEST_COLUMNS)
    extra = [name for name in header if name not in known]
    out: list[dict] = []
    seen_ids: dict[str, int] = {}
    for cells, lineno in zip(rows, linenos):
        cell = _ManifestRow({name: cells[i].strip() for name, i in index.items()}, label, lineno)
        out.append(_manifest_run(cell, folder, seen_ids, extra))
    return out


@dataclass(frozen=True)
class _ManifestRow:
    """One manifest row's cells, read as typed values with errors naming row and column."""

    cell: dict[str, str]
    label: str
    lineno: int

    def where(self, col: str) -> str:
        return f"{self.label}: row {self.lineno}, column {col}"

    def text(self, col: str) -> str:
        value = self.cell[col]
        if not value:
            raise FlightTrainError(f"{self.where(col)}: empty; every run needs a {col}")
        return value

    def number(self, col: str, *, positive: bool = False, optional: bool = False):
        value = self.cell.get(col, "")
        if not value:
            if optional:
                return None
            raise FlightTrainError(f"{self.where(col)}: empty; expected a number")
        if not NUMBER_RE.fullmatch(value) or not math.isfinite(float(value)):
            raise FlightTrainError(f"{self.where(col)}: {short(value)} is not a number")
        x = float(value)
        if positive and not x > 0:
            raise FlightTrainError(f"{self.where(col)}: {value} must be positive")
        return x

    def choice(self, col: str, allowed: tuple[str, ...]) -> str:
        value = self.text(col)
        if value not in allowed:
            raise FlightTrainError(
                f"{self.where(col)}: {short(value)} is not one of {' or '.join(allowed)}"
            )
        return value

    def trial(self) -> int:
        trial_text = self.text("trial")
        if not NUMBER_RE.fullmatch(trial_text) or not float(trial_text).is_integer():
            raise FlightTrainError(
                f"{self.where('trial')}: {short(trial_text)} is not an integer trial number"
            )
        return int(float(trial_text))

    def motor_times(self) -> tuple[float, float]:
        """``(motor_on_s, motor_off_s)``: on >= 0 and off after on."""
        motor_on_s = self.number("motor_on_s")
        if motor_on_s < 0:
            raise FlightTrainError(
                f"{self.where('motor_on_s')}: {self.cell['motor_on_s']} s is negative; motor "
                "times are seconds on the run's own clock (>= 0), with rest samples before "
                "motor-on"
            )
        motor_off_s = self.number("motor_off_s")
        if not motor_off_s > motor_on_s:
            raise FlightTrainError(
                f"{self.label}: row {self.lineno}, column motor_off_s: motor_off_s = "
                f"{motor_off_s} s is not after motor_on_s = {motor_on_s} s"
            )
        return motor_on_s, motor_off_s


def _check_run_file(cell: _ManifestRow, folder: Path, rel: str) -> None:
    """The manifest's ``file`` must name an existing file inside the folder."""
    path = Path(rel)
    if path.is_absolute() or os.path.normpath(rel).split(os.sep)[0] == os.pardir:
        raise FlightTrainError(
            f"{cell.where('file')}: {rel!r} is outside the data folder; give the run file's "
            "path relative to the folder that holds manifest.csv"
        )
    target = folder / path
    try:
        is_file, exists = target.is_file(), target.exists()
    except (OSError, ValueError) as e:  # a name too long, a NUL byte ...
        raise FlightTrainError(
            f"{cell.where('file')}: run file {short(rel)} cannot be looked up "
            f"({getattr(e, 'strerror', None) or e})"
        ) from None
    if not is_file:
        what = "is not a file" if exists else "does not exist"
        raise FlightTrainError(
            f"{cell.where('file')}: run file {rel!r} {what} (looked for {target})"
        )


def _manifest_run(cell: _ManifestRow, folder: Path, seen_ids: dict, extra: list) -> dict:
    """The typed values of one manifest row (in the order the checks run)."""
    run_id = cell.text("run_id")
    if run_id in seen_ids:
        raise FlightTrainError(
            f"{cell.where('run_id')}: duplicate run_id {run_id!r} (also on row "
            f"{seen_ids[run_id]}); every run needs its own run_id"
        )
    seen_ids[run_id] = cell.lineno
    rel = cell.text("file")
    suspension = cell.choice("suspension", SUSPENSIONS)
    advertised_rpm = cell.number("advertised_rpm", positive=True)
    load_rpm = cell.number("load_rpm", positive=True)
    direction = cell.choice("direction", DIRECTIONS)
    trial = cell.trial()
    motor_on_s, motor_off_s = cell.motor_times()
    lowpass_hz = cell.number("lowpass_hz", positive=True, optional=True)
    sample_rate_hz = cell.number("sample_rate_hz", positive=True, optional=True)
    _check_run_file(cell, folder, rel)
    return dict(
        run_id=run_id,
        file=rel,
        suspension=suspension,
        advertised_rpm=advertised_rpm,
        load_rpm=load_rpm,
        direction=direction,
        trial=trial,
        motor_on_s=motor_on_s,
        motor_off_s=motor_off_s,
        lowpass_hz=lowpass_hz,
        sample_rate_hz=sample_rate_hz,
        notes=cell.cell.get("notes", ""),
        metadata={name: cell.cell[name] for name in extra},
        lineno=cell.lineno,
    )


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
) -> tuple[Run, list[str]]:
    """Parse and validate one run file; returns the run and the loader's notes on it.

    `manifest_row` names the run's manifest row (``"FOLDER/manifest.csv: row N"``) for
    the clock errors that concern its columns.
    """
    row = {k: v for k, v in row.items() if k != "lineno"}
    rel = row["file"]
    header, header_row, rows, linenos = read_table(data, label)
    _check_header(header, header_row, label, time_col, pitch_col)
    if not rows:
        raise FlightTrainError(f"{label}: empty run: no data rows after the header")
    index = {name: i for i, name in enumerate(header)}

    def column(name: str) -> np.ndarray:
        i = index[name]
        return parse_numbers([r[i] for r in rows], linenos, label, name)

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

    run = Run(
        **row,
        t=_readonly(np.ascontiguousarray(s.t, dtype=np.float64)),
        pitch_deg=_readonly(np.ascontiguousarray(s.pitch)),
        roll_deg=None if optional["roll_deg"] is None else _readonly(optional["roll_deg"]),
        yaw_deg=None if optional["yaw_deg"] is None else _readonly(optional["yaw_deg"]),
        gyro_dps=None if gyro is None else _readonly(gyro),
        n_dropped_nan=n_dropped,
        n_outliers_masked=n_masked,
    )
    if run.sample_rate_hz is not None and run.n_samples > 1:
        measured = 1.0 / run.median_dt_s
        if abs(measured - run.sample_rate_hz) > 0.05 * run.sample_rate_hz:
            notes.append(
                f"{rel}: median sample rate {measured:.4g} Hz differs from sample_rate_hz = "
                f"{run.sample_rate_hz:g} in the manifest"
            )
    return run, notes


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
