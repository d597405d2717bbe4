r"""The response metrics: one peak-to-peak window, one settle time.

**P-P window.** The start (stop) P-P of a move is max minus min of the payload pitch
over the window $[t_0, t_0 + L]$, $t_0$ the motor-on (motor-off) time and $L$ one damped
period of the dominant pitch mode (`flighttrain.linear.dominant_pitch_period`). Two
ways to evaluate it on samples, by what they are given:

- `window_pp` (host, NumPy): samples at arbitrary times ``t`` (a recording, a model
  prediction at the recording's times), optionally restricted by a ``mask``; NaN when no
  sample falls in the window. fit's and diagnose's P-P and the experiments' generators.
- `refined_pp` (JAX, jittable, differentiable): a window sampled uniformly
  (`window_times`, `N_WINDOW` points) with both extremes refined by a parabola through
  the top three samples (`parabola_peak`); the simulated metrics
  (`flighttrain.trajectory.start_stop_pp_deg`, `flighttrain.sweep`, design).

**Settle time.** The time after the last motor-off ``t_off`` from which ``|pitch|``
stays below a threshold (deg); the threshold is a parameter: an absolute value, or a
fraction of the largest ``|pitch|`` (`relative_threshold`). Two ways to evaluate it:

- `settle_time_s`: on samples (resolved to their spacing);
- `envelope_settle_time_s`: from the modal envelope of the free decay after the move
  (conservative: the pitch is below its envelope).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

N_WINDOW = 401  # samples per uniformly sampled P-P window (plus parabolic refinement)


# ----------------------------------------------------------------------------- P-P


def window_mask(t, t0, length_s):
    """Samples of the P-P window: ``t0 <= t <= t0 + length_s`` (NumPy or JAX arrays)."""
    return (t >= t0) & (t <= t0 + length_s)


def window_pp(t, y, t0, length_s, mask=None) -> float:
    """P-P (unit of ``y``): max minus min of the samples ``y`` at times ``t`` (s) in the
    window ``[t0, t0 + length_s]`` and, if given, where ``mask`` holds; NaN if none.

    fit's ``masked_window_pp(t, y, mask, t0, length)`` is
    ``window_pp(t, y, t0, length, mask)``; diagnose's ``_pp(t, y, t0, length)`` and the
    generators' ``window_pp`` are ``window_pp(t, y, t0, length)``.
    """
    sel = window_mask(t, t0, length_s)
    if mask is not None:
        sel = mask & sel
    if not np.any(sel):
        return float("nan")
    return float(np.max(y[sel]) - np.min(y[sel]))


def window_times(t0, length_s, t_end, n: int = N_WINDOW) -> Float[Array, "... n"]:
    """``n`` uniform sample times (s) of the window ``[t0, t0 + length_s]`` per entry of
    ``t0`` (a trailing axis added), clipped to ``t_end``."""
    frac = jnp.linspace(0.0, 1.0, n)
    return jnp.minimum(jnp.asarray(t0)[..., None] + length_s * frac, t_end)


def parabola_peak(a, b, c):
    """Vertex value of the parabola through three uniformly spaced samples ``a, b, c``
    with ``b`` the largest; ``b`` where the parabola does not open downwards. The
    vertex offset is clipped to one sample spacing."""
    denom = a - 2 * b + c
    delta = jnp.where(denom < 0, 0.5 * (a - c) / jnp.where(denom < 0, denom, -1.0), 0.0)
    delta = jnp.clip(delta, -1.0, 1.0)
    return b - 0.25 * (a - c) * delta


def refined_max(y: Float[Array, " K"]) -> Float[Array, ""]:
    """Max of uniformly sampled ``y`` refined by a parabola through the top 3 samples."""
    k = y.shape[-1]
    j = jnp.clip(jnp.argmax(y), 1, k - 2)
    return jnp.maximum(jnp.max(y), parabola_peak(y[j - 1], y[j], y[j + 1]))


def refined_pp(window: Float[Array, "... K"]) -> Float[Array, ...]:
    """P-P (unit of the input) of each uniformly sampled window (last axis), both
    extremes refined by `refined_max`."""
    f = lambda w: refined_max(w) + refined_max(-w)  # noqa: E731
    flat = window.reshape(-1, window.shape[-1])
    return jax.vmap(f)(flat).reshape(window.shape[:-1])


def moving_average(y: np.ndarray, width: int) -> np.ndarray:
    """Centred moving average over ``width`` samples, edges padded with the end values
    (host, NumPy; ``y`` itself for ``width <= 1``): diagnose's smoothed P-P."""
    if width <= 1:
        return y
    k = np.ones(width) / width
    pad = width // 2
    yp = np.concatenate([np.full(pad, y[0]), y, np.full(width - 1 - pad, y[-1])])
    return np.convolve(yp, k, mode="valid")


# ----------------------------------------------------------------------------- settle time


def relative_threshold(max_abs_deg, fraction):
    """A settle threshold (deg) relative to the largest ``|pitch|``: ``fraction`` of it."""
    return fraction * max_abs_deg


def settle_time_s(t, pitch_deg, t_off, threshold_deg) -> Float[Array, ""]:
    """Time (s) after ``t_off`` until ``|pitch|`` stays below ``threshold_deg``, on samples.

    Zero if it never exceeds the threshold after ``t_off``; resolved to the sampling of
    ``t``. If it still exceeds it at the last sample, returns ``t[-1] - t_off``.
    """
    above = (jnp.abs(pitch_deg) > threshold_deg) & (t >= t_off)
    last = jnp.max(jnp.where(above, t, -jnp.inf))
    return jnp.where(jnp.isfinite(last), last - t_off, 0.0)


#: s: beyond any run; an envelope settle time this long means "never"
SETTLE_HORIZON_S = 1e7


def envelope_settle_time_s(amp_deg, rate, threshold_deg, decel_s, exceeded):
    r"""Time (s) after motor-off until the modal envelope
    $E(\tau) = \sum_i a_i e^{r_i \tau}$ (``amp_deg`` $a_i$, ``rate`` $r_i \le 0$ 1/s) of
    the free decay that starts ``decel_s`` after motor-off stays below ``threshold_deg``.

    Bisection (geometric, 80 halvings up to `SETTLE_HORIZON_S`). Where the envelope starts
    below the threshold: ``decel_s`` if ``exceeded`` (|pitch| went above it between
    motor-off and the free decay), else zero.
    """

    def envelope(tau):
        return jnp.sum(amp_deg * jnp.exp(rate * tau))

    def bisect(_, lohi):
        lo, hi = lohi
        mid = jnp.sqrt(jnp.maximum(lo, 1e-3) * hi)  # geometric: times span decades
        above = envelope(mid) > threshold_deg
        return jnp.where(above, mid, lo), jnp.where(above, hi, mid)

    _, hi = jax.lax.fori_loop(0, 80, bisect, (jnp.zeros(()), jnp.asarray(SETTLE_HORIZON_S)))
    return jnp.where(envelope(0.0) > threshold_deg, decel_s + hi, jnp.where(exceeded, decel_s, 0.0))
