"""The blind benchmark's pre-registration file and its checked loader."""

import tomllib
from pathlib import Path

import pytest
from experiments.blind_registry import RegistryError, load_registry, parse_registry

REG = Path(__file__).resolve().parents[1] / "experiments" / "blind" / "registry.toml"


def test_committed_registry_meets_the_issue():
    r = load_registry(REG)
    assert r.sets.n_per_family * len(r.sets.families) >= 100
    assert r.sets.per_effect >= 10 and "gradual_stop" in r.sets.effects
    assert len(r.curve.levels_noise) >= 5 and r.curve.per_level >= 10
    assert 20251214 in r.seeds.forbidden
    assert set(r.physical) >= set(r.sets.effects)
    assert len(r.motor_time_error_s) >= 2


def _doc():
    return tomllib.loads(REG.read_text())


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda d: d["seeds"].__setitem__("registered", 1500), r"\[seeds\].*dev_range"),
        (lambda d: d["seeds"].__setitem__("registered", 20251214), r"\[seeds\].*forbidden"),
        (lambda d: d["sets"].__setitem__("effects", ["backlash", "warp"]), r"\[sets\].*'warp'"),
        (lambda d: d["detection_curve"].__setitem__("levels_noise", [1, 2, 4]), r"at least 5"),
        (
            lambda d: d["physical"]["backlash"].__setitem__("lo", 1.0),
            r"\[physical.backlash\].*lo < hi",
        ),
        (lambda d: d["physical"]["backlash"].pop("reason"), r"\[physical.backlash\].*'reason'"),
        (lambda d: d["physical"].pop("com_shift"), r"\[physical\]: no range for com_shift"),
        (lambda d: d["sets"].__setitem__("per_effect", "12"), r"'per_effect' must be int"),
        (
            lambda d: d["scoring"]["targets"].__setitem__("top1_above_limit", 90),
            r"top1_above_limit",
        ),
    ],
)
def test_bad_registry_names_the_field(edit, match):
    d = _doc()
    edit(d)
    with pytest.raises(RegistryError, match=match) as err:
        parse_registry(d, "reg.toml")
    assert str(err.value).startswith("reg.toml: ") and "\n" not in str(err.value)


def test_missing_and_broken_files(tmp_path):
    with pytest.raises(RegistryError, match="no such registry file"):
        load_registry(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("version = \n")
    with pytest.raises(RegistryError, match="not valid TOML"):
        load_registry(bad)


def test_dev_seed_check():
    r = load_registry(REG)
    r.seeds.check_dev(1000)
    with pytest.raises(RegistryError, match="outside dev_range"):
        r.seeds.check_dev(r.seeds.registered)
