r"""Sim-to-real gap diagnosis: where the gap lies, which unmodelled effect causes it, how
far it shrinks.

**Where.** The calibrated base model's residual is broken down per run by phase
(before motor-on, acceleration, constant velocity, deceleration, free decay), by
frequency band (each pitch mode's band against the rest; the residual spectrum against
the noise floor measured before motor-on), by suspension and motor speed, and by feature
(start and stop P-P, free-decay envelope, phase lag, final offset). The measure of the
gap is the *excess* of the residual over the noise,
$$g = \sqrt{\max(\chi^2/N - 1,\, 0)}$$
in noise units ($\chi^2$ of residuals weighted by each run's noise rms): the raw rms of
a residual is dominated by the noise and hides the gap.

**Which.** Every candidate of `flighttrain.effects.LIBRARY` is added to the model in
turn and refitted; it is scored on data held out of the fit, twice: leave one motor
speed out (the fit never saw that rpm) and leave one trial out. The held-out score is
$\Delta\chi^2 = \chi^2_\text{ref} - \chi^2_\text{cand}$ summed over the held-out runs
(their per-run nuisance refitted with the globals held at the training values). Its
null distribution -- what the noise alone does when the candidate adds nothing --
has mean $\le 0$ (an extra parameter fitted to noise predicts new data worse) plus,
for per-run parameters refitted on the held-out runs themselves, $+\sum\kappa_j$, and
variance $4\sum_r \delta_r^\top C_r\delta_r + 2\sum\kappa_j^2$, with $\delta_r$ the
change of the held-out prediction (noise units), $C_r$ the noise autocovariance measured
before motor-on and $\kappa_j$ the noise's variance along the per-run parameter's
direction. The test: the candidate beats the reference when
$z = (\Delta\chi^2 - \sum\kappa_j)/\mathrm{sd} > z_\text{crit}$ (3, one-sided) in
*both* hold-out schemes and its in-sample $\Delta\mathrm{BIC} < 0$; else the verdict is
``none``. The winner has the largest mean held-out $\Delta\chi^2$; greedy forward
selection then adds a second effect with the same test against base + winner.

Parameter plausibility is part of the score in two places. (1) Motor-time shifts: the
base model takes up any delay the data carry (a ramped torque, a recorder filter, a
dead zone) in its per-run shifts of the hand-noted motor times; the diagnosis gives
them room (``SHIFT_BOUND_S``) and scores every held-out run's shifts against their
prior (sd ``SHIFT_SD_S``, the recipe's ``shift_sd_s``): each run's $\chi^2$ is its
samples' plus $(\text{shift}/\text{sd})^2$, so a candidate whose fitted physics explains
a delay common to all runs (learnt on the training runs) is rewarded where it predicts.
(2) The recorder's noise: an effect that filters the recorded signal filters the
sensor noise too (`Effect.recorder_gain`); the spectrum of the quiet seconds before
motor-on, which no mechanics can fit, is scored by a one-sided Whittle test
(`recorder_noise_evidence`), held out: each fold's held-out runs' spectra at the filter
fitted on its training runs; the deviance adds to the held-out gain with its null (mean
1/2, variance 5/4 per test; `flighttrain.noise_evidence`). Candidates the held-out data
cannot tell apart are named as a class (`flighttrain.verdict`).

Held-out refits are linearised by default: one Gauss-Newton step from the full-data fit
on the training runs' normal equations (the held-out runs' contributions removed), and
the held-out runs' nuisance refitted by projection, exact to second order in the
parameter change (the infinitesimal jackknife); ``cv="exact"`` refits every fold by
Levenberg-Marquardt instead (slower), to check.

**How far.** The gap before and after each effect, held out, per phase and overall, in
noise units; also as raw rms (deg) and as the start/stop P-P error (deg).

Speed: the data are averaged in bins of ``bin_samples`` samples (4: 25 Hz from 100 Hz;
the bin average and a point sample differ by 1e-3 of the fastest pitch mode), and one
model holding every candidate serves all fits: a candidate not tried is inactive in
the model's traced mask (`flighttrain.effects.Chain`: it contributes exactly nothing, its
parameters fixed), so one compilation serves every candidate, fold and pair. Friction and drag need
the force-integrating linear engine: a second compilation, made only when they are
tried. The library reports progress through a callback ``progress(stage, i, n)``; it
never prints.

**Modules.** `settings` (phases, threshold, schemes, base recipe); `books`, `programs`
and `workspace` (one model holding every candidate: its parameter books, compiled
programs and fits); `noise` (binning, the noise autocovariance); `noise_evidence` (the
recorder-noise Whittle test); `heldout` (folds, held-out residuals, the held-out test);
`gaps` (phases, gap tables, P-P errors, motor shifts), `features` (feature errors, the
residual spectrum) and `where` (where the gap lies); `scoring` (a candidate's ranking row
and pair margins), `verdict` (class verdicts) and `select` (the driver `diagnose`);
`types` (`Diagnosis`, `Round`, `CandidateScore`: the typed result and diagnosis.json);
`markdown` and `figure`; `pp_table` (the diagnosis of a published P-P table).
"""

# ruff: noqa: F401  (re-exports)
# the names of the former module flighttrain/diagnose.py, re-exported (the function
# ``where``, ``features``, ``figure``, ``markdown`` are bound after the submodules of those
# names are imported, so they are the ones seen)
from . import (
    books,
    gaps,
    heldout,
    noise,
    noise_evidence,
    pp_table,
    programs,
    scoring,
    select,
    settings,
    types,
    verdict,
    workspace,
)
from . import features as _features_module
from . import figure as _figure_module
from . import markdown as _markdown_module
from . import where as _where_module
from .books import ParameterBooks
from .features import _ls_feature, features, spectrum
from .figure import figure
from .gaps import (
    Phases,
    _period_jit,
    _pp,
    _smooth,
    gap,
    gap_table,
    masked_residuals,
    motor_shifts,
    period_jit,
    phases,
    pp_errors,
)
from .heldout import (
    HeldOut,
    compare,
    folds,
    heldout_exact,
    heldout_linear,
    refine,
    run_param_inflation,
    shift_prior,
)
from .markdown import _class_lines, _fmt, markdown
from .noise import bin_dataset, noise_autocovariance, quad_form
from .noise_evidence import (
    NOISE_BAND_HI_FRACTION,
    NOISE_BAND_LO_HZ,
    NOISE_SEGMENT_S,
    model_noise_evidence,
    noise_spectra,
    recorder_noise_evidence,
)
from .pp_table import (
    _PP_AFTER_OFF_S,
    _PP_RATE_HZ,
    PP_CAVEAT,
    PP_NOT_ACTING,
    THESIS_LOWPASS_HZ,
    _fit_pp_rows,
    _pp_grid,
    _PPModel,
    _start_points,
    pp_markdown,
    pp_table_diagnosis,
)
from .scoring import Trial, _entry, _gn_stderr, _n_free, _pair_margin, _params, _shrink
from .select import Context, _workspaces, diagnose
from .settings import FOLD_SCHEMES, PHASES, SHIFT_BOUND_S, SHIFT_SD_S, Z_CRIT, diagnosis_recipe
from .types import CandidateScore, Diagnosis, Round, to_json
from .where import where
from .workspace import CompilePool, Solution, Workspace
