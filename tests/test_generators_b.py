"""Family (b) blind-benchmark generator forms (experiments/generators_b.py): each form's
defining property, checked without a rigid-body solve."""

import math

import numpy as np
import pytest
from experiments import generators_b as gb
from experiments.blind_registry import KNOWN_EFFECTS

FS = 100.0


@pytest.mark.parametrize("e", [0.3, 0.6])
def test_contact_train_restitution_ratio_and_impulse(e):
    bl = gb.ContactBacklash(gap_rad=0.1, contact_stiffness=2e4, restitution=e, load_decel=1.0)
    impulse, omega = 0.4, 2.0
    t, tau, v = bl.simulate(impulse, omega)
    # in flight the payload feels exactly minus the load: a separation is where that starts
    load = impulse / omega * bl.load_decel
    flight = np.isclose(tau, -load, rtol=1e-9)
    sep = np.flatnonzero(flight[1:] & ~flight[:-1]) + 1
    rebound = (v[sep] - omega) / omega  # driven ahead of the motor, relative to omega
    assert len(rebound) >= 2
    assert rebound[0] == pytest.approx(e, rel=0.03)  # first impact from rest
    assert rebound[1] / rebound[0] == pytest.approx(e, rel=0.03)
    # (later ratios fall below e: the load acts during the contacts too)
    dt = t[1] - t[0]
    assert np.sum(tau) * dt == pytest.approx(impulse, rel=1e-3)  # J v_end = H


def test_lag_ramp_time_constant_and_impulse():
    ramp = gb.LagRamp(tau_s=0.1)
    s = np.arange(0, 5, 1e-4)
    y = ramp.torque(s, 2.0, 0.5)
    assert y[int(0.1 / 1e-4)] == pytest.approx(2.0 * (1 - math.exp(-1)), rel=1e-3)
    assert np.sum(y) * 1e-4 == pytest.approx(1.0, rel=1e-3)  # T L


def test_scurve_ramp_is_c2_with_the_impulse():
    ramp = gb.SCurveRamp(width_s=0.2)
    s = np.arange(-0.1, 1.5, 1e-4)
    y = ramp.torque(s, 1.0, 0.5)
    d1 = np.gradient(y, 1e-4)
    i0 = np.searchsorted(s, 0.0)
    assert abs(d1[i0]) < 1e-2 and abs(d1[np.searchsorted(s, 0.2)]) < 1e-2  # flat ends
    assert np.max(d1) == pytest.approx(1.875 / 0.2, rel=1e-2)  # 30/16 / width
    assert np.sum(y) * 1e-4 == pytest.approx(0.5, rel=1e-3)


def test_viscous_stop_impulse_and_end_step():
    st = gb.ViscousStop(peak_brake_torque_nm=0.5, viscous_fraction=0.6)
    s = np.arange(0, 20, 1e-4)
    y = st.torque(s, 0.37)
    assert np.sum(y) * 1e-4 == pytest.approx(-0.37, rel=1e-3)
    tau, t_s = st.times(0.37)
    assert y[np.searchsorted(s, t_s) - 1] == pytest.approx(-0.5 * 0.4, rel=1e-3)  # Coulomb part


def test_gyro_drift_random_walk_variances_grow_as_t_and_t_cubed():
    t = np.arange(0, 100, 0.01)
    rng = np.random.default_rng(5)
    arw = np.array([gb.GyroDriftB(0.0, 1e-3, 0.0).sample(t, rng) for _ in range(400)])
    v = arw.var(axis=0)
    assert v[-1] / (1e-6 * t[-1]) == pytest.approx(1.0, rel=0.2)
    assert v[len(t) // 2] / v[-1] == pytest.approx(0.5, rel=0.25)
    rrw = np.array([gb.GyroDriftB(0.0, 0.0, 1e-4).sample(t, rng) for _ in range(400)])
    w = rrw.var(axis=0)
    assert w[-1] / (1e-8 * t[-1] ** 3 / 3) == pytest.approx(1.0, rel=0.25)
    assert w[len(t) // 2] / w[-1] == pytest.approx(1 / 8, rel=0.3)


def test_com_shift_exact_geometry():
    cs = gb.ComShiftB(offset_along_m=2e-3, offset_perp_m=1e-3, elevation0_deg=84.0)
    w = math.radians(3.78)
    t = np.array([20.0, 41.0, 60.0])
    tau = cs.torque(t, 20.0, 41.0, w)
    a0, a1 = math.radians(84.0), math.radians(84.0) - w * 21.0
    dx = 2e-3 * (math.cos(a1) - math.cos(a0)) - 1e-3 * (math.sin(a1) - math.sin(a0))
    assert tau[0] == 0.0
    assert tau[1] == pytest.approx(-16.33 * 9.8 * dx) and tau[2] == tau[1]  # frozen at off


def test_relative_rate_matrix_single_rope():
    import flighttrain

    b = gb.relative_rate_matrix(flighttrain.load_system("single"))
    qdot = np.array([0.1, 0.2, 0.3, 0.1, 0.2])  # the payload swings with the rope: no slip
    assert np.allclose(b @ qdot, [0.1, 0.2, 0.3, 0.0, 0.0])


def test_butterworth4_cutoff_and_slope():
    bw = gb.Butterworth4(cutoff_hz=2.0)
    n = 6000
    t = np.arange(n) / FS

    def gain(f):
        y = bw.apply(np.sin(2 * np.pi * f * t))[n // 2 :]
        return np.sqrt(2) * np.std(y)

    assert gain(2.0) == pytest.approx(1 / math.sqrt(2), rel=0.02)
    assert gain(0.2) == pytest.approx(1.0, rel=0.01)
    assert 20 * math.log10(gain(8.0) / gain(16.0)) > 22  # 4th order (the 2nd: ~12 dB/oct)


@pytest.mark.parametrize("f", [0.5, 2.0, 3.3])
def test_moving_average_frequency_response(f):
    ma = gb.MovingAverageChain(window=12, decimation=1)
    n = 8000
    x = np.sin(2 * np.pi * f * np.arange(n) / FS)
    g = np.sqrt(2) * np.std(ma.average(x)[n // 2 :])
    expect = abs(math.sin(math.pi * f * 12 / FS) / (12 * math.sin(math.pi * f / FS)))
    assert g == pytest.approx(expect, rel=0.01)


def test_decimation_holds_each_value():
    ma = gb.MovingAverageChain(window=4, decimation=3)
    y = ma.apply(np.arange(12.0))
    assert np.all(y[0:3] == y[0]) and np.all(y[3:6] == y[3]) and y[3] != y[0]
    with pytest.raises(ValueError, match="decimation"):
        gb.MovingAverageChain(window=2, decimation=3)


def test_a_moving_average_longer_than_any_record_is_a_generator_failure():
    """The detection curve's scaling may drive the cut-off towards zero: past
    `MAX_AVERAGE_SAMPLES` the recorder is not made (the benchmark drops the set with the
    reason) instead of allocating a window of ~1e10 samples."""
    from flighttrain.errors import FlightTrainError

    ok = gb.make_effect("sensor_lowpass", dict(form="moving_average", cutoff_hz=0.5, decimation=3))
    assert ok.window == 89
    with pytest.raises(FlightTrainError, match="moving average of 44300000 samples"):
        gb.make_effect("sensor_lowpass", dict(form="moving_average", cutoff_hz=1e-6, decimation=3))


def test_draws_make_every_effect():
    rng = np.random.default_rng(1)
    for name in KNOWN_EFFECTS:  # every effect the registry may name
        gb.make_effect(name, gb.draw_params(name, rng))
    with pytest.raises(ValueError, match="family b has no effect"):
        gb.draw_params("warp_drive", rng)


@pytest.mark.slow
def test_family_b_without_effect_is_family_a():
    """The tabulated drive of family b reproduces family a's analytic rectangles (same
    draws, same solve): the two families differ only in the effect forms."""
    from experiments import generators as gen

    import flighttrain

    system = flighttrain.load_system("quad")
    kw = dict(
        rayleigh_k=40.0,
        torque_factor=0.7,
        seed=11,
        t_on=20.0,
        after_off_s=20.0,
        noise_rms_deg=0.012,
        lowpass_hz=None,
    )
    ta, ra, na, _ = gen.record_run(system, 20, 1, effects={}, **kw)
    tb, rb, nb, _ = gb.record_run(system, 20, 1, effects={}, **kw)
    assert np.array_equal(ta, tb)
    scale = np.max(np.abs(na))
    assert np.max(np.abs(na - nb)) < 0.01 * scale  # the 1 ms table edges vs hard edges
    assert np.std(rb - nb) == pytest.approx(0.012, rel=0.1)  # the recorded noise
