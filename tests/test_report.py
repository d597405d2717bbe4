"""The report: report.json against the library, a self-contained page, a headless render.

One reduced report (six runs of the reference folder, the linear fit engine, 64 draws,
no profile, no nonlinear check, no sweeps, no diagnosis) is built once for the module;
its numbers are recomputed here directly from the library with the same calibration
and seed.
"""

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from flighttrain import load_system, torque
from flighttrain import report as rp
from flighttrain import transfer as tr
from flighttrain import uncertainty as un

EXAMPLE = Path(__file__).resolve().parent / "data" / "imu_folder_example"
N_DRAWS = 64
SEED = 7
SECTIONS = (
    "SPB2 prediction per scenario and transfer rule",
    "The data",
    "The calibration",
    "The sim-to-real diagnosis",
    "Transfer rules",
    "Sweeps",
    "Modes",
    "Assumptions and their effect on the answer",
)


def _small_folder(dst: Path) -> Path:
    """Three runs per suspension (4, 10, 20 rpm, first trial) of the reference folder."""
    dst.mkdir()
    man = pd.read_csv(EXAMPLE / "manifest.csv")
    man = man[man.trial == 1]
    for f in man.file:
        shutil.copy(EXAMPLE / f, dst / f)
    man.to_csv(dst / "manifest.csv", index=False)
    return dst


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    data = _small_folder(root / "data")
    out = root / "out"
    rep = rp.build_report(
        data,
        out,
        engine="linear",
        n_draws=N_DRAWS,
        seed=SEED,
        diagnose=False,
        profile=False,
        check=False,
        sweeps=False,
    )
    return rep, out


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
    for rule in tr.RULES:
        t = tr.transfer(cal, target, rule, modes=modes)
        np.testing.assert_allclose(on_disk["transfer"][rule]["rayleigh_k"], t.k_target, rtol=1e-12)
        k_t = np.asarray(tr.transfer_k(k_rig, rule, *modes))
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
