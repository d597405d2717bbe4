"""The one P-P window and the one settle time (`flighttrain.metrics`): every older spelling
of them in the package is expressed through it, with the same numbers."""

import jax.numpy as jnp
import numpy as np
import pytest

from flighttrain import metrics
from flighttrain import trajectory as tj


def _samples(seed=0, n=500):
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0.0, 10.0, n))
    return t, np.sin(2.0 * t) + 0.05 * rng.standard_normal(n), rng.uniform(size=n) > 0.2


def test_window_pp_is_max_minus_min_in_the_window():
    t, y, mask = _samples()
    sel = (t >= 2.0) & (t <= 5.0)
    assert metrics.window_pp(t, y, 2.0, 3.0) == float(np.ptp(y[sel]))
    assert metrics.window_pp(t, y, 2.0, 3.0, mask) == float(np.ptp(y[sel & mask]))
    assert np.isnan(metrics.window_pp(t, y, 20.0, 1.0))


def test_older_spellings_are_the_metric():
    """fit's masked_window_pp and diagnose's _pp / _smooth give the metric's numbers."""
    from flighttrain import diagnose, fit

    t, y, mask = _samples(1)
    for t0, length in ((1.0, 2.5), (7.5, 3.0), (11.0, 1.0)):
        a = fit.masked_window_pp(t, y, mask, t0, length)
        b = metrics.window_pp(t, y, t0, length, mask)
        assert a == b or (np.isnan(a) and np.isnan(b))
        c, d = diagnose._pp(t, y, t0, length), metrics.window_pp(t, y, t0, length)
        assert c == d or (np.isnan(c) and np.isnan(d))
    for width in (1, 4, 7):
        np.testing.assert_array_equal(diagnose._smooth(y, width), metrics.moving_average(y, width))


def test_refined_pp_of_a_sampled_sine():
    """Parabolic refinement recovers the P-P of a coarsely sampled sine far better than the
    raw samples do (error O(h^4) against O(h^2))."""
    t = jnp.linspace(0.0, 1.0, 41)
    y = jnp.sin(2 * jnp.pi * t + 0.3)
    raw = float(jnp.max(y) - jnp.min(y))
    refined = float(metrics.refined_pp(y))
    assert abs(refined - 2.0) < 1e-4 < abs(raw - 2.0)
    assert tj.window_pp is metrics.refined_pp


@pytest.mark.parametrize("thr, want", [(0.5, 3.0), (2.0, 0.0)])
def test_settle_time_on_samples(thr, want):
    t = jnp.arange(0.0, 10.0, 1.0)
    y = jnp.where(t <= 5.0, 1.0, 0.1)
    assert float(metrics.settle_time_s(t, y, 2.0, thr)) == want


def test_envelope_settle_time_is_where_the_envelope_crosses():
    amp, rate = jnp.asarray([1.0]), jnp.asarray([-0.1])
    got = float(metrics.envelope_settle_time_s(amp, rate, 0.01, 0.5, True))
    assert abs(got - (0.5 + np.log(100.0) / 0.1)) < 1e-9
    assert float(metrics.envelope_settle_time_s(amp, rate, 2.0, 0.5, True)) == 0.5
    assert float(metrics.envelope_settle_time_s(amp, rate, 2.0, 0.5, False)) == 0.0
