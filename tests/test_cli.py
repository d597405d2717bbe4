"""The command line: outputs, and one clear line with exit code 2 on bad input."""

import json

import numpy as np
import pandas as pd
import pytest

from flighttrain.cli import main


def _run(capsys, *argv):
    code = main(list(argv))
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_simulate_writes_outputs(tmp_path, capsys):
    out = tmp_path / "sim"
    code, stdout, _ = _run(capsys, "simulate", "quad", "--rpm", "20", "--duration", "60",
                           "--out", str(out))
    assert code == 0
    assert str(out) in stdout
    summary = json.loads((out / "summary.json").read_text())
    for key in ("start_pp_deg", "stop_pp_deg", "max_abs_pitch_deg", "settle_time_s", "modes"):
        assert key in summary
    traj = pd.read_csv(out / "trajectory.csv")
    assert list(traj.columns) == ["time_s", "pitch_deg", "roll_deg", "yaw_deg"]
    assert traj["time_s"].iloc[-1] == pytest.approx(60.0)
    assert np.ptp(traj["pitch_deg"]) == pytest.approx(summary["max_abs_pitch_deg"], rel=1.0)
    assert (out / "pitch.png").stat().st_size > 10_000
    assert not list(out.glob(".*tmp*"))


def test_modes_prints_table(capsys):
    code, stdout, _ = _run(capsys, "modes", "single")
    assert code == 0 and "period" in stdout and "tht2" in stdout


@pytest.mark.parametrize(
    "argv,expected",
    [
        (["simulate", "quad", "--rpm", "7"], "--rpm: the rig's motors are [4, 10, 20] rpm"),
        (["simulate", "quad", "--mode", "fast"], "--mode must be 'exact' or 'thesis'"),
        (["simulate", "spb2", "--scenario", "pm7"], "--scenario: SPB2 scenarios are"),
        (["simulate", "nonesuch"], "unknown system 'nonesuch'"),
        (["simulate", "quad", "--rpm", "20", "--scenario", "pm6"], "either --scenario or --rpm"),
        (["simulate", "quad", "--duration", "10"], "--duration 10.0: must exceed"),
        (["simulate", "quad", "--dt", "-1"], "--dt must be positive"),
        (["simulate", "quad", "--bogus"], "No such option: --bogus"),
        (["simulate", "quad", "--rpm", "ten"], "Invalid value for '--rpm'"),
        (["modes", "quad", "--mode", "x"], "--mode must be 'exact' or 'thesis'"),
    ],
)
def test_bad_arguments_one_line_exit_2(capsys, tmp_path, argv, expected):
    code, stdout, stderr = _run(capsys, *argv, *(["--out", str(tmp_path / "o")] if argv[0] ==
                                                 "simulate" else []))
    assert code == 2
    lines = [ln for ln in stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, stderr
    assert expected in stderr.replace("\n", " "), stderr
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_bad_system_file(capsys, tmp_path):
    bad = tmp_path / "neg.toml"
    bad.write_text(
        'name = "neg"\nrayleigh_k = 9.0\n[[joints]]\ntype = "universal"\n'
        '[payload]\nmass = -5.0\ninertia_com = [[1,0,0],[0,1,0],[0,0,1]]\n'
        "com_offset = [0, 0, -1]\n"
    )
    code, _, stderr = _run(capsys, "simulate", str(bad), "--rpm", "20", "--out",
                           str(tmp_path / "o"))
    assert code == 2 and "payload.mass: must be positive" in stderr
