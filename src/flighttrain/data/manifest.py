"""The manifest of an IMU data folder: `manifest.csv`, one row per run, read and checked.

Each row names its run file (inside the folder, which must exist) and gives the run's
suspension, motor speeds, direction, trial and motor times on the run's own clock; the
reader returns one dict of typed values per row, and any bad cell raises
[`flighttrain.FlightTrainError`][] naming the row and column. Also the folder digest
(sha256 of the bytes read, [`flighttrain.data.imu.Dataset.fingerprint`][]).
"""

from __future__ import annotations

import hashlib
import math
import os
from dataclasses import dataclass
from pathlib import Path

from ..constants import SUSPENSIONS
from ..errors import FlightTrainError
from .table import NUMBER_RE, read_table, short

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
