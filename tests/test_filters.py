"""Recording-chain filters against independent implementations (scipy.signal)."""

import jax.numpy as jnp
import numpy as np
import pytest
from scipy import signal

import flighttrain  # noqa: F401  (float64)
from flighttrain.filters import (
    butterworth2,
    butterworth2_gain,
    first_order_lowpass,
    second_order_gain,
    second_order_lowpass,
)

DT = 0.04
T = np.arange(0.0, 30.0, DT)
# a pendulum-like tone, a step train and an offset: every regime of the filters
Y = np.sin(2 * np.pi * 0.67 * T) + 0.5 * np.sign(np.sin(2 * np.pi * 0.1 * T)) + 1.0


def _lsim_from_rest_at(y0, num, den, y):
    """scipy's continuous simulation (input linear between samples), started in steady
    state at ``y0`` by a long constant pre-roll."""
    pre = 4000
    yy = np.concatenate([np.full(pre, y0), y])
    _, out, _ = signal.lsim(signal.lti(num, den), yy, np.arange(yy.size) * DT, interp=True)
    return out[pre:]


@pytest.mark.parametrize("tau, zeta", [(0.2, 0.707), (0.05, 1.5), (0.3, 0.5), (1e-3, 0.707)])
def test_second_order_lowpass_matches_lsim(tau, zeta):
    w = 1.0 / tau
    ref = _lsim_from_rest_at(Y[0], [w**2], [1.0, 2 * zeta * w, w**2], Y)
    ours = np.asarray(second_order_lowpass(jnp.asarray(Y), DT, tau, zeta))
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-11)


def test_second_order_lowpass_limits():
    """tau -> 0 is the identity up to the lag 2 zeta tau times the slope; a large zeta is
    the first-order RC of time constant 2 zeta tau (to O(1/zeta^2))."""
    ours = np.asarray(second_order_lowpass(jnp.asarray(Y), DT, 1e-4, 0.707))
    slope = np.max(np.abs(np.diff(Y))) / DT
    assert np.max(np.abs(ours - Y)) <= 2 * 0.707 * 1e-4 * slope * 1.01
    smooth = np.sin(2 * np.pi * 0.25 * T) + 1.0
    rc = np.asarray(first_order_lowpass(jnp.asarray(smooth), jnp.asarray(T), 2 * 20 * 0.01))
    so = np.asarray(second_order_lowpass(jnp.asarray(smooth), DT, 0.01, 20.0))
    assert np.max(np.abs(so - rc)) < 3e-4


def test_gains_match_scipy_freqresp():
    f = np.linspace(0.1, 12.0, 50)
    _, h = signal.freqs([1.0], [0.2**2, 2 * 0.6 * 0.2, 1.0], worN=2 * np.pi * f)
    np.testing.assert_allclose(second_order_gain(f, 0.2, 0.6), np.abs(h) ** 2, rtol=1e-12)
    b, a = signal.butter(2, 3.0, fs=100.0)
    _, hd = signal.freqz(b, a, worN=f, fs=100.0)
    np.testing.assert_allclose(butterworth2_gain(f, 0.01, 3.0), np.abs(hd) ** 2, rtol=1e-9)


def test_butterworth2_matches_scipy_lfilter_in_steady_state():
    b, a = signal.butter(2, 3.0, fs=1 / DT)
    zi = signal.lfilter_zi(b, a) * Y[0]
    ref, _ = signal.lfilter(b, a, Y, zi=zi)
    np.testing.assert_allclose(np.asarray(butterworth2(jnp.asarray(Y), DT, 3.0)), ref, atol=1e-12)


@pytest.mark.parametrize(
    "n, block", [(1, 32), (7, 32), (32, 32), (33, 32), (1000, 32), (4864, 64), (250, 5)]
)
def test_blocked_recurrence_matches_the_sample_by_sample_loop(n, block):
    """`blocked_recurrence` against the recurrence written out (numpy, one sample after
    another) for a damped 2-state matrix, lengths that are and are not multiples of the
    block, and its forward-mode derivatives along the input (what the fits' Jacobians
    take) against the same loop on the tangent."""
    import jax

    from flighttrain.filters import blocked_recurrence

    rng = np.random.default_rng(n)
    mat = np.array([[1.6, 1.0], [-0.7, 0.0]])  # poles 0.8 +- 0.245i: |z| = 0.837
    vec = rng.normal(size=2)
    s0 = rng.normal(size=2)
    xs, dxs = rng.normal(size=n), rng.normal(size=n)

    def loop(x, s):
        out = np.empty(n)
        for i in range(n):
            out[i] = s[0]
            s = mat @ s + vec * x[i]
        return out

    f = jax.jit(lambda x: blocked_recurrence(jnp.asarray(mat), jnp.asarray(vec), x,
                                             jnp.asarray(s0), block))
    got, tangent = jax.jvp(f, (jnp.asarray(xs),), (jnp.asarray(dxs),))
    ref = loop(xs, s0)
    scale = np.max(np.abs(ref))
    np.testing.assert_allclose(np.asarray(got), ref, rtol=0, atol=1e-13 * scale)
    ref_t = loop(dxs, np.zeros(2))
    np.testing.assert_allclose(np.asarray(tangent), ref_t, rtol=0,
                               atol=1e-13 * np.max(np.abs(ref_t)))
