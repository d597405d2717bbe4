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
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import scipy.fft

from .errors import FlightTrainError
from .forward import Input, diffrax_pitch, linear_pitch, linear_pitch_forced, pitch_subspace
from .imu import Dataset, Run
from .linear import linearise, undamped_modes
from .simulate import SolverConfig
from .systems import FlightTrain, load_system
from .torque import SMALLSCALE_MOTORS, SMALLSCALE_RAMP_S, Scenario

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

SUSPENSIONS = ("quad", "single")
#: Table 4.3 torque per load rpm (N m / rpm): 0.286/3.65, 0.734/9.35, 1.49/18.99 agree to 0.2%
TORQUE_PER_LOAD_RPM = float(
    np.mean([m["torque"] / m["load_rpm"] for m in SMALLSCALE_MOTORS.values()])
)


def table_torque(advertised_rpm: float, load_rpm: float) -> float:
    """Table 4.3's pitch torque (N m) for a motor; off-table motors scale with load rpm."""
    rpm = int(round(advertised_rpm))
    if rpm in SMALLSCALE_MOTORS and abs(advertised_rpm - rpm) < 1e-9:
        return SMALLSCALE_MOTORS[rpm]["torque"]
    return TORQUE_PER_LOAD_RPM * load_rpm


# ----------------------------------------------------------------------------- recipes


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    """A fitted global parameter: start value, bounds, transform (``log`` or ``linear``)."""

    name: str
    start: float
    lower: float
    upper: float
    transform: str = "log"
    unit: str = ""

    def to_internal(self, x):
        if self.transform == "log":
            lo, hi, v = np.log(self.lower), np.log(self.upper), np.log(x)
        else:
            lo, hi, v = self.lower, self.upper, x
        frac = np.clip((v - lo) / (hi - lo), 1e-9, 1 - 1e-9)
        return float(np.log(frac) - np.log1p(-frac))

    def to_external(self, u):
        frac = jax.nn.sigmoid(u)
        if self.transform == "log":
            lo, hi = np.log(self.lower), np.log(self.upper)
            return jnp.exp(lo + (hi - lo) * frac)
        return self.lower + (self.upper - self.lower) * frac

    def d_external(self, u):
        """d(external)/d(internal), for the delta method."""
        return jax.grad(lambda v: self.to_external(v))(jnp.asarray(u, dtype=float))


@dataclasses.dataclass(frozen=True)
class Recipe:
    """What a fit fits: parameter sharing, starts and bounds, nuisance, solver, optimiser."""

    name: str
    share: dict[str, str]  # rayleigh_k / torque_factor -> "shared" | "per_suspension"
    specs: dict[str, ParamSpec]  # base specs by physical name
    engine: str = "diffrax"
    offset: bool = True
    initial_state: str = "pitch_modes"  # "pitch_modes" | "dominant" | "none"
    motor_shift: tuple[str, ...] = ("on", "off")
    shift_bound_s: float = 0.5
    shift_sd_s: float | None = None  # prior sd of a shift; None: half the bound
    noise_guard_s: float = 0.5
    rtol: float = 1e-8
    atol: float = 1e-10
    adam_steps: int = 150
    lm_maxiter: int = 20
    tol: float = 1e-10
    source: str = "<default>"

    def __hash__(self):  # static under jit: hash by value (dict fields by their items)
        return hash(
            (
                self.name,
                tuple(sorted(self.share.items())),
                tuple(sorted(self.specs.items())),
                self.engine,
                self.offset,
                self.initial_state,
                self.motor_shift,
                self.shift_bound_s,
                self.shift_sd_s,
                self.rtol,
                self.atol,
            )
        )


DEFAULT_SPECS = {
    "rayleigh_k": ParamSpec("rayleigh_k", 9.0, 0.01, 1000.0, "log", "N m s"),
    "torque_factor": ParamSpec("torque_factor", 1.0, 0.005, 20.0, "log", ""),
}


def default_recipe(**changes) -> Recipe:
    base = Recipe(
        name="per_suspension",
        share={"rayleigh_k": "per_suspension", "torque_factor": "per_suspension"},
        specs=dict(DEFAULT_SPECS),
    )
    return dataclasses.replace(base, **changes)


def _optional_positive(table: dict, key: str, path) -> float | None:
    if key not in table:
        return None
    v = table[key]
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not v > 0:
        raise FlightTrainError(f"{path}: nuisance.{key}: a positive number of seconds, got {v!r}")
    return float(v)


def load_recipe(path: str | Path) -> Recipe:
    """Read a fit recipe TOML (see ``fitting/*.toml``)."""
    path = Path(path)
    try:
        desc = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise FlightTrainError(f"{path}: cannot read recipe ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise FlightTrainError(f"{path}: not valid TOML ({exc})") from None
    share, specs = {}, {}
    params = desc.get("parameters", {})
    for name, base in DEFAULT_SPECS.items():
        p = params.get(name, {})
        how = p.get("share", "per_suspension")
        if how not in ("shared", "per_suspension"):
            raise FlightTrainError(
                f"{path}: parameters.{name}.share: use 'shared' or 'per_suspension'"
            )
        share[name] = how
        lo, hi = p.get("bounds", [base.lower, base.upper])
        start = float(p.get("start", base.start))
        if not (0 < lo < start < hi):
            raise FlightTrainError(
                f"{path}: parameters.{name}: need 0 < lower < start < upper, "
                f"got {lo}, {start}, {hi}"
            )
        specs[name] = dataclasses.replace(base, start=start, lower=float(lo), upper=float(hi))
    unknown = set(params) - set(DEFAULT_SPECS)
    if unknown:
        raise FlightTrainError(
            f"{path}: parameters: unknown {sorted(unknown)}; known {list(DEFAULT_SPECS)}"
        )
    nuis = desc.get("nuisance", {})
    solver = desc.get("solver", {})
    opt = desc.get("optimizer", {})
    engine = desc.get("engine", "diffrax")
    if engine not in ("diffrax", "linear"):
        raise FlightTrainError(f"{path}: engine: use 'diffrax' or 'linear', got {engine!r}")
    init = nuis.get("initial_state", "pitch_modes")
    if init not in ("pitch_modes", "dominant", "none"):
        raise FlightTrainError(f"{path}: nuisance.initial_state: use pitch_modes, dominant or none")
    shifts = tuple(nuis.get("motor_shift", ["on", "off"]))
    if not set(shifts) <= {"on", "off"}:
        raise FlightTrainError(f"{path}: nuisance.motor_shift: a subset of ['on', 'off']")
    return Recipe(
        name=str(desc.get("name", path.stem)),
        share=share,
        specs=specs,
        engine=engine,
        offset=bool(nuis.get("offset", True)),
        initial_state=init,
        motor_shift=shifts,
        shift_bound_s=float(nuis.get("shift_bound_s", 0.5)),
        shift_sd_s=_optional_positive(nuis, "shift_sd_s", path),
        noise_guard_s=float(desc.get("noise", {}).get("guard_s", 0.5)),
        rtol=float(solver.get("rtol", 1e-8)),
        atol=float(solver.get("atol", 1e-10)),
        adam_steps=int(opt.get("adam_steps", 150)),
        lm_maxiter=int(opt.get("lm_maxiter", 20)),
        tol=float(opt.get("tol", 1e-10)),
        source=str(path),
    )


# ----------------------------------------------------------------------------- data


@dataclasses.dataclass(frozen=True)
class Batch:
    """The runs of one suspension, padded to a common length ``N`` and stacked.

    ``t``/``y`` (R, N) s / deg (padding repeats the last sample, ``mask`` False there);
    ``sigma`` (R,) deg; motor times, Table 4.3 torque (N m) and recorder low-pass
    (Hz, 0 = none) per run; ``fit_mask`` marks the samples that enter the loss.
    """

    suspension: str
    runs: tuple[Run, ...]
    t: np.ndarray
    y: np.ndarray
    mask: np.ndarray
    sigma: np.ndarray
    t_on: np.ndarray
    t_off: np.ndarray
    torque: np.ndarray
    lowpass_hz: np.ndarray
    dt: np.ndarray
    rpm: np.ndarray
    telescope_deg_s: np.ndarray

    @property
    def n_runs(self) -> int:
        return len(self.runs)


def estimate_noise(run: Run, omegas: Sequence[float], guard_s: float = 0.5) -> float:
    """Noise rms (deg) on the quiet part before motor-on: the residual of a least-squares
    fit of an offset and sinusoids at the pitch-mode frequencies ``omegas`` (rad/s)."""
    sel = run.t < run.motor_on_s - guard_s
    if sel.sum() < 50:
        raise FlightTrainError(
            f"{run.file}: only {int(sel.sum())} samples before motor_on_s - {guard_s} s; the fit "
            "needs the quiet seconds before motor-on to measure the noise"
        )
    t, y = run.t[sel], run.pitch_deg[sel]
    cols = [np.ones_like(t), t - t.mean()]
    for w in omegas:
        cols += [np.cos(w * t), np.sin(w * t)]
    basis = np.column_stack(cols)
    coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
    resid = y - basis @ coef
    return float(np.sqrt(np.sum(resid**2) / max(len(y) - basis.shape[1], 1)))


def make_batch(runs: Sequence[Run], system: FlightTrain, guard_s: float = 0.5) -> Batch:
    """Pad and stack the runs of one suspension."""
    if not runs:
        raise FlightTrainError("no runs to fit")
    omega, _ = undamped_modes(linearise(system))
    omega = [float(w) for w in np.asarray(omega) if w > 1e-6 * float(np.max(omega))]
    n = max(r.n_samples for r in runs)

    def pad(a, fill):
        return np.concatenate([a, np.full(n - len(a), fill)])

    t = np.stack([pad(r.t, r.t[-1]) for r in runs])
    y = np.stack([pad(r.pitch_deg, 0.0) for r in runs])
    mask = np.stack([np.arange(n) < r.n_samples for r in runs])
    sigma = np.array([estimate_noise(r, omega, guard_s) for r in runs])
    for r in runs:
        if r.motor_off_s - r.motor_on_s <= SMALLSCALE_RAMP_S + 0.5:
            raise FlightTrainError(f"{r.file}: motor_off_s must be at least 1 s after motor_on_s")
    return Batch(
        suspension=runs[0].suspension,
        runs=tuple(runs),
        t=t,
        y=y,
        mask=mask,
        sigma=sigma,
        t_on=np.array([r.motor_on_s for r in runs]),
        t_off=np.array([r.motor_off_s for r in runs]),
        torque=np.array([table_torque(r.advertised_rpm, r.load_rpm) for r in runs]),
        lowpass_hz=np.array([r.lowpass_hz or 0.0 for r in runs]),
        dt=np.array([np.median(np.diff(r.t)) for r in runs]),
        rpm=np.array([r.advertised_rpm for r in runs]),
        telescope_deg_s=np.array([r.load_rpm * 360.0 / 60.0 / 30.0 for r in runs]),
    )


# ----------------------------------------------------------------------------- the model


class RunInputs(eqx.Module):
    """Per-run arrays the model needs (one row of a `Batch`), as JAX leaves."""

    t: jax.Array
    t_on: jax.Array
    t_off: jax.Array
    torque: jax.Array
    lowpass_hz: jax.Array
    dt: jax.Array
    rpm: jax.Array
    telescope_deg_s: jax.Array


def batch_inputs(batch: Batch) -> RunInputs:
    return RunInputs(
        t=jnp.asarray(batch.t),
        t_on=jnp.asarray(batch.t_on),
        t_off=jnp.asarray(batch.t_off),
        torque=jnp.asarray(batch.torque),
        lowpass_hz=jnp.asarray(batch.lowpass_hz),
        dt=jnp.asarray(batch.dt),
        rpm=jnp.asarray(batch.rpm),
        telescope_deg_s=jnp.asarray(batch.telescope_deg_s),
    )


def run_scenario(run: RunInputs, torque_factor, shift_on=0.0, shift_off=0.0) -> Scenario:
    """The run's telescope move (traced): Table 4.3 torque x factor about body y for 0.5 s
    from motor-on, reversed for 0.5 s from motor-off; free motion to the last sample."""
    on = run.t_on + shift_on
    off = run.t_off + shift_off
    tau = torque_factor * run.torque
    accel = jnp.stack([jnp.zeros_like(tau), tau, jnp.zeros_like(tau)])[None]
    t_end = jnp.maximum(run.t[-1], off + SMALLSCALE_RAMP_S) + 1e-3
    return Scenario(
        name="run",
        t_on=on[None],
        accel_s=jnp.full((1,), SMALLSCALE_RAMP_S),
        accel_torque=accel,
        constant_s=(off - on - SMALLSCALE_RAMP_S)[None],
        constant_torque=jnp.zeros((1, 3)),
        decel_s=jnp.full((1,), SMALLSCALE_RAMP_S),
        motor_off=off[None],
        t_end=t_end,
    )


@dataclasses.dataclass(frozen=True)
class Layout:
    """How the flat internal parameter vector maps onto names.

    Global parameters first (physical, then effect parameters), then per-run nuisance
    blocks, one per run of each batch in order.
    """

    global_specs: tuple[ParamSpec, ...]
    global_names: tuple[str, ...]
    nuisance_names: dict[str, tuple[str, ...]]  # per suspension
    n_runs: dict[str, int]
    suspensions: tuple[str, ...]

    def __hash__(self):  # static under jit: hash by value
        return hash(
            (
                self.global_specs,
                tuple(sorted(self.nuisance_names.items())),
                tuple(sorted(self.n_runs.items())),
                self.suspensions,
            )
        )

    @property
    def n_global(self) -> int:
        return len(self.global_specs)

    def n_nuisance(self, susp: str) -> int:
        return len(self.nuisance_names[susp])

    def slices(self) -> dict[str, slice]:
        out, i = {}, self.n_global
        for s in self.suspensions:
            size = self.n_runs[s] * self.n_nuisance(s)
            out[s] = slice(i, i + size)
            i += size
        return out

    @property
    def size(self) -> int:
        return self.n_global + sum(self.n_runs[s] * self.n_nuisance(s) for s in self.suspensions)

    @property
    def shift_indices(self) -> tuple[int, ...]:
        """Positions of every run's motor-time shift parameters in theta."""
        out, i = [], self.n_global
        for s in self.suspensions:
            names = self.nuisance_names[s]
            for _ in range(self.n_runs[s]):
                out += [i + j for j, n in enumerate(names) if n.startswith("shift_")]
                i += len(names)
        return tuple(out)

    def split(self, theta):
        g = theta[: self.n_global]
        sl = self.slices()
        return g, {
            s: theta[sl[s]].reshape(self.n_runs[s], self.n_nuisance(s)) for s in self.suspensions
        }

    def physical_name(self, name: str, susp: str) -> str:
        """The global parameter that plays ``name`` for suspension ``susp``."""
        per = f"{name}_{susp}"
        return per if per in self.global_names else name


class Model(eqx.Module):
    """Base model + effects for one suspension: maps (globals, nuisance, run) to pitch."""

    system: FlightTrain
    layout: Layout = eqx.field(static=True)
    suspension: str = eqx.field(static=True)
    effects: tuple = eqx.field(static=True)
    init_shapes: jax.Array  # (n, J) mode shapes normalised to unit pitch
    init_omegas: jax.Array  # (J,)
    recipe: Recipe = eqx.field(static=True)
    recorder_filter: bool = eqx.field(static=True, default=False)
    coords: tuple[int, ...] | None = eqx.field(static=True, default=None)

    def globals_external(self, g):
        return {
            spec.name: spec.to_external(g[i]) for i, spec in enumerate(self.layout.global_specs)
        }

    def predict(self, g, nu, run: RunInputs, engine: str):
        """Model pitch (deg) at ``run.t`` for internal globals ``g`` and nuisance ``nu``."""
        ext = self.globals_external(g)
        lay, susp, rec = self.layout, self.suspension, self.recipe
        k = ext[lay.physical_name("rayleigh_k", susp)]
        f = ext[lay.physical_name("torque_factor", susp)]
        names = lay.nuisance_names[susp]
        val = {nm: nu[i] for i, nm in enumerate(names)}
        bound = rec.shift_bound_s
        shift_on = bound * jnp.tanh(val["shift_on_s"]) if "shift_on_s" in val else 0.0
        shift_off = bound * jnp.tanh(val["shift_off_s"]) if "shift_off_s" in val else 0.0
        system = self.system.replace(rayleigh_k=k)
        scenario = run_scenario(run, f, shift_on, shift_off)
        inp = Input.from_scenario(scenario)
        ctx = EffectContext(run=run, scenario=scenario, torque_factor=f, suspension=susp)
        effect_params = [eff.params(ext, susp, val) for eff in self.effects]
        for eff, p in zip(self.effects, effect_params):
            inp = eff.modify_input(inp, p, ctx)
        n_modes = self.init_omegas.shape[0]
        a = jnp.asarray([val.get(f"init_cos{j}_deg", 0.0) for j in range(n_modes)], dtype=float)
        b = jnp.asarray([val.get(f"init_sin{j}_deg", 0.0) for j in range(n_modes)], dtype=float)
        q0 = self.init_shapes @ jnp.deg2rad(a)
        qd0 = self.init_shapes @ (jnp.deg2rad(b) * self.init_omegas)
        force_fn = _combined_force(self.effects, effect_params)
        gen_force = _combined_generalised_force(system, self.effects, effect_params)
        if engine == "linear" and gen_force is not None:  # forces the linear engine integrates
            pitch = linear_pitch_forced(system, inp, run.t, (q0, qd0), gen_force, coords=self.coords)
        elif engine == "linear":
            pitch = linear_pitch(system, inp, run.t, (q0, qd0), coords=self.coords)
        else:
            pitch, _ = diffrax_pitch(
                system,
                inp,
                run.t,
                (q0, qd0),
                force_fn=force_fn,
                extra=None,
                config=SolverConfig(rtol=rec.rtol, atol=rec.atol, max_steps=200_000),
            )
        out = jnp.rad2deg(pitch)
        for eff, p in zip(self.effects, effect_params):
            out = eff.modify_output(out, p, ctx)
        if self.recorder_filter:  # the manifest's lowpass_hz: model the recorder's filter
            cutoff = jnp.where(run.lowpass_hz > 0, run.lowpass_hz, 1.0)
            out = jnp.where(run.lowpass_hz > 0, recorder_lowpass(out, run.dt, cutoff), out)
        return out + (val["offset_deg"] if "offset_deg" in val else 0.0)


def recorder_lowpass(y, dt, cutoff_hz):
    """The recorder's low-pass on model pitch (deg), ``y`` (N,), ``dt`` s, ``cutoff_hz``:
    the recurrence of `flighttrain.filters.butterworth2` (its coefficients, transposed
    direct form II, steady state at ``y[0]``) as a sequential `jax.lax.scan`.

    Equal to `butterworth2` to roundoff (tested). Its parallel prefix scan compiles in
    ~6 s per program on a CPU at the rig's ~20k samples (~12 s under `jax.grad`), and a
    fit compiles it into every program it runs; the sequential scan compiles in a
    fraction of a second and runs in milliseconds. (A candidate for `flighttrain.filters`.)
    """
    k = jnp.tan(jnp.pi * cutoff_hz * dt)
    q = jnp.sqrt(2.0)
    norm = 1.0 / (1.0 + q * k + k * k)
    b0 = k * k * norm
    a1 = 2 * (k * k - 1) * norm
    a2 = (1 - q * k + k * k) * norm
    b1, b2 = 2 * b0, b0
    x0 = y[0]
    state = jnp.stack([x0 - b0 * x0, b2 * x0 - a2 * x0])
    mat = jnp.stack([jnp.stack([-a1, jnp.ones_like(a1)]), jnp.stack([-a2, jnp.zeros_like(a2)])])
    vec_x = jnp.stack([b1 - a1 * b0, b2 - a2 * b0])

    def step(s, x):
        return mat @ s + vec_x * x, b0 * x + s[0]

    _, out = jax.lax.scan(step, state, y, unroll=8)
    return out


class EffectContext(eqx.Module):
    """What an effect may read about the run it modifies."""

    run: RunInputs
    scenario: Scenario
    torque_factor: jax.Array
    suspension: str = eqx.field(static=True)


def _combined_generalised_force(system, effects, effect_params) -> Callable | None:
    """``Q(q, qdot)`` of the effects whose force the exact-linear engine can integrate."""
    forces = [(e, p) for e, p in zip(effects, effect_params) if e.has_force and e.linear_force]
    if not forces:
        return None
    return lambda q, qdot: sum(e.generalised_force(system, q, qdot, p) for e, p in forces)


def _combined_force(effects, effect_params) -> Callable | None:
    forces = [(e, p) for e, p in zip(effects, effect_params) if e.has_force]
    if not forces:
        return None

    def force_fn(system, q, qdot, extra, mode):
        total = jnp.zeros_like(q)
        for e, p in forces:
            total = total + e.force(system, q, qdot, p)
        return total

    return force_fn


def make_layout(
    recipe: Recipe, batches: dict[str, Batch], effects=(), n_init: dict[str, int] | None = None
):
    susps = tuple(s for s in SUSPENSIONS if s in batches)
    gspecs = []
    for name in ("rayleigh_k", "torque_factor"):
        spec = recipe.specs[name]
        if recipe.share[name] == "shared" or len(susps) == 1:
            gspecs.append(spec)
        else:
            gspecs += [dataclasses.replace(spec, name=f"{name}_{s}") for s in susps]
    for eff in effects:
        for spec in eff.param_specs():
            if eff.shared or len(susps) == 1:
                gspecs.append(spec)
            else:
                gspecs += [dataclasses.replace(spec, name=f"{spec.name}_{s}") for s in susps]
    nuis = {}
    for s in susps:
        names = []
        if recipe.offset:
            names.append("offset_deg")
        if "on" in recipe.motor_shift:
            names.append("shift_on_s")
        if "off" in recipe.motor_shift:
            names.append("shift_off_s")
        for j in range((n_init or {}).get(s, 0)):
            names += [f"init_cos{j}_deg", f"init_sin{j}_deg"]
        for eff in effects:
            names += [n for n in eff.run_param_names() if n not in names]
        nuis[s] = tuple(names)
    return Layout(
        global_specs=tuple(gspecs),
        global_names=tuple(p.name for p in gspecs),
        nuisance_names=nuis,
        n_runs={s: batches[s].n_runs for s in susps},
        suspensions=susps,
    )


def initial_modes(system: FlightTrain, how: str):
    """Pitch-plane modes for the initial free oscillation: shapes scaled to unit pitch."""
    lin = linearise(system)
    omega, shapes = undamped_modes(lin)
    omega, shapes = np.asarray(omega), np.asarray(shapes)
    p = system.pitch_index
    osc = omega > 1e-6 * omega.max()
    share = np.abs(shapes[p]) / np.max(np.abs(shapes), axis=0)
    pick = np.where(osc & (share > 0.05))[0]
    if how == "none":
        pick = pick[:0]
    elif how == "dominant":
        from .linear import dominant_pitch_mode

        pick = np.array([int(dominant_pitch_mode(system)[0])])
    shp = shapes[:, pick] / shapes[p, pick]
    return jnp.asarray(shp), jnp.asarray(omega[pick])


# ----------------------------------------------------------------------------- objective


def shift_sd(recipe: Recipe) -> float:
    """Prior sd (s) of a motor-time shift: ``shift_sd_s``, or half the bound."""
    return recipe.shift_sd_s if recipe.shift_sd_s is not None else recipe.shift_bound_s / 2


def shift_prior_scale(recipe: Recipe) -> float:
    """``bound / sd`` of the motor-time shift prior (2 when sd is half the bound)."""
    return float(recipe.shift_bound_s / shift_sd(recipe))


class Problem(eqx.Module):
    """Everything a fit evaluates: models and data per suspension."""

    models: dict
    inputs: dict
    y: dict
    w: dict  # mask / sigma, (R, N)
    layout: Layout = eqx.field(static=True)

    def residuals(self, theta, engine: str):
        """Weighted residuals per suspension, (R, N) each (zero on padding)."""
        g, nus = self.layout.split(theta)
        out = {}
        for s in self.layout.suspensions:
            model = self.models[s]
            pred = jax.vmap(lambda nu, run: model.predict(g, nu, run, engine))(
                nus[s], self.inputs[s]
            )
            out[s] = (pred - self.y[s]) * self.w[s]
        return out

    def prior_residuals(self, theta):
        """Gaussian prior on the motor-time shifts (hand-noted times), as residuals
        ``shift / sd``: ``(bound / sd) tanh(u)``; sd is the recipe's ``shift_sd_s``,
        by default half the bound (the bound read as 2 sigma)."""
        idx = self.layout.shift_indices
        if not idx:
            return jnp.zeros((0,))
        return shift_prior_scale(next(iter(self.models.values())).recipe) * jnp.tanh(
            theta[jnp.asarray(idx)]
        )

    def loss(self, theta, engine: str):
        res = self.residuals(theta, engine)
        prior = self.prior_residuals(theta)
        return 0.5 * sum(jnp.sum(r**2) for r in res.values()) + 0.5 * jnp.sum(prior**2)


def _run_jacobians(problem: Problem, theta, engine: str, susp: str):
    """Per-run residuals (R, N) and Jacobians w.r.t. (globals, own nuisance) (R, N, G+P)."""
    lay = problem.layout
    g, nus = lay.split(theta)
    model = problem.models[susp]

    def one(nu, run, y, w):
        def res(params):
            gg, nn = params[: lay.n_global], params[lay.n_global :]
            return (model.predict(gg, nn, run, engine) - y) * w

        params = jnp.concatenate([g, nu])
        # the residuals as the Jacobian pass's primal (has_aux): one solve per run, one
        # trace, instead of a second, separate forward solve
        jac, r = jax.jacfwd(lambda p: (lambda v: (v, v))(res(p)), has_aux=True)(params)
        return r, jac

    return jax.vmap(one)(nus[susp], problem.inputs[susp], problem.y[susp], problem.w[susp])


@eqx.filter_jit
def _jac_jit(problem, theta, engine, susp):
    return _run_jacobians(problem, theta, engine, susp)


def normal_equations(problem: Problem, theta, engine: str, jac_fns: dict | None = None):
    """``(loss, J^T J, J^T r, per-run (r, J))`` assembled from the per-run blocks."""
    if jac_fns is None:
        jac_fns = {
            s: (lambda pr, th, s=s: _jac_jit(pr, th, engine, s)) for s in problem.layout.suspensions
        }
    lay = problem.layout
    ng = lay.n_global
    jtj = np.zeros((lay.size, lay.size))
    jtr = np.zeros(lay.size)
    loss = 0.0
    blocks = {}
    for s, sl in lay.slices().items():
        r, j = jac_fns[s](problem, theta)
        r, j = np.asarray(r), np.asarray(j)
        blocks[s] = (r, j)
        p = lay.n_nuisance(s)
        loss += 0.5 * float(np.sum(r**2))
        for i in range(lay.n_runs[s]):
            ji, ri = j[i], r[i]
            jg, jn = ji[:, :ng], ji[:, ng:]
            idx = slice(sl.start + i * p, sl.start + (i + 1) * p)
            jtj[:ng, :ng] += jg.T @ jg
            jtj[:ng, idx] += jg.T @ jn
            jtj[idx, :ng] += jn.T @ jg
            jtj[idx, idx] += jn.T @ jn
            jtr[:ng] += jg.T @ ri
            jtr[idx] += jn.T @ ri
    prior = np.asarray(_prior_jit(problem, jnp.asarray(theta)))
    if prior.size:
        j_prior = np.asarray(_prior_jac_jit(problem, jnp.asarray(theta)))
        loss += 0.5 * float(np.sum(prior**2))
        jtj += j_prior.T @ j_prior
        jtr += j_prior.T @ prior
    return loss, jtj, jtr, blocks


@eqx.filter_jit
def _prior_jit(problem, theta):
    return problem.prior_residuals(theta)


@eqx.filter_jit
def _prior_jac_jit(problem, theta):
    return jax.jacfwd(problem.prior_residuals)(theta)


# ----------------------------------------------------------------------------- results


@dataclasses.dataclass
class FitResult:
    """A converged fit: parameters, covariance, diagnostics, per-run summaries."""

    recipe: Recipe
    layout: Layout
    theta: np.ndarray
    loss: float
    grad_norm: float
    converged: bool
    iterations: dict
    cov_internal: np.ndarray
    cov_internal_hac: np.ndarray
    parameters: dict
    correlation: dict
    identifiability: dict
    runs: list
    residual_acf: dict
    engine: str
    wall_s: float
    messages: list
    problem: Problem = dataclasses.field(repr=False)
    batches: dict = dataclasses.field(repr=False)
    effects: tuple = ()
    free: np.ndarray | None = None
    excluded: tuple = ()
    nonlinear_check: NonlinearCheck | None = None
    # (engine, problem, theta, residuals per suspension) of the last Levenberg-Marquardt pass: the
    # predictions at the fitted theta without compiling the engine's residuals again
    _final_residuals: tuple | None = dataclasses.field(default=None, repr=False)

    def value(self, name: str) -> float:
        return self.parameters[name]["value"]

    def global_covariance(self, hac: bool = True) -> tuple[list[str], np.ndarray]:
        """Covariance of the global parameters in external units (delta method)."""
        ng = self.layout.n_global
        cov = (self.cov_internal_hac if hac else self.cov_internal)[:ng, :ng]
        d = np.array(
            [
                float(spec.d_external(self.theta[i]))
                for i, spec in enumerate(self.layout.global_specs)
            ]
        )
        return list(self.layout.global_names), cov * np.outer(d, d)

    def predictions(self, engine: str | None = None) -> dict[str, np.ndarray]:
        """Model pitch (deg) per suspension at the data's times, (R, N)."""
        eng = engine or self.engine
        final = self._final_residuals
        if (final is not None and eng == final[0] and final[1] is self.problem
                and np.array_equal(final[2], self.theta)):
            res = final[3]  # the residuals of the fit's last Jacobian pass, at this theta
        else:
            res = residuals_jit(self.problem, jnp.asarray(self.theta), eng)
        return {
            s: np.asarray(res[s])
            / np.where(np.asarray(self.problem.w[s]) > 0, np.asarray(self.problem.w[s]), np.inf)
            + np.asarray(self.problem.y[s])
            for s in res
        }


@eqx.filter_jit
def residuals_jit(problem, theta, engine):
    return problem.residuals(theta, engine)


def _acf(x: np.ndarray, max_lag: int) -> np.ndarray:
    x = x - x.mean()
    denom = float(np.dot(x, x))
    if denom <= 0:
        return np.zeros(max_lag + 1)
    return np.array([1.0] + [float(np.dot(x[:-k], x[k:])) / denom for k in range(1, max_lag + 1)])


def _bartlett_long_run(scores: np.ndarray, big_l: int) -> np.ndarray:
    """``sum_{|l| <= L} (1 - |l|/(L+1)) sum_t s_{t+l} s_t^T`` of a score series (N, P):
    the lagged cross-products by FFT (exact: zero-padded to at least N + L, so no lag up
    to L wraps around), the weighted sum over lags taken in the frequency domain,
    ``sum_k F_k F_k^H u_k`` with ``u`` the inverse FFT of the weights, instead of
    transforming back the (n, P, P) cross-spectrum."""
    n_t = scores.shape[0]
    big_l = int(min(big_l, n_t - 1))
    m = scores.T @ scores
    if big_l < 1:
        return m
    if big_l <= 32:
        for lag in range(1, big_l + 1):
            c = scores[lag:].T @ scores[:-lag]
            m += (1.0 - lag / (big_l + 1.0)) * (c + c.T)
        return m
    n_fft = scipy.fft.next_fast_len(n_t + big_l)
    spec = np.fft.fft(scores, n=n_fft, axis=0)  # (n, P)
    weights = np.zeros(n_fft)
    weights[1 : big_l + 1] = 1.0 - np.arange(1, big_l + 1) / (big_l + 1.0)
    # sum_l w_l c[l]_ab, c[l]_ab = sum_t s_a[t+l] s_b[t] = ifft(F_a conj(F_b))[l]
    c = np.real((spec * np.fft.ifft(weights)[:, None]).T @ np.conj(spec))
    return m + c + c.T


def andrews_bandwidth(rho: float, n_samples: int) -> int:
    """Bartlett-kernel bandwidth (samples) by Andrews' (1991) AR(1) plug-in rule,
    ``1.1447 (alpha N)^(1/3)`` with ``alpha = 4 rho^2 / ((1 - rho)^2 (1 + rho)^2)``,
    ``rho`` the lag-1 autocorrelation of the residuals; at least 1, at most N/4."""
    rho = float(np.clip(rho, -0.99, 0.99))
    alpha = 4 * rho**2 / ((1 - rho) ** 2 * (1 + rho) ** 2)
    s_t = 1.1447 * (alpha * max(n_samples, 1)) ** (1.0 / 3.0)
    return int(min(max(math.ceil(s_t), 1), max(n_samples // 4, 1)))


def hac_covariance(blocks: dict, layout: Layout, jtj_inv: np.ndarray, lags: dict[str, int]):
    """Newey-West sandwich ``H^-1 S H^-1`` with Bartlett weights, per-run score series.

    ``S = sum_runs sum_{|l| <= L} w_l sum_t s_t s_{t-l}^T`` with ``s_t = J_t r_t``; for
    white residuals (L = 0) it reduces to the Gauss-Newton covariance in expectation.
    """
    ng = layout.n_global
    meat = np.zeros_like(jtj_inv)
    for s, sl in layout.slices().items():
        r, j = blocks[s]
        p = layout.n_nuisance(s)
        big_l = lags[s]
        for i in range(layout.n_runs[s]):
            idx = np.r_[np.arange(ng), sl.start + i * p + np.arange(p)]
            scores = j[i] * r[i][:, None]  # (N, G+P)
            meat[np.ix_(idx, idx)] += _bartlett_long_run(scores, big_l)
    return jtj_inv @ meat @ jtj_inv


def _describe_direction(vec: np.ndarray, names: Sequence[str], top: int = 4) -> str:
    order = np.argsort(-np.abs(vec))[:top]
    return " ".join(f"{vec[i]:+.2f}*{names[i]}" for i in order if abs(vec[i]) > 0.05)


# ----------------------------------------------------------------------------- driver


def prepare(
    dataset: Dataset,
    recipe: Recipe,
    suspension: str = "all",
    effects=(),
    exclude_runs: Sequence[str] = (),
):
    """Batches, layout, models and the starting internal parameter vector.

    Runs named in ``exclude_runs`` stay in the (padded) batches with zero weight, so fits
    on different subsets of one data set share one compilation.
    """
    if suspension not in ("all", *SUSPENSIONS):
        raise FlightTrainError(f"--suspension must be quad, single or all, got {suspension!r}")
    wanted = SUSPENSIONS if suspension == "all" else (suspension,)
    batches, systems, inits = {}, {}, {}
    for s in wanted:
        runs = dataset.select(suspension=s)
        if not runs:
            continue
        system = load_system(s)
        systems[s] = system
        batches[s] = make_batch(runs, system, recipe.noise_guard_s)
        inits[s] = initial_modes(system, recipe.initial_state)
    if not batches:
        raise FlightTrainError(f"{dataset.folder}: no runs with suspension {suspension}")
    layout = make_layout(recipe, batches, effects, {s: int(inits[s][1].shape[0]) for s in batches})
    models = {
        s: Model(
            system=systems[s],
            layout=layout,
            suspension=s,
            effects=tuple(effects),
            init_shapes=inits[s][0],
            init_omegas=inits[s][1],
            recipe=recipe,
            recorder_filter=bool(np.any(batches[s].lowpass_hz > 0)),
            coords=pitch_subspace(systems[s]),
        )
        for s in batches
    }
    excluded = set(exclude_runs)
    unknown = excluded - {r.run_id for b in batches.values() for r in b.runs}
    if unknown:
        raise FlightTrainError(f"exclude_runs: no such runs {sorted(unknown)}")
    keep = {s: np.array([r.run_id not in excluded for r in b.runs]) for s, b in batches.items()}
    problem = Problem(
        models=models,
        inputs={s: batch_inputs(b) for s, b in batches.items()},
        y={s: jnp.asarray(b.y) for s, b in batches.items()},
        w={
            s: jnp.asarray(b.mask / b.sigma[:, None] * keep[s][:, None]) for s, b in batches.items()
        },
        layout=layout,
    )
    theta0 = np.zeros(layout.size)
    for i, spec in enumerate(layout.global_specs):
        theta0[i] = spec.to_internal(spec.start)
    _, nus = layout.split(np.arange(layout.size))
    for s, b in batches.items():
        names = layout.nuisance_names[s]
        if "offset_deg" in names:
            j = names.index("offset_deg")
            for r, run in enumerate(b.runs):
                pre = run.t < run.motor_on_s - recipe.noise_guard_s
                theta0[nus[s][r, j]] = float(np.median(run.pitch_deg[pre])) if pre.any() else 0.0
    return batches, layout, problem, theta0


@eqx.filter_jit
def _vg_jit(problem: Problem, theta, engine: str, robust: bool):
    def loss(theta):
        res = problem.residuals(theta, engine)
        prior = 0.5 * jnp.sum(problem.prior_residuals(theta) ** 2)
        if robust:  # Cauchy loss: outliers and a far start do not dominate
            return sum(jnp.sum(jnp.log1p(r**2)) for r in res.values()) + prior
        return 0.5 * sum(jnp.sum(r**2) for r in res.values()) + prior

    return jax.value_and_grad(loss)(theta)


def optax_start(
    problem: Problem,
    theta0,
    recipe: Recipe,
    progress=None,
    stride: int = 4,
    free: np.ndarray | None = None,
):
    """Robust start on the linear engine: optax Adam on a Cauchy loss over every
    ``stride``-th sample, so that a far start (k = 9, f = 1) and outliers do not
    dominate; Levenberg-Marquardt then converges on the full Gaussian likelihood.
    Parameters with ``free`` False stay where they are."""
    sub = _subsample(problem, stride)
    mask = jnp.ones(len(theta0)) if free is None else jnp.asarray(free, dtype=float)
    theta = jnp.asarray(theta0)
    adam = optax.adam(0.05)
    state = adam.init(theta)
    value = jnp.inf
    for i in range(recipe.adam_steps):
        value, grad = _vg_jit(sub, theta, "linear", True)
        updates, state = adam.update(grad * mask, state, theta)
        theta = optax.apply_updates(theta, updates * mask)
        if progress:
            progress("adam", i + 1, recipe.adam_steps)
    # tanh-bounded shifts pushed to saturation would give Levenberg-Marquardt no gradient
    idx = jnp.asarray(problem.layout.shift_indices, dtype=int)
    if idx.size:
        theta = theta.at[idx].set(jnp.clip(theta[idx], -1.5, 1.5))
    return np.asarray(theta), dict(
        adam_steps=recipe.adam_steps, adam_stride=stride, adam_cauchy_loss=float(value)
    )


def _subsample(problem: Problem, stride: int) -> Problem:
    def sub(tree):
        return jax.tree.map(lambda a: a[:, ::stride] if a.ndim == 2 else a, tree)

    inputs = {
        s: eqx.tree_at(lambda r: (r.t, r.dt), ri, (ri.t[:, ::stride], ri.dt * stride))
        for s, ri in problem.inputs.items()
    }
    return Problem(
        models=problem.models,
        inputs=inputs,
        y=sub(problem.y),
        w=sub(problem.w),
        layout=problem.layout,
    )


def levenberg_marquardt(
    problem: Problem,
    theta,
    engine: str,
    recipe: Recipe,
    progress=None,
    jac_fns=None,
    max_iter: int | None = None,
    free: np.ndarray | None = None,
):
    """Levenberg-Marquardt on the weighted residuals, Jacobians by `jax.jacfwd`.

    Converged when the undamped Gauss-Newton step would lower the loss (half the chi^2)
    by less than ``GN_TOL`` = 1e-3: statistically nothing is left to gain, and the
    criterion is immune to the ~1e-4 solver noise of an adaptive ODE solve.
    """
    max_iter = recipe.lm_maxiter if max_iter is None else max_iter
    theta = np.asarray(theta, dtype=float)
    free = np.ones(len(theta), bool) if free is None else np.asarray(free, bool)
    f_idx = np.where(free)[0]
    lam = 1e-3
    if progress:
        progress(f"lm_{engine}", 0, max_iter)
    loss, jtj, jtr, blocks = normal_equations(problem, theta, engine, jac_fns)
    history = [loss]
    converged = False
    it = 0
    predicted = np.inf

    def gn_decrease(jtj, jtr):
        a, b = jtj[np.ix_(f_idx, f_idx)], jtr[f_idx]
        step = np.linalg.lstsq(a, -b, rcond=1e-14)[0]
        return -float(step @ b + 0.5 * step @ a @ step)

    for it in range(1, max_iter + 1):
        predicted = gn_decrease(jtj, jtr)
        if predicted < GN_TOL:
            converged = True
            it -= 1
            break
        a, b = jtj[np.ix_(f_idx, f_idx)], jtr[f_idx]
        diag = np.diag(a).copy()
        diag[diag <= 0] = 1.0
        for _ in range(12):
            step = np.zeros_like(theta)
            step[f_idx] = np.linalg.solve(a + lam * np.diag(diag), -b)
            trial = theta + step
            new_loss = float(problem_loss_jit(problem, jnp.asarray(trial), engine))
            if np.isfinite(new_loss) and new_loss <= loss:
                lam = max(lam / 3, 1e-9)
                break
            lam *= 4
        else:
            break
        theta = trial
        loss, jtj, jtr, blocks = normal_equations(problem, theta, engine, jac_fns)
        history.append(loss)
        if progress:
            progress(f"lm_{engine}", it, max_iter)
    else:
        predicted = gn_decrease(jtj, jtr)
        converged = predicted < GN_TOL
    return (
        theta,
        loss,
        jtj,
        jtr,
        blocks,
        dict(
            lm_iterations=it,
            lm_history=history,
            lm_converged=converged,
            gn_predicted_decrease=predicted,
        ),
    )


GN_TOL = 1e-3


def problem_loss_jit(problem, theta, engine) -> float:
    """`Problem.loss` from the compiled residuals (`residuals_jit`) and the prior, so the
    loss, the predictions and the model P-P share one compilation per engine."""
    res = residuals_jit(problem, jnp.asarray(theta), engine)
    prior = np.asarray(_prior_jit(problem, jnp.asarray(theta)))
    return 0.5 * sum(float(np.sum(np.asarray(r) ** 2)) for r in res.values()) + 0.5 * float(
        np.sum(prior**2)
    )


# ----------------------------------------------------------------------------- nonlinear check


def length_groups(batch: Batch, rel_tol: float = 0.1) -> tuple[tuple[int, ...], ...]:
    """Run indices of ``batch`` grouped by record length (runs within ``rel_tol`` of the
    shortest of their group), each group padded to the largest group's size by repeating
    its first run: a rectangular (groups, G) layout, static under jit. A vmapped
    adaptive solve steps at the pace of its longest member, so runs of about equal
    length are solved together and the groups one after another."""
    lengths = batch.mask.sum(axis=1)
    groups: list[tuple[int, ...]] = []
    start = None
    for i in np.argsort(lengths, kind="stable"):
        if start is None or lengths[i] > (1 + rel_tol) * start:
            groups.append(())
            start = lengths[i]
        groups[-1] += (int(i),)
    size = max(len(g) for g in groups)
    return tuple(g + (g[0],) * (size - len(g)) for g in groups)


@eqx.filter_jit
def nonlinear_residuals(problem: Problem, theta, groups: dict[str, tuple]):
    """Weighted residuals (R, N) per suspension from the nonlinear (diffrax) solve, the
    runs of each length group (`length_groups`, static) vmapped together, groups in
    sequence (`jax.lax.map`): one compiled program, forward only (no tangents)."""
    g, nus = problem.layout.split(theta)
    out = {}
    for s in problem.layout.suspensions:
        model, idx = problem.models[s], np.asarray(groups[s])
        first = np.array([int(np.argmax(idx.reshape(-1) == r)) for r in range(idx.max() + 1)])

        def group(ix, model=model, s=s):
            run = jax.tree.map(lambda a: a[ix], problem.inputs[s])
            return jax.vmap(lambda nu, r: model.predict(g, nu, r, "diffrax"))(nus[s][ix], run)

        pred = jax.lax.map(group, jnp.asarray(idx))
        pred = pred.reshape(-1, pred.shape[-1])[jnp.asarray(first)]
        out[s] = (pred - problem.y[s]) * problem.w[s]
    return out


@dataclasses.dataclass(frozen=True)
class NonlinearCheck:
    """The nonlinear solve at the exact-linear optimum, per suspension.

    ``max_abs_diff_deg`` / ``rms_diff_deg``: nonlinear minus linear model pitch over the
    fitted samples; ``rms_diff_over_noise``: that rms over the runs' median noise rms;
    ``first_step_over_stderr``: the largest shift of a free global parameter, in its
    (white) standard errors, that the nonlinear residuals ask of the linear optimum
    (one Gauss-Newton step); ``corrections``: Gauss-Newton steps applied (only while the
    predicted loss decrease is at least ``GN_TOL``, the fit's convergence criterion).
    """

    max_abs_diff_deg: dict[str, float]
    rms_diff_deg: dict[str, float]
    rms_diff_over_noise: dict[str, float]
    first_step_over_stderr: float
    corrections: int
    jacobian: str = (
        "exact-linear engine (differs from the nonlinear one at the size of the pitch "
        "difference above)"
    )

    def __check_init__(self):
        if self.corrections < 0:
            raise ValueError("corrections must be >= 0")


def _model_difference(problem: Problem, r_lin: dict, r_nl: dict) -> dict[str, np.ndarray]:
    """Nonlinear minus linear model pitch (deg) per suspension, (R, N), zero where the
    weight is zero (padding, excluded runs)."""
    out = {}
    for s in r_lin:
        w = np.asarray(problem.w[s])
        out[s] = np.where(w > 0, (r_nl[s] - r_lin[s]) / np.where(w > 0, w, 1.0), 0.0)
    return out


def _gn_step(jtj, jtr, f_idx):
    """Undamped Gauss-Newton step on the free parameters and its predicted decrease."""
    a, b = jtj[np.ix_(f_idx, f_idx)], jtr[f_idx]
    step = np.linalg.lstsq(a, -b, rcond=1e-14)[0]
    return step, -float(step @ b + 0.5 * step @ a @ step)


def diffrax_final_check(
    problem: Problem,
    theta,
    groups: dict[str, tuple],
    sigma: dict[str, np.ndarray],
    free: np.ndarray,
    progress=None,
    max_iter: int = 4,
    linear: tuple | None = None,
):
    """The nonlinear solve as the final check of an exact-linear optimum ``theta``.

    Residuals from the diffrax solve, Jacobian from the exact-linear engine (at these
    amplitudes the two models differ by ~1e-5 deg, three orders below the IMU noise; the
    difference is measured and reported): Gauss-Newton corrections are applied only
    while the predicted decrease of the nonlinear loss is at least ``GN_TOL``, the
    convergence criterion of `levenberg_marquardt`; none at all when the nonlinear
    residuals leave the linear optimum where it is. ``linear``: `normal_equations` on
    the exact-linear engine at ``theta`` when the caller has them (the last pass of
    `levenberg_marquardt`), so that they are not evaluated twice.

    **Returns:** ``(theta, loss, jtj, jtr, blocks, info, check)`` like
    `levenberg_marquardt`, ``blocks`` holding the nonlinear residuals and the linear
    Jacobians, ``check`` a `NonlinearCheck`.
    """
    f_idx = np.where(np.asarray(free, bool))[0]
    ng = problem.layout.n_global
    theta = np.asarray(theta, dtype=float)
    history, first_shift, it, converged = [], None, 0, False
    state = None
    for it in range(max_iter + 1):
        if progress:
            progress("diffrax_check", it, max_iter)
        if it == 0 and linear is not None:
            loss_lin, jtj, jtr_lin, blocks_lin = linear
        else:
            loss_lin, jtj, jtr_lin, blocks_lin = normal_equations(problem, theta, "linear")
        r_lin = {s: r for s, (r, _) in blocks_lin.items()}
        r_nl = {s: np.asarray(r) for s, r in
                nonlinear_residuals(problem, jnp.asarray(theta), groups).items()}
        if not all(np.all(np.isfinite(r)) for r in r_nl.values()):
            raise FlightTrainError("the diffrax check of the fit: the nonlinear solve failed "
                                   "(non-finite pitch); try tighter tolerances or --engine linear")
        jtr = jtr_lin + _jt_vector(problem.layout, blocks_lin,
                                   {s: r_nl[s] - r_lin[s] for s in r_nl})
        loss = loss_lin + 0.5 * sum(float(np.sum(r_nl[s] ** 2 - r_lin[s] ** 2)) for s in r_nl)
        if state is not None and loss > state[1]:  # a correction that does not help: undo
            theta, loss, jtj, jtr, blocks, r_lin, r_nl = state
            it -= 1
            break
        history.append(loss)
        step, predicted = _gn_step(jtj, jtr, f_idx)
        blocks = {s: (r_nl[s], blocks_lin[s][1]) for s in r_nl}
        state = (theta, loss, jtj, jtr, blocks, r_lin, r_nl)
        if first_shift is None:
            inv = np.linalg.pinv(jtj[np.ix_(f_idx, f_idx)], rcond=1e-13, hermitian=True)
            se = np.sqrt(np.maximum(np.diag(inv), 1e-300))
            glob = f_idx < ng
            first_shift = float(np.max(np.abs(step[glob]) / se[glob])) if glob.any() else 0.0
        if predicted < GN_TOL:
            converged = True
            break
        if it == max_iter:
            break
        full = np.zeros_like(theta)
        full[f_idx] = step
        theta = theta + full
    theta, loss, jtj, jtr, blocks, r_lin, r_nl = state
    diff = _model_difference(problem, r_lin, r_nl)
    check = NonlinearCheck(
        max_abs_diff_deg={s: float(np.max(np.abs(d))) for s, d in diff.items()},
        rms_diff_deg={s: _rms_valid(d, problem.w[s]) for s, d in diff.items()},
        rms_diff_over_noise={
            s: _rms_valid(d, problem.w[s]) / float(np.median(sigma[s])) for s, d in diff.items()
        },
        first_step_over_stderr=first_shift,
        corrections=it,
    )
    info = dict(
        lm_iterations=it,
        lm_history=history,
        lm_converged=converged,
        gn_predicted_decrease=predicted,
        final_stage="diffrax check at the exact-linear optimum (Jacobian: exact-linear engine)",
    )
    return theta, loss, jtj, jtr, blocks, info, check


def _rms_valid(d: np.ndarray, w) -> float:
    sel = np.asarray(w) > 0
    return float(np.sqrt(np.mean(d[sel] ** 2))) if sel.any() else 0.0


def _jt_vector(layout: Layout, blocks: dict, vectors: dict) -> np.ndarray:
    """``J^T v`` from the per-run Jacobian blocks of `normal_equations` (globals, then each
    run's own nuisance block), ``v`` per suspension (R, N)."""
    ng = layout.n_global
    out = np.zeros(layout.size)
    for s, sl in layout.slices().items():
        j, v = blocks[s][1], vectors[s]
        p = layout.n_nuisance(s)
        for i in range(layout.n_runs[s]):
            jv = j[i].T @ v[i]
            out[:ng] += jv[:ng]
            out[sl.start + i * p : sl.start + (i + 1) * p] += jv[ng:]
    return out


def fit(
    dataset: Dataset,
    recipe: Recipe | None = None,
    suspension: str = "all",
    effects: Sequence = (),
    engine: str | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    theta0: np.ndarray | None = None,
    fixed: dict[str, float] | None = None,
    exclude_runs: Sequence[str] = (),
    robust_start: bool | None = None,
) -> FitResult:
    """Calibrate ``k`` and the torque factor (and any effects' parameters) on ``dataset``.

    **Arguments:** `recipe` (default: per-suspension k and factor from k = 9, f = 1),
    `suspension` ``quad``/``single``/``all``, `effects` model extensions,
    `engine` of the final stage (``diffrax`` by default: `diffrax_final_check` after the
    exact-linear fit; ``linear``),
    `progress(stage, i, n)` callback, `theta0` a warm start (internal vector, e.g. a
    previous result's ``theta``), `fixed` global parameters held at given values
    (external units; profile likelihoods, held-out scoring), `exclude_runs` runs left
    out of the loss (their nuisance parameters are held too), `robust_start` run the
    optax stage (default: when no warm start is given).
    """
    t_start = time.perf_counter()
    recipe = recipe or default_recipe()
    engine = engine or recipe.engine
    if engine not in ("diffrax", "linear"):
        raise FlightTrainError(f"engine must be 'diffrax' or 'linear', got {engine!r}")
    needs_ode = any(e.has_force for e in effects)
    if needs_ode and engine == "linear" and not all(e.linear_force for e in effects if e.has_force):
        engine = "diffrax"
    batches, layout, problem, start = prepare(dataset, recipe, suspension, effects, exclude_runs)
    messages = []
    theta = start if theta0 is None else np.array(theta0, dtype=float)
    if len(theta) != layout.size:
        raise FlightTrainError(f"theta0 has {len(theta)} entries, the layout needs {layout.size}")
    free = np.ones(layout.size, bool)
    for name, value in (fixed or {}).items():
        if name not in layout.global_names:
            raise FlightTrainError(
                f"fixed: unknown parameter {name!r}; known {layout.global_names}"
            )
        i = layout.global_names.index(name)
        theta[i] = layout.global_specs[i].to_internal(value)
        free[i] = False
    _, nus = layout.split(np.arange(layout.size))
    for s_, b in batches.items():
        for r, run in enumerate(b.runs):
            if run.run_id in set(exclude_runs):
                free[nus[s_][r]] = False
    info = dict(adam_steps=0)
    if (theta0 is None if robust_start is None else robust_start) and not needs_ode:
        theta, info = optax_start(problem, theta, recipe, progress, free=free)
    if engine == "diffrax" and not needs_ode:
        # converge on the exact-linear engine first (fast), then on the nonlinear solve
        theta, *lin_ne, lin_info = levenberg_marquardt(
            problem, theta, "linear", recipe, progress, free=free
        )
        info.update({f"linear_{k}": v for k, v in lin_info.items()})
    check = None
    if engine == "diffrax" and not needs_ode:  # the nonlinear solve as the final check
        groups = {s: length_groups(b) for s, b in batches.items()}
        sigma = {s: b.sigma for s, b in batches.items()}
        theta, loss, jtj, jtr, blocks, lm_info, check = diffrax_final_check(
            problem, theta, groups, sigma, free, progress, linear=tuple(lin_ne)
        )
    else:
        theta, loss, jtj, jtr, blocks, lm_info = levenberg_marquardt(
            problem, theta, engine, recipe, progress, free=free
        )
    info.update(lm_info)
    result = summarise(
        problem,
        batches,
        layout,
        recipe,
        theta,
        loss,
        jtj,
        jtr,
        blocks,
        engine,
        info,
        messages,
        effects,
        free=free,
        excluded=tuple(exclude_runs),
    )
    result.nonlinear_check = check
    result._final_residuals = (
        engine, problem, np.array(theta), {s: r for s, (r, _) in blocks.items()}
    )
    result.wall_s = time.perf_counter() - t_start
    return result


def summarise(
    problem,
    batches,
    layout,
    recipe,
    theta,
    loss,
    jtj,
    jtr,
    blocks,
    engine,
    info,
    messages,
    effects=(),
    free=None,
    excluded=(),
) -> FitResult:
    """Parameters with Gauss-Newton and HAC errors, identifiability, per-run numbers.

    Held (not free) parameters get zero variance and are left out of identifiability.
    """
    all_names = list(layout.global_names)
    for s in layout.suspensions:
        for r in batches[s].runs:
            all_names += [f"{r.run_id}.{n}" for n in layout.nuisance_names[s]]
    free = np.ones(layout.size, bool) if free is None else np.asarray(free, bool)
    f_idx = np.where(free)[0]
    names = [all_names[i] for i in f_idx]
    sub = jtj[np.ix_(f_idx, f_idx)]
    scale = np.sqrt(np.maximum(np.diag(sub), 1e-300))
    scaled = sub / np.outer(scale, scale)
    evals, evecs = np.linalg.eigh(scaled)
    flat = evals < 1e-10 * max(evals.max(), 1e-300)
    jtj_inv = np.zeros_like(jtj)
    jtj_inv[np.ix_(f_idx, f_idx)] = np.linalg.pinv(sub, rcond=1e-13, hermitian=True)
    # residual autocorrelation and the HAC bandwidth per suspension
    acf, lags = {}, {}
    for s in layout.suspensions:
        r, _ = blocks[s]
        mask = batches[s].mask
        per_run = [
            _acf(r[i][mask[i]], 200)
            for i in range(len(mask))
            if batches[s].runs[i].run_id not in set(excluded)
        ] or [np.zeros(201)]
        mean = np.mean(per_run, axis=0)
        acf[s] = dict(
            lag_s=[float(k * np.median(batches[s].dt)) for k in (1, 10, 50, 100, 200)],
            acf=[float(mean[k]) for k in (1, 10, 50, 100, 200)],
        )
        n_valid = [
            int(mask[i].sum())
            for i in range(len(mask))
            if batches[s].runs[i].run_id not in set(excluded)
        ] or [1]
        lags[s] = andrews_bandwidth(mean[1], int(np.median(n_valid)))
    cov_hac = hac_covariance(blocks, layout, jtj_inv, lags)
    gn_se = np.sqrt(np.maximum(np.diag(jtj_inv), 0))
    hac_se = np.sqrt(np.maximum(np.diag(cov_hac), 0))
    params = {}
    ng = layout.n_global
    for i, spec in enumerate(layout.global_specs):
        val = float(spec.to_external(theta[i]))
        d = float(spec.d_external(theta[i]))
        frac = float(jax.nn.sigmoid(theta[i]))
        params[spec.name] = dict(
            value=val,
            stderr=abs(d) * float(hac_se[i]),
            stderr_white=abs(d) * float(gn_se[i]),
            lower=spec.lower,
            upper=spec.upper,
            unit=spec.unit,
            at_bound=bool(free[i] and (frac < 1e-3 or frac > 1 - 1e-3)),
            fixed=not bool(free[i]),
        )
    sd = np.sqrt(np.maximum(np.diag(jtj_inv), 1e-300))
    corr_all = jtj_inv / np.outer(sd, sd)
    correlation = {
        all_names[i]: {all_names[j]: float(corr_all[i, j]) for j in range(ng)} for i in range(ng)
    }
    corr_full = corr_all[np.ix_(f_idx, f_idx)]
    n_glob_free = int(np.sum(free[:ng]))
    # identifiability (free parameters only)
    col_norm = np.sqrt(np.maximum(np.diag(sub), 0))
    no_effect = [names[i] for i in range(len(names)) if col_norm[i] <= 1e-9 * col_norm.max()]
    high_corr = []
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            glob = i < n_glob_free or j < n_glob_free
            if (glob or _same_run(names[i], names[j])) and abs(corr_full[i, j]) > 0.95:
                high_corr.append(dict(a=names[i], b=names[j], correlation=float(corr_full[i, j])))
    flat_dirs = [_describe_direction(evecs[:, k], names) for k in np.where(flat)[0]]
    stuck = [n for n, p in params.items() if p["at_bound"]]
    for i in range(ng, len(all_names)):
        if free[i] and (
            all_names[i].endswith("shift_on_s") or all_names[i].endswith("shift_off_s")
        ):
            if abs(np.tanh(theta[i])) > 0.99:
                stuck.append(all_names[i])
    ident = dict(
        no_effect=no_effect,
        flat_directions=flat_dirs,
        correlated_pairs=high_corr,
        at_bound=stuck,
        min_scaled_hessian_eigenvalue=float(evals.min()),
        hac_lag_samples=lags,
    )
    # per-run numbers
    runs = []
    _, nus = layout.split(theta)
    for s in layout.suspensions:
        r, _ = blocks[s]
        b = batches[s]
        for i, run in enumerate(b.runs):
            if run.run_id in set(excluded):
                continue
            m = b.mask[i]
            rr = r[i][m]
            nu = {n: float(v) for n, v in zip(layout.nuisance_names[s], nus[s][i])}
            for key in ("shift_on_s", "shift_off_s"):
                if key in nu:
                    nu[key] = float(recipe.shift_bound_s * np.tanh(nu[key]))
            runs.append(
                dict(
                    run_id=run.run_id,
                    suspension=s,
                    rpm=float(run.advertised_rpm),
                    trial=run.trial,
                    noise_deg=float(b.sigma[i]),
                    residual_rms_deg=float(np.sqrt(np.mean((rr * b.sigma[i]) ** 2))),
                    chi2_per_sample=float(np.mean(rr**2)),
                    n_samples=int(m.sum()),
                    nuisance=nu,
                    lag1_autocorrelation=float(_acf(rr, 1)[1]),
                )
            )
    grad_norm = float(np.linalg.norm(jtr))
    at_bound = [n for n, p in params.items() if p["at_bound"]]
    if at_bound:
        messages.append(
            f"{', '.join(at_bound)} ended at a bound: not identified by the data "
            "(identified: false); a standard error at a bound is not an uncertainty"
        )
    converged = bool(info.get("lm_converged", False))
    if not converged:
        messages.append(
            f"Levenberg-Marquardt stopped after {info.get('lm_iterations')} iterations with a "
            f"Gauss-Newton predicted decrease of {info.get('gn_predicted_decrease'):.3g} "
            f"(> {GN_TOL:g}); |gradient| {grad_norm:.3g}"
        )
    return FitResult(
        recipe=recipe,
        layout=layout,
        theta=np.asarray(theta),
        loss=float(loss),
        grad_norm=grad_norm,
        converged=converged,
        iterations=info,
        cov_internal=jtj_inv,
        cov_internal_hac=cov_hac,
        parameters=params,
        correlation=correlation,
        identifiability=ident,
        runs=runs,
        residual_acf=acf,
        engine=engine,
        wall_s=0.0,
        messages=messages,
        problem=problem,
        batches=batches,
        effects=tuple(effects),
        free=free,
        excluded=tuple(excluded),
    )


def _same_run(a: str, b: str) -> bool:
    return "." in a and "." in b and a.split(".")[0] == b.split(".")[0]


def versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {}
    for pkg in ("flighttrain", "jax", "jaxlib", "diffrax", "equinox", "optax", "numpy"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:  # pragma: no cover
            out[pkg] = "unknown"
    return out


def calibration_dict(result: FitResult, dataset: Dataset) -> dict[str, Any]:
    """The content of ``calibration.json``."""
    return dict(
        parameters={
            n: dict(
                value=p["value"],
                stderr=p["stderr"],
                stderr_white=p["stderr_white"],
                unit=p["unit"],
                bounds=[p["lower"], p["upper"]],
                at_bound=p["at_bound"],
                identified=not p["at_bound"],
            )
            for n, p in result.parameters.items()
        },
        correlation=result.correlation,
        covariance=dict(
            zip(
                ("names", "matrix"),
                (lambda n, c: (n, c.tolist()))(*result.global_covariance(hac=True)),
            )
        ),
        stderr_method="Newey-West (HAC) sandwich on the Gauss-Newton Hessian, Bartlett weights, "
        "bandwidth by Andrews' (1991) AR(1) plug-in rule on the residuals' lag-1 "
        "autocorrelation; "
        "stderr_white assumes white noise",
        runs=result.runs,
        residual_autocorrelation=result.residual_acf,
        identifiability=result.identifiability,
        convergence=dict(
            converged=result.converged,
            identified=not any(p["at_bound"] for p in result.parameters.values()),
            loss=result.loss,
            gradient_norm_internal=result.grad_norm,
            engine=result.engine,
            **{k: v for k, v in result.iterations.items()},
        ),
        nonlinear_check=(
            None if result.nonlinear_check is None
            else dataclasses.asdict(result.nonlinear_check)
        ),
        recipe=dict(
            name=result.recipe.name,
            source=result.recipe.source,
            share=result.recipe.share,
            initial_state=result.recipe.initial_state,
            motor_shift=list(result.recipe.motor_shift),
            shift_bound_s=result.recipe.shift_bound_s,
            shift_sd_s=shift_sd(result.recipe),
        ),
        effects=[e.name for e in result.effects],
        data=dict(
            folder=str(Path(dataset.folder).resolve()),
            sha256=dataset.fingerprint(),
            n_runs=len(result.runs),
        ),
        messages=[*dataset.messages, *result.messages],
        versions=versions(),
        wall_time_s=result.wall_s,
        internal_theta=[float(x) for x in result.theta],
        layout=dict(
            global_names=list(result.layout.global_names),
            nuisance_names={s: list(v) for s, v in result.layout.nuisance_names.items()},
            run_ids={
                s: [r.run_id for r in result.batches[s].runs] for s in result.layout.suspensions
            },
        ),
    )


# ----------------------------------------------------------------------------- P-P tables


def measured_table(path: str | Path | None = None):
    """The thesis's measured P-P table (Tables 4.6 and 4.8): rows of
    ``suspension, advertised_rpm, load_rpm, peak, sim_deg, measured_deg, measured_err_deg``."""
    from importlib import resources

    import pandas as pd

    if path is None:
        path = Path(str(resources.files("flighttrain") / "data" / "measured_pp.csv"))
    path = Path(path)
    try:
        table = pd.read_csv(path, comment="#")
    except (OSError, ValueError) as exc:
        raise FlightTrainError(f"{path}: cannot read the P-P table ({exc})") from None
    need = {"suspension", "advertised_rpm", "peak", "measured_deg", "measured_err_deg"}
    missing = need - set(table.columns)
    if missing:
        raise FlightTrainError(f"{path}: P-P table lacks columns {sorted(missing)}")
    if not set(table["peak"]) <= {"start", "stop"}:
        raise FlightTrainError(f"{path}: column peak must hold 'start' or 'stop'")
    return table


def masked_window_pp(t, y, mask, t0, length):
    sel = mask & (t >= t0) & (t <= t0 + length)
    if not np.any(sel):
        return np.nan
    return float(np.max(y[sel]) - np.min(y[sel]))


def model_pp(
    result: FitResult, theta=None, engine: str = "linear", recorded: bool = False
) -> list[dict]:
    """Noise-free model P-P (deg) of every run: the predicted recording (with the
    recorder filter) over one damped dominant period after the recorded motor-on
    (start) and motor-off (stop). ``recorded``: the same windows on the folder's own
    recorded traces instead (measured P-P, noise included)."""
    from .linear import dominant_pitch_period

    theta = result.theta if theta is None else theta
    res = None if recorded else residuals_jit(result.problem, jnp.asarray(theta), engine)
    rows = []
    g, _ = result.layout.split(np.asarray(theta))
    ext = {
        spec.name: float(spec.to_external(g[i]))
        for i, spec in enumerate(result.layout.global_specs)
    }
    for s in result.layout.suspensions:
        b = result.batches[s]
        w = np.asarray(result.problem.w[s])
        pred = b.y if recorded else np.asarray(res[s]) / np.where(w > 0, w, np.inf) + b.y
        k = ext[result.layout.physical_name("rayleigh_k", s)]
        period = float(dominant_pitch_period(result.problem.models[s].system.replace(rayleigh_k=k)))
        for i, run in enumerate(b.runs):
            rows.append(
                dict(
                    run_id=run.run_id,
                    suspension=s,
                    rpm=float(run.advertised_rpm),
                    start=masked_window_pp(b.t[i], pred[i], b.mask[i], run.motor_on_s, period),
                    stop=masked_window_pp(b.t[i], pred[i], b.mask[i], run.motor_off_s, period),
                )
            )
    return rows


def uncalibrated_theta(result: FitResult, k: float = 9.0, factor: float = 1.0) -> np.ndarray:
    """The thesis's starting model (k = 9, factor 1) with the fitted offsets, no initial
    motion and no motor-time shifts: the reference the calibration must beat."""
    theta = np.array(result.theta, dtype=float)
    for i, spec in enumerate(result.layout.global_specs):
        if spec.name.startswith("rayleigh_k"):
            theta[i] = spec.to_internal(k)
        elif spec.name.startswith("torque_factor"):
            theta[i] = spec.to_internal(factor)
        else:
            theta[i] = spec.to_internal(spec.start)
    _, nus = result.layout.split(np.arange(result.layout.size))
    for s in result.layout.suspensions:
        for j, name in enumerate(result.layout.nuisance_names[s]):
            if name != "offset_deg":
                theta[nus[s][:, j]] = 0.0
    return theta


def pp_comparison(result: FitResult, table=None) -> list[dict]:
    """The published thesis table's P-P (``measured_deg``: Tables 4.6/4.8, the thesis's
    rig, not this folder) against the uncalibrated and the calibrated model and the P-P
    measured in the fitted folder's own traces (``folder_measured_deg``, mean over its
    runs), per suspension, rpm and peak, for the rows of ``table`` that have runs."""
    table = measured_table() if table is None else table
    cal = model_pp(result)
    unc = model_pp(result, uncalibrated_theta(result))
    rec = model_pp(result, recorded=True)
    out = []
    for _, row in table.iterrows():
        sel = [
            i
            for i, r in enumerate(cal)
            if r["suspension"] == row["suspension"]
            and abs(r["rpm"] - float(row["advertised_rpm"])) < 1e-9
        ]
        if not sel:
            continue
        peak = row["peak"]
        c = float(np.mean([cal[i][peak] for i in sel]))
        u = float(np.mean([unc[i][peak] for i in sel]))
        folder = float(np.nanmean([rec[i][peak] for i in sel]))
        err = float(row["measured_err_deg"])
        out.append(
            dict(
                suspension=row["suspension"],
                rpm=float(row["advertised_rpm"]),
                peak=peak,
                measured_deg=float(row["measured_deg"]),
                measured_err_deg=err,
                table_label="published thesis table",
                folder_measured_deg=folder,
                uncalibrated_deg=u,
                calibrated_deg=c,
                n_runs=len(sel),
                uncalibrated_z=(u - float(row["measured_deg"])) / err,
                calibrated_z=(c - float(row["measured_deg"])) / err,
            )
        )
    return out


def fit_pp_table(table, recipe: Recipe | None = None, rayleigh_k: float | None = None) -> dict:
    """Summary mode: fit the torque factor to a published P-P table instead of traces.

    P-P of the noise-free exact model from rest at the rows' motors (Table 4.3 times),
    which is proportional to the torque factor, so weighted least squares is closed
    form: ``f = sum(p m / e^2) / sum(p^2 / e^2)``, ``stderr = 1/sqrt(sum(p^2 / e^2))``
    with ``p`` the P-P at factor 1, ``m`` measured, ``e`` its error. Stop peaks depend
    on the phase of the motion at motor-off: state that when quoting the result.
    """
    from .linear import linear_trajectory
    from .torque import smallscale_scenario
    from .trajectory import start_stop_pp_deg

    recipe = recipe or default_recipe()
    k = recipe.specs["rayleigh_k"].start if rayleigh_k is None else rayleigh_k
    rows = []
    pp_of = eqx.filter_jit(
        lambda system, sc: start_stop_pp_deg(
            linear_trajectory(system, sc, jnp.linspace(0.0, sc.t_end, 64))
        )
    )
    for _, row in table.iterrows():
        susp, rpm = row["suspension"], int(round(float(row["advertised_rpm"])))
        if susp not in SUSPENSIONS or rpm not in SMALLSCALE_MOTORS:
            raise FlightTrainError(
                f"P-P table row {susp}/{row['advertised_rpm']}: summary mode knows the rig's "
                "quad/single suspensions and 4/10/20 rpm motors only"
            )
        system = load_system(susp).replace(rayleigh_k=k)
        sc = smallscale_scenario(rpm, after_off_s=30.0)
        start, stop = pp_of(system, sc)
        unit = float(start[0] if row["peak"] == "start" else stop[0])
        rows.append(
            dict(
                suspension=susp,
                rpm=rpm,
                peak=row["peak"],
                unit_pp_deg=unit,
                measured_deg=float(row["measured_deg"]),
                measured_err_deg=float(row["measured_err_deg"]),
            )
        )
    groups = (
        {"all": rows}
        if recipe.share["torque_factor"] == "shared"
        else {s: [r for r in rows if r["suspension"] == s] for s in SUSPENSIONS}
    )
    params = {}
    for key, grp in groups.items():
        if not grp:
            continue
        p = np.array([r["unit_pp_deg"] for r in grp])
        m = np.array([r["measured_deg"] for r in grp])
        e = np.array([r["measured_err_deg"] for r in grp])
        f = float(np.sum(p * m / e**2) / np.sum(p**2 / e**2))
        se = float(1 / np.sqrt(np.sum(p**2 / e**2)))
        chi2 = float(np.sum(((f * p - m) / e) ** 2))
        name = "torque_factor" if key == "all" else f"torque_factor_{key}"
        params[name] = dict(
            value=f,
            stderr=se,
            stderr_scaled=se * max(1.0, np.sqrt(chi2 / max(len(grp) - 1, 1))),
            chi2=chi2,
            dof=len(grp) - 1,
        )
        for r in grp:
            r["fitted_deg"] = f * r["unit_pp_deg"]
    return dict(
        parameters=params,
        rayleigh_k_fixed=k,
        rows=rows,
        caveat="P-P values only: stop peaks depend on the phase of the residual swing at "
        "motor-off and the start/stop asymmetry is not in a rigid model with "
        "zero initial motion; the factor absorbs every unmodelled loss",
    )
