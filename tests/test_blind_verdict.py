"""Class verdicts (`flighttrain.verdict`) on hand-made score tables, and their scoring
(`experiments/blind_scoring.py`). No diagnosis runs here."""

from __future__ import annotations

import math

import pytest
from experiments import blind_scoring as scoring

from flighttrain import verdict as v
from flighttrain.diagnose import _class_lines

SCHEMES = ("leave_rpm_out", "leave_trial_out")


def _entry(name, score, z=(5.0, 5.0), passes=True):
    return dict(
        effect=name,
        score=score,
        passes=passes,
        delta_bic=-50.0,
        heldout={s: dict(z=zi) for s, zi in zip(SCHEMES, z)},
    )


def _margin(other, z, sd=10.0):
    """A margin whose z per scheme is ``z`` (chi^2 difference z * sd)."""
    chi2_difference = dict(zip(SCHEMES, [zi * sd for zi in z]))
    return v.margin(other, chi2_difference, dict.fromkeys(SCHEMES, sd * sd), 3.0)


def test_margin_z_and_separation():
    m = v.margin("b", {"x": 40.0, "y": 10.0}, {"x": 100.0, "y": 4.0}, 3.0)
    assert m.by_scheme["x"]["z"] == pytest.approx(4.0) and m.by_scheme["y"]["null_sd"] == 2.0
    assert m.z_min == pytest.approx(4.0) and m.separated
    assert not v.margin("b", {"x": 40.0, "y": 5.0}, {"x": 100.0, "y": 4.0}, 3.0).separated
    with pytest.raises(ValueError, match="no hold-out scheme"):
        v.Margin("b", {}, 3.0)
    with pytest.raises(ValueError, match="bad"):
        v.margin("b", {"x": math.nan}, {"x": 1.0}, 3.0)


def test_separated_winner_is_one_name():
    entries = [_entry("backlash", 300.0), _entry("sensor_lowpass", 120.0)]
    margins = {"sensor_lowpass": _margin("sensor_lowpass", (4.0, 6.0))}
    cls = v.class_verdict(entries, margins, "backlash", 3.0)
    assert cls.members == ("backlash",) and cls.label == "backlash"
    assert cls.separating_measurement == "" and not cls.to_dict()["is_class"]
    assert _class_lines(cls.to_dict()) == []


def test_unseparated_pair_is_a_class_with_its_measurement():
    """Separated in one scheme only: not enough (a claim needs both schemes)."""
    entries = [
        _entry("torque_ramp", 60.0),
        _entry("sensor_lowpass", 55.0, passes=False, z=(2.5, 4.0)),
        _entry("backlash", 10.0, passes=False, z=(0.4, 1.0)),
        _entry("com_shift", -14.0, passes=False, z=(-1.0, -2.0)),
    ]
    margins = {
        "sensor_lowpass": _margin("sensor_lowpass", (0.8, 5.0)),
        "backlash": _margin("backlash", (3.5, 3.2)),
        "com_shift": _margin("com_shift", (0.1, 0.1)),  # no held-out gain: never a member
    }
    cls = v.class_verdict(entries, margins, "torque_ramp", 3.0)
    assert cls.label == "torque_ramp|sensor_lowpass"
    d = cls.to_dict()
    assert d["is_class"] and d["members"] == ["torque_ramp", "sensor_lowpass"]
    margin = d["evidence"]["sensor_lowpass"]["margin_vs_winner"]
    assert margin["leave_rpm_out"]["z"] == pytest.approx(0.8)
    assert "margin_vs_winner" not in d["evidence"]["torque_ramp"]
    assert "noise spectrum" in d["separating_measurement"]
    assert "second sensor" in d["separating_measurement"]
    text = "\n".join(_class_lines(d))
    assert "`torque_ramp`" in text and "`sensor_lowpass`" in text and "separate" in text


def test_members_by_score_and_missing_margin_is_separated():
    entries = [_entry("a_win", 90.0), _entry("b_low", 20.0), _entry("c_mid", 50.0),
               _entry("d", 40.0)]
    margins = {"b_low": _margin("b_low", (1.0, 1.0)), "c_mid": _margin("c_mid", (2.0, 9.0))}
    cls = v.class_verdict(entries, margins, "a_win", 3.0)
    assert cls.members == ("a_win", "c_mid", "b_low")  # winner first, then by score; d: no margin
    with pytest.raises(ValueError, match="not among"):
        v.class_verdict(entries, margins, "zzz", 3.0)


def test_separating_measurement_by_side():
    assert "dead zone" in v.separating_measurement(["backlash", "torque_ramp"])
    # a drive effect against a recorder effect without a named pair: the drive/recorder text
    assert "noise spectrum" in v.separating_measurement(["gradual_stop", "gyro_drift"])
    assert "another drive speed" in v.separating_measurement(["com_shift", "coulomb_friction"])
    assert "amplitudes" in v.separating_measurement(["quadratic_drag", "coulomb_friction"])
    three = v.separating_measurement(["torque_ramp", "sensor_lowpass", "backlash"])
    assert three.count(" vs ") == 3


def test_scoring_reads_class_verdicts():
    """blind_scoring's rules agree: a class with the truth is not wrong and not top-1; it
    has its own confusion column; on a none set it is a false effect."""
    label = "torque_ramp|sensor_lowpass"
    assert scoring.outcome("torque_ramp", label) == "class_with_truth"
    assert scoring.outcome("sensor_lowpass", label) == "class_with_truth"
    assert scoring.outcome("backlash", label) == "class_without_truth"
    assert scoring.outcome("none", label) == "class_without_truth"
    rows = [
        dict(family="b", part="headline", truth="torque_ramp", verdict=label, magnitude_noise=9.0),
        dict(family="b", part="headline", truth="torque_ramp", verdict="torque_ramp",
             magnitude_noise=9.0),
        dict(family="b", part="headline", truth="none", verdict=label, magnitude_noise=math.nan),
    ]
    lim = {"torque_ramp": scoring.DetectionLimit("torque_ramp", 1.0, 2.0, 10, False, False)}
    fam = scoring.family_summary(rows, lim, ["torque_ramp", "sensor_lowpass"])
    assert fam["confusion"]["torque_ramp"]["class_with_truth"] == 1
    assert fam["confusion"]["torque_ramp"]["torque_ramp"] == 1
    assert fam["confusion"]["none"]["class_without_truth"] == 1
    assert fam["top1_above_limit"] == 0.5 and fam["wrong_name_above_limit"] == 0.0
    assert fam["false_effect_rate_none"] == 1.0
