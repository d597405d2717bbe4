"""The candidates cover the physical forms their names stand for (issue 13, item 5).

Each check fits a candidate to a NOISE-FREE synthetic run of one physical form (the
family-b generator's, `experiments/generators_b.py`, or a textbook RC) on the single
rope at 20 rpm through the exact-linear engine, with what the diagnosis fits beside
it (torque factor, motor-on/off shifts), and asks the residual to lie far inside the
single rope's noise (0.029 deg rms, Table 4.4). Synthetic throughout.
"""

from __future__ import annotations

import math
import types

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize
from experiments import generators as ga
from experiments import generators_b as gb

import flighttrain
from flighttrain.effects import (
    RAMP_BINS,
    GradualStop,
    SensorLowpass,
    TorqueRamp,
    ramp_edge_cdf,
)
from flighttrain.filters import first_order_lowpass, second_order_lowpass
from flighttrain.forward import Input, linear_pitch
from flighttrain.torque import smallscale_scenario

NOISE_DEG = 0.029  # single rope, Table 4.4
RPM, ON, OFF, END, FACTOR = 20, 20.0, 41.0, 52.0, 0.7
PULSE_S = 0.5
BIN = 4  # the diagnosis's bin_samples: 25 Hz


@pytest.fixture(scope="module")
def rig():
    system = flighttrain.load_system("single")
    sc0 = smallscale_scenario(RPM, torque_factor=FACTOR, t_on=ON, t_off=OFF, after_off_s=END - OFF)
    return system, sc0


def _scenario(sc0, factor, d_on, d_off):
    sc = eqx.tree_at(
        lambda s: (s.t_on, s.constant_s), sc0, (sc0.t_on + d_on, sc0.constant_s + d_off - d_on)
    )
    return sc.scale_torque(factor)


def _profile_input(sc0, profile) -> Input:
    """The nominal pulses with edges ``profile(s)`` (0 -> 1 at s = 0, back at s = L),
    tabulated every ms: piecewise linear, exact in the linear engine."""
    g = _grid(np.arange(0.0, 3.0, 1e-3))
    return _tabulated(sc0, g, profile(g - ON) - profile(g - OFF))


def _grid(fine):
    """Sample times: the run's ends and ``fine`` after motor-on and after motor-off."""
    return np.unique(np.concatenate([[0.0, END], ON + fine, OFF + fine]))


def _tabulated(sc0, g, tau) -> Input:
    """The piecewise-linear `Input` through ``tau`` (units of the nominal pulse's torque
    vector) at the times ``g``."""
    v = np.asarray(sc0.accel_torque[0])
    return Input(
        edges=jnp.asarray(g),
        value=jnp.asarray(tau[:-1, None] * v),
        slope=jnp.asarray((np.diff(tau) / np.diff(g))[:, None] * v),
    )


def _torque_at(inp: Input, t):
    i = np.clip(np.searchsorted(np.asarray(inp.edges), t, side="right") - 1, 0, len(inp.value) - 1)
    e = np.asarray(inp.edges)
    return np.asarray(inp.value)[i] + np.asarray(inp.slope)[i] * (t - e[i])[:, None]


def _lsq(res, u0):
    """Levenberg-Marquardt (finite differences) on ``res(u)`` (noise units):
    ``(u, rms, worst)``."""
    r = scipy.optimize.least_squares(res, np.asarray(u0, float), method="lm")
    e = res(r.x)
    return r.x, float(np.sqrt(np.mean(e**2))), float(np.max(np.abs(e)))


# ----------------------------------------------------------------------------- ramp


def test_edge_cdf_members_and_monotone():
    x = np.linspace(0, 1, RAMP_BINS + 1)
    np.testing.assert_allclose(ramp_edge_cdf(0.0), x, atol=1e-15)
    np.testing.assert_allclose(ramp_edge_cdf(-1.0), x**3 * (10 - 15 * x + 6 * x * x), atol=1e-15)
    np.testing.assert_allclose(
        ramp_edge_cdf(1.0), (1 - np.exp(-5 * x)) / (1 - np.exp(-5)), atol=1e-15
    )
    for s in np.linspace(-1, 1, 201):
        f = np.asarray(ramp_edge_cdf(s))
        assert f[0] == 0 and abs(f[-1] - 1) < 1e-15 and np.all(np.diff(f) >= 0)
    # the shape has a slope at its start (0): a fit can leave the linear ramp
    assert abs(float(jax.grad(lambda s: ramp_edge_cdf(s)[2])(0.0))) > 1e-3


@pytest.mark.parametrize("rise, shape", [(0.2, -1.0), (0.2, 0.0), (0.8, 0.6), (0.8, 1.0)])
def test_ramp_is_the_rectangle_convolved(rig, rise, shape):
    """The torque is v (F(s) - F(s - L)) at every time (F the edge, linear between
    knots), the linear member is today's trapezoid, and the impulse is the nominal one."""
    _, sc0 = rig
    ctx = types.SimpleNamespace(scenario=sc0)
    inp = TorqueRamp().modify_input(
        Input.from_scenario(sc0), {"rise_s": rise, "edge_shape": shape}, ctx
    )
    knots, cdf = rise * np.linspace(0, 1, RAMP_BINS + 1), np.asarray(ramp_edge_cdf(shape))

    def edge(s):
        return np.interp(s, knots, cdf, left=0.0, right=1.0)

    t = np.sort(np.concatenate([np.linspace(0, END, 20001), ON + knots, OFF + PULSE_S + knots]))
    v = np.asarray(sc0.accel_torque[0])
    want = edge(t - ON) - edge(t - ON - PULSE_S) - edge(t - OFF) + edge(t - OFF - PULSE_S)
    np.testing.assert_allclose(_torque_at(inp, t), want[:, None] * v, atol=1e-12)
    if shape == 0.0:  # the trapezoid: a box of width r convolved with the 0.5 s rectangle
        box = np.clip(t - ON, 0, rise) - np.clip(t - ON - PULSE_S, 0, rise)
        np.testing.assert_allclose(want[t < OFF], box[t < OFF] / rise, atol=1e-12)
    fine = np.linspace(ON - 1, ON + 4, 200001)
    imp = np.trapezoid(_torque_at(inp, fine)[:, 1], fine)
    assert abs(imp - PULSE_S * v[1]) < 1e-6 * abs(PULSE_S * v[1])


def _effect_model(rig, eff, names):
    """``(system, sc0, ts, model)``: ``model(x)`` the pitch (deg, every 0.04 s) with the
    drive effect ``eff`` at ``x[0], x[1]`` (its parameters ``names``) and the torque
    factor and motor-on/off shifts ``x[2:5]``, through the exact-linear engine."""
    system, sc0 = rig
    ts = jnp.arange(0.0, END, 0.04)

    @jax.jit
    def model(x):
        sc = _scenario(sc0, x[2], x[3], x[4])
        ctx = types.SimpleNamespace(scenario=sc)
        inp = eff.modify_input(Input.from_scenario(sc), dict(zip(names, x[:2])), ctx)
        return jnp.rad2deg(linear_pitch(system, inp, ts))

    return system, sc0, ts, model


@pytest.fixture(scope="module")
def ramp_model(rig):
    return _effect_model(rig, TorqueRamp(), ("rise_s", "edge_shape"))


def _fit_ramp(model, y, x0, shape_free):
    def res(u):
        s = math.tanh(u[1]) if shape_free else 0.0
        return (np.asarray(model(jnp.asarray([math.exp(u[0]), s, *u[2:]]))) - y) / NOISE_DEG

    u0 = [math.log(x0[0]), math.atanh(x0[1]), 1.0, 0.0, 0.0]
    return _lsq(res, u0)


@pytest.mark.parametrize(
    "form, start",
    [
        (gb.LagRamp(tau_s=0.2), (0.5, 0.9)),  # the diagnosis's extra start
        # a start on the S-curve side: from the spec's (0.15 s, 0) the fit goes to the
        # lag side (0.53 s, +1, shifts 0.15 s), a local optimum 0.10 noise rms at worst
        (gb.SCurveRamp(width_s=0.5), (0.3, -0.5)),
    ],
    ids=["first_order_lag", "s_curve"],
)
def test_ramp_fits_generator_forms(ramp_model, form, start):
    """torque_ramp fits family b's first-order lag (tau 0.2 s, 5 noise rms of effect) and
    quintic S-curve (0.5 s, 8 noise rms) within 0.1 noise rms at every sample; for the
    lag the linear ramp alone leaves 10x more (the lag the shape parameter is for)."""
    system, sc0, ts, model = ramp_model
    y = np.rad2deg(
        np.asarray(linear_pitch(system, _profile_input(sc0, lambda s: form.torque(s, 1, 0.5)), ts))
    )
    nominal = np.asarray(model(jnp.asarray([1e-3, 0.0, 1.0, 0.0, 0.0])))
    assert np.max(np.abs(y - nominal)) > 3 * NOISE_DEG  # the effect is there
    _, rms, worst = _fit_ramp(model, y, start, shape_free=True)
    assert worst < 0.1, (rms, worst)
    if isinstance(form, gb.LagRamp):
        _, rms_lin, _ = _fit_ramp(model, y, (0.3, 0.0), shape_free=False)
        assert rms_lin > 5 * rms, (rms_lin, rms)


# ----------------------------------------------------------------------------- recorder


@pytest.fixture(scope="module")
def recorded(rig):
    """The nominal run at the recorder's 100 Hz (``ts``, ``y0``), and the candidate: the
    model at the diagnosis's 25 Hz bins (bin-mean times) through `second_order_lowpass`."""
    system, sc0 = rig
    ts = jnp.arange(0.0, END, 0.01)
    t_bins = ts.reshape(-1, BIN).mean(axis=1)

    def base(x, t):
        return jnp.rad2deg(linear_pitch(system, Input.from_scenario(_scenario(sc0, *x)), t))

    @jax.jit
    def model(x):
        return second_order_lowpass(base(x[2:], t_bins), BIN * 0.01, x[0], x[1])

    return ts, np.asarray(jax.jit(base)(jnp.asarray([1.0, 0.0, 0.0]), ts)), model


@pytest.mark.parametrize(
    "form, max_rms, max_worst",
    [
        ("butterworth4", 0.12, 0.7),  # measured 0.091, 0.53
        ("rc", 0.01, 0.05),  # 0.0008, 0.006
        ("moving_average", 0.04, 0.3),  # 0.019, 0.145
        ("moving_average_decimated", 0.07, 0.45),  # 0.034, 0.23
    ],
)
def test_lowpass_fits_recorder_forms(recorded, form, max_rms, max_worst):
    """sensor_lowpass (second order, zeta in [0.5, 3]) fits a 1 Hz recorder filter of
    every form within the noise of the diagnosis's 25 Hz bins (0.0145 deg): a 4th-order
    Butterworth (its higher-order knee is the residual: 0.09 bin-noise rms, 0.5 at
    worst), an RC, a 44-sample moving average, and one decimated by 3 and held (its
    staircase, which no filter makes, is the residual)."""
    ts, y0, model = recorded
    fn = {
        "butterworth4": gb.Butterworth4(cutoff_hz=1.0).apply,
        "rc": lambda x: np.asarray(first_order_lowpass(jnp.asarray(x), ts, 1 / (2 * math.pi))),
        "moving_average": gb.MovingAverageChain(window=44, decimation=1).apply,
        "moving_average_decimated": gb.MovingAverageChain(window=44, decimation=3).apply,
    }[form]
    y = fn(y0)
    assert np.max(np.abs(y - y0)) > 4 * NOISE_DEG
    y = y.reshape(-1, BIN).mean(axis=1)  # the diagnosis's bins; noise rms / 2 per bin

    def res(u):
        zeta = 0.5 * 6.0 ** ((math.tanh(u[1]) + 1) / 2)  # the spec's [0.5, 3] (log)
        x = jnp.asarray([math.exp(u[0]), zeta, *u[2:]])
        return (np.asarray(model(x)) - y) / (NOISE_DEG / math.sqrt(BIN))

    # the diagnosis's starts (the spec's and `SensorLowpass.extra_starts`), tau and zeta
    eff = SensorLowpass()
    starts = [(eff.param_specs()[0].start, eff.param_specs()[1].start)]
    starts += [(d["tau_s"], d["zeta"]) for d in eff.extra_starts()]
    fits = [
        _lsq(res, [math.log(t0), math.atanh(2 * math.log(z0 / 0.5) / math.log(6) - 1), 1, 0, 0])
        for t0, z0 in starts
    ]
    _, rms, worst = min(fits, key=lambda f: f[1])
    assert rms < max_rms and worst < max_worst, (rms, worst)


# ----------------------------------------------------------------------------- stop


def _stop_input(sc0, stop_torque) -> Input:
    """The nominal start rectangle and the stop ``stop_torque(s)`` (N m about pitch,
    ``s`` from motor-off, negative) along the pulse's torque vector, tabulated every ms
    (the start's step over its first ms)."""
    g = _grid(np.arange(-1e-3, 8.0, 1e-3))
    pitch_nm = abs(float(sc0.accel_torque[0][1]))
    return _tabulated(sc0, g, ((g >= ON) & (g < ON + PULSE_S)) + stop_torque(g - OFF) / pitch_nm)


def _half_sine_stop(peak_nm, min_rundown_s, impulse):
    """Family a's run-down (`generators.GradualStop`): ``-T sin(pi s / T_d)`` over its
    duration, impulse ``impulse``."""
    dur = ga.GradualStop(peak_brake_torque_nm=peak_nm, min_rundown_s=min_rundown_s).duration(
        impulse
    )
    amp = impulse * math.pi / (2 * dur)
    return lambda s: np.where(
        (s >= 0) & (s < dur), -amp * np.sin(np.pi * np.clip(s, 0, dur) / dur), 0.0
    )


@pytest.fixture(scope="module")
def stop_model(rig):
    return _effect_model(rig, GradualStop(), ("brake_nm", "stop_shape"))


def test_gradual_stop_off_is_the_nominal_stop(stop_model):
    system, sc0, ts, model = stop_model
    nominal = np.rad2deg(np.asarray(linear_pitch(system, Input.from_scenario(sc0), ts)))
    off = GradualStop().off()
    y = np.asarray(model(jnp.asarray([off["brake_nm"], off["stop_shape"], 1.0, 0.0, 0.0])))
    assert np.max(np.abs(y - nominal)) < 0.01 * NOISE_DEG


@pytest.mark.parametrize(
    "family, peak, other, max_worst, min_gain",
    [
        ("b", 0.3, 0.5, 0.45, 1.3),  # measured worst 0.37 (constant brake 0.55)
        ("b", 0.6, 0.7, 0.45, 3.0),  # 0.36 (1.42)
        ("b", 1.0, 0.8, 0.3, 3.0),  # 0.22 (0.90)
        ("a", 0.3, 0.5, 0.2, 5.0),  # 0.15 (1.03)
        ("a", 0.6, 0.4, 0.06, 5.0),  # 0.04 (0.28)
        ("a", 1.0, 0.6, 0.04, 5.0),  # 0.03 (0.18)
    ],
)
def test_gradual_stop_fits_rundown_forms(stop_model, family, peak, other, max_worst, min_gain):
    """gradual_stop, from its start (0.5 N m, shape 0), fits both generators' run-downs
    (4-10 noise rms of effect): family b's Coulomb plus viscous brake
    (`generators_b.ViscousStop`, peak ``peak`` N m, viscous fraction ``other``) and family
    a's half-sine (`generators.GradualStop`, ``other`` its minimum run-down in s). Its
    shape is the torque ramp's rate profile, no member of which is either form; the
    constant brake alone (shape 0, the form before the shape) leaves ``min_gain`` times
    more at the worst sample."""
    system, sc0, ts, model = stop_model
    impulse = PULSE_S * abs(float(sc0.accel_torque[0][1]))
    if family == "b":
        form = gb.ViscousStop(peak_brake_torque_nm=peak, viscous_fraction=other)
        stop = lambda s: form.torque(s, impulse)  # noqa: E731
    else:
        stop = _half_sine_stop(peak, other, impulse)
    y = np.rad2deg(np.asarray(linear_pitch(system, _stop_input(sc0, stop), ts)))
    nominal = np.asarray(model(jnp.asarray([1000.0, 0.0, 1.0, 0.0, 0.0])))
    assert np.max(np.abs(y - nominal)) > 3 * NOISE_DEG  # the effect is there

    def worst(shape_free):
        def res(u):
            x = jnp.asarray([math.exp(u[0]), math.tanh(u[1]) if shape_free else 0.0, *u[2:]])
            return (np.asarray(model(x)) - y) / NOISE_DEG

        return _lsq(res, [math.log(0.5), 0.0, 1.0, 0.0, 0.0])[2]

    shaped, constant = worst(True), worst(False)
    assert shaped < max_worst and constant > min_gain * shaped, (shaped, constant)
