"""Causal digital filters for the recording chain, in JAX (differentiable in the cutoff).

Applied to model outputs sampled at a recording's (nearly uniform) sample times, so a
model can be compared with data that went through the same filter.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float


def butterworth2_coefficients(dt, cutoff_hz, xp=jnp):
    """``(b0, b1, b2, a1, a2)`` of the second-order Butterworth low-pass (bilinear
    transform, cutoff prewarped) for sample interval ``dt`` (s) and -3 dB frequency
    ``cutoff_hz``; ``xp`` the array module (``jax.numpy``, or ``numpy`` for the gain)."""
    k = xp.tan(xp.pi * cutoff_hz * dt)
    q = xp.sqrt(2.0)
    norm = 1.0 / (1.0 + q * k + k * k)
    b0 = k * k * norm
    a1 = 2 * (k * k - 1) * norm
    a2 = (1 - q * k + k * k) * norm
    return b0, 2 * b0, b0, a1, a2


def butterworth2_recurrence(x0, dt, cutoff_hz):
    """`butterworth2` as the affine recurrence of its transposed direct form II,
    ``s_n = mat s_{n-1} + vec_x x_n``, ``out_n = b0 x_n + s_{n-1}[0]``:
    ``(b0, mat, vec_x, s_init)`` with ``s_init`` the steady state for the input ``x0``."""
    b0, b1, b2, a1, a2 = butterworth2_coefficients(dt, cutoff_hz)
    s_init = jnp.stack([x0 - b0 * x0, b2 * x0 - a2 * x0])
    mat = jnp.stack([jnp.stack([-a1, jnp.ones_like(a1)]), jnp.stack([-a2, jnp.zeros_like(a2)])])
    vec_x = jnp.stack([b1 - a1 * b0, b2 - a2 * b0])
    return b0, mat, vec_x, s_init


def butterworth2(y: Float[Array, " N"], dt, cutoff_hz) -> Float[Array, " N"]:
    """Second-order Butterworth low-pass (bilinear transform, cutoff prewarped).

    ``dt`` is the sample interval (s; the median of a jittered clock), ``cutoff_hz`` the
    -3 dB frequency. The filter starts in steady state at ``y[0]``, so a constant input
    passes unchanged and no start-up transient appears.
    """
    # transposed direct form II as an affine recurrence s_n = A s_{n-1} + B x_n, out_n =
    # b0 x_n + s1_{n-1}, evaluated in blocks of samples (`blocked_recurrence`)
    b0, mat, vec_x, s_init = butterworth2_recurrence(y[0], dt, cutoff_hz)
    return b0 * y + blocked_recurrence(mat, vec_x, y, s_init)


def butterworth2_gain(freqs_hz, dt, cutoff_hz):
    """Power gain |H(f)|^2 of `butterworth2` (the digital filter, bilinear transform) at
    ``freqs_hz`` (numpy, any shape) for sample interval ``dt`` (s)."""
    b0, _, _, a1, a2 = butterworth2_coefficients(dt, cutoff_hz, xp=np)
    z1 = np.exp(-2j * np.pi * np.asarray(freqs_hz, float) * dt)
    h = b0 * (1 + 2 * z1 + z1**2) / (1 + a1 * z1 + a2 * z1**2)
    return np.abs(h) ** 2


def second_order_lowpass(
    y: Float[Array, " N"], dt, tau_s, zeta
) -> Float[Array, " N"]:
    """Continuous second-order low-pass ``tau^2 y_f'' + 2 zeta tau y_f' + y_f = y`` (natural
    frequency 1 / (2 pi tau) Hz, damping ratio ``zeta``) on samples ``dt`` (s) apart,
    exact for a signal linear between samples, starting at rest at ``y[0]``.

    Exact discretisation: the matrix exponential of the filter augmented with the
    input's value and slope; ``tau -> 0`` is the identity (the lag is ``2 zeta tau``),
    ``zeta`` of 1/sqrt(2) the Butterworth response, large ``zeta`` a first-order filter of
    time constant ``2 zeta tau``.
    """
    # state (y_f, tau y_f', u, u'): entries of order 1/tau, not 1/tau^2, so the
    # exponential stays well scaled down to tau << dt
    w = 1.0 / tau_s
    zero = 0.0 * w
    m = jnp.array(
        [
            [zero, w, zero, zero],
            [-w, -2 * zeta * w, w, zero],
            [zero, zero, zero, 1.0 + zero],
            [zero, zero, zero, zero],
        ]
    )
    e = jax.scipy.linalg.expm(m * dt)
    phi = e[:2, :2]
    g_prev = e[:2, 2] - e[:2, 3] / dt  # weight of y_{n-1}
    g_now = e[:2, 3] / dt  # weight of y_n
    s0 = jnp.stack([y[0], 0.0 * y[0]])
    # the first sample is the initial state itself (no step before it); then
    # s_n = phi s_{n-1} + g_prev y_{n-1} + g_now y_n, the output s_n[0]: the lagged
    # first state of `blocked_recurrence` over the inputs from the second sample on
    # (one input past the end, whose output is not used)
    ins = jnp.stack([y, jnp.concatenate([y[1:], y[-1:]])], axis=1)  # (y_{n-1}, y_n)
    return blocked_recurrence(phi, jnp.stack([g_prev, g_now], axis=1), ins, s0)


def second_order_gain(freqs_hz, tau_s, zeta):
    """Power gain |H(f)|^2 of `second_order_lowpass` at ``freqs_hz`` (numpy)."""
    r = 2 * np.pi * np.asarray(freqs_hz, float) * tau_s
    return 1.0 / ((1.0 - r**2) ** 2 + (2 * zeta * r) ** 2)


#: samples per block of `blocked_recurrence`: 32 multiply-adds per sample and lane
#: against N / 32 sequential steps (~600 for a rig record of ~20k samples); the one size
#: measured (benchmarks/README.md, tenth stop)
RECURRENCE_BLOCK = 32


def _matrix_powers(mat, n: int):
    """``mat^k`` for ``k = 0 .. n`` (n + 1, 2, 2), by doubling (log2 n products)."""
    pows = jnp.eye(2, dtype=mat.dtype)[None]
    top = mat
    while pows.shape[0] < n + 1:
        pows = jnp.concatenate([pows, pows @ top], axis=0)
        top = top @ top
    return pows[: n + 1]


def blocked_recurrence(mat, vec, xs, s0, block: int = RECURRENCE_BLOCK):
    r"""``p_n = s_{n-1}[0]`` for every sample of ``s_n = mat s_{n-1} + vec x_n``
    (``s_{-1} = s0``; 2 states), evaluated in blocks of ``block`` samples: ``xs`` (N,)
    with ``vec`` (2,), or ``xs`` (N, C) with ``vec`` (2, C) (C inputs per sample).

    Within a block the recurrence is a matrix product: with ``s_in`` the state entering
    it, $p_k = [A^k s_{in}]_0 + \sum_{i<k} [A^{k-1-i} B]_0\,x_i$ (a lower-triangular
    Toeplitz matrix of the impulse response), and the state leaving it is
    $A^L s_{in} + \sum_i A^{L-1-i} B\,x_i$; only the ``N / block`` block states are
    carried sequentially. The same numbers as the sample-by-sample scan to roundoff
    (tested), with the work in matrix products instead of ``N`` dependent steps: under
    the fits' forward-mode Jacobians (every direction through the same filter) the
    sequential scan of the recorder's low-pass was ~25 % of the diagnosis's Jacobian
    program; a block of 32 costs ``32 N`` multiply-adds per lane and ``N / 32`` steps.
    """
    one = xs.ndim == 1
    xs = xs[:, None] if one else xs
    vec = vec[:, None] if one else vec
    n = xs.shape[0]
    size = max(1, min(block, n))
    nb = -(-n // size)
    x = jnp.pad(xs, ((0, nb * size - n), (0, 0))).reshape(nb, size, xs.shape[1])
    pows = _matrix_powers(mat, size)  # A^0 .. A^L
    imp = pows[:, 0, :] @ vec  # [A^m B]_0, m = 0 .. L: (L + 1, C)
    k = np.arange(size)[:, None]
    lag = k - 1 - np.arange(size)[None, :]
    toeplitz = jnp.where((lag >= 0)[:, :, None], imp[np.clip(lag, 0, size)], 0.0)  # (L, L, C)
    into = pows[size - 1 - np.arange(size)] @ vec  # A^{L-1-i} B: (L, 2, C)
    step_mat = pows[size]

    def carry(s, g):
        return step_mat @ s + g, s

    # the state entering each block (nb, 2)
    _, s_in = jax.lax.scan(carry, s0, jnp.einsum("bic,ijc->bj", x, into))
    p = jnp.einsum("bic,kic->bk", x, toeplitz) + s_in @ pows[:size, 0, :].T
    return p.reshape(-1)[:n]


def first_order_lowpass(y: Float[Array, " N"], t: Float[Array, " N"], tau_s) -> Float[Array, " N"]:
    """RC low-pass ``tau dy_f/dt = y - y_f``, exact for a signal linear between samples
    (uneven sample times allowed), starting in steady state at ``y[0]``."""
    dts = jnp.diff(t, prepend=t[:1])
    a = jnp.exp(-dts / tau_s)
    # exact update for linear interpolation of y between samples
    safe = jnp.where(dts > 0, dts, 1.0)
    c = jnp.where(dts > 0, 1 - tau_s / safe * (1 - a), 0.0)

    def step(carry, inputs):
        yf_prev, y_prev = carry
        ai, ci, yi = inputs
        yf = ai * yf_prev + (1 - ai) * y_prev + ci * (yi - y_prev)
        return (yf, yi), yf

    _, out = jax.lax.scan(step, (y[0], y[0]), (a, c, y))
    return out
