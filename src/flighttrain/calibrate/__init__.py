r"""Maximum-likelihood calibration of the flight-train model against IMU pitch traces.

Model of run $r$ (deg): $m_r(t) = \mathrm{pitch}(t;\,k, f, \delta_r, a_r) + b_r$,
filtered like the recording when the manifest names a recorder low-pass. Physical
parameters: the Rayleigh constant $k$ and the torque factor $f$ (torque reaching the
payload over Table 4.3's), shared or per suspension as the recipe says, plus the
parameters of any model extensions (`flighttrain.effects`). Nuisance parameters per run:
the pitch offset $b_r$, the initial free oscillation in each pitch-plane mode (cos and
sin amplitudes at t = 0), and shifts of the hand-noted motor-on and motor-off times
(bounded, ±0.5 s by default, with a Gaussian prior that reads the bound as 2 sigma, or
of the recipe's ``shift_sd_s``, so a shift the data cannot see stays near zero instead
of wandering to the bound). The
noise level $\sigma_r$ is measured on the quiet seconds before motor-on (a fit of
offset + pitch-mode sinusoids there) and weights the run: the loss is
$\tfrac12\sum_r\sum_i (m_r(t_i) - y_{ri})^2/\sigma_r^2$ plus the shift prior.

Optimisation: a robust start with optax (Adam on a Cauchy loss) on the fast
exact-linear engine, then Levenberg-Marquardt to convergence with Jacobians from
`jax.jacfwd` through the exact-linear engine. With the ``diffrax`` engine (the default)
the nonlinear solve is the final check (`diffrax_final_check`): its residuals at the
linear optimum, the difference reported, Gauss-Newton corrections only where they
would lower the nonlinear loss by ``GN_TOL`` or more; effects whose forces need the ODE
run Levenberg-Marquardt with `jax.jacfwd` through the solve (forward mode).
Runs of one suspension are padded and vmapped: one compilation per suspension.
Uncertainty: Gauss-Newton covariance, and a Newey-West (HAC) sandwich that stays honest
when the residuals are autocorrelated (a wrong or incomplete model).

Modules, in the order of the data flow: `params` (ParamSpec, Layout), `recipe`,
`batch` (the padded runs), `run_model` (the model of one run), `problem` (residuals,
normal equations), `optimise` (optax start, Levenberg-Marquardt), `nonlinear` (the
diffrax final check), `covariance` (HAC, identifiability), `result` (Calibration: calibration.json),
`summary` (FitState, FitResult),
`pp` (P-P tables), `driver` (`fit`).
"""

from .batch import (
    TORQUE_PER_LOAD_RPM,
    Batch,
    RunInputs,
    batch_inputs,
    estimate_noise,
    make_batch,
    table_torque,
)
from .covariance import Identifiability, andrews_bandwidth, gn_inverse, hac_covariance
from .driver import fit
from .nonlinear import NonlinearCheck, diffrax_final_check, nonlinear_residuals
from .optimise import (
    FIT_LM,
    GN_TOL,
    LMOptions,
    LMSolution,
    levenberg_marquardt,
    minimise_lm,
    optax_start,
)
from .params import Layout, ParamKey, ParamSpec, make_layout
from .pp import (
    fit_pp_table,
    masked_window_pp,
    measured_table,
    model_pp,
    pp_comparison,
    uncalibrated_theta,
)
from .problem import (
    Problem,
    normal_equations,
    prepare,
    problem_loss_jit,
    residuals_jit,
)
from .recipe import (
    DEFAULT_SPECS,
    Recipe,
    default_recipe,
    load_recipe,
    shift_prior_scale,
    shift_sd,
)
from .result import (
    Calibration,
    Convergence,
    Covariance,
    DataRef,
    Estimate,
    RunFit,
    versions,
)
from .run_model import EffectContext, Model, initial_modes, recorder_lowpass, run_scenario
from .summary import FitResult, FitState, calibration_dict, estimates, summarise

__all__ = [
    "DEFAULT_SPECS",
    "FIT_LM",
    "GN_TOL",
    "TORQUE_PER_LOAD_RPM",
    "Batch",
    "Calibration",
    "Convergence",
    "Covariance",
    "DataRef",
    "EffectContext",
    "Estimate",
    "FitResult",
    "FitState",
    "Identifiability",
    "LMOptions",
    "LMSolution",
    "Layout",
    "Model",
    "NonlinearCheck",
    "ParamKey",
    "ParamSpec",
    "Problem",
    "Recipe",
    "RunFit",
    "RunInputs",
    "andrews_bandwidth",
    "batch_inputs",
    "calibration_dict",
    "default_recipe",
    "diffrax_final_check",
    "estimate_noise",
    "estimates",
    "fit",
    "fit_pp_table",
    "gn_inverse",
    "hac_covariance",
    "initial_modes",
    "levenberg_marquardt",
    "load_recipe",
    "make_batch",
    "make_layout",
    "masked_window_pp",
    "measured_table",
    "minimise_lm",
    "model_pp",
    "nonlinear_residuals",
    "normal_equations",
    "optax_start",
    "pp_comparison",
    "prepare",
    "problem_loss_jit",
    "recorder_lowpass",
    "residuals_jit",
    "run_scenario",
    "shift_prior_scale",
    "shift_sd",
    "summarise",
    "table_torque",
    "uncalibrated_theta",
    "versions",
]
