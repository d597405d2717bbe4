"""The data of a fit: the runs of one suspension padded and stacked (`Batch`), their
noise level (`estimate_noise`), their per-run model inputs as JAX leaves (`RunInputs`)."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..data.imu import Run
from ..drive import SMALLSCALE_MOTORS, SMALLSCALE_RAMP_S
from ..errors import FlightTrainError
from ..linear import linearise, undamped_modes
from ..systems import FlightTrain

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
