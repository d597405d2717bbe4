"""Typed results of a design run, their JSON form, and the profile CSVs.

A profile CSV has columns ``time_s, telescope_angle_deg, telescope_rate_deg_s, torque_x_nm,
torque_y_nm, torque_z_nm`` (body-frame torque on the payload: x roll, y pitch, z yaw). It
is piecewise linear between rows: the torque exactly (rows at every segment edge, two rows
at the same time where the torque steps, the second the value after the step); the angle
and rate, which are cubic and quadratic within a segment, on rows dense enough that linear
interpolation reproduces them to 1e-7 of the move's angle and speed (`csv_rows`).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pandas as pd

from ..drive import Input
from ..errors import FlightTrainError
from ..outputs import write_csv
from .profile import Profile

CSV_COLUMNS = ("time_s", "telescope_angle_deg", "telescope_rate_deg_s",
               "torque_x_nm", "torque_y_nm", "torque_z_nm")
CSV_REL_TOL = 1e-7


@dataclasses.dataclass(frozen=True)
class ProfileResult:
    """One profile's figures. Times s, torque N m, angles deg. ``nominal_*`` from the
    nonlinear solve on the nominal model; ``linear_*`` the linear engine's; ``spread_*``
    the linear engine's worst case over the spread grid (None without ``--robust``);
    ``ratio_*`` the trapezoid's value over this profile's (nominal: nonlinear; spread:
    worst over worst, and ``spread_min_pointwise_ratio`` the smallest ratio at one point)."""

    name: str
    description: str
    duration_s: float
    extra_s: float
    peak_torque_nm: float
    peak_rate_deg_s: float
    constraints: dict
    nominal_start_pp_deg: float
    nominal_stop_pp_deg: float
    nominal_start_phase_pp_deg: float
    nominal_stop_phase_pp_deg: float
    nominal_max_abs_pitch_deg: float
    linear_start_pp_deg: float
    linear_stop_pp_deg: float
    residual_energy_j: tuple[float, float]
    ratio_start: float
    ratio_stop: float
    spread_start_pp_deg: float | None = None
    spread_stop_pp_deg: float | None = None
    spread_ratio_start: float | None = None
    spread_ratio_stop: float | None = None
    spread_min_pointwise_ratio: float | None = None

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class ParetoPoint:
    """A robust design at one extra time: worst-case ring-down P-P over the spread grid
    (deg, linear engine; worst of start and stop), and its ratio to the trapezoid's."""

    extra_s: float
    extra_periods: float
    worst_pp_deg: float
    ratio_to_trapezoid: float
    within_budget: bool
    one_period: bool


@dataclasses.dataclass(frozen=True)
class DesignResult:
    """Everything `design.json` holds (see `to_json`)."""

    system: str
    scenario: str
    move: dict
    modes: dict
    max_extra_s: float
    used_extra_s: float
    spread: dict | None
    search: dict
    profiles: tuple[ProfileResult, ...]
    pareto: tuple[ParetoPoint, ...] | None
    targets: dict
    definitions: dict
    wall_time_s: float

    def profile(self, name: str) -> ProfileResult:
        for p in self.profiles:
            if p.name == name:
                return p
        raise KeyError(name)

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["profiles"] = {p.name: p.as_dict() for p in self.profiles}
        return d

    @classmethod
    def from_json(cls, d: dict, *, source: str = "design.json") -> DesignResult:
        """The inverse of `to_json` (as read back from ``design.json``); a file that is not
        one raises `FlightTrainError` naming `source` and the missing field."""
        names = [f.name for f in dataclasses.fields(cls)]
        missing = [n for n in names if n not in d]
        if missing:
            raise FlightTrainError(f"{source}: not a design.json (missing {', '.join(missing)})")
        try:
            profiles = tuple(
                ProfileResult(**{**p, "residual_energy_j": tuple(p["residual_energy_j"])})
                for p in d["profiles"].values())
            pareto = (None if d["pareto"] is None
                      else tuple(ParetoPoint(**x) for x in d["pareto"]))
        except (TypeError, KeyError, AttributeError) as err:
            raise FlightTrainError(f"{source}: a profile or Pareto entry is malformed ({err})")
        return cls(**{**{n: d[n] for n in names}, "profiles": profiles, "pareto": pareto})


def csv_rows(profile: Profile) -> dict[str, np.ndarray]:
    """The CSV's columns (module docstring)."""
    inp = profile.to_input()
    edges = np.asarray(inp.edges)
    value, slope = np.asarray(inp.value), np.asarray(inp.slope)
    _, _, alpha = profile.kinematics(jnp.asarray(edges[:-1]))
    a_max = float(np.max(np.abs(np.asarray(alpha)))) or 1.0
    jerk_max = max(float(np.max(np.abs(np.asarray(profile.start.slope)))),
                   float(np.max(np.abs(np.asarray(profile.stop.slope)))), 1e-300)
    w, theta = profile.rate, profile.move.angle_rad
    # linear interpolation errs by h^2/8 times the second derivative
    h_sub = min(np.sqrt(8 * CSV_REL_TOL * theta / a_max), np.sqrt(8 * CSV_REL_TOL * w / jerk_max))
    t_rows, tau_rows = [], []
    for s in range(len(edges) - 1):
        h = edges[s + 1] - edges[s]
        moving = np.any(value[s] != 0) or np.any(slope[s] != 0)
        n = max(1, int(np.ceil(h / h_sub))) if moving and h > 0 else 1
        dt = np.linspace(0.0, h, n + 1)
        t_rows.append(edges[s] + dt)
        tau_rows.append(value[s] + slope[s] * dt[:, None])
    t = np.concatenate(t_rows)
    tau = np.concatenate(tau_rows)
    keep = np.ones(len(t), bool)  # drop repeated rows where the torque does not step
    tol = 1e-12 * float(np.max(np.abs(tau)))
    same = (np.diff(t) == 0) & np.all(np.abs(np.diff(tau, axis=0)) <= tol, axis=1)
    keep[1:][same] = False
    t, tau = t[keep], tau[keep]
    angle, rate, _ = profile.kinematics(jnp.asarray(t))
    return dict(
        time_s=t,
        telescope_angle_deg=np.degrees(np.asarray(angle)),
        telescope_rate_deg_s=np.degrees(np.asarray(rate)),
        torque_x_nm=tau[:, 0],
        torque_y_nm=tau[:, 1],
        torque_z_nm=tau[:, 2],
    )


def write_profile_csv(path: Path, profile: Profile) -> Path:
    return write_csv(path, csv_rows(profile), fmt="%.17g")


def read_profile_csv(path: Path) -> Input:
    """A profile CSV as the piecewise-linear `flighttrain.forward.Input` it describes
    (segments between rows of distinct times; at a repeated time the later row starts
    the next segment)."""
    try:
        df = pd.read_csv(path)
    except (OSError, ValueError) as exc:
        raise FlightTrainError(f"{path}: cannot read the profile ({exc})") from None
    missing = [c for c in CSV_COLUMNS if c not in df.columns]
    if missing:
        raise FlightTrainError(f"{path}: missing columns {missing}")
    t = df["time_s"].to_numpy(float)
    tau = df[["torque_x_nm", "torque_y_nm", "torque_z_nm"]].to_numpy(float)
    if np.any(np.diff(t) < 0) or not np.all(np.isfinite(tau)):
        raise FlightTrainError(f"{path}: time_s must not decrease and torques must be finite")
    start = np.nonzero(np.diff(t) > 0)[0]  # row i starts a segment to row i+1
    h = t[start + 1] - t[start]
    slope = (tau[start + 1] - tau[start]) / h[:, None]
    edges = np.concatenate([t[start], [t[-1]]])
    return Input(edges=jnp.asarray(edges), value=jnp.asarray(tau[start]),
                 slope=jnp.asarray(slope))
