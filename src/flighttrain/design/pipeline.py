"""One design run: search the profile, build the baselines, check everything with the
nonlinear solve, measure it under the spread, and (robust runs) trace the Pareto front of
worst-case swing against extra move time."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable

import jax
import numpy as np

from ..errors import FlightTrainError
from ..systems import FlightTrain
from .evaluate import Modes, Response, modes_of, nonlinear_responses
from .move import Move
from .objective import (
    FREQ_SPREAD,
    K_MAX_FACTOR,
    Spread,
    batched_metrics_jit,
    grid_spread,
    nominal_spread,
    random_spread,
)
from .optimise import DEFAULT_LM_STEPS, DEFAULT_STEPS, optimise
from .profile import Profile, ShapeSpec, check_constraints, designed_profile, shape_spec
from .result import DesignResult, ParetoPoint, ProfileResult
from .shapers import ei, scurve, shaped_trapezoid, trapezoid, zv, zvd

PARETO_PERIODS = (0.25, 0.5, 0.75, 1.0, 1.5, 2.0)
PARETO_MAX_PERIODS = 3.0
ROBUSTNESS_SCALES = np.linspace(0.7, 1.3, 61)
NOMINAL_TARGET = 100.0
ROBUST_TARGET = 20.0

DESCRIPTIONS = {
    "designed": "optimised symmetric acceleration pulse (cosine basis, softplus), both ramps",
    "trapezoid": "thesis: 0.5 s constant acceleration at each end",
    "zv": "trapezoid ramps convolved with a ZV shaper for the dominant pitch mode",
    "zvd": "trapezoid ramps convolved with a ZVD shaper for the dominant pitch mode",
    "ei": "trapezoid ramps convolved with an EI shaper (5 %) for the dominant pitch mode",
    "scurve": "jerk-limited S-curve with the designed ramp time (thirds: jerk, hold, jerk)",
}
DEFINITIONS = dict(
    start_pp_deg="nonlinear solve: max - min of payload pitch over one damped period of the "
    "dominant pitch mode right after the start ramp ends (ring-down)",
    stop_pp_deg="the same after the stop ramp ends (telescope at rest)",
    phase_pp_deg="from the ramp's start to one period after its end: includes the quasi-static "
    "deflection while the drive pushes (the thesis's window, stretched by the ramp)",
    residual_energy_j="energy of the oscillating pitch-coupled modes at each ramp's end (linear)",
    spread="linear engine over a 41 x 5 grid: pitch-mode frequency x (1 - s ... 1 + s) "
    "through gravity, Rayleigh k x (floor, 0.5, 1, 2, 3)",
    ratio="trapezoid's value over the profile's",
)


@dataclasses.dataclass(frozen=True)
class DesignOptions:
    """``robust_draws`` 0 for the nominal design, else the number of model draws;
    ``max_extra_s`` None for the default budget (`default_budget_s`); ``pareto`` None
    traces the Pareto front in robust runs whose budget is at most `PARETO_MAX_PERIODS`
    dominant periods (where time and robustness trade off), True/False always/never."""

    robust_draws: int = 0
    max_extra_s: float | None = None
    freq_spread: float = FREQ_SPREAD
    steps: int = DEFAULT_STEPS
    lm_steps: int = DEFAULT_LM_STEPS
    pareto: bool | None = None
    seed: int = 0

    def __post_init__(self):
        if self.robust_draws < 0 or self.robust_draws == 1:
            raise FlightTrainError(f"--robust needs at least 2 draws, got {self.robust_draws}")
        if self.max_extra_s is not None and not self.max_extra_s >= 0:
            raise FlightTrainError(f"--max-extra-s must be >= 0 s, got {self.max_extra_s:g}")
        if not 0 <= self.freq_spread < 1:
            raise FlightTrainError(f"frequency spread must be in [0, 1), got {self.freq_spread}")


@dataclasses.dataclass(frozen=True)
class DesignRun:
    """The result plus what writes its files: the profiles (designed first), their
    nonlinear responses, and the robustness curves (linear, worst of start/stop ring-down
    P-P in deg at nominal k against ``scales`` of the pitch-mode frequency)."""

    result: DesignResult
    profiles: tuple[Profile, ...]
    responses: tuple[Response, ...]
    scales: np.ndarray
    robustness: dict


def default_budget_s(move: Move, modes: Modes) -> float:
    """5 % of the trapezoid's move or one dominant pitch period, whichever is larger."""
    return max(0.05 * move.trapezoid_duration_s, modes.period_s)


def _spec(move: Move, modes: Modes, extra_s: float, n_knots: int | None = None) -> ShapeSpec:
    """Knots 1/8 of the fastest pitch-coupled period apart, and at least 40 per ramp."""
    knot_s = min(modes.fastest_period_s / 8, (extra_s + 0.5) / 40)
    return shape_spec(move, extra_s, knot_s=knot_s, n_knots=n_knots)


def _profiles(move: Move, modes: Modes, spec: ShapeSpec, beta) -> list[Profile]:
    w, z = modes.omega, modes.zeta
    profiles = [
        designed_profile("designed", move, spec, beta),
        trapezoid(move),
        shaped_trapezoid(move, zv(w, z)),
        shaped_trapezoid(move, zvd(w, z)),
        shaped_trapezoid(move, ei(w, z)),
        scurve(move, spec.duration_s),
    ]
    n_a = max(p.start.value.shape[0] for p in profiles)
    n_d = max(p.stop.value.shape[0] for p in profiles)
    return [p.padded(n_a, n_d) for p in profiles]


def _worst(metrics) -> np.ndarray:
    return np.degrees(np.max(np.asarray(metrics.ring_pp), axis=0))


def _nominal_and_robustness(system, profiles, modes, factor) -> tuple[list, dict]:
    """Per profile its linear metrics at the nominal model (torque factor ``factor``) and
    its robustness curve (the worst ring-down P-P, deg, at the nominal k and unit factor
    against `ROBUSTNESS_SCALES` of the pitch-mode frequency): one batch of both (the
    nominal row first), one compilation for every profile."""
    k = float(system.rayleigh_k)
    n = len(ROBUSTNESS_SCALES)
    sp = Spread(np.full(n + 1, k), np.concatenate([[factor], np.ones(n)]),
                np.concatenate([[1.0], ROBUSTNESS_SCALES]))
    linear, curves = [], {}
    for p in profiles:
        m = batched_metrics_jit(system, sp, p, modes.coords, modes.period_s)
        linear.append(jax.tree_util.tree_map(lambda x: x[0], m))
        curves[p.name] = np.degrees(np.max(np.asarray(m.ring_pp)[1:], axis=1))
    return linear, curves


def _pareto(system, move, modes, budget, spread, grid, options, trap_worst, main,
            n_knots) -> tuple:
    extras = sorted({f * modes.period_s for f in PARETO_PERIODS
                     if abs(f * modes.period_s - main[0]) > 1e-3 * modes.period_s} | {main[0]})
    points = []
    for e in extras:
        if e == main[0]:
            worst = main[1]
        else:
            spec = _spec(move, modes, e, n_knots)
            s = optimise(system, move, spec, spread, modes.coords, modes.period_s,
                         steps=options.steps, lm_steps=options.lm_steps)
            prof = designed_profile("designed", move, spec, s.beta)
            worst = float(np.max(_worst(batched_metrics_jit(system, grid, prof, modes.coords,
                                                        modes.period_s))))
        points.append(ParetoPoint(
            extra_s=float(e), extra_periods=float(e / modes.period_s), worst_pp_deg=worst,
            ratio_to_trapezoid=float(trap_worst / worst),
            within_budget=bool(e <= budget + 1e-9),
            one_period=bool(abs(e - modes.period_s) < 1e-3 * modes.period_s),
        ))
    return tuple(points)


def run_design(
    system: FlightTrain,
    move: Move,
    options: DesignOptions = DesignOptions(),
    *,
    scenario_label: str = "",
    factor: float = 1.0,
    factor_draws: np.ndarray | None = None,
    progress: Callable[[str], None] = lambda msg: None,
) -> DesignRun:
    """Design the move's profile for ``system`` (torque factor ``factor``; calibration
    draws of it in ``factor_draws`` for the robust spread) and measure it and the baselines."""
    t0 = time.perf_counter()
    modes = modes_of(system)
    budget = default_budget_s(move, modes) if options.max_extra_s is None else options.max_extra_s
    used = min(budget, 2 * modes.slowest_period_s)
    spec = _spec(move, modes, used)
    robust = options.robust_draws > 0
    spread = (random_spread(system, modes.coords, options.robust_draws, factor_draws,
                            options.freq_spread, options.seed) if robust
              else nominal_spread(system, factor))
    progress(f"searching the profile ({spread.n} model{'s' if spread.n > 1 else ''})")
    search = optimise(system, move, spec, spread, modes.coords, modes.period_s,
                      steps=options.steps, lm_steps=options.lm_steps)
    profiles = _profiles(move, modes, spec, search.beta)
    constraints = [check_constraints(p) for p in profiles]
    progress("nonlinear check of every profile")
    step = modes.fastest_period_s / 40
    span = max(float(p.start.duration_s) for p in profiles) + 3 * modes.period_s + 1.0
    responses = nonlinear_responses(system, profiles, modes.period_s, step, factor, span_s=span)
    for p, r in zip(profiles, responses):
        if r.result != 0:
            raise FlightTrainError(f"design: the nonlinear solve of {p.name} failed "
                                   f"(diffrax result {r.result})")
    progress("the spread and the robustness curves")
    grid = grid_spread(system, modes.coords, options.freq_spread, factor)
    spread_worst = pointwise = None
    if robust:
        rings = [np.degrees(np.asarray(
            batched_metrics_jit(system, grid, p, modes.coords, modes.period_s).ring_pp))
            for p in profiles]  # (grid points, 2) deg
        spread_worst = [r.max(axis=0) for r in rings]
        pointwise = [float(np.min(rings[1] / r)) for r in rings]
    linear, robustness = _nominal_and_robustness(system, profiles, modes, factor)
    results = _profile_results(profiles, constraints, responses, linear, spread_worst, pointwise)
    pareto = None
    want = (options.pareto if options.pareto is not None
            else budget <= PARETO_MAX_PERIODS * modes.period_s)
    if robust and want:
        progress("Pareto front of worst-case swing against extra time")
        pareto = _pareto(system, move, modes, budget, spread, grid, options,
                         float(np.max(spread_worst[1])), (used, float(np.max(spread_worst[0]))),
                         spec.n_knots)
    result = DesignResult(
        system=system.name,
        scenario=scenario_label or move.label,
        move=_move_dict(move, modes),
        modes=dict(dominant_period_s=modes.period_s, dominant_frequency_hz=modes.omega / 2 / np.pi,
                   dominant_damping_ratio=modes.zeta, slowest_period_s=modes.slowest_period_s,
                   fastest_period_s=modes.fastest_period_s, table=list(modes.table)),
        max_extra_s=float(budget),
        used_extra_s=float(used),
        spread=_spread_dict(spread, grid, options, system, modes) if robust else None,
        search=dict(adam_steps=search.steps, lm_steps=search.lm_steps,
                    log_j_initial=search.log_j_initial, log_j_adam=search.log_j_adam,
                    log_j_final=search.log_j_final, n_knots=spec.n_knots,
                    n_basis=spec.n_basis, ramp_s=float(spec.duration_s), beta=search.beta.tolist()),
        profiles=tuple(results),
        pareto=pareto,
        targets=_targets(results, budget, robust),
        definitions=DEFINITIONS,
        wall_time_s=time.perf_counter() - t0,
    )
    return DesignRun(result, tuple(profiles), tuple(responses), ROBUSTNESS_SCALES, robustness)


def _profile_results(profiles, constraints, responses, linear, spread_worst, pointwise):
    out = []
    trap_nl = responses[1].ring_pp
    for i, (p, c, r, m) in enumerate(zip(profiles, constraints, responses, linear)):
        sw = None if spread_worst is None else spread_worst[i]
        tw = None if spread_worst is None else spread_worst[1]
        out.append(ProfileResult(
            name=p.name, description=DESCRIPTIONS[p.name],
            duration_s=float(p.duration_s()), extra_s=float(p.extra_s()),
            peak_torque_nm=float(p.peak_torque_nm()),
            peak_rate_deg_s=math.degrees(p.rate), constraints=c,
            nominal_start_pp_deg=math.degrees(r.ring_pp[0]),
            nominal_stop_pp_deg=math.degrees(r.ring_pp[1]),
            nominal_start_phase_pp_deg=math.degrees(r.phase_pp[0]),
            nominal_stop_phase_pp_deg=math.degrees(r.phase_pp[1]),
            nominal_max_abs_pitch_deg=math.degrees(r.max_abs),
            linear_start_pp_deg=math.degrees(float(m.ring_pp[0])),
            linear_stop_pp_deg=math.degrees(float(m.ring_pp[1])),
            residual_energy_j=tuple(float(x) for x in m.energy),
            ratio_start=float(trap_nl[0] / r.ring_pp[0]),
            ratio_stop=float(trap_nl[1] / r.ring_pp[1]),
            spread_start_pp_deg=None if sw is None else float(sw[0]),
            spread_stop_pp_deg=None if sw is None else float(sw[1]),
            spread_ratio_start=None if sw is None else float(tw[0] / sw[0]),
            spread_ratio_stop=None if sw is None else float(tw[1] / sw[1]),
            spread_min_pointwise_ratio=None if pointwise is None else pointwise[i],
        ))
    return out


def _targets(results, budget, robust) -> dict:
    d = results[0]
    nominal = min(d.ratio_start, d.ratio_stop)
    out = dict(
        nominal_ratio=nominal, nominal_target=NOMINAL_TARGET,
        nominal_met=bool(nominal >= NOMINAL_TARGET and d.extra_s <= budget + 1e-9),
        extra_s=d.extra_s, budget_s=budget,
    )
    if robust:
        worst = min(d.spread_ratio_start, d.spread_ratio_stop)
        out.update(spread_ratio=worst, spread_min_pointwise_ratio=d.spread_min_pointwise_ratio,
                   robust_target=ROBUST_TARGET,
                   robust_met=bool(min(worst, d.spread_min_pointwise_ratio) >= ROBUST_TARGET))
    return out


def _move_dict(move: Move, modes: Modes) -> dict:
    return dict(
        label=move.label, t_on_s=move.t_on_s, angle_deg=math.degrees(move.angle_rad),
        rate_deg_s=math.degrees(move.rate_rad_s), inertia_col_kgm2=move.inertia_col.tolist(),
        constant_torque_nm=move.constant_torque.tolist(), max_torque_nm=move.max_torque_nm,
        trapezoid_duration_s=move.trapezoid_duration_s, free_s=move.free_s,
    )


def _spread_dict(spread, grid, options, system, modes) -> dict:
    return dict(
        draws=spread.n, seed=options.seed, freq_spread=options.freq_spread,
        k_range=[float(np.min(grid.k)), K_MAX_FACTOR * float(system.rayleigh_k)],
        k_nominal=float(system.rayleigh_k), draws_values=spread.as_dict(),
        grid=grid.as_dict(),
    )
