"""The fit: recovery of the hidden parameters of an independently made data folder."""

import dataclasses
import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from flighttrain import FlightTrainError, fit, imu
from flighttrain.cli import main

DATA = Path(__file__).parent / "data" / "imu_folder_example"
TRUTH = json.loads((Path(__file__).parent / "data" / "imu_folder_example_truth.json").read_text())
CASE = TRUTH["cases"][0]


@pytest.fixture(scope="module")
def dataset():
    return imu.load_folder(DATA)


@pytest.fixture(scope="module")
def result(dataset):
    return fit.fit(dataset, engine="linear")


def test_recovers_hidden_parameters(result):
    """The independent implementation's k and torque factor, within 3 standard errors."""
    assert result.converged, result.messages
    for susp in ("quad", "single"):
        for name in ("rayleigh_k", "torque_factor"):
            truth = CASE[name]
            p = result.parameters[f"{name}_{susp}"]
            z = (p["value"] - truth) / p["stderr"]
            assert abs(z) < 3, (
                f"{name}_{susp}: {p['value']:.4f} ± {p['stderr']:.4f}, truth {truth:.4f}")
            tol = 0.06 if name == "rayleigh_k" else 0.02
            assert abs(p["value"] / truth - 1) < tol, f"{name}_{susp}"
            assert not p["at_bound"]


def test_residuals_are_noise(result):
    for run in result.runs:
        assert 0.9 < run["chi2_per_sample"] < 1.1, run
        assert abs(run["lag1_autocorrelation"]) < 0.05, run
        assert abs(run["nuisance"]["shift_on_s"]) < 0.5
    assert not result.identifiability["at_bound"]
    assert not result.identifiability["no_effect"]


def test_noise_estimate_matches_table_4_4(result):
    for run in result.runs:
        expected = 0.012 if run["suspension"] == "quad" else 0.029
        assert run["noise_deg"] == pytest.approx(expected, rel=0.05)


def test_held_parameter_and_excluded_runs(dataset, result):
    """A profile point: k held 2 stderr above its optimum raises the loss by ~2 (chi2/2)."""
    p = result.parameters["rayleigh_k_single"]
    held = fit.fit(dataset, engine="linear", theta0=result.theta,
                   fixed={"rayleigh_k_single": p["value"] + 2 * p["stderr"]})
    assert held.parameters["rayleigh_k_single"]["fixed"]
    assert 1.0 < held.loss - result.loss < 4.0  # Laplace: 0.5 * 2^2 = 2
    subset = [r.run_id for r in dataset.runs if r.advertised_rpm != 20]
    part = fit.fit(dataset, engine="linear", theta0=result.theta, exclude_runs=subset)
    assert len(part.runs) == 6
    se_all = result.parameters["torque_factor_single"]["stderr"]
    assert part.parameters["torque_factor_single"]["stderr"] > se_all


def test_diffrax_check_at_the_linear_optimum(dataset):
    """The diffrax stage: the nonlinear residuals, run after run, equal the plain
    vmapped nonlinear solve (records of two lengths), the linear-vs-nonlinear difference
    is reported (tiny at the rig's amplitudes) and no correction is needed at the linear
    optimum."""
    import equinox as eqx
    import jax.numpy as jnp

    keep = ("quad_20rpm_cw_t1", "quad_20rpm_cw_t2", "quad_10rpm_cw_t1")  # two lengths
    small = dataclasses.replace(dataset, runs=tuple(r for r in dataset.runs if r.run_id in keep))
    nl = fit.fit(small, suspension="quad", engine="diffrax", robust_start=False)
    assert nl.engine == "diffrax" and nl.converged and nl.iterations["linear_lm_converged"]
    lengths = np.asarray(nl.batches["quad"].mask).sum(axis=1)
    assert len(set(lengths.tolist())) == 2  # records of two lengths (10 and 20 rpm)
    one_by_one = fit.nonlinear_residuals(nl.problem, jnp.asarray(nl.theta))["quad"]
    plain = eqx.filter_jit(lambda p, th: p.residuals(th, "diffrax"))(nl.problem, nl.theta)["quad"]
    w = np.asarray(nl.problem.w["quad"])
    assert np.max(np.abs(np.asarray(one_by_one - plain)) / np.where(w > 0, w, 1.0)) < 1e-7  # deg
    check = nl.nonlinear_check
    assert check.corrections == 0 and 0 < check.max_abs_diff_deg["quad"] < 1e-3
    assert check.first_step_over_stderr < 0.05
    assert nl.iterations["lm_history"][0] == pytest.approx(nl.loss, rel=1e-12)


def test_recorder_lowpass_equals_scipy_butterworth():
    """The model's recorder filter against scipy's second-order Butterworth (`lfilter`
    started in steady state at the first sample)."""
    import jax
    import jax.numpy as jnp
    from scipy import signal

    y = np.cumsum(np.random.default_rng(0).normal(size=256)) * 0.01
    b, a = signal.butter(2, 3.0, fs=100.0)
    ref, _ = signal.lfilter(b, a, y, zi=signal.lfilter_zi(b, a) * y[0])
    got = np.asarray(jax.jit(fit.recorder_lowpass)(jnp.asarray(y), 0.01, 3.0))
    assert np.max(np.abs(got - ref)) < 1e-12 * np.max(np.abs(ref))


def test_pp_comparison_and_summary_mode(result):
    rows = fit.pp_comparison(result)
    assert len(rows) == 12
    summary = fit.fit_pp_table(fit.measured_table())
    f_quad = summary["parameters"]["torque_factor_quad"]
    assert 0.1 < f_quad["value"] < 1.0 and f_quad["stderr"] > 0
    assert "phase" in summary["caveat"]


def _tree_hash(folder: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(p.name.encode() + p.read_bytes())
    return h.hexdigest()


def test_cli_fit_writes_calibration_and_leaves_data_untouched(tmp_path, capsys):
    folder = tmp_path / "data"
    folder.mkdir()
    keep = [f"quad_20rpm_cw_t{i}" for i in (1, 2)]
    lines = (DATA / "manifest.csv").read_text().splitlines()
    (folder / "manifest.csv").write_text(
        "\n".join([lines[0]] + [ln for ln in lines[1:] if ln.split(",")[0] in keep]) + "\n")
    for run in keep:
        shutil.copy(DATA / f"{run}.csv", folder / f"{run}.csv")
    before = _tree_hash(folder)
    out = tmp_path / "out"
    code = main(["fit", str(folder), "--engine", "linear", "--out", str(out)])
    cap = capsys.readouterr()
    assert code == 0, cap.err
    assert _tree_hash(folder) == before
    cal = json.loads((out / "calibration.json").read_text())
    assert set(cal["parameters"]) == {"rayleigh_k", "torque_factor"}
    for p in cal["parameters"].values():
        assert p["stderr"] > 0
    assert cal["data"]["sha256"] == imu.load_folder(folder).fingerprint()
    assert (out / "overview.png").exists() and (out / "fit_quad_20rpm_cw_t1.png").exists()
    assert str(out) in cap.out
    # bad input: exit 2, one line, nothing written
    bad = tmp_path / "bad.toml"
    bad.write_text('[parameters.rayleigh_k]\nshare = "sometimes"\n')
    code = main(["fit", str(folder), "--recipe", str(bad), "--out", str(tmp_path / "o2")])
    err = capsys.readouterr().err
    assert code == 2 and "share" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o2").exists()
    code = main(["fit", str(folder), "--out", str(folder / "inside")])
    assert code == 2 and "data folder" in capsys.readouterr().err
    assert _tree_hash(folder) == before


def test_recipe_errors(tmp_path):
    bad = tmp_path / "r.toml"
    bad.write_text("[parameters.rayleigh_k]\nstart = 5.0\nbounds = [10.0, 20.0]\n")
    with pytest.raises(FlightTrainError, match="0 < lower < start < upper"):
        fit.load_recipe(bad)
    bad.write_text("[parameters.gravity]\nstart = 9.8\n")
    with pytest.raises(FlightTrainError, match="unknown"):
        fit.load_recipe(bad)
    rec = fit.load_recipe(Path(__file__).parents[1] / "fitting" / "shared.toml")
    assert rec.share == {"rayleigh_k": "shared", "torque_factor": "shared"}
    bad.write_text("[nuisance]\nshift_sd_s = -0.2\n")
    with pytest.raises(FlightTrainError, match="nuisance.shift_sd_s: a positive number"):
        fit.load_recipe(bad)
    bad.write_text("[nuisance]\nshift_bound_s = 1.5\nshift_sd_s = 0.25\n")
    rec = fit.load_recipe(bad)
    assert (rec.shift_bound_s, rec.shift_sd_s) == (1.5, 0.25)


def test_shift_prior_is_shift_over_sd():
    """The prior residual of a motor-time shift is shift / sd: sd half the bound by
    default (the bound read as 2 sigma), or the recipe's shift_sd_s."""
    for rec, sd in ((fit.default_recipe(), 0.25), (fit.default_recipe(shift_bound_s=1.5,
                                                                     shift_sd_s=0.3), 0.3)):
        assert fit.shift_sd(rec) == sd
        u = 0.7
        shift = rec.shift_bound_s * np.tanh(u)
        assert fit.shift_prior_scale(rec) * np.tanh(u) == pytest.approx(shift / sd, rel=1e-12)


def test_hac_long_run_fft_equals_direct_sum_and_andrews_bandwidth():
    """The FFT form of the Bartlett long-run sum equals the direct lag loop to 1e-12
    relative; Andrews' AR(1) bandwidth: 1 for white residuals, grows with rho, capped at N/4."""
    from flighttrain.fit import _bartlett_long_run, andrews_bandwidth

    rng = np.random.default_rng(3)
    s = rng.normal(size=(700, 3))
    s[:, 1] += np.convolve(s[:, 0], np.ones(7) / 7, "same")
    for big_l in (0, 5, 33, 120, 699):
        ref = s.T @ s
        for lag in range(1, big_l + 1):
            c = s[lag:].T @ s[:-lag]
            ref += (1 - lag / (big_l + 1)) * (c + c.T)
        np.testing.assert_allclose(_bartlett_long_run(s, big_l), ref, rtol=1e-12, atol=1e-9)
    assert andrews_bandwidth(0.0, 20000) == 1
    widths = [andrews_bandwidth(r, 20000) for r in (0.3, 0.6, 0.9, 0.985)]
    assert widths == sorted(widths) and widths[-1] == 509  # 1.1447 (alpha N)^(1/3), ceil
    assert andrews_bandwidth(0.999, 400) == 100


def test_calibration_is_typed_and_round_trips(dataset, result):
    """calibration.json from the typed `Calibration` reads back to itself; the estimates
    are keyed by `ParamKey`, the solver state is apart (`FitState`)."""
    from flighttrain.calibrate import Calibration, FitState, ParamKey
    from flighttrain.outputs import jsonable

    cal = jsonable(fit.calibration_dict(result, dataset))
    assert Calibration.from_json(cal).to_json() == cal
    typed = result.calibration(dataset)
    assert isinstance(result.state, FitState) and result.theta is result.state.theta
    key = ParamKey("rayleigh_k", "single")
    assert typed.estimates[key].value == result.parameters[str(key)]["value"]
    assert typed.for_suspension("single")["rayleigh_k"] is typed.estimates[key]
    assert result.layout.physical_key("rayleigh_k", "single") == key


def test_hac_stderr_at_the_fit_bandwidth_is_the_fit_stderr(result):
    """uncertainty.hac_stderr with lag factor 1 recomputes the fit's HAC errors."""
    from flighttrain import uncertainty

    se = uncertainty.hac_stderr(result, lag_factor=1.0)
    assert list(se) == list(result.parameters)
    for name, p in result.parameters.items():
        assert se[name] == pytest.approx(p["stderr"], rel=1e-9), name
