"""Scoring and detection limits of the registered blind benchmark, on SYNTHETIC verdict
tables (no diagnosis runs)."""

import math

import numpy as np
import pytest
from experiments import blind_scoring as bs

EFFECTS = ("backlash", "com_shift")


def test_outcomes():
    assert bs.outcome("backlash", "backlash") == "top1"
    assert bs.outcome("backlash", "sensor_lowpass") == "wrong_name"
    assert bs.outcome("backlash", "none") == "none"
    assert bs.outcome("backlash", "sensor_lowpass|torque_ramp") == "class_without_truth"
    assert bs.outcome("torque_ramp", "sensor_lowpass|torque_ramp") == "class_with_truth"
    assert bs.outcome("none", "none") == "top1"
    assert bs.outcome("none", "gyro_drift") == "wrong_name"


def test_isotonic_pools_violators():
    fit = bs.isotonic(np.array([0, 1, 0, 1, 1, 0, 1.0]))
    assert np.all(np.diff(fit) >= 0)
    assert fit.tolist() == pytest.approx([0, 0.5, 0.5, 2 / 3, 2 / 3, 2 / 3, 1])
    assert np.sum(fit) == pytest.approx(4.0)  # least squares keeps the mean


def test_detection_limit_of_a_known_logistic_curve():
    # P(correct) = logistic in log magnitude with mag50 = 4, mag90 = 4 * 3**(1/2) ... drawn
    rng = np.random.default_rng(3)
    mags = np.repeat([0.5, 1, 2, 4, 8, 16, 32], 400)
    slope = 2.0
    p = 1 / (1 + np.exp(-slope * (np.log(mags) - math.log(4.0))))
    correct = rng.random(mags.size) < p
    d = bs.detection_limit("backlash", mags, correct)
    assert d.mag50_noise == pytest.approx(4.0, rel=0.1)
    true90 = 4.0 * math.exp(math.log(9) / slope)  # logit(0.9) = ln 9
    assert d.mag90_noise == pytest.approx(true90, rel=0.25)  # linear between the levels
    assert not d.below_tested and not d.above_tested


def test_detection_limit_censored():
    d = bs.detection_limit("x", [1, 2, 4, 8, 16], [0, 0, 0, 1, 0])
    assert d.mag90_noise is None and d.above_tested
    d = bs.detection_limit("x", [1, 2, 4], [1, 1, 1])
    assert d.mag50_noise == 1.0 and d.below_tested
    with pytest.raises(ValueError, match="no set"):
        bs.detection_limit("x", [float("nan")], [1])


def _rows():
    rows = []
    # backlash: seen from 4 noise units up; com_shift always right at >= 2
    for fam in ("a", "b"):
        for m in (1, 2, 4, 8, 16):
            for k in range(10):
                v = "backlash" if m >= 4 else ("none" if k < 9 else "sensor_lowpass")
                rows.append(
                    dict(
                        set_id=f"{fam}{m}{k}",
                        family=fam,
                        part="curve",
                        truth="backlash",
                        verdict=v,
                        magnitude_noise=m,
                    )
                )
                v = "com_shift" if m >= 2 else "none"
                rows.append(
                    dict(
                        set_id=f"c{fam}{m}{k}",
                        family=fam,
                        part="curve",
                        truth="com_shift",
                        verdict=v,
                        magnitude_noise=m,
                    )
                )
        rows += [
            dict(
                set_id=f"h{fam}1",
                family=fam,
                part="headline",
                truth="backlash",
                verdict="backlash",
                magnitude_noise=10.0,
            ),
            dict(
                set_id=f"h{fam}2",
                family=fam,
                part="headline",
                truth="backlash",
                verdict="com_shift",
                magnitude_noise=20.0,
            ),
            dict(
                set_id=f"h{fam}3",
                family=fam,
                part="headline",
                truth="backlash",
                verdict="none",
                magnitude_noise=1.0,
            ),
            dict(
                set_id=f"h{fam}4",
                family=fam,
                part="headline",
                truth="com_shift",
                verdict="backlash|com_shift",
                magnitude_noise=5.0,
            ),
        ]
        rows += [
            dict(
                set_id=f"n{fam}{k}",
                family=fam,
                part="headline",
                truth="none",
                verdict="none" if k else "gyro_drift",
                magnitude_noise=float("nan"),
            )
            for k in range(4)
        ]
    return rows


def test_score_families_and_limits():
    out = bs.score(_rows(), EFFECTS, ("a", "b"))
    lim = out["detection_limits"]
    # backlash: headline 10 ok, 20 wrong, 1 none -> the curve dominates; 90 % between 2 and 4
    assert 2.0 < lim["backlash"]["mag90_noise"] <= 4.5
    assert 1.0 < lim["com_shift"]["mag50_noise"] <= 2.0
    fa = out["families"]["a"]
    assert fa["n_sets"] == 8  # headline only
    assert fa["n_above_limit"] == 3  # backlash 10 and 20, com_shift 5
    assert fa["top1_above_limit"] == pytest.approx(1 / 3)  # the class is not top-1
    assert fa["wrong_name_above_limit"] == pytest.approx(1 / 3)  # backlash named com_shift
    assert fa["false_effect_rate_none"] == pytest.approx(0.25)
    assert fa["none_below_limit"] == 1.0  # the 1-unit backlash set said none
    c = fa["confusion"]
    assert c["com_shift"]["class_with_truth"] == 1 and c["none"]["gyro_drift"] == 1
    assert c["backlash"]["com_shift"] == 1 and c["none"]["none"] == 3
