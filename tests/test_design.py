"""Move design (issue 15): constraints, input shapers against their analytic residual,
the objective's gradient, the CSV replay, and the command line's bad options."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from flighttrain.cli import main
from flighttrain.design import (
    DesignOptions,
    DesignRequest,
    move_for,
    read_profile_csv,
    report_section,
    run_request,
)
from flighttrain.design.evaluate import linear_metrics, modes_of, residual_energy
from flighttrain.design.objective import Spread
from flighttrain.design.optimise import loss_function
from flighttrain.design.profile import check_constraints, designed_profile, shape_spec
from flighttrain.design.result import csv_rows
from flighttrain.design.shapers import (
    ei,
    residual_vibration,
    scurve,
    shaped_trapezoid,
    trapezoid,
    zv,
    zvd,
)
from flighttrain.forward import diffrax_pitch
from flighttrain.systems import load_system
from flighttrain.trajectory import window_pp


@pytest.fixture(scope="module")
def quad():
    return load_system("quad")


@pytest.fixture(scope="module")
def move(quad):
    return move_for(quad, rpm=20)


def _constraints_ok(profile, tol=1e-9):
    c = check_constraints(profile)
    angle, rate = profile.move.angle_rad, profile.rate
    assert abs(c["final_angle_error_rad"]) <= tol * angle
    assert abs(c["final_rate_rad_s"]) <= tol * rate
    assert abs(c["start_rate_error_rad_s"]) <= tol * rate
    assert c["peak_torque_nm"] <= c["max_torque_nm"] * (1 + tol)
    _, r, _ = profile.kinematics(jnp.linspace(0.0, float(profile.times()[-1]), 4001))
    assert float(jnp.max(r)) <= rate * (1 + tol) and float(jnp.min(r)) >= -tol * rate


@pytest.mark.parametrize("seed", [0, 1])
def test_designed_profile_meets_constraints(move, seed):
    spec = shape_spec(move, 3.0, knot_s=0.1)
    beta = 3.0 * jax.random.normal(jax.random.PRNGKey(seed), (spec.n_basis,))
    _constraints_ok(designed_profile("designed", move, spec, beta))


def test_torque_limit_binds_exactly(move):
    import dataclasses

    tight = dataclasses.replace(move, max_torque_nm=0.3)  # needs >= 0.25 N m over 2.5 s
    spec = shape_spec(tight, 2.0, knot_s=0.1)
    beta = jnp.zeros(spec.n_basis).at[1].set(6.0)  # a peaked shape, clipped by the blend
    prof = designed_profile("designed", tight, spec, beta)
    assert float(prof.peak_torque_nm()) == pytest.approx(0.3, rel=1e-12)
    _constraints_ok(prof)


def test_baselines_meet_constraints(move, quad):
    m = modes_of(quad)
    for prof in (trapezoid(move), shaped_trapezoid(move, zv(m.omega, m.zeta)),
                 shaped_trapezoid(move, zvd(m.omega, m.zeta)), shaped_trapezoid(move, ei(m.omega)),
                 scurve(move, 3.0)):
        _constraints_ok(prof)
    assert trapezoid(move).duration_s() == pytest.approx(move.trapezoid_duration_s, rel=1e-12)


def test_zv_zvd_analytic_residual():
    w = 2.0
    assert float(residual_vibration(zv(w), w)) < 1e-15
    assert float(residual_vibration(zvd(w), w)) < 1e-15
    assert float(residual_vibration(zv(w, 0.05), w, 0.05)) < 1e-15
    assert float(residual_vibration(ei(w), w)) == pytest.approx(0.05, abs=1e-15)
    # ZVD: zero derivative (residual ~ eps^2), ZV's grows linearly (~ eps)
    for eps in (1e-3, 2e-3):
        assert float(residual_vibration(zv(w), w * (1 + eps))) == pytest.approx(
            np.pi / 2 * eps, rel=1e-2)
    r1, r2 = (float(residual_vibration(zvd(w), w * (1 + e))) for e in (1e-3, 2e-3))
    assert r2 / r1 == pytest.approx(4.0, rel=1e-2)
    h = 1e-5
    deriv = (residual_vibration(zvd(w), w + h) - residual_vibration(zvd(w), w - h)) / (2 * h)
    assert abs(float(deriv)) < 1e-4


@pytest.mark.parametrize("shaper", [zv, zvd, ei])
def test_shaped_trapezoid_residual_matches_formula(quad, move, shaper):
    """On the undamped rig (k = 0: one pitch mode), the residual of the shaped trapezoid
    relative to the trapezoid's is the shaper's V at the actual frequency."""
    sy = quad.replace(rayleigh_k=0.0)
    m = modes_of(sy)
    shp = shaper(m.omega)
    for scale in (1.0, 1.15):
        s2 = sy.replace(g=sy.g * scale**2)
        prof_s, prof_t = shaped_trapezoid(move, shp), trapezoid(move)
        e_shaped, _ = residual_energy(s2, prof_s.to_input(), prof_s.end_indices()[:1], m.coords)
        e_trap, _ = residual_energy(s2, prof_t.to_input(), prof_t.end_indices()[:1], m.coords)
        ratio = float(jnp.sqrt(e_shaped[0] / e_trap[0]))
        expected = float(residual_vibration(shp, m.omega * scale))
        assert ratio == pytest.approx(expected, rel=1e-6, abs=1e-12)


def test_objective_gradient_matches_finite_differences(quad, move):
    m = modes_of(quad)
    spec = shape_spec(move, 2.0, knot_s=0.2, n_basis=6)
    spread = Spread(np.array([9.0, 20.0]), np.ones(2), np.array([1.0, 1.1]))
    loss = jax.jit(loss_function(quad, move, spec, spread, m.coords, m.period_s))
    beta = 0.5 * jax.random.normal(jax.random.PRNGKey(3), (spec.n_basis,))
    grad = jax.grad(loss)(beta)
    h = 1e-5
    for i in range(spec.n_basis):
        e = jnp.zeros(spec.n_basis).at[i].set(h)
        fd = (loss(beta + e) - loss(beta - e)) / (2 * h)
        assert float(grad[i]) == pytest.approx(float(fd), rel=1e-5, abs=1e-8)


def test_csv_is_piecewise_linear_to_tolerance(quad, move):
    spec = shape_spec(move, 2.0, knot_s=0.1)
    prof = designed_profile("designed", move, spec, jnp.zeros(spec.n_basis).at[2].set(1.0))
    for p in (prof, trapezoid(move)):
        rows = csv_rows(p)
        t = rows["time_s"]
        distinct = np.nonzero(np.diff(t) > 0)[0]
        mid = 0.5 * (t[distinct] + t[distinct + 1])
        angle, rate, alpha = p.kinematics(mid)
        interp = lambda col: 0.5 * (rows[col][distinct] + rows[col][distinct + 1])  # noqa: E731
        assert np.max(np.abs(interp("telescope_angle_deg") - np.degrees(angle))) <= (
            1e-6 * np.degrees(move.angle_rad))
        assert np.max(np.abs(interp("telescope_rate_deg_s") - np.degrees(rate))) <= (
            1e-6 * np.degrees(move.rate_rad_s))
        tau = np.asarray(alpha) * move.inertia_col[1]
        assert np.max(np.abs(interp("torque_y_nm") - tau)) <= 1e-9 * move.max_torque_nm


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """A short design (few optimiser steps) through the code path of ``flighttrain design
    quad --rpm 20`` and ``report --run-design quad:20`` (`run_request`)."""
    request = DesignRequest("quad", "20", DesignOptions(steps=10, lm_steps=20, pareto=False))
    out = tmp_path_factory.mktemp("design") / request.folder_name()
    run = run_request(request, out)
    return run, out


def test_nominal_and_robustness_batch_alike_apart(quick_run, quad):
    """The nominal model's metrics and the robustness curve come from one batch (the
    nominal row first): each row as its own batch gives the same numbers."""
    from flighttrain.design.objective import batched_metrics_jit, nominal_spread
    from flighttrain.design.pipeline import ROBUSTNESS_SCALES, _nominal_and_robustness

    run, _ = quick_run
    m = modes_of(quad)
    profiles = run.profiles[:2]
    linear, curves = _nominal_and_robustness(quad, profiles, m, 1.3)  # factor: row 0 only
    n = len(ROBUSTNESS_SCALES)
    scan = Spread(np.full(n, float(quad.rayleigh_k)), np.ones(n), ROBUSTNESS_SCALES)
    for p, lin in zip(profiles, linear):
        alone = batched_metrics_jit(quad, nominal_spread(quad, 1.3), p, m.coords, m.period_s)
        for a, b in zip(jax.tree_util.tree_leaves(lin), jax.tree_util.tree_leaves(alone)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b)[0], rtol=1e-12, atol=0)
        ring = batched_metrics_jit(quad, scan, p, m.coords, m.period_s).ring_pp
        np.testing.assert_allclose(curves[p.name], np.degrees(np.max(np.asarray(ring), axis=1)),
                                   rtol=1e-12, atol=0)
        assert np.array_equal(run.robustness[p.name], curves[p.name])


@pytest.mark.slow
def test_outputs_and_csv_replay(quick_run, quad):
    run, out = quick_run
    design = json.loads((out / "design.json").read_text())
    for name in ("profile", "baseline_trapezoid", "baseline_zv", "baseline_zvd",
                 "baseline_ei", "baseline_scurve"):
        df = pd.read_csv(out / f"{name}.csv")
        assert list(df.columns) == ["time_s", "telescope_angle_deg", "telescope_rate_deg_s",
                                    "torque_x_nm", "torque_y_nm", "torque_z_nm"]
    assert (out / "design.png").stat().st_size > 20_000
    m = modes_of(quad)
    for csv, key in (("profile.csv", "designed"), ("baseline_trapezoid.csv", "trapezoid")):
        inp = read_profile_csv(out / csv)
        prof = next(p for p in run.profiles if p.name == key)
        t_on, a_end, off, d_end, _ = (float(x) for x in prof.times())
        frac = np.linspace(0.0, 1.0, 401)
        ts = jnp.asarray(np.concatenate([a_end + m.period_s * frac, d_end + m.period_s * frac]))
        pitch, code = diffrax_pitch(quad, inp, ts)
        assert int(code) == 0
        pp = np.degrees(np.asarray(window_pp(pitch.reshape(2, 401))))
        rep = design["profiles"][key]
        trap = design["profiles"]["trapezoid"]["nominal_start_pp_deg"]
        # to 1 % of the value, or far below the trapezoid's swing (solver floor)
        for got, want in zip(pp, (rep["nominal_start_pp_deg"], rep["nominal_stop_pp_deg"])):
            assert abs(got - want) <= max(0.01 * want, 1e-7 * trap)


@pytest.mark.slow
def test_design_meets_nominal_target(quick_run):
    run, _ = quick_run
    t = run.result.targets
    assert t["nominal_met"] and t["extra_s"] <= t["budget_s"] + 1e-9
    d = run.result.profile("designed")
    quad = load_system("quad")
    coords = modes_of(quad).coords
    lin = jax.jit(lambda p: linear_metrics(quad, p, coords,
                                           run.result.modes["dominant_period_s"]))(run.profiles[0])
    assert np.degrees(float(lin.ring_pp[0])) == pytest.approx(d.linear_start_pp_deg, rel=1e-9)


@pytest.mark.slow
def test_report_section(quick_run):
    html = report_section(quick_run[0].result, b"\x89PNG fake")
    assert html.startswith("<section") and html.endswith("</section>")
    for name in ("designed", "trapezoid", "zv", "zvd", "ei", "scurve"):
        assert f"<td>{name}</td>" in html
    assert "data:image/png;base64," in html and "met" in html


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["design", "spb2", "--move-deg", "12", "--move-s", "5"], "shortest possible move"),
        (["design", "quad", "--rpm", "20", "--max-extra-s", "-1"], "--max-extra-s"),
        (["design", "quad", "--move-deg", "-3", "--move-s", "30"], "--move-deg"),
        (["design", "quad", "--move-deg", "5", "--move-s", "3"], "angle budget"),
        (["design", "quad", "--rpm", "7"], "--rpm"),
        (["design", "spb2", "--rpm", "20"], "--scenario"),
    ],
)
def test_bad_options_exit_2(argv, needle, capsys, tmp_path):
    code = main(argv + ["--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2
    assert needle in err and len(err.strip().splitlines()) == 1
    assert not list((tmp_path / "o").glob("*")) if (tmp_path / "o").exists() else True
