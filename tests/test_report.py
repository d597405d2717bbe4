"""The report: report.json against the library, a self-contained page, a headless render.

One reduced report (six runs of the reference folder, the linear fit engine, 64 draws,
no profile, no nonlinear check, no sweeps, no diagnosis: tests/golden/case.py) is built
once, in the subprocess that also computes tests/test_golden.py's outputs
(tests/conftest.py `golden_run`, started at collection and running beside the other
tests); its numbers are recomputed here directly from the library with the same
calibration and seed.
"""

import json
import re
import shutil
import subprocess

import numpy as np
import pytest

from flighttrain import load_system, torque
from flighttrain import report as rp
from flighttrain import transfer as tr
from flighttrain import uncertainty as un
from tests.golden import case

EXAMPLE = case.EXAMPLE
ROOT = case.ROOT
PP_TABLE = case.PP_TABLE
N_DRAWS = case.N_DRAWS
SEED = case.SEED
SECTIONS = (
    "Answer table: scenario x rule x calibration source x torque variant",
    "Calibration sources",
    "SPB2 prediction per scenario and transfer rule",
    "The data",
    "The calibration",
    "The sim-to-real diagnosis",
    "What this rig can and cannot see",
    "Transfer rules",
    "Sweeps",
    "Modes",
    "Assumptions and their effect on the answer",
)


@pytest.fixture(scope="module")
def built(golden_run):
    """``(rep, out)``: the report's content as the building process held it and its
    output folder (the golden case's run, tests/conftest.py `golden_run`)."""
    _, out = golden_run
    return json.loads((out / "in_memory_report.json").read_text(encoding="utf-8")), out


def test_report_json_has_the_required_keys(built):
    rep, out = built
    on_disk = json.loads((out / "report.json").read_text(encoding="utf-8"))
    assert on_disk["spb2"] == json.loads(json.dumps(rep["spb2"]))
    for sc in ("pm6", "p6m90"):
        for rule in tr.RULES:
            s = on_disk["spb2"][sc][rule]
            for key in ("start_pp_deg", "stop_pp_deg"):
                assert set(s[key]) == {"median", "lo90", "hi90"}
                assert s[key]["lo90"] <= s[key]["median"] <= s[key]["hi90"]
            assert 0.0 <= s["p_exceed_0p1deg"] <= 1.0
    assert on_disk["meta"]["stages_skipped"] == [
        "diagnosis",
        "profile",
        "nonlinear check",
        "sweeps",
    ]
    assert on_disk["diagnosis"]["available"] is False


def test_report_numbers_equal_the_library(built):
    """Every prediction number recomputed from calibration.json with the same seed."""
    rep, out = built
    on_disk = json.loads((out / "report.json").read_text(encoding="utf-8"))
    cal = tr.calibrated(json.loads((out / "calibration.json").read_text(encoding="utf-8")), "quad")
    for name, p in on_disk["calibration"]["parameters"].items():
        lo, hi = un.interval(p["value"], p["stderr"])
        np.testing.assert_allclose([p["lo90"], p["hi90"]], [lo, hi], rtol=1e-12, err_msg=name)
    assert on_disk["calibration"]["parameters"]["rayleigh_k_quad"]["value"] == cal.k
    target = load_system("spb2")
    modes = (tr.pitch_mode(load_system("quad")), tr.pitch_mode(target))
    k_rig, f = un.draw_calibrated(cal, N_DRAWS, SEED)
    amp = f * tr.predicted_amplitude_rad(target)
    for rule in tr.RULES:
        t = tr.transfer(cal, target, rule, modes=modes)
        np.testing.assert_allclose(on_disk["transfer"][rule]["rayleigh_k"], t.k_target, rtol=1e-12)
        k_t = np.asarray(tr.transfer_k(k_rig, rule, *modes, amplitude_rad=amp))
        for sc in ("pm6", "p6m90"):
            m = un.propagate_draws(target, torque.spb2_scenario(sc), k_t, f, batch_size=N_DRAWS)
            got = on_disk["spb2"][sc][rule]
            for key in ("start_pp_deg", "stop_pp_deg", "settle_time_s"):
                want = np.quantile(m[key], [0.05, 0.5, 0.95])
                np.testing.assert_allclose(
                    [got[key]["lo90"], got[key]["median"], got[key]["hi90"]],
                    want,
                    rtol=1e-9,
                    atol=1e-12,
                    err_msg=f"{sc} {rule} {key}",
                )
            p = float(np.mean(m["max_abs_pitch_deg"] > 0.1))
            assert got["p_exceed_0p1deg"] == pytest.approx(p, abs=1e-12)
            np.testing.assert_allclose(got["rayleigh_k"]["median"], np.median(k_t), rtol=1e-12)
    # the envelope over rules
    for sc in ("pm6", "p6m90"):
        env = on_disk["spb2"][sc]["all_rules"]
        hi = max(on_disk["spb2"][sc][r]["stop_pp_deg"]["hi90"] for r in tr.RULES)
        assert env["stop_pp_deg"]["hi90"] == hi


def test_html_is_self_contained_with_every_section(built):
    rep, out = built
    page = (out / "report.html").read_text(encoding="utf-8")
    assert "http://" not in page and "https://" not in page
    srcs = re.findall(r"""src\s*=\s*['"]([^'"]*)""", page)
    assert srcs and all(s.startswith("data:image/png;base64,") for s in srcs)
    assert "<script" not in page.lower() and "<link" not in page.lower()
    headings = re.findall(r"<h2>(.*?)</h2>", page)
    for sec in SECTIONS:
        assert any(h.startswith(html_escape(sec)) for h in headings), sec
    # the numbers on the page are those of report.json
    s = rep["spb2"]["pm6"]["same_k"]["start_pp_deg"]
    assert rp._iv(s) in page
    # left-out stages are said so on the page
    assert "Sweeps were left out" in page and "diagnosis left out" in page
    assert "no detection limits given" in page and not rep["detection_limits"]["available"]


def html_escape(s: str) -> str:
    import html

    return html.escape(s)


def test_report_cli_rejects_bad_input(tmp_path, capsys):
    from flighttrain.cli import main

    assert main(["report", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing" in err[0]
    assert main(["report", str(EXAMPLE), "--draws", "0"]) == 2
    assert "--draws" in capsys.readouterr().err


def _browser() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


@pytest.mark.skipif(
    _browser() is None,
    reason="no headless browser: none of chromium, chromium-browser, google-chrome is on PATH",
)
def test_page_renders_in_headless_chromium(built, tmp_path):
    _, out = built
    shot = tmp_path / "report.png"
    proc = subprocess.run(
        [
            _browser(),
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--window-size=1280,3000",
            f"--screenshot={shot}",
            (out / "report.html").resolve().as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert shot.exists() and shot.stat().st_size > 20000
    assert "Uncaught" not in proc.stderr


# ----------------------------------------------------------------------------- issue 14


def test_every_rule_has_k_pp_envelope_and_exceedance(built):
    rep, _ = built
    for sc in ("pm6", "p6m90"):
        for rule in ("same_k", "same_zeta", "inertia_scaled", "float_air", "zero_damping"):
            s = rep["spb2"][sc][rule]
            for key in ("k_spb2", "start_pp_deg", "stop_pp_deg", "stop_pp_envelope_deg"):
                assert set(s[key]) == {"median", "lo90", "hi90"}, (sc, rule, key)
                assert s[key]["lo90"] <= s[key]["median"] <= s[key]["hi90"]
            assert 0.0 <= s["p_exceed_0p1deg"] <= 1.0
            # the envelope over the stop phase includes the nominal timing
            assert s["stop_pp_envelope_deg"]["median"] >= s["stop_pp_deg"]["median"] * (1 - 1e-9)
        air = rep["spb2"][sc]["float_air"]["k_spb2"]["hi90"]
        for rule in tr.RIG_RULES:
            assert air < rep["spb2"][sc][rule]["k_spb2"]["lo90"], (sc, rule)
    env = rep["answer"]["envelope"]
    assert env["rule"] in tr.RULES and env["hi90_deg"] == max(
        rep["spb2"][sc][r]["torque_variants"]["calibrated"]["worst_pp_deg"]["hi90"]
        for sc in ("pm6", "p6m90")
        for r in tr.RULES
    )
    b = env["budget"]
    assert b["linear_sum_deg"] == pytest.approx(env["hi90_deg"] + 0.06)
    assert b["rss_deg"] == pytest.approx(np.hypot(env["hi90_deg"], 0.06))


def _refined_max(y):
    """Max of samples refined by the parabola through the top three (the P-P metric)."""
    j = int(np.clip(np.argmax(y), 1, len(y) - 2))
    a, b, c = y[j - 1], y[j], y[j + 1]
    den = a - 2 * b + c
    d = np.clip(0.5 * (a - c) / den, -1, 1) if den < 0 else 0.0
    return max(np.max(y), b - 0.25 * (a - c) * d)


def _undamped_stop_envelope(scenario_name: str, n_phase=256, n_window=401, ringing=1e-3):
    """Closed-form undamped modal response of SPB2 to the scenario's torque steps (f = 1),
    its stop P-P over one dominant period after motor-off, maximised over motor-off
    shifts of one period of the slowest ringing mode (deg)."""
    from flighttrain.linear import linearise

    system = load_system("spb2").replace(rayleigh_k=0.0)
    lin = linearise(system)
    m, k, bmap = (np.asarray(x) for x in (lin.mass, lin.stiffness, lin.torque_map))
    chol = np.linalg.cholesky(m)
    li = np.linalg.inv(chol)
    w2, v = np.linalg.eigh(li @ k @ li.T)
    shapes = li.T @ v  # mass-normalised
    p = system.pitch_index
    osc = w2 > 1e-8 * w2.max()
    assert np.all(np.abs(shapes[p, ~osc]) < 1e-12)  # rigid yaw: no pitch
    w, phi = np.sqrt(w2[osc]), shapes[:, osc]
    sc = torque.spb2_scenario(scenario_name)
    t_on, acc, const = float(sc.t_on[0]), float(sc.accel_s[0]), float(sc.constant_s[0])
    tau_a, tau_c = np.asarray(sc.accel_torque[0]), np.asarray(sc.constant_torque[0])
    t_off = t_on + acc + const
    # dominant pitch mode: largest static pitch share to a pitch torque
    share = np.abs(phi[p] * (phi.T @ bmap[:, 1])) / w**2
    window = 2 * np.pi / w[np.argmax(share)]

    def steps(delta):
        return [
            (t_on, tau_a),
            (t_on + acc, tau_c - tau_a),
            (t_off + delta, -tau_c - tau_a),
            (t_off + delta + acc, tau_a),
        ]

    def pitch(t, delta, rate=False):
        out = np.zeros_like(t)
        for ts, dtau in steps(delta):
            f = phi.T @ bmap @ dtau
            dt = np.maximum(t[:, None] - ts, 0.0)
            on = t[:, None] >= ts
            resp = (w * np.sin(w * dt) if rate else 1 - np.cos(w * dt)) * f / w**2
            out += (np.where(on, resp, 0.0) * phi[p]).sum(1)
        return out

    # modal pitch amplitudes at motor-off -> the slowest mode still ringing
    amps = []
    for r in range(len(w)):
        q = d = 0.0
        for ts, dtau in steps(0.0)[:2]:
            f = phi[:, r] @ bmap @ dtau
            q += f * (1 - np.cos(w[r] * (t_off - ts))) / w[r] ** 2
            d += f * np.sin(w[r] * (t_off - ts)) / w[r]
        amps.append(abs(phi[p, r]) * np.hypot(q, d / w[r]))
    amps = np.array(amps)
    period = np.max(2 * np.pi / w[amps >= ringing * amps.max()])
    pps = []
    for j in range(n_phase):
        delta = period * j / n_phase
        t = t_off + delta + window * np.linspace(0, 1, n_window)
        y = pitch(t, delta)
        pps.append(np.rad2deg(_refined_max(y) + _refined_max(-y)))
    pps = np.array(pps)
    j = int(np.argmax(pps))
    y0, y1, y2 = pps[(j - 1) % n_phase], pps[j], pps[(j + 1) % n_phase]
    den = y0 - 2 * y1 + y2
    d = np.clip(0.5 * (y0 - y2) / den, -1, 1) if den < 0 else 0.0
    return max(y1, y1 - 0.25 * (y0 - y2) * d)


def test_zero_damping_envelope_matches_closed_form_modal_response(built):
    rep, _ = built
    for sc in ("pm6", "p6m90"):
        got = rep["spb2"][sc]["zero_damping"]["torque_variants"]["f = 1 (Euler-equation torque)"]
        want = _undamped_stop_envelope(sc)
        for key in ("median", "lo90", "hi90"):  # f = 1 and k -> 0: every draw is the same
            assert got["stop_pp_envelope_deg"][key] == pytest.approx(want, rel=1e-6), sc


def test_provenance_bundled_synthetic_fixture_not(built):
    from flighttrain.imu import load_folder
    from flighttrain.provenance import data_provenance

    rep, _ = built
    pv = rep["data_provenance"]
    assert pv["synthetic"] is False and pv["seed"] is None
    assert "no synthetic marker" in pv["decided_by"][0]
    folder = ROOT / "data" / "imu" / "smallscale"
    ds = load_folder(folder)
    bundled = data_provenance(folder, ds.runs, ds.fingerprint())
    assert bundled["synthetic"] is True and bundled["seed"] == 20251213
    assert bundled["generator"] == "experiments/make_reference_data.py"
    assert bundled["tuned_to_published_table"] is True
    assert len(bundled["decided_by"]) == 3  # manifest notes, README, '#' headers


def test_calibration_sources_list_the_pp_table(built):
    rep, out = built
    srcs = {s["id"]: s for s in rep["calibration_sources"]}
    assert set(srcs) == {"folder", "pp_table"}
    tab = srcs["pp_table"]
    assert tab["kind"] == "published_thesis_table" and tab["path"] == str(PP_TABLE)
    assert tab["synthetic"] is False and tab["transferred_suspension"] == "single"
    # the folder is not marked synthetic, so the answer comes from it
    assert srcs["folder"]["used_for_answer"] and not tab["used_for_answer"]
    assert rep["answer"]["source"] == "folder"
    for sc in ("pm6", "p6m90"):
        for rule in tr.RULES:
            assert set(tab["spb2"][sc][rule]["stop_pp_envelope_deg"]) == {"median", "lo90", "hi90"}
    pp = rep["pp_table_calibration"]
    assert pp["single"]["identified"] and not pp["quad"]["identified"]
    rows = rep["answer_table"]
    assert {r["source"] for r in rows} == {"folder", "pp_table"}
    assert any(r["torque_variant"].startswith("f = 1") for r in rows)


def test_measured_never_labels_the_thesis_table(built):
    from flighttrain.cli import pp_markdown
    from flighttrain.plots import fit_overview_figure

    rep, out = built
    page = (out / "report.html").read_text(encoding="utf-8")
    headers = re.findall(r"<th[^>]*>(.*?)</th>", page)
    assert "published thesis table (deg)" in headers
    assert not any(h.lower().startswith("measured") and "folder" not in h for h in headers)
    md = pp_markdown(rep["calibration"]["pp_comparison"])
    first = md.splitlines()[0]
    assert "published thesis table" in first and "| measured |" not in first
    fig = fit_overview_figure([], rep["calibration"]["pp_comparison"], {})
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    labels = [t.get_text() for lg in legends for t in lg.get_texts()]
    assert "published thesis table" in labels and "measured" not in labels


def test_every_exceedance_names_its_threshold(built):
    """Keys named for the 0.1 deg threshold (``p_exceed_0p1deg``, ...) stay for
    compatibility; every dict that holds one also holds ``threshold_deg``, the value."""
    _, out = built
    rep = json.loads((out / "report.json").read_text(encoding="utf-8"))
    assert rep["meta"]["threshold_deg"] == 0.1
    seen = []

    def walk(obj, where):
        if isinstance(obj, dict):
            if any(k.endswith("0p1deg") for k in obj):
                seen.append(where)
                assert obj.get("threshold_deg") == rep["meta"]["threshold_deg"], where
            for k, v in obj.items():
                walk(v, f"{where}.{k}")
        elif isinstance(obj, list):
            for i, v in enumerate(obj):
                walk(v, f"{where}[{i}]")

    walk(rep, "report")
    assert {"report.answer", "report.spb2.pm6.all_rules", "report.answer_table[0]"} <= set(seen)


def test_diagnosis_view_of_a_payload():
    """The report's typed view of diagnosis.json: the refit calibration of the selected
    effect, the notes when none is selected or none refitted, report.json's keys."""
    from flighttrain.report import DiagnosisView

    ranking = [dict(effect="backlash", parameters=dict(
        rayleigh_k_quad=dict(value=8.0, stderr=0.4), torque_factor_quad=dict(value=0.9,
                                                                             stderr=0.09)))]
    view = DiagnosisView.from_payload(dict(verdict="backlash", selected=["backlash"],
                                           ranking=ranking), wall_s=3.0, path="d.json")
    cal, name = view.refit("quad")
    assert name == "backlash" and (cal.k, cal.f) == (8.0, 0.9)
    np.testing.assert_allclose(np.sqrt(np.diag(cal.cov)), [0.4, 0.09])
    assert list(view.to_json()) == ["available", "wall_s", "verdict", "selected", "ranking",
                                    "path"]
    assert view.refit("single") == (None, "backlash")  # no single-rope parameters
    assert "reports no refitted k" in view.with_outcome_note("backlash").note
    none = DiagnosisView.from_payload(dict(verdict="none", ranking=[]))
    assert none.refit("quad") == (None, "none")
    assert "selects no effect" in none.with_outcome_note("none").note
    left = DiagnosisView.left_out()
    assert left.to_json() == dict(available=False, note="diagnosis left out (--no-diagnose)")
    assert left.with_outcome_note(None) is left


def test_class_verdict_on_the_page():
    """A class verdict (members the data do not separate): no single refit is propagated,
    the note and the page name the class, its members' evidence and the measurement
    that would separate them; report.json carries `verdict_class`."""
    from flighttrain.report import DiagnosisView
    from flighttrain.report.html import _class_verdict_html

    vc = dict(label="sensor_lowpass|torque_ramp", members=["sensor_lowpass", "torque_ramp"],
              is_class=True, separating_measurement="the quiet-period noise spectrum",
              evidence=dict(sensor_lowpass=dict(z_by_scheme=dict(leave_rpm_out=4.4), score=9.0,
                                                delta_bic=-3.0),
                            torque_ramp=dict(z_by_scheme=dict(leave_rpm_out=4.3), score=8.0,
                                             delta_bic=-2.0)),
              rule="a candidate joins the class unless ...")
    ranking = [dict(effect="sensor_lowpass", parameters=dict(
        rayleigh_k_quad=dict(value=8.0, stderr=0.4), torque_factor_quad=dict(value=0.9,
                                                                             stderr=0.09)))]
    view = DiagnosisView.from_payload(dict(verdict=vc["label"], selected=["sensor_lowpass"],
                                           ranking=ranking, verdict_class=vc))
    assert view.is_class
    assert view.refit("quad") == (None, vc["label"])
    note = view.with_outcome_note(vc["label"]).note
    assert "names a class" in note and "quiet-period noise spectrum" in note
    assert view.to_json()["verdict_class"] == vc
    page = "\n".join(_class_verdict_html(vc))
    assert "Class verdict" in page and "torque_ramp" in page and "4.3" in page
    single = dict(vc, label="sensor_lowpass", members=["sensor_lowpass"], is_class=False)
    assert _class_verdict_html(single) == []
    assert not DiagnosisView.from_payload(dict(verdict="x", verdict_class=single)).is_class


def test_diagnosis_worker_error_is_a_note(tmp_path):
    """The report runs the diagnosis in a spawned worker process (in-process code, never
    the command line); an error there comes back as the page's note, not a crash. A
    `--run-design` queued behind it in the same worker still runs (the diagnosis does not
    stop a worker it shares), and its error comes back naming the request."""
    from flighttrain.design import DesignRequest
    from flighttrain.errors import FlightTrainError
    from flighttrain.imu import load_folder
    from flighttrain.pipeline import DiagnosisOptions
    from flighttrain.systems import builtin_path
    from flighttrain.worker import DesignJob, DiagnosisJob, Worker

    system = tmp_path / "gone.toml"
    shutil.copy(builtin_path("quad"), system)
    request = DesignRequest(str(system), "20")
    folder = tmp_path / request.folder_name()
    system.unlink()  # valid when the report starts, gone when the worker reaches it
    worker = Worker()
    job = DiagnosisJob(load_folder(case.BLIND_SET), DiagnosisOptions(candidates=("warp_drive",)),
                       tmp_path / "diagnosis", worker)
    design = DesignJob(request, folder, worker)
    view = job.view(timeout_s=300)
    assert not view.available and view.wall_s > 0
    assert "unknown effect 'warp_drive'" in view.note and "report goes on" in view.note
    with pytest.raises(FlightTrainError, match="failed in the worker process") as err:
        design.wait(timeout_s=300)
    assert f"--run-design {request.text}" in str(err.value)
    assert "cannot read system description" in str(err.value) and not folder.exists()
    job.close()  # idempotent
    worker.close()
