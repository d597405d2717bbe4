"""Held-out noise-spectrum evidence (`flighttrain.noise_evidence`) and its null on
SYNTHETIC none-set noise (`experiments/blind_noise_calibration.py`, dev seeds)."""

from __future__ import annotations

import math
import types

import numpy as np
import pytest
from experiments import blind_noise_calibration as cal

from flighttrain import noise_evidence as ne
from flighttrain.effects import SensorLowpass


def test_null_on_none_set_noise():
    """Quiet noise of dev none sets (declared 3 Hz filter, quantised) scored at a 50 ms
    low-pass it did not go through: mean near 1/2 (chi-bar^2), nothing extreme."""
    d = cal.noise_null(range(1000, 1006), tau_s=0.05)
    assert d.size == 12 and np.all(d >= 0)
    assert d.mean() < 1.3, d
    assert d.max() < 15.0, d


def _fold_setup(filt):
    rng = np.random.default_rng(3)
    ds = cal.quiet_dataset(1001, suspension="single")
    if filt is not None:
        import dataclasses

        runs = []
        for r in ds.runs:
            x = filt(rng.standard_normal(r.t.size + 300) * 0.03)[300:]
            runs.append(dataclasses.replace(r, pitch_deg=np.round(x / 1e-3) * 1e-3))
        ds = dataclasses.replace(ds, runs=tuple(runs))
    eff = SensorLowpass()
    ws = types.SimpleNamespace(effect=lambda name: eff)
    folds = [
        (f"trial {k}", [r.run_id for r in ds.runs if r.trial == k]) for k in (1, 2)
    ]
    # each fold's TRAINING globals: the filter the training runs taught (here given)
    heldout = types.SimpleNamespace(
        globals_by_fold={name: {"tau_s": 0.2, "zeta": 1 / math.sqrt(2)} for name, _ in folds}
    )
    return ds, ws, folds, heldout


def test_heldout_evidence_per_fold():
    from scipy.signal import butter, lfilter

    b, a = butter(2, 0.8, fs=100.0)
    ds, ws, folds, ho = _fold_setup(lambda x: lfilter(b, a, x))
    ev = ne.heldout_noise_evidence(ws, ("sensor_lowpass",), ho, folds, ds, 0.5)
    assert ev["tested"] and ev["n_tests"] == 2
    assert [g["fold"] for g in ev["groups"]] == ["trial 1", "trial 2"]
    assert all(g["deviance"] > 100 for g in ev["groups"])  # each fold's held-out runs see it
    # the spectra a diagnosis computes once (`fold_spectra`) give the same evidence
    given = ne.heldout_noise_evidence(ws, ("sensor_lowpass",), ho, folds, ds, 0.5,
                                      spectra=ne.fold_spectra(ds, 0.5, folds))
    assert given == ev
    ds, ws, folds, ho = _fold_setup(None)
    white = ne.heldout_noise_evidence(ws, ("sensor_lowpass",), ho, folds, ds, 0.5)
    assert white["deviance"] < 10
    none = ne.heldout_noise_evidence(ws, (), ho, folds, ds, 0.5)
    assert not none["tested"] and none["n_tests"] == 0 and none["deviance"] == 0.0


def test_add_noise_term_null():
    cmp = {"s": dict(delta_chi2=10.0, null_mean=1.0, null_sd=2.0, z=4.5)}
    ref = {"s": dict(deviance=0.0, n_tests=0)}
    cand = {"s": dict(deviance=20.0, n_tests=4)}
    out = ne.add_noise_term(cmp, ref, cand)["s"]
    assert out["delta_chi2"] == 30.0 and out["null_mean"] == pytest.approx(1.0 + 0.5 * 4)
    assert out["null_sd"] == pytest.approx(math.sqrt(4.0 + 1.25 * 4))
    assert out["z"] == pytest.approx((30.0 - 3.0) / out["null_sd"])
    assert out["noise_deviance"] == 20.0 and cmp["s"]["delta_chi2"] == 10.0  # input untouched
