"""Golden outputs: calibration.json, diagnosis.json and report.json of a small folder
equal the committed goldens (tests/golden/) to 1e-6 relative (1e-12 absolute).

The case (tests/golden/case.py) is the reduced report tests/test_report.py checks and a
diagnosis of a CI blind set, computed by tests/golden/regenerate.py in a subprocess with
XLA on one thread (tests/determinism.py), so that the same code gives the same bits on one
machine; another kind of CPU sums in another order (tests/golden/compare.py: measured up
to 1.7e-8 relative on an ill-conditioned fit), hence the tolerance. A pure refactor
leaves every number where it was; a change meant to move numbers regenerates the goldens
(``.venv/bin/python tests/golden/regenerate.py``) and says in its commit which numbers
moved, by how much and why. The fields that differ from run to run (wall times,
timestamps, versions, the machine's load) are listed in tests/golden/compare.py
(`RUN_DEPENDENT`); the run's temporary folders are compared as placeholders.
"""

import json

import pytest

from tests.golden import case, compare

HOW_TO = (
    "the outputs of the golden case differ from tests/golden/ (first differences above). "
    "A pure refactor must leave them equal; a change meant to move numbers regenerates them "
    "with `.venv/bin/python tests/golden/regenerate.py` and explains in its commit which "
    "numbers moved, by how much and why."
)


@pytest.fixture(scope="module")
def outputs(golden_run):
    """The golden case computed anew (tests/conftest.py `golden_run`: a subprocess with
    XLA on one thread, the rest of the suite keeps XLA's threads), normalised."""
    dest, _ = golden_run
    return {name: json.loads((dest / name).read_text(encoding="utf-8"))
            for name in compare.OUTPUTS}


@pytest.mark.parametrize("name", list(compare.OUTPUTS))
def test_outputs_equal_the_goldens(outputs, name):
    want = json.loads((case.GOLDEN / name).read_text(encoding="utf-8"))
    diffs = compare.differences(outputs[name], want, where=name)
    assert not diffs, "\n".join(diffs) + "\n" + HOW_TO


def test_comparison_sees_a_change_at_the_tolerance():
    """The comparison itself: 1e-7 relative passes, 1e-5 fails, a structural zero may move
    by 1e-13 but not by 1e-11, keys must match, and the run-dependent fields are dropped."""
    want = {"a": [1.0, {"b": 2.0}], "c": "x", "z": 1e-13}
    same = {"a": [1.0 + 1e-7, {"b": 2.0}], "c": "x", "z": -1e-13}
    assert compare.differences(same, want) == []
    assert compare.differences({**same, "a": [1.0 + 1e-5, {"b": 2.0}]}, want)
    assert compare.differences({**same, "z": 1e-11}, want)
    want = {"a": [1.0, {"b": 2.0}], "c": "x"}
    assert compare.differences({"a": [1.0, {}], "c": "x"}, want) == [".a[1].b: missing"]
    assert compare.differences({"a": [1.0, {"b": 2.0}], "c": "y"}, want)
    rep = compare.normalise({"stages_s": {"fit": 3.0}, "meta": {"created": "now", "seed": 7}},
                            "report.json", {})
    assert rep == {"meta": {"seed": 7}}
