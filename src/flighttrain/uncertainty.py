r"""How sure are we: parameter uncertainty from the fit, and its propagation to SPB2.

**Parameter uncertainty.** The fit (`flighttrain.calibrate`) gives a Gauss-Newton covariance
and a Newey-West (HAC) sandwich that stays honest when the residuals are
autocorrelated (recorder filters, unmodelled effects). Here:

- `laplace_table`: the Laplace (Gauss-Newton / HAC) 90% intervals of every calibrated
  parameter, log-normal (k and the torque factor are positive and fitted in log space):
  $[\hat v e^{-z\,s/\hat v},\ \hat v e^{z\,s/\hat v}]$ with $z = 1.645$, $s$ the HAC
  standard error. The HAC bandwidth follows Andrews' (1991) AR(1) plug-in rule
  (`flighttrain.calibrate.andrews_bandwidth`). On synthetic data from known parameters
  (``experiments/coverage.py``, 50 fresh seeds) they cover the truth 88-90% of the time
  on the single rope (white noise) and 84-90% on the quad rope, whose recorder
  low-passes the noise (the earlier rule, the first lag where the residual
  autocorrelation fell below 0.05, gave only 78% there).
- `profile_likelihood` (in `flighttrain.calibrate.profile`, read here too): the loss with
  one parameter held at each point of a grid and everything else (the other physical
  parameter, every run's offset, motor-time shifts and initial oscillation)
  re-optimised. $\Delta = 2(\ell - \ell_{\min})$ is the white-noise profile; with
  autocorrelated residuals it is too narrow, so the interval uses the *adjusted* profile
  $\Delta\,s_\mathrm{white}^2/s_\mathrm{HAC}^2$ (Chandler & Bate 2007, a sandwich-scaled
  likelihood ratio) against $\chi^2_{1,0.9} = 2.706$. A profile that does not reach the
  threshold on a side within the grid, or is far from quadratic, shows a poorly
  identified parameter.

**Propagation** (`propagate`): ``n_draws`` (>= 1000) joint draws of (k, f) from the
Laplace approximation in log space, each carried to SPB2 by a transfer rule
(`flighttrain.transfer`) and simulated in one vmapped, sharded batch
(`flighttrain.sweep.evaluate`) with the exact linear response; the same run solves a
sample of draws with the nonlinear diffrax solve (`nonlinear_check`) and the linear
fast path is used only where its P-P agrees to < 1%.

**Structural uncertainty** (`structural`): the spread between transfer rules, between
the two suspensions' calibrations, a calibration refitted with the diagnosed effect
(when a diagnosis gives one), and the model itself: the thesis's model (Listing A.1
energy, Listing A.3 torque order) against the exact rigid-body model, which is the
thesis's most consequential error (``thesis/README.md`` finding 3).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .constants import MODES, THRESHOLD_DEG, Mode
from .drive import Scenario
from .errors import FlightTrainError
from .prediction import (  # noqa: F401 (PP_KEYS, Prediction: their old home)
    LEVEL,
    PP_KEYS,
    DrawSummary,
    Prediction,
    Quantiles,
    RuleSummary,
    TorqueVariantSummary,
    VariantSummary,
    quantiles,
)
from .systems import FlightTrain
from .transfer import RULES, Calibrated, PitchMode, check_rule, predicted_amplitude_rad, transfer_k

Z90 = 1.6448536269514722  # standard normal quantile at 0.95
CHI2_1_90 = 2.705543454095414  # chi^2 quantile, 1 dof, 0.90
DEFAULT_DRAWS = 1000
NONLINEAR_TOLERANCE = 0.01  # relative P-P difference allowed for the linear fast path


def interval(value: float, stderr: float, z: float = Z90) -> tuple[float, float]:
    """Log-normal interval ``value * exp(+/- z stderr / value)`` of a positive parameter."""
    if value <= 0:
        return (float("nan"), float("nan"))
    r = z * stderr / value
    return float(value * math.exp(-r)), float(value * math.exp(r))


def laplace_table(parameters: Mapping[str, Mapping[str, Any]], z: float = Z90) -> dict:
    """90% Laplace intervals of every parameter of a calibration (``parameters`` of
    ``calibration.json`` or of a `FitResult`): HAC (``lo90``/``hi90``) and white-noise
    Gauss-Newton (``lo90_white``/``hi90_white``), log-normal."""
    out = {}
    for name, p in parameters.items():
        v, s, sw = float(p["value"]), float(p["stderr"]), float(p.get("stderr_white", p["stderr"]))
        lo, hi = interval(v, s, z)
        lo_w, hi_w = interval(v, sw, z)
        out[name] = dict(
            value=v,
            stderr=s,
            stderr_white=sw,
            lo90=lo,
            hi90=hi,
            lo90_white=lo_w,
            hi90_white=hi_w,
            unit=p.get("unit", ""),
        )
    return out


def hac_stderr(result, lag_factor: float = 3.0, engine: str | None = None) -> dict[str, float]:
    """HAC standard errors of the global parameters of a `FitResult` with the Newey-West
    bandwidth of each suspension multiplied by ``lag_factor`` (external units).

    The fit's bandwidth is Andrews' AR(1) plug-in (`flighttrain.calibrate.andrews_bandwidth`);
    a larger ``lag_factor`` checks how sensitive the errors are to it. One Jacobian
    evaluation.
    """
    from . import calibrate as calib  # not at the top: calibrate (profile) imports this module

    eng = engine or result.engine
    _, jtj, _, blocks = calib.normal_equations(result.problem, jnp.asarray(result.theta), eng)
    free = np.ones(len(result.theta), bool) if result.free is None else np.asarray(result.free)
    inv = calib.gn_inverse(jtj, free)
    lags = {
        s: int(min(max(round(lag_factor * max(v, 1)), 1), 2000))
        for s, v in result.identifiability["hac_lag_samples"].items()
    }
    cov = calib.hac_covariance(blocks, result.layout, inv, lags)
    est = calib.estimates(result.layout, result.theta, free, inv, cov)
    return {str(key): e.stderr for key, e in est.items()}


def draw_calibrated(cal: Calibrated, n: int = DEFAULT_DRAWS, seed: int = 0):
    """``n`` joint draws of ``(k, f)`` from the Laplace approximation in log space.

    ``log(k), log(f)`` are normal with mean ``log`` of the estimates and covariance
    ``cov / (v v^T)`` (delta method from the external covariance): positive draws
    whose median is the estimate and whose central 90% matches `interval`.
    """
    v = np.array([cal.k, cal.f])
    cov_log = np.asarray(cal.cov, dtype=float) / np.outer(v, v)
    rng = np.random.default_rng(seed)
    z = rng.multivariate_normal(np.zeros(2), cov_log, size=n, method="eigh")
    draws = v * np.exp(z)
    return draws[:, 0], draws[:, 1]


#: moved to `flighttrain.calibrate.profile` (the profile likelihood is a calibration
#: concept); read here lazily, since that module imports this one's `interval`
_PROFILE_NAMES = ("profile_likelihood", "_crossings", "_quadratic_check", "_theta_for")


def __getattr__(name):
    if name in _PROFILE_NAMES:
        from .calibrate import profile

        return getattr(profile, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# ----------------------------------------------------------------------------- propagation


#: draws per batch with the stop-phase envelopes (each draw's 256 x 401 phase-window
#: pitch is 0.8 MB): 4000 SPB2 draws took 9.8 s at 32, 10.2 s at 128 and 10.7 s at 8
#: (2 cores, freed memory kept: `flighttrain.runtime.keep_freed_memory`; the numbers do
#: not depend on it)
ENVELOPE_BATCH = 32


#: the metrics of `propagate_draws` proportional to the torque (the linear response from
#: rest is: P-P and |pitch|), and those that do not depend on its scale (a settle time to
#: a fraction of the maximum, the phase envelope's period); ``settle_time_abs_s`` is
#: computed from `flighttrain.sweep.SETTLE_PARTS` per torque factor
TORQUE_LINEAR = ("start_pp_deg", "stop_pp_deg", "max_abs_pitch_deg", "stop_pp_envelope_deg",
                 "max_abs_pitch_envelope_deg")
TORQUE_INVARIANT = ("settle_time_s", "phase_period_s")


@functools.lru_cache(maxsize=16)
def _metrics_fn(mode: Mode, settle_deg: float, envelope: bool):
    """One k's metrics at the scenario's own torque, with the settle time's parts,
    ``fn(point, system, scenario)`` (one function per setting, so
    `flighttrain.sweep.evaluate` reuses its compilation across calls)."""
    from .sweep import apply_params, response_metrics

    def one(point, system, scenario):
        s, sc = apply_params(system, scenario, point)
        return response_metrics(
            s, sc, mode=mode, settle_threshold_deg=settle_deg, angles=False,
            phase_envelope=envelope, settle_parts=True,
        )

    return one


@jax.jit
def _settle_abs_s(amp_deg, rate, threshold_deg, decel_s, after_off_deg):
    """`flighttrain.metrics.envelope_settle_time_s` per row (one threshold)."""
    from .metrics import envelope_settle_time_s

    return jax.vmap(lambda a, r, d, m: envelope_settle_time_s(a, r, threshold_deg, d,
                                                               m > threshold_deg))(
        amp_deg, rate, decel_s, after_off_deg)


def propagate_draws(
    system: FlightTrain,
    scenario: Scenario,
    k: np.ndarray,
    f: np.ndarray,
    *,
    mode: Mode = "exact",
    settle_threshold_deg: float | None = None,
    batch_size: int = 512,
    devices=None,
    progress: Callable[[int, int], None] | None = None,
    phase_envelope: bool = False,
) -> dict[str, np.ndarray]:
    """Metrics (`flighttrain.sweep.response_metrics`) of ``system`` with Rayleigh ``k``
    (N m s) and ``scenario`` with torques times ``f`` (> 0), one row per draw, in one
    vmapped, sharded batch (exact linear response). ``phase_envelope`` adds the stop-phase
    envelopes (`flighttrain.sweep.stop_phase_envelope`; batches of at most
    `ENVELOPE_BATCH` draws).

    The response is linear in the torque, so each distinct ``k`` is evaluated once at
    the scenario's torque and its metrics carried to each draw's ``f``: `TORQUE_LINEAR`
    times ``f``, `TORQUE_INVARIANT` as they are, ``settle_time_abs_s`` from the modal
    envelope times ``f`` (the same numbers to roundoff; a rule or variant whose k is one
    constant, ``zero_damping`` or an uncalibrated model, costs one evaluation).
    ``progress(done, total)`` counts the distinct k."""
    from .sweep import DEFAULT_SETTLE_DEG, SETTLE_PARTS, evaluate

    k = np.asarray(k, float).reshape(-1)
    f = np.asarray(f, float).reshape(-1)
    if k.shape != f.shape or np.any(~(f > 0)):
        raise FlightTrainError("propagate: one torque factor > 0 per draw of k is needed")
    settle = DEFAULT_SETTLE_DEG if settle_threshold_deg is None else settle_threshold_deg
    fn = _metrics_fn(mode, float(settle), bool(phase_envelope))
    if phase_envelope:
        batch_size = min(batch_size, ENVELOPE_BATCH)
    k_distinct, of_draw = np.unique(k, return_inverse=True)
    res = evaluate(fn, {"rayleigh_k": k_distinct}, batch_size=batch_size, devices=devices,
                   progress=progress, args=(system, scenario))
    parts = [res.pop(name)[of_draw] for name in SETTLE_PARTS]
    amp, rate, decel, after = parts
    out = {}
    for name, v in res.items():
        if name == "settle_time_abs_s":
            out[name] = np.asarray(_settle_abs_s(amp * f[:, None], rate, float(settle), decel,
                                                 after * f))
        elif name in TORQUE_LINEAR:
            out[name] = v[of_draw] * f
        elif name in TORQUE_INVARIANT:
            out[name] = v[of_draw]
        else:
            raise FlightTrainError(f"propagate: metric {name!r} has no rule for the torque "
                                   "factor")
    return out


@eqx.filter_jit
def _nonlinear_pp(system, scenario, ks, fs, ts, config, mode):
    from .solve.ode import solve
    from .trajectory import start_stop_pp_deg

    def one(k, f):
        traj = solve(
            system.replace(rayleigh_k=k), scenario.scale_torque(f), ts, mode=mode, config=config
        )
        start, stop = start_stop_pp_deg(traj)
        return start[0], stop[-1], traj.result

    return jax.vmap(one)(ks, fs)


def nonlinear_check(
    system: FlightTrain,
    scenario: Scenario,
    k,
    f,
    *,
    mode: Mode = "exact",
    linear: Mapping[str, np.ndarray] | None = None,
    free_s: float = 30.0,
    rtol: float = 1e-8,
    atol: float = 1e-10,
) -> dict:
    """Start and stop P-P of draws ``(k, f)`` by the nonlinear diffrax solve (one vmapped
    batch) against the exact linear response, on the scenario cut to ``free_s`` of free
    motion after the move (the P-P windows lie within 1.3 s of motor-off). ``linear``:
    the draws' linear ``start_pp_deg``/``stop_pp_deg`` when already computed (they do
    not depend on the end time).

    **Returns:** both P-P sets, their largest relative difference ``max_rel_diff`` and
    ``ok`` (below `NONLINEAR_TOLERANCE`).
    """
    from .solve.ode import SolverConfig

    k = np.atleast_1d(np.asarray(k, float))
    f = np.atleast_1d(np.asarray(f, float))
    short = eqx.tree_at(lambda s: s.t_end, scenario, scenario.edges()[-2] + free_s)
    t0 = time.perf_counter()
    ts = jnp.asarray([float(short.t_end)])
    start_nl, stop_nl, codes = _nonlinear_pp(
        system, short, jnp.asarray(k), jnp.asarray(f), ts, SolverConfig(rtol=rtol, atol=atol), mode
    )
    if np.any(np.asarray(codes) != 0):
        raise FlightTrainError("nonlinear check: the ODE solver failed on a parameter draw")
    wall = time.perf_counter() - t0
    lin = (
        linear
        if linear is not None
        else propagate_draws(system, short, k, f, mode=mode, batch_size=len(k))
    )
    start_nl, stop_nl = np.asarray(start_nl), np.asarray(stop_nl)
    rel = np.concatenate(
        [
            np.abs(lin["start_pp_deg"] - start_nl) / start_nl,
            np.abs(lin["stop_pp_deg"] - stop_nl) / stop_nl,
        ]
    )
    return dict(
        k=k.tolist(),
        torque_factor=f.tolist(),
        start_pp_nonlinear_deg=start_nl.tolist(),
        stop_pp_nonlinear_deg=stop_nl.tolist(),
        start_pp_linear_deg=lin["start_pp_deg"].tolist(),
        stop_pp_linear_deg=lin["stop_pp_deg"].tolist(),
        max_rel_diff=float(rel.max()),
        tolerance=NONLINEAR_TOLERANCE,
        ok=bool(rel.max() < NONLINEAR_TOLERANCE),
        mode=mode,
        rtol=rtol,
        nonlinear_wall_s=wall,
    )


def summarise_draws(
    metrics: Mapping[str, np.ndarray], threshold_deg: float = THRESHOLD_DEG, level: float = LEVEL
) -> dict:
    """Median and central 90% of each metric, and the exceedance probabilities, as a plain
    dict (`flighttrain.prediction.DrawSummary.as_dict`)."""
    return DrawSummary.of(metrics, threshold_deg, level).as_dict()


def torque_variant_summary(
    metrics: Mapping[str, np.ndarray],
    f_draws: np.ndarray,
    f_variant: np.ndarray,
    threshold_deg: float = THRESHOLD_DEG,
) -> TorqueVariantSummary:
    """The P-P metrics of ``metrics`` (computed at torque factors ``f_draws``) carried to
    torque factors ``f_variant`` (same length, or a scalar) by proportionality
    (`flighttrain.prediction.TorqueVariantSummary`)."""
    return TorqueVariantSummary.of(metrics, f_draws, f_variant, threshold_deg)


def propagate(
    cal: Calibrated,
    target: FlightTrain,
    scenarios: Mapping[str, Scenario],
    modes: tuple[PitchMode, PitchMode],
    *,
    rules: Sequence[str] = tuple(RULES),
    n_draws: int = DEFAULT_DRAWS,
    seed: int = 0,
    mode: Mode = "exact",
    check: bool = True,
    batch_size: int = 512,
    devices=None,
    progress: Callable[[str, int, int], None] | None = None,
    phase_envelope: bool = True,
    torque_variants: Mapping[str, np.ndarray | float] | None = None,
) -> Prediction:
    """The SPB2 prediction with its parameter uncertainty, per scenario and rule.

    One set of ``n_draws`` Laplace draws of the rig's ``(k, f)`` (`draw_calibrated`),
    carried to ``target`` by each rule (`flighttrain.transfer.transfer_k`; ``float_air``
    at the amplitude ``f`` x `flighttrain.transfer.predicted_amplitude_rad`), all rules
    of a scenario evaluated in one vmapped batch, with the stop-phase envelopes when
    ``phase_envelope``. ``torque_variants``: ``{name: f draws (n_draws,) or a
    constant}``, summarised per rule in ``summary_for(sc, rule).torque_variants``
    (`torque_variant_summary`; the calibration's own f is always there as
    ``calibrated``). With ``check``, a sample of three
    draws (5th, 50th and 95th percentile of k) per scenario under the rules with the
    smallest and the largest k is solved nonlinearly (`nonlinear_check`); a difference
    of 1% or more raises, since the fast path would then be wrong.
    """
    if n_draws < 1:
        raise FlightTrainError("n_draws must be positive")
    t0 = time.perf_counter()
    k_rig, f = draw_calibrated(cal, n_draws, seed)
    rig_mode, target_mode = modes
    amp = f * predicted_amplitude_rad(target) if "float_air" in rules else None
    k_t = {r: np.asarray(transfer_k(k_rig, r, rig_mode, target_mode, amp)) for r in rules}
    summary, draws, checks = {}, {}, {}
    variants = {"calibrated": f, **dict(torque_variants or {})}
    for sc_name, sc in scenarios.items():
        ks = np.concatenate([k_t[r] for r in rules])
        fs = np.tile(f, len(rules))
        cb = (lambda d, n, s=sc_name: progress(f"propagate {s}", d, n)) if progress else None
        res = propagate_draws(
            target, sc, ks, fs, mode=mode, batch_size=batch_size, devices=devices, progress=cb,
            phase_envelope=phase_envelope,
        )
        summary[sc_name], draws[sc_name] = _rule_summaries(
            res, rules, k_t, f, variants, phase_envelope
        )
        if check:
            checks[sc_name] = _check_linear_path(
                target, sc_name, sc, res, ks, fs, k_rig, k_t, rules, mode
            )
    return Prediction(summary=summary, draws=draws, k_rig=k_rig, torque_factor=f, checks=checks,
                      wall_s=time.perf_counter() - t0)


def _rule_summaries(
    res: Mapping[str, np.ndarray],
    rules: Sequence[str],
    k_t: Mapping[str, np.ndarray],
    f: np.ndarray,
    variants: Mapping[str, np.ndarray | float],
    phase_envelope: bool,
) -> tuple[dict[str, RuleSummary], dict[str, dict[str, np.ndarray]]]:
    """``(summary, draws)`` of one scenario per rule: ``res`` holds the rules' draws one
    after the other (``len(f)`` each, in the order of ``rules``)."""
    n_draws = len(f)
    summary, draws = {}, {}
    for i, r in enumerate(rules):
        part = {m: v[i * n_draws : (i + 1) * n_draws] for m, v in res.items()}
        draws[r] = part
        tv = ({name: torque_variant_summary(part, f, fv) for name, fv in variants.items()}
              if phase_envelope else {})
        summary[r] = RuleSummary(draws=DrawSummary.of(part), rayleigh_k=Quantiles.of(k_t[r]),
                                 torque_factor=Quantiles.of(f), torque_variants=tv)
    return summary, draws


def _check_linear_path(
    target: FlightTrain,
    sc_name: str,
    sc: Scenario,
    res: Mapping[str, np.ndarray],
    ks: np.ndarray,
    fs: np.ndarray,
    k_rig: np.ndarray,
    k_t: Mapping[str, np.ndarray],
    rules: Sequence[str],
    mode: Mode,
) -> dict:
    """`nonlinear_check` of one scenario's linear draws ``res`` (at ``ks``, ``fs``, the
    rules one after the other): the draws at the 5th, 50th and 95th percentile of the
    rig's k under the rules with the smallest and the largest median k; raises when the
    linear fast path is off by 1% or more."""
    n_draws = len(k_rig)
    order = np.argsort(k_rig)
    pick = order[[int(0.05 * (n_draws - 1)), int(0.5 * (n_draws - 1)), int(0.95 * (n_draws - 1))]]
    lo_rule = min(rules, key=lambda r: float(np.median(k_t[r])))
    hi_rule = max(rules, key=lambda r: float(np.median(k_t[r])))
    idx = np.concatenate([list(rules).index(r) * n_draws + pick for r in (lo_rule, hi_rule)])
    lin = {m: res[m][idx] for m in ("start_pp_deg", "stop_pp_deg")}
    chk = nonlinear_check(target, sc, ks[idx], fs[idx], mode=mode, linear=lin)
    chk["rules"] = [lo_rule] * 3 + [hi_rule] * 3
    if not chk["ok"]:
        raise FlightTrainError(
            f"{sc_name}: the linear fast path differs from the nonlinear solve by "
            f"{chk['max_rel_diff']:.2%} (> 1%); propagate with the nonlinear solve"
        )
    return chk


#: the keys of the structural variants (`Variant.key`) the findings look up
THESIS_CALIBRATED = "thesis_calibrated_same_k"
NOMINAL_TORQUE = "nominal_torque_same_k"
UNCALIBRATED_EXACT = "uncalibrated_exact"
UNCALIBRATED_THESIS = "uncalibrated_thesis"
DIAGNOSED = "diagnosed_same_k"


def suspension_key(suspension: str, rule: str) -> str:
    """The key of the variant "another suspension's calibration under ``rule``"."""
    return f"{suspension}_{rule}"


@dataclasses.dataclass(frozen=True)
class Variant:
    """A structural variant: a calibration carried to the target by a transfer rule and
    propagated with the equations of motion ``mode``.

    ``key`` its stable name (looked up by it, e.g. ``quad_same_k``), ``label`` the text
    report.json and the page show. The rule and the mode are checked once, here.
    """

    key: str
    label: str
    calibration: Calibrated
    rule: str = "same_k"
    mode: Mode = "exact"

    def __post_init__(self):
        check_rule(self.rule)
        if self.mode not in MODES:
            raise FlightTrainError(f"variant {self.key!r}: mode must be one of {MODES}, "
                                   f"got {self.mode!r}")


def structural(
    variants: Sequence[Variant],
    target: FlightTrain,
    scenarios: Mapping[str, Scenario],
    modes_by_suspension: Mapping[str, tuple[PitchMode, PitchMode]],
    *,
    n_draws: int = DEFAULT_DRAWS,
    seed: int = 0,
    batch_size: int = 512,
    devices=None,
) -> dict:
    """The prediction under alternative assumptions, each with its parameter uncertainty:
    ``{scenario: {variant.key: VariantSummary}}`` in the order of ``variants``.

    All variants of a scenario are evaluated in one batch per mode.
    """
    out = {sc: {} for sc in scenarios}
    by_mode: dict[Mode, list] = {}
    for v in variants:
        cal = v.calibration
        k_rig, f = draw_calibrated(cal, n_draws, seed)
        rig_mode, target_mode = modes_by_suspension[cal.suspension]
        amp = f * predicted_amplitude_rad(target) if v.rule == "float_air" else None
        k_t = np.asarray(transfer_k(k_rig, v.rule, rig_mode, target_mode, amp))
        by_mode.setdefault(v.mode, []).append((v, k_t, f))
    for mode, items in by_mode.items():
        ks = np.concatenate([it[1] for it in items])
        fs = np.concatenate([it[2] for it in items])
        for sc_name, sc in scenarios.items():
            res = propagate_draws(
                target, sc, ks, fs, mode=mode, batch_size=batch_size, devices=devices
            )
            for i, (v, k_t, f) in enumerate(items):
                n = len(k_t)
                part = {m: val[i * n : (i + 1) * n] for m, val in res.items()}
                out[sc_name][v.key] = VariantSummary(
                    draws=DrawSummary.of(part),
                    rayleigh_k=Quantiles.of(k_t),
                    torque_factor=Quantiles.of(f),
                    rule=v.rule,
                    mode=mode,
                    suspension=v.calibration.suspension,
                    source=v.calibration.source,
                )
    return out
