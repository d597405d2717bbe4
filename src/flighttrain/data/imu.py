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

The manifest is read by [`flighttrain.data.manifest`][], each run file by
[`flighttrain.data.run_file`][]; this module puts them together into a `Dataset`.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..constants import SUSPENSIONS  # noqa: F401  (re-exported by flighttrain.imu)
from ..errors import FlightTrainError
from ..screen import (  # noqa: F401  (re-exported by flighttrain.imu)
    OUTLIER_LEVEL_Z,
    OUTLIER_MODES,
    OUTLIER_WINDOW,
    OUTLIER_Z,
    check_clock,
    outlier_samples,
)
from .manifest import (  # noqa: F401  (re-exported by flighttrain.imu)
    DIRECTIONS,
    MANIFEST,
    OPTIONAL_MANIFEST_COLUMNS,
    REQUIRED_MANIFEST_COLUMNS,
    _digest,
    _posix,
    _read_manifest,
)
from .run_file import _TIME_DIVISOR, ANGLE_COLUMNS, GYRO_COLUMNS, _read_run  # noqa: F401
from .table import read_bytes

__all__ = ["Dataset", "Run", "load_folder", "mask_window", "resample_uniform"]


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
        fields, notes = _read_run(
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
        runs.append(Run(**fields))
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
