"""The registered blind runner's plumbing: the plan, family-blind folders, resumable
partial files, the results schema, bad input. No diagnosis and no rigid-body solve."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from experiments import blind_benchmark as bb
from experiments import blind_registered as br
from experiments.blind_registry import RegistryError, load_registry

REG_PATH = Path(__file__).resolve().parents[1] / "experiments" / "blind" / "registry.toml"


@pytest.fixture(scope="module")
def reg():
    return load_registry(REG_PATH)


def test_plan_counts_seeds_and_blind_ids(reg):
    p = br.plan(reg, reg.seeds.registered)
    head = [s for s in p if s["part"] == "headline"]
    assert len(head) == reg.sets.n_per_family * len(reg.sets.families) >= 100
    assert len({s["set_id"] for s in p}) == len(p) and len({s["seed"] for s in p}) == len(p)
    assert p == br.plan(reg, reg.seeds.registered)  # fixed by the seed
    dev = br.plan(reg, reg.seeds.dev_range[0])
    assert {s["seed"] for s in dev}.isdisjoint({s["seed"] for s in p})
    # the id order is shuffled: family a is not the first half
    fam_a = [int(s["set_id"][4:]) for s in p if s["family"] == "a"]
    assert np.mean(fam_a) == pytest.approx(len(p) / 2, rel=0.15)
    for e in reg.sets.effects:
        for lvl in reg.curve.levels_noise:
            assert sum(s["effect"] == e and s["level"] == lvl for s in p) == reg.curve.per_level


def test_draw_set_in_the_physical_range(reg):
    for fam in ("a", "b"):
        for e in reg.sets.effects:
            t = br.draw_set(dict(family=fam, effect=e, part="headline", level=None, seed=7), reg)
            pr = reg.physical[e]
            assert pr.contains(t["effect_params"][pr.param]), (fam, e)
            assert t["motor_time_error_s"] in reg.motor_time_error_s


def _fake_record(tag):
    def record(system, rpm, trial, **kw):
        t = np.arange(0, 5, 0.01)
        y = np.sin(t) * rpm * 1e-3
        return t, y, y, dict(start_pp_deg=1.0, stop_pp_deg=1.0, end_offset_deg=0.0, family=tag)

    return record


def test_written_folders_carry_no_family_label(tmp_path):
    truth = dict(
        effect="backlash",
        effect_params={},
        rayleigh_k={"quad": 1, "single": 1},
        torque_factor={"quad": 1, "single": 1},
        seed=3,
    )
    layout = bb.LAYOUTS["full"]
    for tag in ("a", "b"):
        bb.make_set(
            tmp_path / tag,
            truth,
            layout,
            {"quad": None, "single": None},
            record=_fake_record(tag),
            effects={"backlash": object()},
        )
    files = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert files == sorted(p.name for p in (tmp_path / "b").iterdir()) and len(files) == 14
    for f in files:
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes()


def _header():
    return dict(
        registry="r.toml",
        master_seed=1000,
        dev=True,
        registry_sha256="ab" * 32,
        commit="c0ffee",
        command="python experiments/blind_benchmark.py --registry r.toml",
    )


def test_partial_file_resumes_and_refuses_another_run(tmp_path):
    path = tmp_path / "x.partial.jsonl"
    path.write_text(
        json.dumps(_header())
        + "\n"
        + json.dumps(dict(set_id="set_001"))
        + "\n"
        + '{"set_id": "set_0'
    )  # a torn last line
    old, rows = br.read_partial(path, _header())
    assert old == _header() and [r["set_id"] for r in rows] == ["set_001"]
    with pytest.raises(RegistryError, match="another method"):
        br.read_partial(path, dict(_header(), commit="other", method_tree="f00d"))
    with pytest.raises(RegistryError, match="master_seed"):
        br.read_partial(path, dict(_header(), master_seed=1001))


def test_a_run_resumes_at_another_commit_only_with_the_same_method_tree():
    """The method is the package's tree (src/): a harness or results commit between two
    invocations keeps the run; a changed, dirty or unknown tree does not."""
    old = dict(_header(), method_tree="tree1")
    assert br._same_method(old, dict(_header(), commit="later", method_tree="tree1"))
    assert not br._same_method(old, dict(_header(), commit="later", method_tree="tree2"))
    assert not br._same_method(dict(old, method_tree="tree1+dirty"),
                               dict(_header(), commit="later", method_tree="tree1+dirty"))
    # a header without a tree (written before it was recorded): its commit's tree
    head = br._git("rev-parse", "HEAD")
    here = br.method_tree(head)
    assert br._same_method(dict(_header(), commit=head),
                           dict(_header(), commit="later", method_tree=here))
    assert br.method_tree("0" * 40) == "unknown"


def test_generator_failures_drop_a_set_and_method_refusals_are_its_verdict(monkeypatch):
    """Both repeat on a rerun, so both are rows: a set the generator cannot make is
    dropped (with its reason), a folder the method refuses gets the verdict `refused`;
    anything else fails the set (retried on a rerun)."""
    from flighttrain.errors import FlightTrainError

    spec = dict(family="b", effect="coulomb_friction", part="curve", level=8.0,
                set_id="set_042", seed=5)

    def no_solve(*a):
        raise FlightTrainError("family-b truth solve: the ODE solver failed\n(max steps)")

    monkeypatch.setattr(br, "_make", no_solve)
    row = br.run_one(spec, str(REG_PATH), "unused")
    assert row["dropped"] and row["verdict"] is None
    assert row["drop_reason"] == (
        "generator: family-b truth solve: the ODE solver failed (max steps)"
    )

    def refuse(folder, method):
        raise FlightTrainError("x.csv: row 17, column pitch_deg: 0.03 deg is an outlier")

    made = dict(spec, dropped=False, verdict=None)
    monkeypatch.setattr(br, "_make", lambda *a: (made, Path(".")))
    monkeypatch.setattr(br, "_diagnose", refuse)
    row = br.run_one(spec, str(REG_PATH), "unused")
    assert row["verdict"] == "refused" and "outlier" in row["refusal"] and not row["dropped"]
    monkeypatch.setattr(br, "_diagnose", lambda f, m: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        br.run_one(spec, str(REG_PATH), "unused")


def test_refused_sets_are_scored_on_the_safe_side():
    from experiments import blind_scoring as sc

    rows = [
        dict(set_id=f"s{k}", family="b", part="headline", truth=t, verdict=v, magnitude_noise=m)
        for k, (t, v, m) in enumerate([
            ("backlash", "backlash", 8.0), ("backlash", "refused", 9.0),
            ("backlash", "none", 0.5), ("backlash", "refused", 0.4),
            ("none", "refused", float("nan")), ("none", "none", float("nan")),
        ])
    ]
    lim = {"backlash": sc.DetectionLimit("backlash", 5.0, 6.0, 4, False, False, (), ())}
    fam = sc.family_summary(rows, lim, ["backlash"])
    assert fam["top1_above_limit"] == 0.5 and fam["wrong_name_above_limit"] == 0.0
    assert fam["false_effect_rate_none"] == 0.0 and fam["none_below_limit"] == 0.5
    assert fam["n_refused"] == 3
    assert fam["confusion"]["backlash"]["refused"] == 2 and fam["confusion"]["none"]["refused"] == 1


def test_results_schema(tmp_path, reg):
    rows = []
    for k, (truth, verdict, m) in enumerate(
        [
            ("backlash", "backlash", 8.0),
            ("backlash", "none", 1.0),
            ("com_shift", "com_shift", 4.0),
            ("none", "none", float("nan")),
        ]
    ):
        rows.append(
            dict(
                set_id=f"set_{k:03d}",
                family="b",
                part="headline",
                truth=truth,
                effect=truth,
                verdict=verdict,
                magnitude_noise=m,
                dropped=False,
            )
        )
    doc = br.finish(
        rows,
        reg,
        _header(),
        tmp_path / "blind_dev_1000",
        12.0,
        ["b"],
        tmp_path / "detection_limits",
    )
    lim = json.loads((tmp_path / "detection_limits.json").read_text())
    assert lim["commit"] == "c0ffee" and "backlash" in lim["detection_limits"]
    assert lim["detection_limits"]["backlash"]["largest_physical_noise"] == 8.0
    assert lim["noise_rms_deg"] == bb.NOISE[reg.noise_reference]
    from flighttrain.report.detection import load_detection_limits

    page = load_detection_limits(tmp_path / "detection_limits.json")  # what the report reads
    assert {e.effect for e in page.effects} == {"backlash", "com_shift"}
    assert "cannot see" in (tmp_path / "detection_limits.md").read_text()
    saved = json.loads((tmp_path / "blind_dev_1000.json").read_text())
    for key in ("commit", "command", "n_sets", "families", "detection_limits", "wall_s"):
        assert key in saved
    fam = saved["families"]["b"]
    for key in (
        "n_sets",
        "top1_above_limit",
        "wrong_name_above_limit",
        "false_effect_rate_none",
        "none_below_limit",
        "confusion",
    ):
        assert key in fam
    assert set(saved["detection_limits"]["backlash"]) >= {"mag50_noise", "mag90_noise"}
    assert doc["n_sets"] == 4
    md = (tmp_path / "blind_dev_1000.md").read_text()
    assert "DEV SMOKE" in md and "can and cannot see" in md
    assert (tmp_path / "blind_dev_1000.png").stat().st_size > 1000


def test_rescore_scores_a_finished_partial_file_and_keeps_its_commit(tmp_path, reg, capsys):
    import hashlib

    sel = br.plan(reg, 1000)[:2]
    header = dict(
        registry=str(REG_PATH),
        master_seed=1000,
        dev=True,
        registry_sha256=hashlib.sha256(REG_PATH.read_bytes()).hexdigest(),
        commit="c0ffee",
        command="python experiments/blind_benchmark.py --registry r.toml --dev 1000",
    )
    rows = [
        dict(s, truth=s["effect"], verdict="none", magnitude_noise=2.0, dropped=False)
        for s in sel
    ]
    partial = tmp_path / "blind_dev_1000_limit2.partial.jsonl"
    argv = ["--registry", str(REG_PATH), "--dev", "1000", "--limit", "2",
            "--results", str(tmp_path), "--rescore"]
    partial.write_text(json.dumps(header) + "\n" + json.dumps(rows[0]) + "\n")
    assert br.main(argv) == 2  # a planned set not run yet
    assert "not run yet" in capsys.readouterr().err
    partial.write_text("\n".join(json.dumps(x) for x in [header, *rows]) + "\n")
    assert br.main(argv) == 0
    saved = json.loads((tmp_path / "blind_dev_1000_limit2.json").read_text())
    assert saved["commit"] == "c0ffee" and saved["n_sets"] == 2 and saved["wall_s"] is None
    # a second rescore keeps what the last run's results said of its invocation
    out = tmp_path / "blind_dev_1000_limit2.json"
    out.write_text(json.dumps(dict(saved, wall_s=61.0, resumed_sets=1)))
    assert br.main(argv) == 0
    again = json.loads(out.read_text())
    assert again["wall_s"] == 61.0 and again["resumed_sets"] == 1
    assert {k: v for k, v in again.items() if k not in ("wall_s", "resumed_sets")} == {
        k: v for k, v in saved.items() if k not in ("wall_s", "resumed_sets")
    }


def test_bad_input_exits_2(tmp_path, capsys):
    assert br.main(["--registry", str(tmp_path / "none.toml")]) == 2
    assert "no such registry file" in capsys.readouterr().err
    assert br.main(["--registry", str(REG_PATH), "--dev", "5"]) == 2
    err = capsys.readouterr().err
    assert "outside dev_range" in err and err.count("\n") == 1


@pytest.mark.parametrize("effect, power", [("com_shift", 1.5), ("sensor_lowpass", -2.0)])
def test_scale_to_level_converges_on_a_power_law(reg, monkeypatch, effect, power):
    pr = reg.physical[effect]
    monkeypatch.setattr(br, "_reference_record", lambda *a, **k: None)

    def size(truth, systems, reg_, family, base=None):
        return 3.0 * (abs(truth["effect_params"][pr.param]) / pr.lo) ** power

    monkeypatch.setattr(br, "effect_size_noise", size)
    truth = dict(effect=effect, effect_params={pr.param: -pr.lo * 2.0})
    got, tries = br.scale_to_level(truth, {}, reg, "a", 8.0)
    assert got == pytest.approx(8.0, rel=reg.curve.scale_tolerance) and tries <= 4
    assert truth["effect_params"][pr.param] < 0  # the sign of the draw is kept


def test_release_compiled_drops_programs_only_past_the_map_limit():
    """A worker keeps its compiled programs between sets (they serve every set of the
    layout) and drops them only when its memory maps near Linux's limit."""
    import jax
    import jax.numpy as jnp

    if not Path("/proc/self/maps").exists():
        pytest.skip("no /proc/self/maps")
    traces = []

    @jax.jit
    def f(x):
        traces.append(1)  # runs once per trace
        return x * 2.0

    f(jnp.ones(3))
    assert bb.release_compiled(max_maps=10**9) is False
    f(jnp.ones(3))
    assert len(traces) == 1  # kept
    assert bb.release_compiled(max_maps=1) is True
    f(jnp.ones(3))
    assert len(traces) == 2  # dropped: traced again


SUP_PATH = REG_PATH.with_name("registry_v3_supplement.toml")


def _bracket_case(monkeypatch, reg_, effect, size_of):
    """`bracket_to_level` on a synthetic size function of the magnitude parameter."""
    pr = reg_.physical[effect]
    monkeypatch.setattr(br, "_reference_record", lambda *a, **k: None)
    monkeypatch.setattr(
        br, "effect_size_noise", lambda truth, *a, **k: size_of(truth["effect_params"])
    )
    v0 = math.sqrt(pr.lo * pr.hi)
    return pr, dict(effect=effect, effect_params={pr.param: -v0, "offset_perp_m": 2e-3})


@pytest.mark.parametrize("level", [1.0, 2.0, 4.0, 16.0])
def test_bracket_sizing_through_a_zero_and_a_saturation(monkeypatch, level):
    """A size with a zero inside the range (a stop equal to the nominal one) and a
    saturation above: every reachable level is met within the tolerance, near the
    physical range, the sign of the draw kept."""
    sup = load_registry(SUP_PATH)
    x0 = 0.7  # the size's zero (parameter units)

    def size(p):
        u = abs(math.log(abs(p["peak_brake_torque_nm"]) / x0))
        return 20.0 * u / (1.0 + u)

    pr, truth = _bracket_case(monkeypatch, sup, "gradual_stop", size)
    got, tries, reach = br.bracket_to_level(truth, {}, sup, "a", level)
    assert got == pytest.approx(level, rel=sup.curve.scale_tolerance)
    assert truth["effect_params"][pr.param] < 0 and tries < 40
    assert reach[1] > level


def test_bracket_sizing_reports_an_unreachable_level(monkeypatch):
    sup = load_registry(SUP_PATH)

    def size(p):  # a floor of 3 noise units, growing to 12
        return 3.0 + 9.0 * min(abs(p["gap_rad"]) / 10.0, 1.0)

    _, truth = _bracket_case(monkeypatch, sup, "backlash", size)
    got, _, reach = br.bracket_to_level(truth, {}, sup, "a", 1.0)
    assert reach[0] == pytest.approx(3.0, rel=1e-3) and got >= 3.0
    assert not abs(got / 1.0 - 1) <= sup.curve.scale_tolerance


def test_bracket_sizing_scales_the_co_scaled_component(monkeypatch):
    """The COM offset's two components scale together (the supplement's `co_scaled`):
    a size that follows the offset's length reaches levels the along-boresight part
    alone could not go below."""
    sup = load_registry(SUP_PATH)

    def size(p):
        return 1e3 * math.hypot(p["offset_along_m"], p["offset_perp_m"])

    _, truth = _bracket_case(monkeypatch, sup, "com_shift", size)
    ratio = truth["effect_params"]["offset_perp_m"] / abs(truth["effect_params"]["offset_along_m"])
    got, _, _ = br.bracket_to_level(truth, {}, sup, "b", 0.5)  # below the 2 mm perp's floor
    assert got == pytest.approx(0.5, rel=sup.curve.scale_tolerance)
    p = truth["effect_params"]
    assert p["offset_perp_m"] / abs(p["offset_along_m"]) == pytest.approx(ratio)


def test_supplement_plans_its_cells_only(reg):
    sup = load_registry(SUP_PATH)
    p = br.plan(sup, sup.seeds.registered)
    assert len(p) == sum(n for *_, n in sup.cells) == 153
    assert all(s["part"] == "curve" and s["set_id"].startswith("sup_") for s in p)
    assert sup.seeds.registered != reg.seeds.registered
    assert reg.seeds.registered in sup.seeds.forbidden
    assert reg.curve.sizing == "secant" and sup.curve.sizing == "bracket"
    assert len(br.plan(reg, reg.seeds.registered)) == 704  # v3's plan is untouched


def test_pooled_rows_replace_only_the_dropped_curve_sets():
    from experiments import blind_pooled as bp

    base = [
        dict(set_id="set_001", part="headline", dropped=False, verdict="none"),
        dict(set_id="set_002", part="curve", dropped=True, verdict=None),
        dict(set_id="set_003", part="curve", dropped=False, verdict="backlash"),
    ]
    sup = [dict(set_id="sup_001", part="curve", dropped=False, verdict="backlash")]
    rows = bp.pool(base, sup)
    assert [r["set_id"] for r in rows] == ["set_001", "set_003", "sup_001"]
    assert rows[-1]["run"] == "supplement" and "run" not in rows[0]


def test_pooled_refuses_an_unfinished_run(tmp_path, capsys):
    from experiments import blind_pooled as bp

    (tmp_path / "blind_registered.partial.jsonl").write_text("{}\n")
    assert bp.main(["--results", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1
