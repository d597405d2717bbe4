"""An independent check of numbers the report shows (issue 16): tests/test_report.py
recomputes the report with the same library calls; here the modes of the report's
"Modes" section (``linear.mode_table``, report.json's ``modes``) are checked against
closed-form formulas that share no code with the library.

The single-rope rig (systems/single.toml) is a double pendulum: a rope of length L1
with a point mass m1 at its end, and a rigid payload (mass m2, inertia I about its COM,
COM L2 below the rope's end). In each vertical plane its small oscillations obey
M q'' + K q = 0 with, for the absolute angles q = (rope, payload),

    M = [[(m1 + m2) L1^2, m2 L1 L2], [m2 L1 L2, I + m2 L2^2]],
    K = g diag((m1 + m2) L1, m2 L2),

so omega^2 are the roots of det(K - omega^2 M) = 0, a quadratic in omega^2. The pitch
plane takes I = I_yy, the roll plane I = I_xx (the inertia is diagonal and the COM is on
the axis, so the planes decouple).
"""

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from flighttrain import load_system
from flighttrain import report as rp
from flighttrain.linear import mode_table

SINGLE = Path(rp.__file__).parents[1] / "systems" / "single.toml"


def _planar_frequencies_hz(g, m1, l1, m2, l2, inertia) -> list[float]:
    """Both roots of det(K - w^2 M) = 0 (Hz), from the quadratic's closed form."""
    a11, a12, a22 = (m1 + m2) * l1**2, m2 * l1 * l2, inertia + m2 * l2**2
    k1, k2 = g * (m1 + m2) * l1, g * m2 * l2
    # (a11 a22 - a12^2) w^4 - (k1 a22 + k2 a11) w^2 + k1 k2 = 0
    qa, qb, qc = a11 * a22 - a12**2, -(k1 * a22 + k2 * a11), k1 * k2
    disc = math.sqrt(qb * qb - 4 * qa * qc)
    return sorted(math.sqrt(w2) / (2 * math.pi) for w2 in ((-qb - disc) / (2 * qa),
                                                            (-qb + disc) / (2 * qa)))


def _single_parameters():
    desc = tomllib.loads(SINGLE.read_text(encoding="utf-8"))
    (rope, _) = desc["joints"]
    pay = desc["payload"]
    assert pay["com_offset"][:2] == [0.0, 0.0]  # the COM is on the axis: planes decouple
    inertia = np.asarray(pay["inertia_com"])
    assert np.count_nonzero(inertia - np.diag(np.diag(inertia))) == 0
    return dict(g=desc["g"], m1=rope["mass"], l1=rope["length"], m2=pay["mass"],
                l2=-pay["com_offset"][2]), inertia


def test_single_rope_modes_match_the_double_pendulum_closed_form():
    par, inertia = _single_parameters()
    pitch = _planar_frequencies_hz(**par, inertia=inertia[1, 1])
    roll = _planar_frequencies_hz(**par, inertia=inertia[0, 0])
    rows = mode_table(load_system("single"))
    swinging = sorted(r["frequency_hz"] for r in rows if r["frequency_hz"] > 0)
    np.testing.assert_allclose(swinging, sorted(pitch + roll), rtol=1e-9)
    # the pitch-plane modes are the ones the table labels by the payload pitch (tht2)
    by_pitch = sorted(r["frequency_hz"] for r in rows if r["dominant_coordinate"] == "tht2")
    np.testing.assert_allclose(by_pitch, pitch, rtol=1e-9)
    # and the report's Modes table prints them
    page = rp._modes_table(rows)
    for f in pitch:
        assert rp._f(f) in page


def test_closed_form_is_the_pendulum_limit():
    """The formula itself: a massless payload inertia and a vanishing second pendulum
    give the simple pendulum sqrt(g / L1) / 2 pi."""
    f = _planar_frequencies_hz(g=9.8, m1=1.0, l1=2.0, m2=1e-9, l2=1e-3, inertia=0.0)
    assert f[0] == pytest.approx(math.sqrt(9.8 / 2.0) / (2 * math.pi), rel=1e-6)
