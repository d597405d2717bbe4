r"""Parameter sweeps: any system or scenario parameter, grids of several, vmapped and sharded.

A sweep evaluates `response_metrics` (start and stop P-P pitch, max |pitch|, |roll|,
|yaw|, settle time) at every point of a grid. Points are evaluated with `jax.vmap` in
fixed-size batches, and each batch is split over all visible jax devices with
`jax.shard_map` on a one-axis `jax.sharding.Mesh`: every device runs the same vmapped
function on its slice, so the result does not depend on the number of devices (tested
with ``XLA_FLAGS=--xla_force_host_platform_device_count=2``). Padding a batch repeats its
last point; one compilation serves every batch.

Engine: the exact linear response (`flighttrain.linear.linear_trajectory`, closed
form); for the flight trains here its P-P agrees with the nonlinear solve to ~1e-3
relative (`flighttrain.uncertainty.nonlinear_check` verifies it in each report run).

**Parameters** (``NAME=START:STOP:N`` or ``NAME=v1,v2,...``; SI units):

- system: ``rayleigh_k``, ``payload_mass``, ``g``, ``inertia_com[i,j]`` (kept
  symmetric), ``com_offset[i]``, ``arm_lengths[i]``, ``point_masses[i]``;
- scenario: ``t_on``, ``accel_s``, ``constant_s``, ``decel_s``, ``accel_torque[i]``,
  ``constant_torque[i]`` (body axes: 0 roll, 1 pitch, 2 yaw; N m), ``torque_scale``
  (all torques times this), ``free_s`` (free motion after the move);
- telescope (thesis section 5.1, `telescope_move`): ``telescope_mass`` (kg),
  ``telescope_speed_deg_s`` (motor speed before the 1:100 gear, deg/s),
  ``telescope_travel_deg`` (total rotation, deg). The telescope torque then follows
  from its inertia by Euler's equation (thesis eq. 3.10), and the payload's mass and
  pitch inertia change with the telescope's mass.
"""

from __future__ import annotations

import dataclasses
import functools
import re
from collections.abc import Callable, Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from .drive import (  # noqa: F401  (the telescope names are re-exported here)
    ACCEL_REF_S,
    GEAR_RATIO,
    SPB2_ACCEL_S,
    SPB2_ACCEL_TRIPLE,
    SPB2_CONSTANT_TRIPLE,
    SPB2_SCENARIOS,
    TELESCOPE_MASS_KG,
    TELESCOPE_REF_SPEED_DEG_S,
    TELESCOPE_TRAVEL_DEG,
    Input,
    Scenario,
    telescope_check,
    telescope_inertia_column,
    telescope_move,
    triple_to_body,
)
from .errors import FlightTrainError
from .linear import dominant_pitch_period, linearise, modal_decomposition
from .metrics import N_WINDOW, envelope_settle_time_s, parabola_peak, relative_threshold
from .metrics import refined_pp as window_pp
from .solve.closed_form import (
    exp_phi,
    linear_pitch,
    linear_response,
    linear_trajectory,
    real_outputs,
    segment_starts,
)
from .systems import FlightTrain
from .trajectory import start_stop_pp_deg

DEFAULT_SETTLE_DEG = 0.01  # a tenth of the 0.1 deg pointing requirement
SETTLE_FRACTION = 0.1  # settle_time_s: until |pitch| stays below 10% of its maximum
BURST_S = 20.0  # |pitch| is sampled this long after the first motor-on and last motor-off
N_BURST = 801  # samples per burst (0.025 s apart: < 0.2% low on a 1.2 s peak)
#: what `response_metrics` adds with ``settle_parts``
SETTLE_PARTS = ("settle_amp_deg", "settle_rate_per_s", "settle_decel_s", "after_off_deg")
METRICS = (
    "start_pp_deg",
    "stop_pp_deg",
    "max_abs_pitch_deg",
    "max_abs_roll_deg",
    "max_abs_yaw_deg",
    "settle_time_s",
    "settle_time_abs_s",
)


# ----------------------------------------------------------------------------- metrics


def response_metrics(
    system: FlightTrain,
    scenario: Scenario,
    *,
    mode: str = "exact",
    settle_threshold_deg: float = DEFAULT_SETTLE_DEG,
    burst_s: float = BURST_S,
    n_burst: int = N_BURST,
    angles: bool = True,
    phase_envelope: bool = False,
    n_phase: int | None = None,
    settle_parts: bool = False,
) -> dict[str, jax.Array]:
    r"""Metrics of one run from the exact linear response (pure; vmap and jit it).

    With ``phase_envelope``, also the metrics of `stop_phase_envelope` (the stop P-P and
    max |pitch| maximised over the phase of the residual swing at motor-off). With
    ``settle_parts``, also what the settle times are computed from (`SETTLE_PARTS`: the
    modal envelope's amplitudes (deg) and rates (1/s), the deceleration's length (s) and
    the largest |pitch| after motor-off (deg)), so that a caller can evaluate them at
    other thresholds or torque scales (`flighttrain.uncertainty.propagate_draws`).

    - ``start_pp_deg``/``stop_pp_deg``: P-P payload pitch over one damped dominant pitch
      period after the first motor-on / last motor-off (`start_stop_pp_deg`).
    - ``max_abs_pitch_deg``: the largest |pitch| sampled over ``burst_s`` after the
      first motor-on and the last motor-off (and in the P-P windows); for SPB2 it falls
      within 10 s of the event for every k from 3 to 800 N m s (checked over 300 s).
      ``max_abs_roll_deg``/``max_abs_yaw_deg`` likewise when ``angles``.
    - ``settle_time_s``: time after the last motor-off until |pitch| can no longer
      exceed 10% of its maximum (`SETTLE_FRACTION`); ``settle_time_abs_s`` the same
      for ``settle_threshold_deg``. After the move the response is free decay,
      $\theta(\tau) = \mathrm{Re}\sum_i c_i z_i e^{\lambda_i\tau}$, bounded by the modal
      envelope $E(\tau) = \sum_i |c_i z_i| e^{\mathrm{Re}\lambda_i \tau}$; the settle
      time is where $E$ falls to the threshold (bisection; zero when |pitch| stays
      below it after motor-off). Conservative: the pitch itself is below $E$.
    """
    window_s = dominant_pitch_period(system, mode)
    frac = jnp.linspace(0.0, 1.0, n_burst)
    t_end_move = scenario.edges()[-2]
    ts = jnp.concatenate(
        [
            jnp.minimum(scenario.t_on[0] + burst_s * frac, scenario.t_end),
            jnp.minimum(scenario.motor_off[-1] + burst_s * frac, scenario.t_end),
        ]
    )
    traj = linear_trajectory(system, scenario, t_end_move[None], mode=mode, window_s=window_s)
    start, stop = start_stop_pp_deg(traj)
    lin = linearise(system, mode)
    pitch, out = _burst(system, scenario, ts, mode, lin, angles)
    win = jnp.rad2deg(traj.window_pitch)
    max_pitch = jnp.maximum(jnp.max(jnp.abs(pitch)), jnp.max(jnp.abs(win)))
    # settle times from the modal state at the end of the last deceleration
    lam, vecs, vecs_inv, _ = modal_decomposition(lin)
    z_f = vecs_inv @ jnp.concatenate([traj.q[0], traj.qdot[0]]).astype(vecs.dtype)
    amp = jnp.rad2deg(jnp.abs(vecs[system.pitch_index] * z_f))
    rate = jnp.minimum(jnp.real(lam), 0.0)
    decel_s = t_end_move - scenario.motor_off[-1]
    after_off = jnp.max(jnp.abs(pitch[n_burst:]))

    def settle(thr):
        return envelope_settle_time_s(amp, rate, thr, decel_s, after_off > thr)

    if phase_envelope:
        env = stop_phase_envelope(
            system, scenario, mode=mode, n_phase=n_phase or N_PHASE, window_s=window_s, lin=lin
        )
        out.update(
            stop_pp_envelope_deg=env["stop_pp_envelope_deg"],
            max_abs_pitch_envelope_deg=jnp.maximum(max_pitch, env["max_abs_pitch_envelope_deg"]),
            phase_period_s=env["phase_period_s"],
        )
    if settle_parts:
        out.update(settle_amp_deg=amp, settle_rate_per_s=rate, settle_decel_s=decel_s,
                   after_off_deg=after_off)
    return dict(
        start_pp_deg=start[0],
        stop_pp_deg=stop[-1],
        max_abs_pitch_deg=max_pitch,
        settle_time_s=settle(relative_threshold(max_pitch, SETTLE_FRACTION)),
        settle_time_abs_s=settle(jnp.asarray(settle_threshold_deg, dtype=float)),
        **out,
    )


def _burst(system, scenario, ts, mode, lin, angles: bool):
    """Pitch (deg) at the burst times ``ts`` and, with ``angles``, the max |roll| and
    |yaw| there (deg); without, the pitch by the faster real-arithmetic closed form."""
    if not angles:
        return jnp.rad2deg(linear_pitch(system, Input.from_scenario(scenario), ts, mode=mode)), {}
    q, _ = linear_response(system, scenario, ts, mode=mode, lin=lin)
    out = dict(
        max_abs_roll_deg=jnp.max(jnp.abs(jnp.rad2deg(q[:, system.roll_index]))),
        max_abs_yaw_deg=(
            jnp.zeros(())
            if system.yaw_index is None
            else jnp.max(jnp.abs(jnp.rad2deg(q[:, system.yaw_index])))
        ),
    )
    return jnp.rad2deg(q[:, system.pitch_index]), out


#: phases per envelope (one period of the slowest ringing mode), refined by a parabola
N_PHASE = 256
#: a mode "still rings" at motor-off while its pitch amplitude there is at least this
#: fraction of the largest modal pitch amplitude
RINGING_FRACTION = 1e-3


def phase_period_s(lam, pitch_amp) -> jax.Array:
    """Period (s) of the slowest oscillating mode whose pitch amplitude ``pitch_amp``
    (per eigenvalue ``lam``) is at least `RINGING_FRACTION` of the largest."""
    osc = jnp.imag(lam) > 1e-9
    amp = jnp.where(osc, pitch_amp, 0.0)
    ringing = osc & (amp >= RINGING_FRACTION * jnp.max(amp))
    return jnp.max(jnp.where(ringing, 2 * jnp.pi / jnp.where(osc, jnp.imag(lam), 1.0), 0.0))


def stop_phase_envelope(
    system: FlightTrain,
    scenario: Scenario,
    *,
    mode: str = "exact",
    n_phase: int = N_PHASE,
    window_s=None,
    lin=None,
) -> dict[str, jax.Array]:
    r"""Stop P-P (deg) maximised over the phase of the residual swing at motor-off.

    The last move's constant-velocity phase is lengthened by $\delta_j = T j / n$,
    $j = 0 \ldots n-1$, with $T$ the period of the slowest mode still ringing at the
    nominal motor-off (`phase_period_s`); everything after (deceleration, P-P window)
    moves with it. Linear and exact: with $z_0$ the modal state at the nominal motor-off,
    $z(\delta) = e^{\Lambda\delta} z_0 + \varphi_1(\Lambda, \delta) V^{-1}G\tau_c$,
    and the window pitch is $\mathrm{Re}\,v_p^\top[e^{\Lambda\tau} z(\delta) + F(\tau)]$
    with $F$ the response to the deceleration from rest. The maximum over $j$ is refined
    by a parabola through its neighbours (periodic in $j$).

    **Returns:** ``stop_pp_envelope_deg``, ``stop_pp_phase_deg`` (n,),
    ``max_abs_pitch_envelope_deg`` (largest |pitch| in the stop window over the phases),
    ``phase_period_s`` ($T$).
    """
    lin = linearise(system, mode) if lin is None else lin
    window_s = dominant_pitch_period(system, mode) if window_s is None else window_s
    lam, vecs, vecs_inv, g_modal = modal_decomposition(lin)
    t_off = scenario.motor_off[-1]
    q, qd = linear_response(system, scenario, t_off[None], mode=mode, lin=lin)
    z_off = vecs_inv @ jnp.concatenate([q[0], qd[0]]).astype(vecs.dtype)
    vp = vecs[system.pitch_index]
    period = phase_period_s(lam, jnp.abs(vp * z_off))
    delta = period * jnp.arange(n_phase) / n_phase
    f_const = g_modal @ scenario.constant_torque[-1].astype(vecs.dtype)
    e_d, phi1_d, _ = exp_phi(lam, delta[:, None])
    z_d = e_d * z_off + phi1_d * f_const
    tau = window_s * jnp.linspace(0.0, 1.0, N_WINDOW)
    free = vp[:, None] * jnp.exp(lam[:, None] * tau[None, :])  # (2n, K)
    pitch = (
        jnp.real(z_d) @ jnp.real(free) - jnp.imag(z_d) @ jnp.imag(free)
        + _rest_of_move_pitch(scenario, lam, vp, g_modal, t_off, tau)
    )
    pp = jnp.rad2deg(window_pp(pitch))
    j = jnp.argmax(pp)
    y0, y1, y2 = pp[(j - 1) % n_phase], pp[j], pp[(j + 1) % n_phase]
    env = jnp.maximum(y1, parabola_peak(y0, y1, y2))
    return dict(
        stop_pp_envelope_deg=env,
        stop_pp_phase_deg=pp,
        max_abs_pitch_envelope_deg=jnp.rad2deg(jnp.max(jnp.abs(pitch))),
        phase_period_s=period,
    )


def _rest_of_move_pitch(scenario: Scenario, lam, vp, g_modal, t_off, tau) -> jax.Array:
    """Pitch (rad) at ``tau`` s after ``t_off`` of the rest of the last move from rest:
    its constant torque until the deceleration, the deceleration, then none
    (`flighttrain.solve.closed_form.real_outputs`: one real exponential, cosine and sine
    per mode and sample)."""
    d0 = scenario.t_on[-1] + scenario.accel_s[-1] + scenario.constant_s[-1] - t_off
    d1 = d0 + scenario.decel_s[-1]
    torque = jnp.stack([scenario.constant_torque[-1], -scenario.accel_torque[-1],
                        jnp.zeros(3)])
    inp = Input(edges=jnp.stack([0.0, d0, d1, d1 + tau[-1] + 1.0]), value=torque,
                slope=jnp.zeros_like(torque))
    starts = segment_starts(lam, g_modal, inp, jnp.zeros_like(lam))
    return real_outputs(lam, vp, starts, inp.edges, tau)


# ----------------------------------------------------------------------------- parameters


_INDEXED = re.compile(r"^([a-z_]+)(?:\[(\d)(?:,(\d))?\])?$")
SYSTEM_FIELDS = {
    "rayleigh_k": 0,
    "payload_mass": 0,
    "g": 0,
    "inertia_com": 2,
    "com_offset": 1,
    "arm_lengths": 1,
    "point_masses": 1,
}
SCENARIO_FIELDS = {
    "t_on": 0,
    "accel_s": 0,
    "constant_s": 0,
    "decel_s": 0,
    "accel_torque": 1,
    "constant_torque": 1,
    "torque_scale": 0,
    "free_s": 0,
}
TELESCOPE_FIELDS = ("telescope_mass", "telescope_speed_deg_s", "telescope_travel_deg")


def check_param_name(name: str) -> str:
    """Raise unless ``name`` is a sweepable parameter (see the module docstring)."""
    m = _INDEXED.match(name.replace(" ", ""))
    if not m:
        raise FlightTrainError(f"--param {name!r}: not a parameter name")
    base, i, j = m.group(1), m.group(2), m.group(3)
    ndim = 0 if i is None else (1 if j is None else 2)
    fields = {**SYSTEM_FIELDS, **SCENARIO_FIELDS, **{t: 0 for t in TELESCOPE_FIELDS}}
    if base not in fields:
        raise FlightTrainError(
            f"--param {name!r}: unknown parameter {base!r}; system: {sorted(SYSTEM_FIELDS)}, "
            f"scenario: {sorted(SCENARIO_FIELDS)}, telescope: {list(TELESCOPE_FIELDS)}"
        )
    if ndim != fields[base]:
        shape = {
            0: "a scalar: no index",
            1: "a vector: index it as NAME[i]",
            2: "a matrix: index it as NAME[i,j]",
        }[fields[base]]
        raise FlightTrainError(f"--param {name!r}: {base} is {shape}")
    if any(x is not None and int(x) > 2 for x in (i, j)):
        raise FlightTrainError(f"--param {name!r}: index out of range (0, 1 or 2)")
    return name.replace(" ", "")


def parse_param(spec: str) -> tuple[str, np.ndarray]:
    """``NAME=START:STOP:N`` (N points, inclusive) or ``NAME=v1,v2,...`` -> (name, values)."""
    if "=" not in spec:
        raise FlightTrainError(f"--param {spec!r}: use NAME=START:STOP:N or NAME=v1,v2,...")
    name, rhs = spec.split("=", 1)
    name = check_param_name(name.strip())
    try:
        if ":" in rhs:
            parts = rhs.split(":")
            if len(parts) != 3:
                raise ValueError
            start, stop, n = float(parts[0]), float(parts[1]), int(parts[2])
            values = np.linspace(start, stop, max(n, 0))
        else:
            values = np.array([float(v) for v in rhs.split(",") if v.strip()])
    except ValueError:
        raise FlightTrainError(
            f"--param {spec!r}: use NAME=START:STOP:N (numbers, N an integer) or NAME=v1,v2,..."
        ) from None
    if ":" in rhs and values.size == 0:
        raise FlightTrainError(f"--param {spec!r}: N must be at least 1")
    if values.size == 0 or not np.all(np.isfinite(values)):
        raise FlightTrainError(f"--param {spec!r}: needs finite values")
    return name, values


def grid(params: Sequence[tuple[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The full factorial grid of the named values, flattened (first name slowest)."""
    names = [n for n, _ in params]
    if len(set(names)) != len(names):
        raise FlightTrainError(f"--param: a parameter is given twice: {names}")
    mesh = np.meshgrid(*[v for _, v in params], indexing="ij")
    return {n: m.reshape(-1) for n, m in zip(names, mesh)}


def _set(arr, idx, value):
    return arr.at[idx].set(value) if idx else jnp.asarray(value, dtype=arr.dtype)


def apply_params(system: FlightTrain, scenario: Scenario, point: Mapping[str, jax.Array]):
    """``(system, scenario)`` with the point's parameters set (pure, traceable).

    Telescope parameters first (they rebuild the first move's torques and duration and
    add the telescope's mass change to the payload), then ``torque_scale``, then the
    others; times after a changed duration shift with it, and the end time keeps the
    free motion (``free_s``, default the base scenario's).
    """
    point = dict(point)
    free_s = point.pop("free_s", scenario.t_end - scenario.edges()[-2])
    tel = {k: point.pop(k) for k in TELESCOPE_FIELDS if k in point}
    if tel:
        mass = tel.get("telescope_mass", TELESCOPE_MASS_KG)
        speed = tel.get("telescope_speed_deg_s", TELESCOPE_REF_SPEED_DEG_S)
        travel = tel.get("telescope_travel_deg", TELESCOPE_TRAVEL_DEG)
        accel, const, c_s = telescope_move(mass, speed, travel)
        scenario = eqx.tree_at(
            lambda s: (s.accel_torque, s.constant_torque, s.constant_s),
            scenario,
            (
                scenario.accel_torque.at[0].set(accel),
                scenario.constant_torque.at[0].set(const),
                scenario.constant_s.at[0].set(c_s),
            ),
        )
        # the payload carries the telescope: mass and the telescope's inertia column
        dm = mass - TELESCOPE_MASS_KG
        col = jnp.asarray(telescope_inertia_column()) * (dm / TELESCOPE_MASS_KG)
        inertia = system.inertia_com.at[:, 1].add(col).at[1, :].add(col).at[1, 1].add(-col[1])
        system = system.replace(payload_mass=system.payload_mass + dm, inertia_com=inertia)
    if "torque_scale" in point:
        scenario = scenario.scale_torque(point.pop("torque_scale"))
    sys_changes, sc_changes = {}, {}
    for name, value in point.items():
        m = _INDEXED.match(name)
        base = m.group(1)
        idx = tuple(int(g) for g in m.groups()[1:] if g is not None)
        value = jnp.asarray(value, dtype=float)
        if base in SYSTEM_FIELDS:
            arr = sys_changes.get(base, getattr(system, base))
            arr = _set(arr, idx, value)
            if base == "inertia_com" and idx[0] != idx[1]:
                arr = arr.at[idx[1], idx[0]].set(value)
            sys_changes[base] = arr
        else:
            arr = sc_changes.get(base, getattr(scenario, base))
            sc_changes[base] = _set(arr, (0,) + idx, value) if arr.ndim else value
    if sys_changes:
        system = system.replace(**sys_changes)
    if sc_changes:
        names = list(sc_changes)
        scenario = eqx.tree_at(
            lambda s: [getattr(s, n) for n in names], scenario, [sc_changes[n] for n in names]
        )
    # keep the recorded motor-off at the start of the deceleration, and the free motion
    off = scenario.t_on + scenario.accel_s + scenario.constant_s
    scenario = eqx.tree_at(
        lambda s: (s.motor_off, s.t_end), scenario, (off, scenario.edges()[-2] + free_s)
    )
    return system, scenario


# ----------------------------------------------------------------------------- evaluation


def _mesh(devices=None) -> Mesh:
    devices = list(jax.devices()) if devices is None else list(devices)
    return Mesh(np.array(devices), ("batch",))


def evaluate(
    fn: Callable[[dict], dict],
    points: Mapping[str, np.ndarray],
    *,
    batch_size: int = 256,
    devices=None,
    progress: Callable[[int, int], None] | None = None,
    args: tuple = (),
) -> dict[str, np.ndarray]:
    """``fn`` (one point's dict of scalars -> dict of scalars) at every point.

    Batches of ``batch_size`` points (rounded up to a multiple of the device count) are
    vmapped and sharded over ``devices`` (default: all visible) with `jax.shard_map`;
    one compilation for all batches. ``args``: pytrees passed to ``fn(point, *args)``
    unbatched (replicated): with a module-level ``fn`` the compilation is reused by every
    call with arguments of the same structure. ``progress(done, total)`` after each batch.
    """
    names = list(points)
    cols = {n: np.asarray(points[n], dtype=float).reshape(-1) for n in names}
    total = len(next(iter(cols.values()))) if cols else 0
    if total == 0:
        raise FlightTrainError("sweep: no points to evaluate")
    if any(len(c) != total for c in cols.values()):
        raise FlightTrainError("sweep: every parameter needs one value per point")
    mesh = _mesh(devices)
    n_dev = mesh.devices.size
    bs = max(1, min(batch_size, total))
    bs = -(-bs // n_dev) * n_dev
    spec = PartitionSpec("batch")
    sharding = NamedSharding(mesh, spec)
    mapped = _mapped(fn, mesh, len(args))
    out: dict[str, list] = {}
    for start in range(0, total, bs):
        stop = min(start + bs, total)
        batch = {}
        for n in names:
            chunk = cols[n][start:stop]
            chunk = np.concatenate([chunk, np.full(bs - len(chunk), chunk[-1])])
            batch[n] = jax.device_put(chunk, sharding)
        res = mapped(batch, *args)
        for k, v in res.items():
            out.setdefault(k, []).append(np.asarray(v)[: stop - start])
        if progress:
            progress(stop, total)
    return {k: np.concatenate(v) for k, v in out.items()}


@functools.lru_cache(maxsize=32)
def _mapped(fn, mesh: Mesh, n_args: int):
    """The jitted, sharded, vmapped ``fn(point, *args)`` (cached per function and mesh)."""
    spec = PartitionSpec("batch")
    in_specs = (spec,) + (PartitionSpec(),) * n_args
    vm = jax.vmap(fn, in_axes=(0,) + (None,) * n_args)
    return jax.jit(
        jax.shard_map(vm, mesh=mesh, in_specs=in_specs, out_specs=spec, check_vma=False)
    )


@dataclasses.dataclass
class SweepResult:
    """Grid columns and metrics (numpy, one row per point), what was swept, and how."""

    system: str
    scenario: str
    mode: str
    params: dict[str, np.ndarray]
    metrics: dict[str, np.ndarray]
    axes: list[tuple[str, np.ndarray]]
    n_devices: int
    wall_s: float = 0.0

    def columns(self) -> dict[str, np.ndarray]:
        return {**self.params, **self.metrics}


def run_sweep(
    system: FlightTrain,
    scenario: Scenario,
    axes: Sequence[tuple[str, np.ndarray]],
    *,
    mode: str = "exact",
    settle_threshold_deg: float = DEFAULT_SETTLE_DEG,
    batch_size: int = 256,
    devices=None,
    progress: Callable[[int, int], None] | None = None,
    scenario_name: str = "",
) -> SweepResult:
    """`response_metrics` over the full grid of ``axes`` (``[(name, values), ...]``)."""
    import time

    if mode not in ("exact", "thesis"):
        raise FlightTrainError(f"--mode must be 'exact' or 'thesis', got {mode!r}")
    if not axes:
        raise FlightTrainError("sweep: give at least one --param NAME=START:STOP:N")
    points = grid([(check_param_name(n), np.asarray(v, float)) for n, v in axes])

    def one(point):
        s, sc = apply_params(system, scenario, point)
        return response_metrics(s, sc, mode=mode, settle_threshold_deg=settle_threshold_deg)

    t0 = time.perf_counter()
    metrics = evaluate(one, points, batch_size=batch_size, devices=devices, progress=progress)
    return SweepResult(
        system=system.name,
        scenario=scenario_name or scenario.name,
        mode=mode,
        params=points,
        metrics=metrics,
        axes=[(n, np.asarray(v)) for n, v in axes],
        n_devices=_mesh(devices).devices.size,
        wall_s=time.perf_counter() - t0,
    )


# ----------------------------------------------------------------------------- section 5.1


#: Section 5.1: four telescope masses (one of them the real 202.74 kg; the others are
#: not given, so 0.5x, 0.75x and 1.25x of it) and three motor speeds (deg/s)
SECTION51_MASSES = tuple(round(TELESCOPE_MASS_KG * f, 3) for f in (0.5, 0.75, 1.0, 1.25))
SECTION51_SPEEDS = (0.5, 1.8, 6.0)


def linear_fit(x, y) -> dict:
    """Least-squares line ``y = a + b x`` and its coefficient of determination R^2."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    b, a = np.polyfit(x, y, 1)
    resid = y - (a + b * x)
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    r2 = 1.0 - float(np.sum(resid**2)) / ss_tot if ss_tot > 0 else 1.0
    return dict(intercept=float(a), slope=float(b), r2=r2)


def section51(
    system: FlightTrain,
    *,
    masses=SECTION51_MASSES,
    speeds=SECTION51_SPEEDS,
    mode: str = "exact",
    batch_size: int = 256,
    devices=None,
    progress=None,
    free_s: float = 3600.0,
) -> tuple[SweepResult, dict]:
    """The thesis's section 5.1 sweep: telescope mass x motor speed, 12 deg (+/-6) moves.

    **Returns:** the `SweepResult` and the trend fits: for each speed, start and stop
    P-P against mass; for each mass, against speed; R^2 of each line (the thesis
    reports R^2 >= 0.999 for both).
    """
    from .drive import spb2_scenario

    base = spb2_scenario("pm6", free_s=free_s)
    res = run_sweep(
        system,
        base,
        [
            ("telescope_mass", np.asarray(masses, float)),
            ("telescope_speed_deg_s", np.asarray(speeds, float)),
        ],
        mode=mode,
        batch_size=batch_size,
        devices=devices,
        progress=progress,
        scenario_name="pm6 (12 deg)",
    )
    m = res.params["telescope_mass"].reshape(len(masses), len(speeds))
    v = res.params["telescope_speed_deg_s"].reshape(len(masses), len(speeds))
    trends = {"vs_mass": {}, "vs_speed": {}}
    for key in ("start_pp_deg", "stop_pp_deg"):
        y = res.metrics[key].reshape(len(masses), len(speeds))
        trends["vs_mass"][key] = {
            f"{s:g}": linear_fit(m[:, j], y[:, j]) for j, s in enumerate(speeds)
        }
        trends["vs_speed"][key] = {f"{ms:g}": linear_fit(v[i], y[i]) for i, ms in enumerate(masses)}
        # through the origin: P-P proportional to the torque (mass x speed)?
        torque = (m * v).reshape(-1)
        trends[f"{key}_vs_mass_x_speed"] = linear_fit(torque, y.reshape(-1))
    return res, trends


def accel_s_default() -> float:
    return SPB2_ACCEL_S
