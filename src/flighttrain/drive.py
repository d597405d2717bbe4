"""What drives a flight train: telescope moves (scenarios) and body-torque inputs.

A `Scenario` holds telescope moves and the piecewise-constant torque profile they put on
the payload; an `Input` is a piecewise-linear body torque (a scenario's profile, or one
that model extensions reshaped), what the solvers of `flighttrain.solve` take.

A *move* is one telescope rotation: the motor turns on at ``t_on``; the acceleration
torque acts for ``accel_s``, the constant-velocity torque for ``constant_s``, then the
deceleration torque (minus the acceleration torque, Listing A.3) for ``decel_s``.
A *scenario* is a list of moves and an end time. Torques are body-frame vectors
``(tau_x, tau_y, tau_z) = (roll, pitch, yaw)`` in N m; the thesis's tables give
``(pitch, roll, yaw)`` triples, converted by `triple_to_body`.

The profile's segments are, per move: rest (or the gap since the last move), accel,
constant, decel; then free motion to the end.

SPB2's telescope move from the telescope's mass and speed (thesis section 5.1,
`telescope_move`) scales Table 5.1's torques.

(`flighttrain.torque` and `flighttrain.forward.Input` re-export these names, and
`flighttrain.sweep` the telescope's.)
"""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .errors import FlightTrainError

PHASES = ("rest", "accel", "constant", "decel")

# Tables 4.2 / 4.3 of the thesis, by advertised motor rpm (params.toml [small_scale.motors]).
SMALLSCALE_MOTORS = {
    4: dict(load_rpm=3.65, telescope_deg_s=0.72, on=20.0, off=125.0, torque=0.286),
    10: dict(load_rpm=9.35, telescope_deg_s=1.86, on=20.0, off=61.0, torque=0.734),
    20: dict(load_rpm=18.99, telescope_deg_s=3.78, on=20.0, off=41.0, torque=1.49),
}
SMALLSCALE_RAMP_S = 0.5

# Tables 5.1 / 5.2: (pitch, roll, yaw) in N m; constant-velocity durations per scenario.
SPB2_ACCEL_TRIPLE = (16.3, -4.22, 2.19e-2)
SPB2_CONSTANT_TRIPLE = (0.0, -6.91e-8, -1.32e-5)
SPB2_ACCEL_S = 0.5
SPB2_SCENARIOS = {"pm6": 666.67, "p6m90": 5333.33}
SPB2_MOTOR_ON_S = 20.0  # Listing A.3: 20 s of motion before the motor starts
SPB2_FREE_S = 3600.0  # at least one hour of free motion after the move


def triple_to_body(triple) -> np.ndarray:
    """A thesis ``(pitch, roll, yaw)`` triple -> body ``(x, y, z) = (roll, pitch, yaw)``."""
    pitch, roll, yaw = triple
    return np.array([roll, pitch, yaw], dtype=float)


class Scenario(eqx.Module):
    """Telescope moves (arrays of shape ``(n_moves,)`` / ``(n_moves, 3)``) and an end time.

    All times in s, all torques body-frame in N m. ``motor_off`` is the recorded motor
    stop (the start of the stop P-P window); it equals the start of the deceleration
    unless the deceleration is delayed as in Listing A.3.
    """

    name: str = eqx.field(static=True)
    t_on: Float[Array, " n_moves"]
    accel_s: Float[Array, " n_moves"]
    accel_torque: Float[Array, "n_moves 3"]
    constant_s: Float[Array, " n_moves"]
    constant_torque: Float[Array, "n_moves 3"]
    decel_s: Float[Array, " n_moves"]
    motor_off: Float[Array, " n_moves"]
    t_end: Float[Array, ""]

    @property
    def n_moves(self) -> int:
        return self.t_on.shape[-1]

    @property
    def n_segments(self) -> int:
        return 4 * self.n_moves + 1

    @property
    def phase_names(self) -> tuple[str, ...]:
        """Name of each profile segment (``rest`` before a move, ``free`` at the end)."""
        return PHASES * self.n_moves + ("free",)

    def edges(self) -> Float[Array, " n_seg_plus_1"]:
        """Segment boundaries (s): 0, then per move on, accel end, constant end, decel end;
        then the end time."""
        starts = self.t_on
        a_end = starts + self.accel_s
        c_end = a_end + self.constant_s
        d_end = c_end + self.decel_s
        inner = jnp.stack([starts, a_end, c_end, d_end], axis=-1).reshape(-1)
        zero = jnp.zeros((1,), dtype=inner.dtype)
        return jnp.concatenate([zero, inner, self.t_end[None]])

    def torques(self) -> Float[Array, "n_seg 3"]:
        """Body-frame torque (N m) on each segment."""
        zero = jnp.zeros_like(self.accel_torque)
        per_move = jnp.stack([zero, self.accel_torque, self.constant_torque, -self.accel_torque], 1)
        return jnp.concatenate([per_move.reshape(-1, 3), jnp.zeros((1, 3))], axis=0)

    def torque_at(self, t) -> Float[Array, "... 3"]:
        """The torque (N m) at times ``t`` (s): right-continuous piecewise constant."""
        idx = jnp.clip(jnp.searchsorted(self.edges(), t, side="right") - 1, 0, self.n_segments - 1)
        return self.torques()[idx]

    def scale_torque(self, factor) -> Scenario:
        """All torques times ``factor`` (the fit's effective torque factor)."""
        return eqx.tree_at(
            lambda s: (s.accel_torque, s.constant_torque),
            self,
            (self.accel_torque * factor, self.constant_torque * factor),
        )

    def shift_motor_times(self, shift) -> Scenario:
        """Every move, and its recorded motor-off, ``shift`` seconds later."""
        return eqx.tree_at(
            lambda s: (s.t_on, s.motor_off), self, (self.t_on + shift, self.motor_off + shift)
        )


def make_scenario(name: str, moves: list[dict], t_end: float) -> Scenario:
    """Build a scenario from move dicts with keys ``t_on, accel_s, accel_torque,
    constant_s, constant_torque, decel_s`` and optional ``motor_off`` (body-frame torques)."""
    if not moves:
        raise FlightTrainError(f"scenario {name!r}: needs at least one move")
    rows = []
    last_end = 0.0
    for i, mv in enumerate(moves):
        for key in ("t_on", "accel_s", "constant_s", "decel_s"):
            if key not in mv:
                raise FlightTrainError(f"scenario {name!r}: move {i}: missing {key}")
            if not np.isfinite(mv[key]) or mv[key] < 0:
                raise FlightTrainError(
                    f"scenario {name!r}: move {i}: {key} must be >= 0, got {mv[key]}"
                )
        if mv["t_on"] < last_end:
            raise FlightTrainError(
                f"scenario {name!r}: move {i} starts at {mv['t_on']} s, before the previous one "
                f"ends ({last_end} s)"
            )
        last_end = mv["t_on"] + mv["accel_s"] + mv["constant_s"] + mv["decel_s"]
        off = mv.get("motor_off", mv["t_on"] + mv["accel_s"] + mv["constant_s"])
        rows.append((mv, off))
    if t_end <= last_end:
        raise FlightTrainError(
            f"scenario {name!r}: end time {t_end} s must come after the last move ends "
            f"({last_end} s)"
        )

    def arr(key):
        return jnp.asarray(np.asarray([mv[key] for mv, _ in rows], dtype=np.float64))

    return Scenario(
        name=name,
        t_on=arr("t_on"),
        accel_s=arr("accel_s"),
        accel_torque=jnp.asarray([np.asarray(mv["accel_torque"], float) for mv, _ in rows]),
        constant_s=arr("constant_s"),
        constant_torque=jnp.asarray(
            [np.asarray(mv.get("constant_torque", (0.0, 0.0, 0.0)), float) for mv, _ in rows]
        ),
        decel_s=arr("decel_s"),
        motor_off=jnp.asarray(np.asarray([off for _, off in rows], dtype=np.float64)),
        t_end=jnp.asarray(np.float64(t_end)),
    )


def smallscale_scenario(
    rpm: int,
    *,
    torque_factor: float = 1.0,
    decel: str = "at_off",
    t_on: float | None = None,
    t_off: float | None = None,
    after_off_s: float = 120.0,
) -> Scenario:
    """One clockwise run of the small-scale rig (Tables 4.2 and 4.3) by advertised rpm.

    The Table 4.3 torque acts about the payload's pitch (body y) axis for 0.5 s at
    motor-on, and reversed for 0.5 s at motor-off. ``decel="at_off"`` (default, the
    physical reading) decelerates over [off, off + 0.5] s; ``decel="listing"`` over
    [off + 0.5, off + 1] s as Listing A.3 does. The run lasts until off + ``after_off_s``.
    """
    if rpm not in SMALLSCALE_MOTORS:
        raise FlightTrainError(
            f"--rpm: the rig's motors are {sorted(SMALLSCALE_MOTORS)} rpm, got {rpm}"
        )
    if decel not in ("at_off", "listing"):
        raise FlightTrainError(f"decel must be 'at_off' or 'listing', got {decel!r}")
    motor = SMALLSCALE_MOTORS[rpm]
    on = motor["on"] if t_on is None else float(t_on)
    off = motor["off"] if t_off is None else float(t_off)
    if off <= on + SMALLSCALE_RAMP_S:
        raise FlightTrainError(
            f"motor_off_s ({off}) must come after motor_on_s + 0.5 s ({on + 0.5})"
        )
    constant = off - on - SMALLSCALE_RAMP_S if decel == "at_off" else off - on
    torque = triple_to_body((motor["torque"] * torque_factor, 0.0, 0.0))
    move = dict(
        t_on=on,
        accel_s=SMALLSCALE_RAMP_S,
        accel_torque=torque,
        constant_s=constant,
        constant_torque=(0.0, 0.0, 0.0),
        decel_s=SMALLSCALE_RAMP_S,
        motor_off=off,
    )
    # one name for every small-scale run: the name is static under jit, so runs of
    # different motors share one compilation
    return make_scenario("smallscale", [move], t_end=off + after_off_s)


def spb2_scenario(name: str, *, free_s: float = SPB2_FREE_S, telescope_torque_scale: float = 1.0):
    """EUSO-SPB2 scenario ``pm6`` (12 deg) or ``p6m90`` (96 deg), Tables 5.1/5.2.

    Motor on at 20 s, 0.5 s of (16.3, -4.22, 0.0219) N m (pitch, roll, yaw), the
    constant-velocity torque for 666.67 s or 5333.33 s, 0.5 s of deceleration, then
    ``free_s`` of free motion (default one hour).
    """
    if name not in SPB2_SCENARIOS:
        raise FlightTrainError(
            f"--scenario: SPB2 scenarios are {sorted(SPB2_SCENARIOS)}, got {name!r}"
        )
    accel = triple_to_body(SPB2_ACCEL_TRIPLE) * telescope_torque_scale
    const = triple_to_body(SPB2_CONSTANT_TRIPLE) * telescope_torque_scale
    move = dict(
        t_on=SPB2_MOTOR_ON_S,
        accel_s=SPB2_ACCEL_S,
        accel_torque=accel,
        constant_s=SPB2_SCENARIOS[name],
        constant_torque=const,
        decel_s=SPB2_ACCEL_S,
    )
    end = SPB2_MOTOR_ON_S + 2 * SPB2_ACCEL_S + SPB2_SCENARIOS[name] + free_s
    return make_scenario("spb2", [move], t_end=end)


# ----------------------------------------------------------------------------- SPB2 telescope


#: Table 5.1's telescope: 202.74 kg, its acceleration torque at 1.8 deg/s
TELESCOPE_MASS_KG = 202.74
TELESCOPE_REF_SPEED_DEG_S = 1.8
GEAR_RATIO = 100.0
TELESCOPE_TRAVEL_DEG = 12.0
#: the thesis's acceleration: "the motor's velocity over 1 second" (section 3.5)
ACCEL_REF_S = 1.0


def telescope_inertia_column() -> np.ndarray:
    r"""The y column $(I_{xy}, I_{yy}, I_{zy})$ (kg m^2) of the 202.74 kg telescope's
    inertia about its elevation axis, recovered from Table 5.1 by Euler's equation
    (thesis eq. 3.10): $\tau = I\dot\omega + \omega\times I\omega$ with $\omega$ about y.

    The acceleration torque (-4.22, 16.3, 0.0219) N m (body roll, pitch, yaw) is
    $I_{:,y}\,\dot\omega$ with $\dot\omega$ = 1.8 deg/s over 1 s; the constant-velocity
    torque (-6.91e-8, 0, -1.32e-5) N m is then reproduced, to the table's rounding and
    with the opposite sign of $\omega\times I\omega$, at the telescope speed
    1.8/100 deg/s (the thesis applies it so; it is 1e-6 of the acceleration torque).
    """
    accel = triple_to_body(SPB2_ACCEL_TRIPLE)
    return accel / (math.radians(TELESCOPE_REF_SPEED_DEG_S) / ACCEL_REF_S)


def telescope_move(mass, speed_deg_s, travel_deg=TELESCOPE_TRAVEL_DEG):
    r"""Body torques (N m) and constant-velocity time (s) of one telescope move (JAX).

    The telescope's inertia scales with its mass at fixed geometry, $I = (m/m_0) I_0$
    (`telescope_inertia_column`). Acceleration torque $I_{:,y}\dot\omega$ with
    $\dot\omega$ = motor speed over 1 s (the thesis's rule); constant-velocity torque
    $-\omega\times I\omega$ at the telescope speed $\omega$ = motor speed / 100;
    constant-velocity time = travel / telescope speed (12 deg at 1.8 deg/s: 666.67 s,
    Table 5.1).

    **Returns:** ``(accel_torque (3,), constant_torque (3,), constant_s)``.
    """
    col = jnp.asarray(telescope_inertia_column()) * (mass / TELESCOPE_MASS_KG)
    w_motor = jnp.deg2rad(speed_deg_s)
    w_tel = w_motor / GEAR_RATIO
    accel = col * (w_motor / ACCEL_REF_S)
    # -(w e_y) x (I w e_y) = -w^2 (I_zy, 0, -I_xy)
    const = -(w_tel**2) * jnp.stack([col[2], jnp.zeros_like(col[2]), -col[0]])
    constant_s = travel_deg / jnp.rad2deg(w_tel)
    return accel, const, constant_s


def telescope_check() -> dict:
    """Table 5.1 against `telescope_move` at 202.74 kg, 1.8 deg/s (body axes, N m, s)."""
    accel, const, c_s = telescope_move(TELESCOPE_MASS_KG, TELESCOPE_REF_SPEED_DEG_S)
    return dict(
        accel=np.asarray(accel),
        accel_table=triple_to_body(SPB2_ACCEL_TRIPLE),
        constant=np.asarray(const),
        constant_table=triple_to_body(SPB2_CONSTANT_TRIPLE),
        constant_s=float(c_s),
        constant_s_table=SPB2_SCENARIOS["pm6"],
    )


class Input(eqx.Module):
    """Piecewise-linear body torque: ``edges`` (S+1,) s, ``value`` and ``slope`` (S, 3)
    in N m and N m/s, ``tau = value[s] + slope[s] * (t - edges[s])`` on segment s."""

    edges: Float[Array, " S1"]
    value: Float[Array, "S 3"]
    slope: Float[Array, "S 3"]

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> Input:
        torques = scenario.torques()
        return cls(edges=scenario.edges(), value=torques, slope=jnp.zeros_like(torques))

    def split(self, index: int, at, value_after=None, slope_after=None) -> Input:
        """Insert an edge at time ``at`` inside segment ``index`` (static), continuing the
        same torque unless a new value/slope is given for the part after ``at``."""
        e, v, d = self.edges, self.value, self.slope
        cont_v = v[index] + d[index] * (at - e[index])
        new_v = cont_v if value_after is None else value_after
        new_d = d[index] if slope_after is None else slope_after
        edges = jnp.concatenate([e[: index + 1], jnp.reshape(at, (1,)), e[index + 1 :]])
        value = jnp.concatenate([v[: index + 1], new_v[None], v[index + 1 :]])
        slope = jnp.concatenate([d[: index + 1], new_d[None], d[index + 1 :]])
        return Input(edges=edges, value=value, slope=slope)
