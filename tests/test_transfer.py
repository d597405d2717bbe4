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
    for r in tr.RULES:
        v = np.asarray(tr.transfer_k(ks, r, modes["quad"], modes["spb2"]))
        one = [float(tr.transfer_k(k, r, modes["quad"], modes["spb2"])) for k in ks]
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
