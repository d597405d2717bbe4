"""Sim-to-real gap diagnosis: the effect library and `flighttrain diagnose`.

The blind sets in tests/data/blind_ci are SYNTHETIC (experiments/blind_benchmark.py,
layout ci, seed 20251214; see that folder's README); what each hides is in
tests/data/blind_ci_truth.json, outside the folders the tool reads.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from flighttrain import diagnose as diag
from flighttrain import fit as fitmod
from flighttrain.cli import main
from flighttrain.effects import LIBRARY
from flighttrain.imu import load_folder

DATA = Path(__file__).parent / "data"
BLIND = DATA / "blind_ci"
THESIS_PP = Path(__file__).resolve().parents[1] / "data" / "thesis" / "measured_pp.csv"
TRUTH = {
    s["set_id"]: s["effect"] for s in json.loads((DATA / "blind_ci_truth.json").read_text())["sets"]
}
# the candidates the CI check offers (the full library is the experiment's job): the two
# hidden effects of the CI sets, each a decoy for the other and for the `none` set
CANDIDATES = "backlash,com_shift"
RANKING_KEYS = {
    "effect",
    "heldout_rms_before_deg",
    "heldout_rms_after_deg",
    "shrink_fraction",
    "delta_bic",
    "params",
}


# ----------------------------------------------------------------------------- effects


@pytest.fixture(scope="module")
def small_data():
    """Two runs of a CI set (10 and 20 rpm, trial 1), binned as the diagnosis does."""
    ds = load_folder(BLIND / "set_03")
    keep = [r for r in ds.runs if r.trial == 1]
    import dataclasses

    return diag.bin_dataset(dataclasses.replace(ds, runs=tuple(keep)), 4)


def _predictions(ws, theta, active=()):
    return ws.predictions_at(theta, active)


EXACT_OFF = ("backlash", "com_shift", "gyro_drift")


@pytest.fixture(scope="module")
def base_and_exact(small_data):
    recipe = fitmod.default_recipe()
    base_ws = diag.Workspace(small_data, [], recipe)
    exact_ws = diag.Workspace(small_data, [LIBRARY[n]() for n in EXACT_OFF], recipe)
    return base_ws, exact_ws


# Effects whose `off` values sit at a parameter bound rather than at an exact identity,
# and the largest change (deg) that bound leaves in the prediction of the small data
# (measured: torque_ramp 7.1e-4 with a 1 ms rise, gradual_stop 5.7e-4 with a 1000 N m
# brake, sensor_lowpass 2.0e-4 with tau = 0.1 ms: its lag 2 zeta tau times the pitch
# rate; friction 2.8e-5 at 1e-5 N m, drag 2.6e-6 at 1e-2 N m s^2; all five off together
# 1.4e-3). The single rope's noise is 0.029 deg rms per 100 Hz sample.
BOUND_OFF = {
    ("torque_ramp", "gradual_stop", "sensor_lowpass", "coulomb_friction", "quadratic_drag"): 2e-3
}


def test_effects_off_reproduce_base_model(base_and_exact, small_data):
    """Inactive in the workspace's mask (the effects not tried), every effect leaves the
    base model's prediction as it is, to roundoff: 1e-15 of its largest value (measured
    4.5e-16; bit for bit until the closed form summed each conjugate pair of modes once,
    `flighttrain.solve.closed_form._folded_sum`, whose reduction XLA compiles apart in
    each program). Active at their `off` values (a fit's start, `at_off`), backlash (the
    nominal 0.5 s rectangle after a dead-zone delay below 1e-8 s: 3.7e-8 deg measured),
    com_shift (zero offset) and gyro_drift (zero drift) predict what the base model
    predicts to 1e-7 deg; the bound-limited ones to within their stated size."""
    base_ws, exact_ws = base_and_exact
    theta_b = base_ws.with_active(base_ws.theta0, ())
    base = _predictions(base_ws, theta_b)
    th = exact_ws.transfer(base_ws, theta_b)
    pred = _predictions(exact_ws, th)
    off = _predictions(exact_ws, exact_ws.at_off(th, EXACT_OFF), EXACT_OFF)
    for s in base:
        scale = float(np.max(np.abs(base[s])))
        np.testing.assert_allclose(pred[s], base[s], rtol=0, atol=1e-15 * scale)
        np.testing.assert_allclose(off[s], base[s], rtol=0, atol=1e-7)
    recipe = fitmod.default_recipe()
    for names, tol in BOUND_OFF.items():
        ws = diag.Workspace(small_data, [LIBRARY[n]() for n in names], recipe)
        th = ws.transfer(base_ws, theta_b)
        pred = _predictions(ws, th)
        off = _predictions(ws, ws.at_off(th, names), names)
        for s in base:
            np.testing.assert_allclose(pred[s], base[s], rtol=0, atol=1e-12)
            dev = float(np.max(np.abs(off[s] - base[s])))
            assert dev < tol, (names, dev)


def test_effects_compose_by_superposition(base_and_exact):
    """Base + backlash + com_shift: both reshape or add drive torque, so the linear
    model's change is the sum of the single effects' changes; each is nonzero."""
    _, ws = base_and_exact
    names = ("backlash", "com_shift")
    values = {"contact_s": 0.02, "dead_deg": 3.0, "com_offset_m": 0.003}

    def theta(active):
        th = ws.with_active(ws.theta0, active)
        for n in active:
            for g in ws.effect_globals[n]:
                spec = ws.layout.global_specs[ws.gidx[g]]
                th[ws.gidx[g]] = spec.to_internal(values[spec.name])
        return th

    base = _predictions(ws, theta(()))
    both = _predictions(ws, theta(names), names)
    singles = {n: _predictions(ws, theta((n,)), (n,)) for n in names}
    for s in base:
        for n in names:
            assert np.max(np.abs(singles[n][s] - base[s])) > 1e-3, n
        total = sum(singles[n][s] - base[s] for n in names)
        np.testing.assert_allclose(both[s] - base[s], total, rtol=0, atol=1e-9)


# ----------------------------------------------------------------------------- CLI, blind


@pytest.mark.parametrize("set_id", ["set_01", "set_03"])
def test_cli_blind_verdict(set_id, tmp_path, capsys):
    """`flighttrain diagnose` on a CI blind set: the verdict is the hidden effect."""
    out = tmp_path / "diag"
    code = main(
        [
            "diagnose",
            str(BLIND / set_id),
            "--out",
            str(out),
            "--effects",
            CANDIDATES,
            "--max-effects",
            "1",
        ]
    )
    assert code == 0, capsys.readouterr().err
    res = json.loads((out / "diagnosis.json").read_text())
    assert res["verdict"] == TRUTH[set_id]
    assert {"verdict", "ranking", "where"} <= set(res)
    assert len(res["ranking"]) == 2
    for e in res["ranking"]:
        assert RANKING_KEYS <= set(e)
        assert e["effect"] in CANDIDATES.split(",")
    top = res["ranking"][0]
    if TRUTH[set_id] != "none":
        assert top["effect"] == TRUTH[set_id] and top["passes"]
        assert top["shrink_fraction"] > 0.5
        assert top["heldout_rms_after_deg"] < top["heldout_rms_before_deg"]
        # the calibration `flighttrain report` reuses: k and factor with errors
        assert {"value", "stderr"} <= set(top["parameters"]["rayleigh_k"])
        assert {"value", "stderr"} <= set(top["parameters"]["torque_factor"])
    else:
        assert not any(e["passes"] for e in res["ranking"])
    # where: per phase (overall, per suspension, per suspension and rpm, per run), per
    # band, per feature, and what carries the gap
    where = res["where"]
    assert {
        "overall",
        "by_suspension",
        "by_group",
        "per_run",
        "bands",
        "features",
        "carriers",
    } <= set(where)
    assert set(where["overall"]["phases"]) == set(diag.PHASES)
    assert (out / "diagnosis.md").read_text().startswith("#")
    assert (out / "diagnosis.png").stat().st_size > 10_000
    assert "wrote" in capsys.readouterr().out


@pytest.mark.slow
def test_cli_backlash_near_miss_is_ranked_first(tmp_path, capsys):
    """set_02 hides backlash at about its detection limit (largest change 0.10 deg of the
    noise-free 20 rpm record, 3.4 noise rms; see the set's README). The diagnosis must
    point at it: ranked first with strong in-sample evidence and a held-out gain when a
    trial is left out. Its verdict is `none` because leaving an rpm out (two speeds, one
    left) stays below z = 3: the documented near miss, tested as such (not skipped)."""
    out = tmp_path / "diag"
    code = main(["diagnose", str(BLIND / "set_02"), "--out", str(out), "--effects", CANDIDATES,
                 "--max-effects", "1"])
    assert code == 0, capsys.readouterr().err
    res = json.loads((out / "diagnosis.json").read_text())
    assert TRUTH["set_02"] == "backlash"
    top = res["ranking"][0]
    assert top["effect"] == "backlash"
    assert top["delta_bic"] < -10
    assert top["heldout"]["leave_trial_out"]["z"] > 3


# ----------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--effects", "backlash,warp_drive"], "unknown effect 'warp_drive'"),
        (["--effects", ","], "--effects: empty list"),
        (["--max-effects", "0"], "--max-effects must be at least 1"),
        (["--cv", "fast"], "--cv must be linear or exact"),
        (["--time-unit", "h"], "--time-unit must be s, ms or us"),
        (["--out", str(BLIND / "set_01" / "out")], "lies inside the input folder"),
    ],
)
def test_cli_bad_input_one_line_exit_2(args, fragment, capsys):
    code = main(["diagnose", str(BLIND / "set_01"), *args])
    err = capsys.readouterr().err
    assert code == 2
    assert fragment in err
    assert len(err.strip().splitlines()) == 1 and err.startswith("flighttrain: error:")
    assert not (BLIND / "set_01" / "out").exists()


def test_cli_missing_inputs_exit_2(tmp_path, capsys):
    assert main(["diagnose", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["diagnose", "--out", str(tmp_path / "o")]) == 2
    assert "give a DATA_DIR" in capsys.readouterr().err
    bad = tmp_path / "pp.csv"
    bad.write_text("suspension,advertised_rpm,peak,measured_deg\nsingle,20,start,0.4\n")
    assert main(["diagnose", "--pp-table", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "lacks columns ['measured_err_deg']" in err and len(err.strip().splitlines()) == 1


def test_pp_table_trailing_comments_read_the_same_rows(tmp_path):
    """A ``#`` after a row's cells starts a comment, as pandas' ``comment="#"`` read it, but
    not inside a quoted cell; rows keep their line numbers, and a bad row is still named by
    file and row in one line."""
    import pandas as pd

    from flighttrain import FlightTrainError
    from flighttrain.data.pp_table import read_pp_table

    plain = read_pp_table(THESIS_PP)
    lines = THESIS_PP.read_text(encoding="utf-8").splitlines()
    noted = [ln if ln.startswith("#") else f"{ln}  # note, with a comma" for ln in lines]
    noted[5] = '"quad","20",18.99,"start",0.044,0.020,0.008#"a quote"'
    (tmp_path / "noted.csv").write_text("\n".join(noted) + "\n", encoding="utf-8")
    got = read_pp_table(tmp_path / "noted.csv")
    pd.testing.assert_frame_equal(got, plain)
    assert got.attrs["lines"] == plain.attrs["lines"]

    header = "suspension,advertised_rpm,peak,measured_deg,measured_err_deg,note"
    (tmp_path / "quoted.csv").write_text(
        f'{header}\nsingle,20,start,0.4,0.05,"no #1, kept" # cut\n', encoding="utf-8")
    assert list(read_pp_table(tmp_path / "quoted.csv")["note"]) == ["no #1, kept"]

    bad = tmp_path / "bad.csv"
    bad.write_text(f"{header.removesuffix(',note')}\n# a line\nsingle,20,start,0.4,0.05 # ok\n"
                   "single,20,start,0.4,-1 # err\n", encoding="utf-8")
    with pytest.raises(FlightTrainError) as e:
        read_pp_table(bad)
    assert str(e.value) == f"{bad}: row 4: measured_err_deg must be > 0, got -1.0"


# ----------------------------------------------------------------------------- recorder noise


def _noise_dataset(rng, filt=None, lowpass_hz=None, n_runs=6):
    """Runs of 20 s of quiet SYNTHETIC noise (0.03 deg rms, quantised to 1e-3 deg) before a
    motor-on at 20.5 s; ``filt(x)`` colours the noise (a recorder filter)."""
    import dataclasses

    from flighttrain.imu import Dataset, Run

    runs = []
    t = np.arange(2100) / 100.0
    for i in range(n_runs):
        x = rng.standard_normal(t.size + 300) * 0.03
        x = (filt(x) if filt else x)[300:]
        x = np.round(x / 1e-3) * 1e-3
        runs.append(
            Run(
                run_id=f"r{i}", file=f"r{i}.csv", suspension="single", advertised_rpm=10,
                load_rpm=10, direction="cw", trial=i + 1, motor_on_s=20.5, motor_off_s=40.0,
                lowpass_hz=lowpass_hz, sample_rate_hz=100, notes="", metadata={}, t=t,
                pitch_deg=x,
            )
        )
    return dataclasses.replace(Dataset(folder=Path("synthetic"), runs=()), runs=tuple(runs))


def _butter(cutoff_hz):
    from scipy.signal import butter, lfilter

    b, a = butter(2, cutoff_hz, fs=100.0)
    return lambda x: lfilter(b, a, x)


def _rc_gain(tau):
    return lambda f: 1.0 / (1.0 + (2 * np.pi * f * tau) ** 2)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recorder_noise_evidence_null_white(seed):
    """White noise: no evidence for a filter, whatever filter is proposed (null mean 1/2:
    a one-sided test of one fraction), nor for noise left unfiltered by a declared one."""
    rng = np.random.default_rng(seed)
    for ds in (_noise_dataset(rng), _noise_dataset(rng, lowpass_hz=3.0)):
        (spec,) = diag.noise_spectra(ds, guard_s=0.5)
        for tau in (0.02, 0.1, 0.3):
            ev = diag.recorder_noise_evidence(spec, _rc_gain(tau)(spec["freqs_hz"]))
            assert 0.0 <= ev["deviance"] < 6.0, (seed, tau, ev)


def test_recorder_noise_evidence_filtered():
    """Noise through an undeclared 0.8 Hz Butterworth: overwhelming evidence for a
    low-pass; noise through a declared 3 Hz filter (the thesis's quad recorder): none."""
    rng = np.random.default_rng(5)
    (spec,) = diag.noise_spectra(_noise_dataset(rng, _butter(0.8)), guard_s=0.5)
    ev = diag.recorder_noise_evidence(spec, _rc_gain(0.2)(spec["freqs_hz"]))
    assert ev["deviance"] > 1000 and ev["fraction_filtered"] > 0.9
    (spec,) = diag.noise_spectra(_noise_dataset(rng, _butter(3.0), lowpass_hz=3.0), 0.5)
    ev = diag.recorder_noise_evidence(spec, _rc_gain(0.2)(spec["freqs_hz"]))
    assert ev["deviance"] < 6.0, ev


def test_heldout_scores_include_shift_prior(small_data):
    """Each held-out run's chi2 is its samples' plus its motor-time shift prior (shift /
    sd at the refitted shifts), the same by one Gauss-Newton step as by refitting."""
    ws = diag.Workspace(small_data, [], diag.diagnosis_recipe())
    sol = ws.solve((), ws.with_active(ws.theta0, ()), max_iter=40)
    fl = [(rid, [rid]) for rid in ws.run_ids]  # leave each run (one per speed) out
    lin = diag.heldout_linear(ws, sol, fl)
    ex = diag.heldout_exact(ws, sol, fl)
    for ho in (lin, ex):
        for rid in ho.chi2:
            assert ho.prior[rid].shape == (2,)  # motor-on and motor-off shifts
    # independently of the diagnosis's workspace: the held-out run fitted on its own by
    # `flighttrain.fit` (its own residuals and prior) with the globals held at the fold's
    # refitted values. Both minimise the same chi2 over the run's nuisance, each to a
    # loss (chi2 / 2) within GN_TOL = 1e-3 of the minimum: chi2 agrees to 4e-3 + slack.
    import dataclasses

    import jax.numpy as jnp

    for rid in ex.chi2:
        one = dataclasses.replace(small_data, runs=(small_data.by_id(rid),))
        alone = fitmod.fit(one, diag.diagnosis_recipe(), engine="linear",
                           fixed=ex.globals_by_fold[rid], robust_start=False)
        theta = jnp.asarray(alone.theta)
        e2 = float(sum(np.sum(np.asarray(r) ** 2)
                       for r in alone.problem.residuals(theta, "linear").values()))
        p_alone = np.asarray(alone.problem.prior_residuals(theta))
        np.testing.assert_allclose(p_alone, ex.prior[rid], atol=0.02)
        assert ex.chi2[rid] == pytest.approx(e2 + float(p_alone @ p_alone), abs=0.01), rid
        assert ex.chi2[rid] - e2 == pytest.approx(float(p_alone @ p_alone), abs=0.01), rid
        assert lin.chi2[rid] == pytest.approx(ex.chi2[rid], rel=2e-3)
        np.testing.assert_allclose(lin.prior[rid], ex.prior[rid], atol=0.05)


def test_workspace_jacobian_columns_match_finite_differences(base_and_exact):
    """The workspace's directional Jacobian (free globals of the active effects, every
    nuisance parameter) against central differences of its residuals, and the padded
    problem's residuals equal to the unpadded batch's on the real samples."""
    _, ws = base_and_exact
    active = ("backlash",)
    theta = ws.with_active(ws.theta0, active, start=active)
    free = ws.free_mask(active)
    problem = ws.problem_for(None, active)
    _, jtj, jtr, blocks = ws.normal_equations(problem, theta, free)
    full = ws.full_blocks(blocks)
    s = ws.layout.suspensions[0]
    r0, jac = full[s]
    cols = [i for i in np.where(free)[0] if i < ws.layout.n_global] + [
        ws.layout.n_global + j for j in range(ws.layout.n_nuisance(s))
    ]
    for c in cols:
        h = 1e-5
        step = np.zeros_like(theta)
        if c < ws.layout.n_global:
            step[c] = h
        else:  # the same nuisance parameter in every run
            step[ws.nus[s][:, c - ws.layout.n_global]] = h
        up = ws.predictions_at(theta + step, active)[s]
        down = ws.predictions_at(theta - step, active)[s]
        fd = (up - down) / (2 * h) / ws.batches[s].sigma[:, None] * ws.batches[s].mask
        scale = max(float(np.max(np.abs(jac[:, :, c]))), 1e-6)
        assert np.max(np.abs(fd - jac[:, :, c])) < 1e-4 * scale, ws.layout.global_names[c] if (
            c < ws.layout.n_global) else ws.layout.nuisance_names[s][c - ws.layout.n_global]
    # J^T r and J^T J assembled from the blocks (the prior's rows added)
    f = np.where(free)[0]
    assert np.all(np.isfinite(jtj[np.ix_(f, f)])) and np.all(np.diag(jtj)[f] > 0)
    np.testing.assert_allclose(ws.loss(problem, theta), 0.5 * float(np.sum(r0**2)) + 0.5 * float(
        np.sum(np.asarray(problem.prior_residuals(theta)) ** 2)), rtol=1e-12)
    assert ws.problem.inputs[s].t.shape[1] % 256 == 0 and r0.shape[1] == ws.batches[s].t.shape[1]
