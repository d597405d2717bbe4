"""Uncertainty: intervals, draws, profile crossings, propagation, the nonlinear check,
and interval coverage on synthetic data from known parameters."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from flighttrain import load_system, torque
from flighttrain import pptable as pt
from flighttrain import transfer as tr
from flighttrain import uncertainty as un


def _cal(k=56.5, f=0.43, sk=6.0, sf=0.03, rho=0.5):
    cov = np.array([[sk**2, rho * sk * sf], [rho * sk * sf, sf**2]])
    return tr.Calibrated(suspension="quad", k=k, f=f, cov=cov)


def test_interval_and_quantiles():
    lo, hi = un.interval(2.0, 0.2)
    np.testing.assert_allclose([lo, hi], [2 * np.exp(-0.1 * un.Z90), 2 * np.exp(0.1 * un.Z90)])
    q = un.quantiles(np.arange(1001.0))
    np.testing.assert_allclose(
        [q["median"], q["lo90"], q["hi90"]], [500.0, 50.0, 950.0], rtol=1e-12
    )
    tab = un.laplace_table({"a": dict(value=2.0, stderr=0.2, stderr_white=0.1)})
    assert tab["a"]["lo90"] == pytest.approx(lo) and tab["a"]["hi90_white"] < hi


def test_draws_match_the_laplace_interval():
    c = _cal()
    k, f = un.draw_calibrated(c, 40000, seed=3)
    assert np.all(k > 0) and np.all(f > 0)
    lo, hi = un.interval(c.k, c.stderr[0])
    q = un.quantiles(k)
    np.testing.assert_allclose([q["median"], q["lo90"], q["hi90"]], [c.k, lo, hi], rtol=0.01)
    lo, hi = un.interval(c.f, c.stderr[1])
    q = un.quantiles(f)
    np.testing.assert_allclose([q["median"], q["lo90"], q["hi90"]], [c.f, lo, hi], rtol=0.01)
    assert np.corrcoef(np.log(k), np.log(f))[0, 1] == pytest.approx(0.5, abs=0.02)
    # same seed, same draws
    k2, _ = un.draw_calibrated(c, 40000, seed=3)
    assert np.array_equal(k, k2)


def test_profile_crossings_exact_for_a_quadratic():
    """For a quadratic profile in log(x), the crossings are the log-normal interval."""
    x0, s = 50.0, 0.12  # s: stderr of log(x)
    x = x0 * np.exp(np.linspace(-3, 3, 7) * s)
    delta = ((np.log(x) - np.log(x0)) / s) ** 2
    lo, hi, closed = un._crossings(x, delta, x0, un.CHI2_1_90)
    assert closed
    np.testing.assert_allclose(
        [lo, hi], [x0 * np.exp(-un.Z90 * s), x0 * np.exp(un.Z90 * s)], rtol=1e-12
    )
    # a grid that stops short is flagged and extrapolated
    lo, hi, closed = un._crossings(x[2:], delta[2:], x0, un.CHI2_1_90)
    assert not closed and lo == pytest.approx(x0 * np.exp(-un.Z90 * s), rel=1e-9)


@pytest.fixture(scope="module")
def spb2_setup():
    spb2 = load_system("spb2")
    modes = (tr.pitch_mode(load_system("quad")), tr.pitch_mode(spb2))
    return spb2, modes


def test_propagate_equals_direct_evaluation(spb2_setup):
    """Summaries equal quantiles of metrics computed draw by draw; P-P is proportional to
    the torque factor; exceedance probabilities are the empirical fractions."""
    spb2, modes = spb2_setup
    c = _cal()
    scs = {"pm6": torque.spb2_scenario("pm6")}
    pred = un.propagate(
        c,
        spb2,
        scs,
        modes,
        rules=("same_k", "same_zeta"),
        n_draws=64,
        seed=5,
        check=False,
        batch_size=32,
    )
    k, f = un.draw_calibrated(c, 64, 5)
    for rule in ("same_k", "same_zeta"):
        kt = np.asarray(tr.transfer_k(k, rule, *modes))
        direct = un.propagate_draws(spb2, scs["pm6"], kt, f, batch_size=64)
        s = pred.summary_for("pm6", rule)
        for key in ("start_pp_deg", "stop_pp_deg", "max_abs_pitch_deg"):
            assert dataclasses.asdict(s.metric(key)) == un.quantiles(direct[key]), key
        assert s.draws.p_exceed_0p1deg == float(np.mean(direct["max_abs_pitch_deg"] > 0.1))
    assert pred.summary_for("pm6", "same_k").draws.n_draws == 64
    assert pred.draws_for("pm6", "same_k")["start_pp_deg"].shape == (64,)
    np.testing.assert_array_equal(pred.k_rig, k)
    with pytest.raises(un.FlightTrainError):
        pred.summary_for("p6m90", "same_k")
    with pytest.raises(dataclasses.FrozenInstanceError):
        pred.wall_s = 0.0


def test_propagate_draws_equal_each_draw_solved_at_its_torque(spb2_setup):
    """`propagate_draws` evaluates each distinct k once and carries it to every draw's
    torque factor: every metric (the stop-phase envelope's included) equals
    `response_metrics` of that draw's own system and scaled scenario (repeated k and the
    zero-damping k included; settle times at an absolute threshold that some draws cross
    and some do not)."""
    envelope = True
    import jax

    from flighttrain.sweep import response_metrics

    spb2, _ = spb2_setup
    sc = torque.spb2_scenario("pm6")
    k = np.array([9.0, 9.0, 1e-8, 1e-8, 300.0, 40.0])
    f = np.array([0.4, 1.3, 0.2, 0.9, 0.6, 0.05])
    thr = 0.004
    got = un.propagate_draws(spb2, sc, k, f, settle_threshold_deg=thr, batch_size=4,
                             phase_envelope=envelope)

    def one(kk, ff):
        return response_metrics(spb2.replace(rayleigh_k=kk), sc.scale_torque(ff),
                                settle_threshold_deg=thr, angles=False, phase_envelope=envelope)

    want = jax.jit(jax.vmap(one))(k, f)
    assert set(got) == set(want)
    for name in want:
        np.testing.assert_allclose(got[name], np.asarray(want[name]), rtol=1e-11, atol=1e-12,
                                   err_msg=name)
    settle = np.asarray(want["settle_time_abs_s"])
    assert np.any(settle > 0) and np.any(settle == 0)  # the threshold is crossed and not
    with pytest.raises(un.FlightTrainError, match="torque factor"):
        un.propagate_draws(spb2, sc, k, -f)


@pytest.mark.slow
def test_nonlinear_check_agrees(spb2_setup):
    spb2, _ = spb2_setup
    chk = un.nonlinear_check(spb2, torque.spb2_scenario("pm6"), [9.0, 700.0], [1.0, 0.43])
    assert chk["ok"] and chk["max_rel_diff"] < 1e-3
    # k = 9, factor 1: the exact-mode numbers of experiments/results/reproduce_thesis.md
    np.testing.assert_allclose(chk["start_pp_nonlinear_deg"][0], 0.0418, atol=5e-5)
    np.testing.assert_allclose(chk["stop_pp_nonlinear_deg"][0], 0.0584, atol=5e-5)


@pytest.mark.slow
def test_interval_coverage_few_seeds():
    """Coverage on synthetic single-rope data from known parameters (the full 50-seed
    figure for both suspensions: experiments/results/coverage.md). With 6 seeds a true
    90% coverage gives at least 4 of 6 hits per parameter with probability 0.98."""
    from experiments.coverage import RECIPE, covered, synthetic_dataset, truth_start

    from flighttrain import fit as fitmod

    rec = dataclasses.replace(RECIPE, lm_maxiter=40)
    hits = {}
    for seed in range(6):
        ds = synthetic_dataset(500 + seed, suspensions=("single",), rpms=(10, 20), trials=(1, 2))
        res = fitmod.fit(ds, rec, engine="linear", theta0=truth_start(ds), robust_start=False)
        for name, c in covered(res).items():
            hits[name] = hits.get(name, 0) + int(c["covered"])
    assert set(hits) == {"rayleigh_k", "torque_factor"}
    for name, h in hits.items():
        assert h >= 4, (name, h)


def test_pp_table_calibration_recovers_known_values_and_the_thesis_single_rope():
    """A table made by the model at (k, f) = (3, 0.5) gives them back, identified; the
    thesis's own table gives the single rope's (k, f) of the P-P diagnosis
    (experiments/results/pp_table_diagnosis.md: 1.56 +/- 0.76, 0.408 +/- 0.036), and
    leaves the quad rope's k unidentified."""
    import pandas as pd

    from flighttrain import fit as fitmod

    rows = []
    k_true, f_true = 3.0, 0.5
    for rpm in (4, 10, 20):
        for peak in ("start", "stop"):
            rows.append(dict(rpm=rpm, peak=peak, value_deg=0.0, err_deg=0.01))
    unit = pt._pp_unit_rows("single", rows, np.array([k_true]))[0]
    table = pd.DataFrame(
        [
            dict(suspension="single", advertised_rpm=r["rpm"], peak=r["peak"],
                 measured_deg=f_true * u, measured_err_deg=0.01 * f_true * u / 0.1)
            for r, u in zip(rows, unit)
        ]
    )
    got = pt.pp_table_calibration(table, ("single",))["single"]
    assert got["identified"] and got["chi2"] < 1e-3  # k interpolated on a log grid
    np.testing.assert_allclose([got["k"], got["f"]], [k_true, f_true], rtol=2e-3)
    real = pt.pp_table_calibration(fitmod.measured_table(ROOT_PP))
    s = real["single"]
    assert s["identified"] and not real["quad"]["identified"]
    assert abs(s["k"] - 1.56) < 0.2 * 0.76 and abs(s["f"] - 0.408) < 0.2 * 0.036
    lo, hi = s["k_interval90"]
    assert lo < s["k"] < hi


ROOT_PP = Path(__file__).resolve().parents[1] / "data" / "thesis" / "measured_pp.csv"


def test_structural_variants_by_key(spb2_setup):
    """`structural` returns each variant's summary under its key, in the given order, and
    equals `propagate`'s for the same calibration and rule; a `Variant` checks its rule
    and mode once, when made."""
    spb2, modes = spb2_setup
    c = _cal()
    scs = {"pm6": torque.spb2_scenario("pm6")}
    variants = [un.Variant("quad_same_zeta", "calibrated (quad), same_zeta", c, "same_zeta"),
                un.Variant(un.NOMINAL_TORQUE, "nominal", c)]
    out = un.structural(variants, spb2, scs, {"quad": modes}, n_draws=32, seed=3)
    assert list(out["pm6"]) == ["quad_same_zeta", un.NOMINAL_TORQUE]
    pred = un.propagate(c, spb2, scs, modes, rules=("same_zeta",), n_draws=32, seed=3,
                        check=False)
    s, p = out["pm6"]["quad_same_zeta"], pred.summary_for("pm6", "same_zeta")
    assert s.metric("start_pp_deg") == p.metric("start_pp_deg") and s.mode == "exact"
    assert s.rule == "same_zeta"
    with pytest.raises(un.FlightTrainError):
        un.Variant("x", "x", c, "no_such_rule")
    with pytest.raises(un.FlightTrainError):
        un.Variant("x", "x", c, "same_k", "approximate")
    with pytest.raises(dataclasses.FrozenInstanceError):
        variants[0].key = "y"
