"""Telescope moves and their torque profile: re-exported from `flighttrain.drive`."""

from .drive import (  # noqa: F401
    PHASES,
    SMALLSCALE_MOTORS,
    SMALLSCALE_RAMP_S,
    SPB2_ACCEL_S,
    SPB2_ACCEL_TRIPLE,
    SPB2_CONSTANT_TRIPLE,
    SPB2_FREE_S,
    SPB2_MOTOR_ON_S,
    SPB2_SCENARIOS,
    Scenario,
    make_scenario,
    smallscale_scenario,
    spb2_scenario,
    triple_to_body,
)
