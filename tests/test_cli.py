"""The command line: outputs, one clear line with exit code 2 on bad input, 3 on a fit
at a bound, 130 on Ctrl-C; atomic result folders; help without JAX.

The data folders here are copies of tests/data/blind_ci/set_01 (SYNTHETIC,
experiments/blind_benchmark.py, seed 20251214; see that folder's README).
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import typer

from flighttrain import cli
from flighttrain.cli import main

SET_01 = Path(__file__).parent / "data" / "blind_ci" / "set_01"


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
    # the summary's max |pitch| is the written trajectory's (to the output sampling), and
    # the run starts at rest at zero pitch, so max - min lies between it and twice it
    pitch = traj["pitch_deg"].to_numpy()
    assert np.max(np.abs(pitch)) == pytest.approx(summary["max_abs_pitch_deg"], rel=3e-3)
    assert pitch[0] == pytest.approx(0.0, abs=1e-12)
    assert summary["max_abs_pitch_deg"] * (1 - 3e-3) <= np.ptp(pitch)
    assert np.ptp(pitch) <= 2 * summary["max_abs_pitch_deg"]
    assert (out / ".flighttrain-output").exists()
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


# ----------------------------------------------------------------------------- speed of help


HELP_SCRIPT = """
import sys
from flighttrain.cli import main
codes = [main(["--help"]), main(["simulate", "--help"]), main(["--version"]),
         main(["simulate", "quad", "--mode", "x"]), main(["fit", sys.argv[1]]),
         main(["report", sys.argv[1], "--time-unit", "h"])]
print(codes, "jax" in sys.modules)
"""


def test_help_and_input_errors_do_not_import_jax(tmp_path):
    """--help, --version and bad input answer before JAX is imported (issue 12: fast)."""
    proc = subprocess.run([sys.executable, "-c", HELP_SCRIPT, str(tmp_path / "missing")],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "[0, 0, 0, 2, 2, 2] False", proc.stdout
    assert "flighttrain 0.1.0" in proc.stdout


def test_package_import_turns_on_float64():
    """The package no longer imports JAX, yet JAX imported after it (or before) is float64."""
    for code in ("import flighttrain, sys; assert 'jax' not in sys.modules; import jax.numpy as j",
                 "import jax.numpy as j; import flighttrain"):
        proc = subprocess.run([sys.executable, "-c", code + "; print(j.ones(1).dtype)"],
                              capture_output=True, text=True, timeout=120,
                              env={k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"})
        assert proc.stdout.strip() == "float64", (code, proc.stderr)


def test_cli_constants_match_the_library():
    """The argument checks made before JAX is imported use the library's values; the
    modules that keep their own copy of a shared constant agree with flighttrain.constants."""
    from flighttrain import answer, constants, fit, report, sweep, torque, transfer, uncertainty

    assert cli.SMALLSCALE_RPM == tuple(sorted(torque.SMALLSCALE_MOTORS))
    assert set(cli.SPB2_SCENARIO_NAMES) == set(torque.SPB2_SCENARIOS)
    assert cli.TRANSFER_RULES == tuple(transfer.RULES)
    assert cli.SETTLE_THRESHOLD_DEG == sweep.DEFAULT_SETTLE_DEG
    assert constants.SUSPENSIONS == tuple(fit.SUSPENSIONS)
    assert constants.THRESHOLD_DEG == uncertainty.THRESHOLD_DEG
    assert answer.THRESHOLD_DEG is report.THRESHOLD_DEG is constants.THRESHOLD_DEG


# ----------------------------------------------------------------------------- options


def _commands():
    group = typer.main.get_command(cli.app)
    return {name: cmd for name, cmd in group.commands.items()}


# options whose absence means "not given" (an extra input or output), not a hidden default
OPTIONAL_INPUTS = {"pp_table", "stages_json", "preset", "param"}
SHARED = ("time_col", "pitch_col", "time_unit", "suspension", "outliers", "overwrite")
FIT_SHARED = ("allow_bounds", "recipe", "engine")


def test_every_option_shows_its_default():
    for name, cmd in _commands().items():
        for p in cmd.params:
            if p.param_type_name != "option" or p.name in OPTIONAL_INPUTS:
                continue
            assert p.help, (name, p.name)
            if p.default is None:
                assert "[default:" in p.help, (name, p.name)
            elif not p.is_flag:
                assert p.show_default is not False, (name, p.name)


def test_shared_options_are_one_set():
    """fit, diagnose and report take the same data options with the same defaults; simulate
    and sweep share one settle threshold."""
    cmds = _commands()
    opts = {c: {p.name: p for p in cmds[c].params} for c in ("fit", "diagnose", "report")}
    for key in SHARED:
        got = {c: (tuple(o[key].opts), o[key].default, o[key].help) for c, o in opts.items()}
        assert len(set(got.values())) == 1, (key, got)
    for key in FIT_SHARED:  # the fit options `report` passes on
        got = {c: (tuple(o[key].opts), o[key].default) for c, o in opts.items() if c != "diagnose"}
        assert len(set(got.values())) == 1, (key, got)
    thr = {c: {p.name: p for p in cmds[c].params}["threshold"].default
           for c in ("simulate", "sweep")}
    assert thr == {"simulate": cli.SETTLE_THRESHOLD_DEG, "sweep": cli.SETTLE_THRESHOLD_DEG}
    for c, cmd in cmds.items():
        if any(p.name == "out" for p in cmd.params):
            assert any(p.name == "overwrite" for p in cmd.params), c


def test_version(capsys):
    from flighttrain import __version__

    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"flighttrain {__version__}"


# ----------------------------------------------------------------------------- outputs


def _simulate(out, *extra):
    return main(["simulate", "quad", "--rpm", "20", "--duration", "45", "--out", str(out),
                 *extra])


def test_ctrl_c_exits_130_and_writes_nothing(tmp_path, capsys, monkeypatch):
    """Ctrl-C while writing (the figure): exit 130, one line, no output folder, no
    temporary folder left; with an earlier result set there, that set is unchanged."""
    import flighttrain.plots as plots

    def interrupt(*a, **k):
        raise KeyboardInterrupt

    out = tmp_path / "sim"
    monkeypatch.setattr(plots, "save_figure", interrupt)
    assert _simulate(out) == 130
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "interrupted; nothing written" in err[0], err
    assert sorted(os.listdir(tmp_path)) == []
    monkeypatch.undo()
    assert _simulate(out) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    monkeypatch.setattr(plots, "save_figure", interrupt)
    capsys.readouterr()
    assert _simulate(out) == 130
    assert "earlier results are unchanged" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(os.listdir(tmp_path)) == ["sim"]


def test_ctrl_c_before_any_output(tmp_path, capsys, monkeypatch):
    """Ctrl-C before the output stage (here: while setting up JAX) is exit 130 too."""

    def interrupt(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli.common, "compute_setup", interrupt)
    assert _simulate(tmp_path / "sim") == 130
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert err == ["flighttrain: error: interrupted; nothing written"], err
    assert not (tmp_path / "sim").exists()


def test_reused_out_holds_only_the_new_results(tmp_path, capsys):
    """A result folder of ours is replaced whole (no stale files); a foreign non-empty
    folder is refused unless --overwrite."""
    out = tmp_path / "sim"
    assert _simulate(out) == 0
    (out / "fit_stale.png").write_bytes(b"from an earlier run")
    assert _simulate(out) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        ".flighttrain-output", "pitch.png", "summary.json", "trajectory.csv"]
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    capsys.readouterr()
    assert _simulate(foreign) == 2
    err = capsys.readouterr().err
    assert "did not write" in err and "--overwrite" in err and len(err.splitlines()) == 1
    assert (foreign / "notes.txt").read_text() == "keep me"
    assert _simulate(foreign, "--overwrite") == 0
    assert not (foreign / "notes.txt").exists() and (foreign / "summary.json").exists()


def test_out_may_not_hold_the_data(tmp_path, capsys):
    data = tmp_path / "data"
    shutil.copytree(SET_01, data)
    assert main(["fit", str(data), "--out", str(tmp_path), "--overwrite"]) == 2
    assert "holds the input folder" in capsys.readouterr().err
    assert (data / "manifest.csv").exists()


# ----------------------------------------------------------------------------- input errors


def _folder(tmp_path, runs=("single_20rpm_cw_t1",), name="data"):
    """A copy of some runs of the CI set set_01 (SYNTHETIC)."""
    d = tmp_path / name
    d.mkdir()
    man = pd.read_csv(SET_01 / "manifest.csv")
    man = man[man.run_id.isin(runs)]
    for f in man.file:
        shutil.copy(SET_01 / f, d / f)
    man.to_csv(d / "manifest.csv", index=False)
    return d


def _edit_run(folder, run, fn):
    p = folder / f"{run}.csv"
    lines = p.read_text().splitlines()
    p.write_text("\n".join(fn(lines)) + "\n")


def _to_ms(lines):
    out = []
    for ln in lines:
        if ln[0].isdigit():
            t, v = ln.split(",")
            ln = f"{float(t) * 1000:.3f},{v}"
        out.append(ln)
    return out


@pytest.mark.parametrize("command", ["fit", "diagnose", "report"])
def test_ms_clock_caught_at_load_before_out(tmp_path, capsys, command):
    """A ms clock without --time-unit ms: refused by the loader (manifest row, column,
    hint), before any output folder exists, by every command that reads data."""
    data = _folder(tmp_path)
    _edit_run(data, "single_20rpm_cw_t1", _to_ms)
    out = tmp_path / "o"
    assert main([command, str(data), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert "manifest.csv: row 2, column sample_rate_hz" in err and "--time-unit ms" in err
    assert not out.exists()


def test_negative_motor_on_caught_at_load(tmp_path, capsys):
    data = _folder(tmp_path)
    man = data / "manifest.csv"
    man.write_text(man.read_text().replace(",20.0,41.0,", ",-5.0,41.0,"))
    assert main(["report", str(data), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "row 2, column motor_on_s: -5.0 s is negative" in err
    assert not (tmp_path / "o").exists()


def test_wild_sample_refused_or_masked(tmp_path, capsys):
    """One 1e6 deg sample: refused with file and row named; --outliers mask loads it
    with a note (the fit itself is tested below)."""
    data = _folder(tmp_path)
    _edit_run(data, "single_20rpm_cw_t1",
              lambda ln: ln[:3000] + [ln[3000].split(",")[0] + ",1e6"] + ln[3001:])
    assert main(["fit", str(data), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "single_20rpm_cw_t1.csv: row 3001, column pitch_deg: 1e+06 deg is an outlier" in err
    assert "--outliers mask" in err and not (tmp_path / "o").exists()
    from flighttrain.imu import load_folder

    ds = load_folder(data, outliers="mask")
    assert ds.runs[0].n_outliers_masked == 1
    assert any("masked 1 outlier" in m and "row 3001" in m for m in ds.messages)


def test_fit_at_a_bound_exits_3_and_says_so(tmp_path, capsys, monkeypatch):
    """A fit whose k ends at a bound (a recipe that bounds k at 5 N m s below the set's
    13.4): exit 3 with one line, calibration.json says `identified: false`; with
    --allow-bounds exit 0. Load notes reach calibration.json; data.folder is absolute."""
    data = _folder(tmp_path)
    _edit_run(data, "single_20rpm_cw_t1",
              lambda ln: ln[:500] + [ln[500].split(",")[0] + ",nan"] + ln[501:])
    recipe = tmp_path / "tight.toml"
    recipe.write_text("[parameters.rayleigh_k]\nstart = 3.0\nbounds = [1.0, 5.0]\n")
    monkeypatch.chdir(tmp_path)
    argv = ["fit", "data", "--recipe", str(recipe), "--engine", "linear", "--no-plots",
            "--out", "o"]
    assert main(argv) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fit did not identify rayleigh_k" in err[0], err
    cal = json.loads((tmp_path / "o" / "calibration.json").read_text())
    assert cal["parameters"]["rayleigh_k"]["at_bound"]
    assert cal["parameters"]["rayleigh_k"]["identified"] is False
    assert cal["convergence"]["identified"] is False
    assert any("rayleigh_k ended at a bound" in m for m in cal["messages"])
    assert any("dropped 1 rows with NaN pitch_deg (row 501)" in m for m in cal["messages"])
    assert cal["data"]["folder"] == str(data.resolve())
    assert main([*argv, "--allow-bounds"]) == 0
    assert "NOT identified: rayleigh_k" in capsys.readouterr().out


def test_ctrl_c_during_the_final_rename_is_held(tmp_path, monkeypatch):
    """SIGINT while the result folder is renamed into place waits for the renames; the
    message then says the results are complete (they are)."""
    import signal

    from flighttrain import outputs
    from flighttrain.errors import Interrupted

    real_rename = Path.rename

    def rename(self, target):
        os.kill(os.getpid(), signal.SIGINT)
        return real_rename(self, target)

    out = tmp_path / "o"
    with pytest.raises(Interrupted, match="results in .* are complete"):
        with outputs.staged_out_dir(out) as tmp:
            (tmp / "a.txt").write_text("x")
            monkeypatch.setattr(Path, "rename", rename)
    monkeypatch.undo()
    assert sorted(os.listdir(tmp_path)) == ["o"]
    assert sorted(os.listdir(out)) == [".flighttrain-output", "a.txt"]
