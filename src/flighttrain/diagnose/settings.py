"""The diagnosis's fixed choices: the phases of a run, the held-out test's threshold, the
hold-out schemes and the base fit's recipe (motor-time shifts bounded and scored)."""

from __future__ import annotations

from .. import calibrate as calib

PHASES = ("before_on", "acceleration", "constant", "deceleration", "free_decay")
Z_CRIT = 3.0
# the base model puts a delay the data carry (a ramp, a filter, a dead zone) into the
# motor-time shifts: give them room (+/-1.5 s) and score their plausibility against the
# hand-noted times' +/-0.5 s (2 sigma) in every held-out score
SHIFT_BOUND_S = 1.5
SHIFT_SD_S = 0.25


def diagnosis_recipe(**changes) -> calib.Recipe:
    """The base fit of the diagnosis: k and torque factor per suspension, motor-time
    shifts bounded at ``SHIFT_BOUND_S`` with prior sd ``SHIFT_SD_S``."""
    return calib.default_recipe(
        **{"name": "diagnose", "shift_bound_s": SHIFT_BOUND_S, "shift_sd_s": SHIFT_SD_S, **changes}
    )
FOLD_SCHEMES = ("leave_rpm_out", "leave_trial_out")
