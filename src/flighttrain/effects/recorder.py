"""Recorder effects: changes of the recorded signal. Candidates: an unnamed low-pass
(`SensorLowpass`), gyro drift (`GyroDrift`); base effects (always active in a chain):
the low-pass the manifest names (`ManifestLowpass`), the per-run offset (`Offset`).

Their order in the recording chain (`Effect.output_rank`, lowest first): the unnamed
low-pass (10) acts on the model pitch, the drift (20) is added to the filtered pitch,
the manifest's low-pass (30) filters both, the offset (40) comes last."""

from __future__ import annotations

import math
from typing import ClassVar

import jax.numpy as jnp

from ..filters import butterworth2, second_order_gain, second_order_lowpass
from .base import Effect, _spec


class SensorLowpass(Effect):
    r"""A low-pass filter in the recording chain that the manifest does not name.

    Physics/processing (thesis 4.3: "A low pass filter at 3 Hz was used for the quad
    rope data collection"; a phone app may filter or fuse its orientation output without
    saying so): the recorded pitch lags and the faster pitch mode is attenuated, and the
    sensor noise is filtered with it (`recorder_gain`: the diagnosis scores the
    spectrum of the quiet seconds before motor-on). Form: a continuous second-order
    low-pass on the model output, $\tau^2\ddot y_f + 2\zeta\tau\dot y_f + y_f = y$
    (`flighttrain.filters.second_order_lowpass`, exact for a signal linear between
    samples), applied on top of any recorder filter the manifest names: $\zeta$ of
    $1/\sqrt2$ is a Butterworth response, a large $\zeta$ a first-order RC of time
    constant $2\zeta\tau$, so one family covers the recorders' usual filters; the knee's
    shape is what tells a filter from a ramped torque, whose lag and attenuation are
    alike at the pendulum's periods. Parameters: ``tau_s`` ($1/(2\pi f_n)$) in
    [0.1 ms, 1 s] (log), off at 0.1 ms; ``zeta`` in [0.5, 3] (log; a recorder's filter has no
    resonance to speak of: 0.5 is a 1 dB Chebyshev's), off at $1/\sqrt2$.
    """

    name: ClassVar[str] = "sensor_lowpass"
    stage: ClassVar[str] = "output"
    output_rank: ClassVar[int] = 10
    summary: ClassVar[str] = "second-order low-pass in the recording chain: lag and attenuation"

    def param_specs(self):
        return (
            _spec("tau_s", 0.05, 1e-4, 1.0, "log", "s"),
            _spec("zeta", 0.8, 0.5, 3.0, "log", ""),
        )

    def off(self):
        return {"tau_s": 1e-4, "zeta": 1 / math.sqrt(2)}

    def extra_starts(self):
        # a damped knee is a local optimum apart from a first-order-like one
        return ({"tau_s": 0.2, "zeta": 1.0}, {"tau_s": 0.1, "zeta": 0.55})

    def modify_output(self, out, p, ctx):
        return second_order_lowpass(out, ctx.run.dt, p["tau_s"], p["zeta"])

    def recorder_gain(self, p, freqs_hz):
        return second_order_gain(freqs_hz, float(p["tau_s"]), float(p["zeta"]))


class GyroDrift(Effect):
    r"""Slow drift of the phone's orientation estimate (gyroscope bias).

    Physics (thesis 4.4: "Figure 4.12 exhibits gyroscope drift error as shown in Figure
    4.7"): the fused pitch integrates a gyro bias, so the recorded pitch walks away from
    the true one at a rate of its own in each recording. Form: a per-run linear drift,
    $y \mathrel{+}= b_r\,t$ with the rate $b_r = B\tanh(u_r/B)$ bounded by
    $B$ = 2e-3 deg/s; $u_r$ = ``drift_deg_s`` is a per-run nuisance parameter. Off: all
    rates zero (hold the per-run parameters at 0).
    """

    name: ClassVar[str] = "gyro_drift"
    stage: ClassVar[str] = "output"
    output_rank: ClassVar[int] = 20
    summary: ClassVar[str] = "a drift rate of its own in every run"
    max_rate_deg_s: ClassVar[float] = 2e-3

    def run_param_names(self):
        return ("drift_deg_s",)

    def rate(self, u):
        """The drift rate (deg/s) of the internal per-run parameter ``u``."""
        b = self.max_rate_deg_s
        return b * jnp.tanh(u / b)

    def modify_output(self, out, p, ctx):
        return out + self.rate(p["drift_deg_s"]) * ctx.run.t


class ManifestLowpass(Effect):
    r"""The recorder's low-pass that the run's manifest names (``lowpass_hz``; thesis 4.3:
    3 Hz on the quad rope's recordings), applied to the model pitch like the recorder
    applied it to the measured one (`recorder_lowpass`: a second-order Butterworth);
    runs without one (``lowpass_hz`` 0) pass unchanged. A base effect: no parameters."""

    name: ClassVar[str] = "manifest_lowpass"
    stage: ClassVar[str] = "output"
    base: ClassVar[bool] = True
    output_rank: ClassVar[int] = 30
    summary: ClassVar[str] = "the recorder's low-pass named in the manifest (base model)"

    def modify_output(self, out, p, ctx):
        run = ctx.run
        cutoff = jnp.where(run.lowpass_hz > 0, run.lowpass_hz, 1.0)
        return jnp.where(run.lowpass_hz > 0, recorder_lowpass(out, run.dt, cutoff), out)


class Offset(Effect):
    r"""The recording's constant pitch offset (deg), a per-run parameter ``offset_deg``
    (the phone's mounting, the fused estimate's zero). A base effect."""

    name: ClassVar[str] = "offset"
    stage: ClassVar[str] = "output"
    base: ClassVar[bool] = True
    output_rank: ClassVar[int] = 40
    summary: ClassVar[str] = "a constant offset of each recording (base model)"

    def run_param_names(self):
        return ("offset_deg",)

    def modify_output(self, out, p, ctx):
        return out + p["offset_deg"]


def recorder_lowpass(y, dt, cutoff_hz):
    """The recorder's low-pass on model pitch (deg), ``y`` (N,), ``dt`` s, ``cutoff_hz``:
    `flighttrain.filters.butterworth2` (transposed direct form II, steady state at
    ``y[0]``), whose recurrence runs in blocks of samples
    (`flighttrain.filters.blocked_recurrence`): it compiles in a fraction of a second
    (the parallel prefix scan it once used took ~6 s per program at the rig's ~20k
    samples, ~12 s under `jax.grad`, and a fit compiles it into every program it runs)
    and does its work in matrix products (the sequential scan it replaced took ~25 % of
    the diagnosis's Jacobian program)."""
    return butterworth2(y, dt, cutoff_hz)
