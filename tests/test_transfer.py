"""Transfer rules: pitch modes against analytic values, each rule's defining property."""

import json

import numpy as np
import pytest

from flighttrain import load_system
from flighttrain import transfer as tr
from flighttrain.cli import main
from flighttrain.errors import FlightTrainError


@pytest.fixture(scope="module")
def modes():
    return {s: tr.pitch_mode(load_system(s)) for s in ("quad", "single", "spb2")}


def _cal(k=56.5, f=0.43, names=("rayleigh_k_quad", "torque_factor_quad")):
    params = {names[0]: dict(value=k, stderr=6.0), names[1]: dict(value=f, stderr=0.03)}
    cov = dict(names=list(names), matrix=[[36.0, 0.05], [0.05, 0.0009]])
    return dict(parameters=params, covariance=cov)


def test_quad_pitch_mode_is_the_pendulum(modes):
    """Single pendulum: J = I_yy + m L^2 about the pulley, omega^2 = m g L / J."""
    q = load_system("quad")
    m, length, i_yy, g = 51.0, 4.11, 19.666, 9.8
    j = i_yy + m * length**2
    np.testing.assert_allclose(modes["quad"].inertia, j, rtol=1e-12)
    np.testing.assert_allclose(modes["quad"].omega, np.sqrt(m * g * length / j), rtol=1e-12)
    # first order in k: zeta = k / (2 J omega)
    for k in (1.0, 9.0, 60.0):
        np.testing.assert_allclose(
            float(modes["quad"].zeta(k)),
            k / (2 * j * modes["quad"].omega),
            rtol=2e-3,
            err_msg=f"k={k}",
        )
    assert q.name == "quad"


@pytest.mark.parametrize("k", [3.0, 9.0, 56.5, 150.0])
def test_rules_defining_properties(modes, k):
    rig, tgt = modes["quad"], modes["spb2"]
    assert float(tr.transfer_k(k, "same_k", rig, tgt)) == k
    np.testing.assert_allclose(
        float(tr.transfer_k(k, "inertia_scaled", rig, tgt)),
        k * tgt.inertia / rig.inertia,
        rtol=1e-12,
    )
    # same_zeta: the damped eigenvalues (a direct solve, not the table) have equal zeta
    k_t = float(tr.transfer_k(k, "same_zeta", rig, tgt))
    z_rig = tr.damped_pitch_zeta(load_system("quad"), k, rig.omega)
    z_tgt = tr.damped_pitch_zeta(load_system("spb2"), k_t, tgt.omega)
    np.testing.assert_allclose(z_tgt, z_rig, rtol=1e-5)
    # and agree with the first-order formula to within the coupling of the modes
    first = k * tgt.inertia * tgt.omega / (rig.inertia * rig.omega)
    np.testing.assert_allclose(k_t, first, rtol=0.05)


def test_rules_vectorised(modes):
    ks = np.array([5.0, 50.0, 500.0])
    amp = np.deg2rad(np.array([0.005, 0.01, 0.02]))
    for r in tr.RULES:
        v = np.asarray(tr.transfer_k(ks, r, modes["quad"], modes["spb2"], amp))
        one = [
            float(tr.transfer_k(k, r, modes["quad"], modes["spb2"], a)) for k, a in zip(ks, amp)
        ]
        np.testing.assert_allclose(v, one, rtol=1e-14)


def test_calibrated_reads_both_namings():
    c = tr.calibrated(_cal(), "quad")
    assert (c.k, c.f) == (56.5, 0.43) and c.cov.shape == (2, 2)
    np.testing.assert_allclose(c.stderr, (6.0, 0.03))
    shared = tr.calibrated(_cal(names=("rayleigh_k", "torque_factor")), "single")
    assert shared.k == 56.5
    with pytest.raises(FlightTrainError, match="rayleigh_k_single"):
        tr.calibrated(_cal(), "single")
    with pytest.raises(FlightTrainError, match="no 'parameters'"):
        tr.calibrated({}, "quad")


def test_transfer_sets_k_and_keeps_factor(modes):
    t = tr.transfer(_cal(), "spb2", "inertia_scaled", modes=(modes["quad"], modes["spb2"]))
    assert float(t.system.rayleigh_k) == pytest.approx(t.k_target)
    assert t.torque_factor == 0.43
    d = t.as_dict()
    assert d["rule"] == "inertia_scaled" and "assumption" in d and d["suspension"] == "quad"
    with pytest.raises(FlightTrainError, match="unknown transfer rule"):
        tr.transfer(_cal(), "spb2", "bogus")


def test_transfer_cli(tmp_path, capsys):
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps(_cal()))
    out = tmp_path / "t"
    code = main(["transfer", str(path), "--rule", "same_k", "--out", str(out)])
    cap = capsys.readouterr()
    assert code == 0, cap.err
    data = json.loads((out / "transfer.json").read_text())
    row = data["rules"]["same_k"]
    assert row["rayleigh_k"] == 56.5
    # nominal SPB2 response: P-P is proportional to the torque factor (k = 9 gives 0.0418)
    assert 0.3 * 0.0418 < row["pm6"]["start_pp_deg"] < 0.6 * 0.0418
    assert str(out) in cap.out
    code = main(["transfer", str(path), "--rule", "nope", "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "unknown transfer rule" in err


# ----------------------------------------------------------------------------- float air


def test_float_air_is_the_stated_drag_formula(modes):
    """zeta_air = 4/(3 pi) H sum 1/2 rho Cd w int |u|^3 ds, written out for SPB2's strips
    from the mass-normalised pitch mode; linear in the amplitude and the density."""
    from flighttrain.linear import dominant_pitch_mode, linearise, undamped_modes

    spb2 = load_system("spb2")
    lin = linearise(spb2)
    idx, _ = dominant_pitch_mode(spb2, "exact", lin)
    phi = np.asarray(undamped_modes(lin)[1])[:, int(idx)]
    t1, t2 = phi[1], phi[4]  # tht1 (ladder), tht2 (payload pitch)
    assert spb2.coordinate_names[1] == "tht1" and spb2.pitch_index == 4
    total = 0.0
    for st in tr.FLOAT_AIR["spb2"].strips:
        s = np.linspace(st.top_m, st.bottom_m, 20001)
        u = s * t1 if st.link == 0 else 75.0 * t1 + s * t2
        total += 0.5 * tr.FLOAT_DENSITY_KG_M3 * st.cd * st.width_m * np.trapezoid(np.abs(u) ** 3, s)
    theta = np.deg2rad(0.01)
    want = 4 / (3 * np.pi) * (theta / abs(t2)) * total
    tgt = modes["spb2"]
    np.testing.assert_allclose(tgt.air_zeta_per_rad * theta, want, rtol=1e-6)
    k = float(tr.transfer_k(50.0, "float_air", modes["quad"], tgt, amplitude_rad=theta))
    np.testing.assert_allclose(float(tgt.zeta(k)), want, rtol=1e-6)
    k2 = float(tr.transfer_k(50.0, "float_air", modes["quad"], tgt, amplitude_rad=2 * theta))
    np.testing.assert_allclose(k2, 2 * k, rtol=1e-6)  # first order: zeta and k linear
    # far below every rig rule at any plausible rig k
    for rule in tr.RIG_RULES:
        assert k < 1e-2 * float(tr.transfer_k(1.0, rule, modes["quad"], tgt))
    with pytest.raises(FlightTrainError, match="float_air"):
        tr.transfer_k(50.0, "float_air", modes["quad"], tgt)


def test_zero_damping_and_zeta_below_the_table(modes):
    tgt = modes["spb2"]
    k = np.asarray(tr.transfer_k(np.array([1.0, 90.0]), "zero_damping", modes["quad"], tgt))
    np.testing.assert_array_equal(k, tr.ZERO_DAMPING_K)
    # below the table zeta is first order in k, and k_for_zeta inverts it
    k0 = tgt.k_grid[0]
    z = float(tgt.zeta(k0 / 100))
    np.testing.assert_allclose(z, tgt.zeta_grid[0] / 100, rtol=1e-12)
    np.testing.assert_allclose(float(tgt.k_for_zeta(z)), k0 / 100, rtol=1e-12)
    z_direct = tr.damped_pitch_zeta(load_system("spb2"), 1e-4, tgt.omega)
    np.testing.assert_allclose(float(tgt.zeta(1e-4)), z_direct, rtol=1e-4)


@pytest.mark.parametrize("k, delay_s", [(tr.ZERO_DAMPING_K, 0.0), (9.0, 0.0), (9.0, 0.7)])
def test_stop_phase_envelope_equals_shifted_scenarios(k, delay_s):
    """Each phase of the envelope equals the stop P-P of the scenario whose constant phase
    is longer by that shift (a full linear solve of the shifted scenario); ``delay_s``:
    the deceleration starts that long after motor-off (Listing A.3's order)."""
    import equinox as eqx
    import jax

    from flighttrain import torque
    from flighttrain.sweep import N_PHASE, response_metrics, stop_phase_envelope

    system = load_system("spb2").replace(rayleigh_k=k)
    sc = torque.spb2_scenario("pm6")
    sc = eqx.tree_at(lambda s: s.motor_off, sc, sc.motor_off - delay_s)
    env = jax.jit(stop_phase_envelope)(system, sc)
    pp = np.asarray(env["stop_pp_phase_deg"])
    period = float(env["phase_period_s"])
    for j in (0, 37, 200):
        d = period * j / N_PHASE
        shifted = eqx.tree_at(
            lambda s: (s.constant_s, s.motor_off), sc, (sc.constant_s + d, sc.motor_off + d)
        )
        want = float(response_metrics(system, shifted, angles=False)["stop_pp_deg"])
        np.testing.assert_allclose(pp[j], want, rtol=1e-9, err_msg=f"j={j}")
    assert float(env["stop_pp_envelope_deg"]) >= pp.max()
    assert float(env["stop_pp_envelope_deg"]) <= pp.max() * 1.01


def test_each_rule_carries_its_k_function(modes):
    """`transfer_k` is the rule's own k function; an unknown rule is refused."""
    ks = np.array([5.0, 50.0])
    amp = np.deg2rad(np.array([0.005, 0.01]))
    for name, rule in tr.RULES.items():
        assert rule.name == name and callable(rule.k)
        np.testing.assert_array_equal(
            np.asarray(rule.k(ks, modes["quad"], modes["spb2"], amp)),
            np.asarray(tr.transfer_k(ks, name, modes["quad"], modes["spb2"], amp)),
        )
    with pytest.raises(FlightTrainError):
        tr.transfer_k(5.0, "no_such_rule", modes["quad"], modes["spb2"])
