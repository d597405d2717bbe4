r"""The commanded telescope move and the drive's limits.

A move turns the telescope by ``angle_rad`` from rest to rest at the commanded speed
``rate_rad_s``. Its reaction torque on the payload (body frame, N m) follows from the
telescope's angular acceleration $\alpha(t)$ by Euler's equation (thesis eq. 3.10, as the
section 5.1 sweep uses it, `flighttrain.sweep.telescope_move`): $\tau = I_{:,y}\,\alpha$,
with $I_{:,y}$ the inertia column of the rotating part about its axis, referred to the
telescope's angle (for a geared drive the rotor's reflected inertia included). The column
is the one that makes the thesis's own trapezoid (``accel_s`` of ``accel_torque`` reaching
the commanded speed) exact: $I_{:,y} = \tau_\mathrm{accel}\,t_\mathrm{accel}/\omega$.
The gyroscopic term $-\omega\times I\omega$ of the constant-speed phase is the thesis's
``constant_torque`` (1e-6 of the acceleration torque for SPB2, zero on the rig), applied
while the telescope turns at constant speed.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..drive import (
    SMALLSCALE_MOTORS,
    SMALLSCALE_RAMP_S,
    Scenario,
    smallscale_scenario,
    spb2_scenario,
)
from ..errors import FlightTrainError
from ..systems import FlightTrain

#: thesis trapezoid ramps (s): Tables 4.3 and 5.1
TRAPEZOID_RAMP_S = 0.5
#: SPB2's telescope speed: 1.8 deg/s motor speed through the 1:100 gear (Table 5.1)
SPB2_TELESCOPE_DEG_S = 0.018


@dataclasses.dataclass(frozen=True, eq=False)
class Move:
    """One rest-to-rest telescope move (SI units).

    ``t_on_s`` motor-on; ``angle_rad`` total rotation; ``rate_rad_s`` commanded speed;
    ``inertia_col`` (3,) kg m^2 body-frame torque per unit telescope acceleration;
    ``constant_torque`` (3,) N m during the constant-speed phase; ``max_torque_nm`` the
    drive's peak torque (norm of the body torque); ``free_s`` free motion after the move.
    """

    label: str
    t_on_s: float
    angle_rad: float
    rate_rad_s: float
    inertia_col: np.ndarray
    constant_torque: np.ndarray
    max_torque_nm: float
    free_s: float

    def __check_init__(self):  # noqa: D105 (dataclass: called from __post_init__)
        if not (self.angle_rad > 0 and math.isfinite(self.angle_rad)):
            raise FlightTrainError(f"move {self.label}: angle must be positive, got "
                                   f"{math.degrees(self.angle_rad):g} deg")
        if not (self.rate_rad_s > 0 and math.isfinite(self.rate_rad_s)):
            raise FlightTrainError(f"move {self.label}: speed must be positive")
        if self.max_torque_nm <= 0:
            raise FlightTrainError(f"move {self.label}: --max-torque must be positive, got "
                                   f"{self.max_torque_nm:g} N m")

    def __post_init__(self):
        object.__setattr__(self, "inertia_col", np.asarray(self.inertia_col, float))
        object.__setattr__(self, "constant_torque", np.asarray(self.constant_torque, float))
        self.__check_init__()

    @property
    def inertia_norm(self) -> float:
        """|I_{:,y}| (kg m^2): peak torque norm per unit acceleration."""
        return float(np.linalg.norm(self.inertia_col))

    @property
    def trapezoid_duration_s(self) -> float:
        """Motor-on to rest of the thesis trapezoid (0.5 s ramps)."""
        return self.angle_rad / self.rate_rad_s + TRAPEZOID_RAMP_S

    def min_ramp_s(self) -> float:
        """Shortest ramp that reaches the speed under the torque limit (s)."""
        return self.inertia_norm * self.rate_rad_s / self.max_torque_nm


def _from_scenario(label, sc: Scenario, rate_rad_s, free_s, max_torque_nm) -> Move:
    accel_s = float(sc.accel_s[0])
    accel = np.asarray(sc.accel_torque[0], float)
    angle = rate_rad_s * (float(sc.constant_s[0]) + accel_s)  # the trapezoid's rotation
    col = accel * accel_s / rate_rad_s
    return Move(
        label=label,
        t_on_s=float(sc.t_on[0]),
        angle_rad=angle,
        rate_rad_s=rate_rad_s,
        inertia_col=col,
        constant_torque=np.asarray(sc.constant_torque[0], float),
        max_torque_nm=float(np.linalg.norm(accel)) if max_torque_nm is None else max_torque_nm,
        free_s=free_s,
    )


def move_for(
    system: FlightTrain,
    *,
    scenario: str | None = None,
    rpm: int | None = None,
    move_deg: float | None = None,
    move_s: float | None = None,
    max_torque_nm: float | None = None,
    free_s: float = 60.0,
) -> Move:
    """The move of a thesis scenario (SPB2 ``pm6``/``p6m90``, rig ``rpm`` 4/10/20) or a
    custom one (``move_deg`` in ``move_s`` as a 0.5 s-ramp trapezoid, with the drive of the
    system's thesis scenario); none of them: the thesis default (SPB2 pm6, the rig 20 rpm).
    The drive's torque limit defaults to the thesis trapezoid's."""
    given = [x is not None for x in (scenario, rpm)] + [move_deg is not None or move_s is not None]
    if sum(given) > 1:
        raise FlightTrainError("give one of --scenario, --rpm, or --move-deg with --move-s")
    spb2 = system.name.startswith("spb2")
    if scenario is not None or (spb2 and rpm is None):
        if not spb2:
            raise FlightTrainError(f"{system.name}: --scenario is for SPB2; use --rpm 4|10|20")
        name = scenario or "pm6"
        sc = spb2_scenario(name)
        mv = _from_scenario(name, sc, math.radians(SPB2_TELESCOPE_DEG_S), free_s, max_torque_nm)
    else:
        if spb2:
            raise FlightTrainError("spb2: --rpm is for the rig; use --scenario pm6|p6m90")
        r = 20 if rpm is None else rpm
        sc = smallscale_scenario(r)  # raises for an unknown rpm
        rate = math.radians(SMALLSCALE_MOTORS[r]["telescope_deg_s"])
        mv = _from_scenario(f"{r}rpm", sc, rate, free_s, max_torque_nm)
    if move_deg is None and move_s is None:
        return mv
    return _custom(mv, move_deg, move_s)


def _custom(drive: Move, move_deg, move_s) -> Move:
    if move_deg is None or move_s is None:
        raise FlightTrainError("--move-deg and --move-s go together")
    if not move_deg > 0:
        raise FlightTrainError(f"--move-deg must be positive, got {move_deg:g}")
    if not move_s > 2 * SMALLSCALE_RAMP_S:
        raise FlightTrainError(f"--move-s must exceed the two 0.5 s ramps (1 s), got {move_s:g}")
    angle = math.radians(move_deg)
    rate = angle / (move_s - TRAPEZOID_RAMP_S)
    need = drive.inertia_norm * rate / TRAPEZOID_RAMP_S
    if need > drive.max_torque_nm * (1 + 1e-12):
        # 0.5 s ramps at the torque limit: rate <= tau_max 0.5 / I
        shortest = TRAPEZOID_RAMP_S + angle * drive.inertia_norm / (
            drive.max_torque_nm * TRAPEZOID_RAMP_S)
        raise FlightTrainError(
            f"--move-s {move_s:g}: {move_deg:g} deg in {move_s:g} s needs {need:.4g} N m in its "
            f"0.5 s ramps, above the drive's {drive.max_torque_nm:.4g} N m; the shortest "
            f"possible move is {shortest:.4g} s (or raise --max-torque)"
        )
    return dataclasses.replace(drive, label=f"{move_deg:g}deg_{move_s:g}s", angle_rad=angle,
                               rate_rad_s=rate)


__all__ = ["Move", "move_for", "TRAPEZOID_RAMP_S"]
