"""The calibration, re-exported from its new home `flighttrain.calibrate` (one concept
per module there): ``from flighttrain.fit import X`` and ``fit.X`` keep working and
resolve to the same objects (the same jitted functions, the same classes)."""

from .calibrate import *  # noqa: F403
from .calibrate import __all__ as _calibrate_all
from .calibrate.batch import TORQUE_PER_LOAD_RPM, table_torque  # noqa: F401
from .calibrate.covariance import (  # noqa: F401
    _acf,
    _bartlett_long_run,
    _describe_direction,
    _same_run,
)
from .calibrate.nonlinear import _model_difference, _rms_valid  # noqa: F401
from .calibrate.optimise import _gn_step, _subsample, _vg_jit  # noqa: F401
from .calibrate.problem import (  # noqa: F401
    _jac_jit,
    _jt_vector,
    _prior_jac_jit,
    _prior_jit,
    _run_jacobians,
)
from .calibrate.recipe import _optional_positive  # noqa: F401
from .constants import SUSPENSIONS  # noqa: F401

__all__ = [*_calibrate_all, "SUSPENSIONS"]
