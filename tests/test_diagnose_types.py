"""The diagnosis's typed result (`flighttrain.diagnose.Diagnosis`): it reads a
diagnosis.json and writes back exactly what it read, and its refit is the one the report
propagates (`flighttrain.report.diagnosis_view.diagnosed_calibration`); the P-P table
diagnosis runs end to end."""

import copy
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from flighttrain import diagnose as diag
from flighttrain.diagnose import CandidateScore, Diagnosis, Round
from flighttrain.report.diagnosis_view import diagnosed_calibration
from flighttrain.transfer import Calibrated

GOLDEN = Path(__file__).parent / "golden" / "diagnosis.json"


@pytest.fixture(scope="module")
def payload():
    return json.loads(GOLDEN.read_text(encoding="utf-8"))


def test_from_json_to_json_round_trip(payload):
    d = Diagnosis.from_json(payload)
    assert isinstance(d.rounds[0], Round)
    assert all(isinstance(e, CandidateScore) for e in d.ranking)
    assert d.ranking == d.rounds[0].ranking
    assert d.to_json() == payload  # every key and value, the ranking (round 1's) included
    assert diag.to_json(payload) == payload


def test_to_json_drops_the_spectrum_arrays_only(payload):
    result = copy.deepcopy(payload)
    result["timing"] = {"total_s": 1.0}
    for s, sp in result["where"]["spectrum"].items():
        sp.update(freqs_hz=np.arange(3.0), residual_psd=np.ones(3), noise_psd=np.ones(3))
    out = Diagnosis.from_json(result).to_json()
    assert set(out["where"]["spectrum"][s]) == {"mode_freqs_hz"}
    assert out["timing"] == {"total_s": 1.0}
    assert {k: v for k, v in out.items() if k not in ("where", "timing")} == {
        k: v for k, v in payload.items() if k != "where"
    }


def test_frozen(payload):
    d = Diagnosis.from_json(payload)
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.verdict = "x"
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.ranking[0].score = 0.0


def test_refit_is_the_reports(payload):
    """For each candidate taken as the verdict, the typed refit equals the report's (k,
    torque factor, covariance, source), with and without a fallback calibration."""
    d = Diagnosis.from_json(payload)
    if d.verdict == "none":
        assert d.refit("single") == (None, "none")
    fallback = Calibrated(suspension="single", k=2.0, f=0.5, cov=np.diag([0.04, 0.0025]),
                          source="base")
    for e in d.ranking:
        v = dataclasses.replace(d, verdict=e.effect)
        view = dict(v.to_json(), available=True)
        for fb in (None, fallback):
            got, name = v.refit("single", fb)
            want, want_name = diagnosed_calibration(view, "single", fb)
            assert name == want_name == e.effect
            assert got is not None and want is not None
            assert (got.k, got.f, got.source) == (want.k, want.f, want.source)
            np.testing.assert_array_equal(got.cov, want.cov)
            assert got.k == e.parameters.get("rayleigh_k_single", e.parameters.get("rayleigh_k"))[
                "value"
            ]


def test_refit_of_a_class_verdict_is_none(payload):
    d = Diagnosis.from_json(payload)
    names = [e.effect for e in d.ranking]
    cls = dataclasses.replace(d, verdict="|".join(names))
    assert cls.refit("single") == (None, "|".join(names))


@pytest.mark.slow
def test_pp_table_diagnosis_runs_and_renders():
    """The P-P table diagnosis on the thesis table (one candidate and one that cannot act
    on a P-P value): its structure and its markdown."""
    from flighttrain import fit

    pp = diag.pp_table_diagnosis(fit.measured_table(), candidates=["torque_ramp", "gyro_drift"])
    assert pp["candidates"] == ["torque_ramp"]
    assert set(pp["not_acting_on_pp"]) == {"gyro_drift"}
    d = pp["suspensions"]["single"]
    assert [e["effect"] for e in d["ranking"]] == ["torque_ramp"]
    assert d["base"]["dof"] == len(d["rows"]) - 2
    assert d["ranking"][0]["chi2"] <= d["base"]["chi2"] + 1e-9  # the off value is a start
    assert set(d["start_stop_ratio"]) == {"measured", "base", "torque_ramp"}
    md = diag.pp_markdown(pp)
    assert md.startswith("# Which effect") and "torque_ramp" in md and "gyro_drift" in md


def test_markdown_of_the_typed_result_is_that_of_its_json(payload):
    """`markdown` renders a `Diagnosis` (what `diagnose` returns) and the content of a
    diagnosis.json the same way."""
    d = Diagnosis.from_json(payload)
    text = diag.markdown(d)
    assert text == diag.markdown(payload)
    assert f"`{d.verdict}`" in text
