"""Derivatives through the diffrax solve against central finite differences."""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flighttrain import simulate as sim
from flighttrain import torque
from flighttrain import trajectory as tj


@pytest.fixture(scope="module")
def case(systems):
    s = systems["quad"]
    sc = torque.smallscale_scenario(20, after_off_s=10.0)
    ts = jnp.array([25.0, 40.0])
    return s, sc, ts


def _start_pp(s, sc, ts, k, factor):
    traj = sim.solve(
        s.replace(rayleigh_k=k), sc.scale_torque(factor), ts, adjoint=diffrax.ForwardMode()
    )
    return tj.start_stop_pp_deg(traj)[0][0]


def _central(f, x, h):
    return (f(x + h) - f(x - h)) / (2 * h)


def test_start_pp_gradients_match_finite_differences(case):
    s, sc, ts = case
    f = eqx.filter_jit(lambda k, a: _start_pp(s, sc, ts, k, a))
    grad = eqx.filter_jit(jax.jacfwd(lambda p: _start_pp(s, sc, ts, p[0], p[1])))
    k0, a0 = 9.0, 1.0
    g = np.asarray(grad(jnp.array([k0, a0])))
    fd_k = float(_central(lambda k: f(k, a0), k0, 1e-2))
    fd_a = float(_central(lambda a: f(k0, a), a0, 1e-3))
    np.testing.assert_allclose(g[0], fd_k, rtol=1e-5, err_msg="d start P-P / d k")
    np.testing.assert_allclose(g[1], fd_a, rtol=1e-5, err_msg="d start P-P / d torque factor")
    # P-P is linear in the torque at these amplitudes: a sanity bound on the slope
    assert g[1] == pytest.approx(float(f(k0, a0)), rel=1e-3)


def test_motor_on_time_gradient_matches_finite_differences(case):
    """Traced phase edges make d(pitch)/d(motor-on) exact although the torque is a step."""
    s, sc, ts = case

    def pitch_at(shift):
        moved = sc.shift_motor_times(shift)
        traj = sim.solve(s, moved, ts, adjoint=diffrax.ForwardMode())
        return traj.q[:, s.pitch_index]

    f = eqx.filter_jit(pitch_at)
    g = np.asarray(eqx.filter_jit(jax.jacfwd(pitch_at))(0.0))
    fd = np.asarray(_central(f, 0.0, 1e-4))
    assert np.all(np.abs(g) > 1e-6), "pitch must depend on the motor-on time"
    np.testing.assert_allclose(g, fd, rtol=1e-5, err_msg="d pitch(t) / d t_on")
