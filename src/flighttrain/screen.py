"""Screening of IMU runs at load: wild samples and clocks in the wrong unit.

Used by [`flighttrain.imu.load_folder`][]; the functions take plain arrays.

**Outlier screen** (`outliers=`, on the pitch column after NaN rows are dropped): a
sample is an outlier when it departs from the median of its `OUTLIER_WINDOW` = 11
neighbours (itself included) by more than `OUTLIER_Z` = 20 robust units, or from the
run's median level by more than `OUTLIER_LEVEL_Z` = 1000 robust units (a block of wild
samples longer than half the window). A robust unit is 1.4826 times the median absolute
value of those departures (the standard deviation for Gaussian noise), at least the
smallest non-zero departure (the recorder's resolution) and at least
`OUTLIER_SPREAD_FLOOR` = 1 % of the run's 1-99 percentile range (so a sharp real peak
of a smooth, finely quantised record is not flagged: a flagged sample departs from its
neighbours by over 20 % of the record's range). For the local test it is also at least
the neighbourhood's own spread (1.4826 times the median absolute departure of the 11
samples from their median): on a smooth record, an oversampled low-passed signal, most
departures from the running median are exactly zero (monotone stretches), so the
record-wide unit falls to the resolution while each peak departs by a few of its own
neighbourhood's spread (a 3 Hz recorder low-pass on a quiet 4 rpm run scored 20-39
units, registered blind sets); a lone wild sample does not move that spread (up to 4 of
10 neighbours may be wild). The price: on a steep stretch (neighbours a few slope steps
apart) a wild sample must clear 20 of those spreads. White noise exceeds 20 units with
probability ~1e-88 per sample; a single 1e6 deg sample exceeds it by ~1e7. On the
bundled synthetic folders the largest clean value is 5 units (11 before the two rules
here). Held samples (a value repeated on consecutive rows: a recorder that updates
slower than it writes, e.g. a 25 Hz sensor written at 100 Hz) count once: the screen
runs on the record with each repeat collapsed into one sample, and a flag covers every
row of its value. Without that, a hold of 4 rows makes most departures exactly zero and
the noise itself "outliers" (seen on a moving-average-and-hold recorder, 20-30 units).
`"refuse"` (the default) raises naming the file and the rows; `"mask"` drops them with
a note; `"keep"` does not screen.

**Clock checks:** `motor_on_s` must be >= 0 s on the run's clock, and the motor phase
`[motor_on_s, motor_off_s]` must hold at least `MIN_MOTOR_SAMPLES` = 100 samples (enough
to resolve the response; a millisecond clock read as seconds leaves 2 to 11); a run
whose median sample rate is off the manifest's `sample_rate_hz` by more than a factor of
two is refused (by 5 % to a factor of two: a note). Those errors name the manifest row
and column and suggest `--time-unit` when the mismatch is a factor 1000 or 1e6.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import FlightTrainError

__all__ = ["check_clock", "outlier_samples"]

OUTLIER_WINDOW = 11  # samples in the neighbourhood of the local test (itself included)
OUTLIER_Z = 20.0  # robust units: the local test's threshold
OUTLIER_LEVEL_Z = 1000.0  # robust units: the level test's threshold
OUTLIER_SPREAD_FLOOR = 0.01  # the robust unit is at least this fraction of the 1-99 % range
OUTLIER_MODES = ("refuse", "mask", "keep")
MIN_MOTOR_SAMPLES = 100  # samples the motor phase must hold


def outlier_samples(pitch_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The outlier screen of the module docstring on one pitch record.

    **Returns:** `(indices, z)`: the flagged sample indices (sorted) and, for every
    sample, its largest departure in robust units (the local or the level test scaled to
    the local test's threshold), shape `(N,)`.
    """
    x = np.asarray(pitch_deg, dtype=np.float64)
    if x.size == 0:
        return np.zeros(0, dtype=int), np.zeros(0)
    starts = np.flatnonzero(np.r_[True, x[1:] != x[:-1]])  # held rows count once
    z = np.repeat(_departures(x[starts]), np.diff(np.r_[starts, x.size]))
    return np.flatnonzero(z > OUTLIER_Z), z


def _departures(x: np.ndarray) -> np.ndarray:
    """Each sample's largest departure in robust units (`outlier_samples`, no holds)."""
    n = x.size
    if n < OUTLIER_WINDOW:
        return np.zeros(n)
    h = OUTLIER_WINDOW // 2
    windows = np.lib.stride_tricks.sliding_window_view(np.pad(x, h, mode="edge"), OUTLIER_WINDOW)
    centre = np.median(windows, axis=1)
    # the neighbourhood's own spread: on a smooth record (an oversampled, low-passed
    # signal) most departures from the running median are exactly zero and its peaks
    # depart by a few of these; a lone wild sample does not move it
    local_spread = 1.4826 * np.median(np.abs(windows - centre[:, None]), axis=1)
    level = x - np.median(x)
    lo, hi = np.percentile(x, [1.0, 99.0])
    spread = OUTLIER_SPREAD_FLOOR * float(hi - lo)
    z = np.zeros(n)
    for dev, thr, floor in ((x - centre, OUTLIER_Z, local_spread), (level, OUTLIER_LEVEL_Z, 0.0)):
        size = np.abs(dev)
        nonzero = size[size > 0]
        unit = np.maximum(
            max(
                1.4826 * float(np.median(size)),
                float(nonzero.min()) if nonzero.size else 0.0,
                spread,
            ),
            floor,
        )
        scaled = np.divide(size, unit, out=np.zeros(n), where=unit > 0)
        z = np.maximum(z, scaled * (OUTLIER_Z / thr))
    return z


def check_clock(row: dict, t: np.ndarray, label: str, where: str, time_col: str) -> None:
    """The clock checks of the module docstring (raise naming the manifest row)."""
    span = row["motor_off_s"] - row["motor_on_s"]
    n_motor = int(np.count_nonzero((t >= row["motor_on_s"]) & (t <= row["motor_off_s"])))
    dt = float(np.median(np.diff(t))) if t.size > 1 else math.inf
    declared = row.get("sample_rate_hz")
    ratio = (1.0 / dt) / declared if declared and math.isfinite(dt) else 1.0
    hint = ""
    for unit, factor in (("ms", 1e-3), ("us", 1e-6)):
        if abs(math.log10(max(ratio, 1e-300)) - math.log10(factor)) < 0.3:
            hint = f"; the time column looks like {unit}: pass --time-unit {unit}"
    if hint == "" and n_motor < MIN_MOTOR_SAMPLES and dt > 0 and span / dt < MIN_MOTOR_SAMPLES:
        for unit, factor in (("ms", 1e-3), ("us", 1e-6)):
            if MIN_MOTOR_SAMPLES <= span / (dt * factor) <= 1e5:
                hint = f"; if {time_col} is in {unit}, pass --time-unit {unit}"
                break
    if not 0.5 <= ratio <= 2.0:
        raise FlightTrainError(
            f"{where}, column sample_rate_hz: {declared:g} Hz, but {label} has a median "
            f"sample rate of {1 / dt:.4g} Hz (median spacing {dt:.6g} s){hint}"
        )
    if n_motor < MIN_MOTOR_SAMPLES:
        raise FlightTrainError(
            f"{where}, columns motor_on_s, motor_off_s: only {n_motor} sample(s) of {label} lie "
            f"in the motor phase [{row['motor_on_s']}, {row['motor_off_s']}] s (median spacing "
            f"{dt:.6g} s; at least {MIN_MOTOR_SAMPLES} needed){hint}"
        )
