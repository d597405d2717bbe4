"""The report's "what this rig can and cannot see": the blind benchmark's detection limits
read (checked, typed), the scaling of trials and noise, the page's section, and a bad
file refused in one line before any work. The limits here are made up for the test
(not a benchmark's)."""

import json
import math
from pathlib import Path

import pytest

from flighttrain.cli import main
from flighttrain.errors import FlightTrainError
from flighttrain.report.detection import (
    NOT_GIVEN,
    DetectionLimits,
    EffectLimit,
    detection_html,
    load_detection_limits,
)

SET_01 = Path(__file__).parent / "data" / "blind_ci" / "set_01"  # SYNTHETIC (its README)

DOC = dict(
    commit="c0ffee" * 6,
    command="python experiments/blind_benchmark.py --registry r.toml",
    master_seed=7,
    noise_reference="single",
    noise_rms_deg=0.029,
    detection_limits=dict(
        com_shift=dict(mag50_noise=0.5, mag90_noise=1.0, n_sets=30, below_tested=True,
                       largest_physical_noise=6.0),
        backlash=dict(mag50_noise=2.0, mag90_noise=5.0, n_sets=40, below_tested=False,
                      largest_physical_noise=2.5),
        quadratic_drag=dict(mag50_noise=None, mag90_noise=None, n_sets=20,
                            largest_physical_noise=0.002),
    ),
)


def test_trials_and_noise_follow_the_tests_scaling():
    e = EffectLimit("backlash", 2.0, 5.0, 40, largest_physical_noise=2.5)
    assert e.trials_factor() == 4  # (5 / 2.5)^2
    assert "4x the trials" in e.verdict() and "noise / 2" in e.verdict()
    assert EffectLimit("x", 0.5, 1.0, 3, largest_physical_noise=6.0).trials_factor() == 1
    assert EffectLimit("x", 0.5, 3.0, 3, largest_physical_noise=1.0).trials_factor() == 9
    assert EffectLimit("x", None, None, 3, largest_physical_noise=1.0).trials_factor() is None
    assert "not seen" in EffectLimit("x", None, None, 3).verdict()
    factor = EffectLimit("x", 1.0, 7.0, 3, largest_physical_noise=2.0).trials_factor()
    assert factor == math.ceil(3.5**2)


def test_file_read_and_the_page_section(tmp_path):
    path = tmp_path / "detection_limits.json"
    path.write_text(json.dumps(DOC))
    lim = load_detection_limits(path)
    assert isinstance(lim, DetectionLimits) and lim.master_seed == 7
    js = lim.to_json()
    assert js["available"] and [e["effect"] for e in js["effects"]] == list(
        DOC["detection_limits"])
    assert js["effects"][1]["trials_factor"] == 4
    page = "\n".join(detection_html(js))
    assert "can and cannot see" in page and "SYNTHETIC" in page
    assert "&le; 1" in page  # censored below: an upper bound
    assert "0.145 deg" in page  # backlash mag90 5 x 0.029 deg
    assert "not reached" in page and "not seen" in page
    absent = "\n".join(detection_html(NOT_GIVEN))
    assert "no detection limits given" in absent


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.pop("commit"), "missing key 'commit'"),
        (lambda d: d.update(detection_limits={}), "must map effects"),
        (lambda d: d["detection_limits"]["backlash"].update(mag90_noise=-1.0),
         "backlash.mag90_noise"),
        (lambda d: d["detection_limits"]["backlash"].pop("n_sets"), "needs mag50_noise"),
    ],
)
def test_malformed_files_name_file_and_key(tmp_path, edit, message):
    doc = json.loads(json.dumps(DOC))
    edit(doc)
    path = tmp_path / "d.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(FlightTrainError, match=message) as err:
        load_detection_limits(path)
    assert str(path) in str(err.value)


def test_report_refuses_a_bad_file_before_any_work(tmp_path, capsys):
    bad = tmp_path / "limits.json"
    bad.write_text("{not json")
    out = tmp_path / "o"
    code = main(["report", str(SET_01), "--out", str(out), "--detection-limits", str(bad)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert not out.exists()
    assert len(err) == 1 and "--detection-limits" in err[0] and "limits.json" in err[0]


def test_pooled_runs_name_every_master_seed(tmp_path):
    """Limits pooled from several registered runs (`experiments/blind_pooled.py`'s
    ``runs`` block) name every run's master seed on the page; a malformed block is one
    error naming the file."""
    path = tmp_path / "detection_limits.json"
    runs = dict(v3=dict(master_seed=7), supplement=dict(master_seed=8))
    path.write_text(json.dumps(dict(DOC, runs=runs)))
    js = load_detection_limits(path).to_json()
    assert js["pooled_seeds"] == [7, 8]
    assert "master seeds 7 and 8" in "\n".join(detection_html(js))
    path.write_text(json.dumps(dict(DOC, runs=dict(v3=dict(seed=7)))))
    with pytest.raises(FlightTrainError, match="detection_limits.json: 'runs'"):
        load_detection_limits(path)
