"""Constants the whole package shares, in one place (no JAX: the command line checks its
arguments with them before anything heavy is imported).

tests/test_cli.py checks that the library's modules that keep their own copy
(`flighttrain.fit`, `flighttrain.torque`, `flighttrain.transfer`, `flighttrain.sweep`,
`flighttrain.uncertainty`) agree with these.
"""

from __future__ import annotations

from typing import Literal, get_args

#: EUSO-SPB2's pointing requirement on the payload's pitch (deg): the threshold of
#: every exceedance probability (the report's ``p_exceed_0p1deg`` keys are named for
#: it; report.json's ``meta.threshold_deg`` carries the value)
THRESHOLD_DEG = 0.1
#: the settle threshold on |pitch| (deg): a tenth of the pointing requirement
SETTLE_THRESHOLD_DEG = 0.01
#: the small-scale rig's suspensions
SUSPENSIONS = ("quad", "single")
#: the rig's motor speeds (advertised rpm)
SMALLSCALE_RPM = (4, 10, 20)
#: SPB2's telescope-move scenarios (thesis Table 5.1)
SPB2_SCENARIO_NAMES = ("p6m90", "pm6")
#: the damping-transfer rules (`flighttrain.transfer.RULES`), in their order
TRANSFER_RULES = ("same_k", "same_zeta", "inertia_scaled", "float_air", "zero_damping")
#: the equations of motion: exact rigid body, or the thesis's Listing A.1
Mode = Literal["exact", "thesis"]
#: the values of `Mode`, in their order
MODES: tuple[Mode, ...] = get_args(Mode)
#: units of an IMU file's time column
TIME_UNITS = ("s", "ms", "us")
