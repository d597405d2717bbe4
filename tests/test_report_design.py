"""The report's move-design section: `flighttrain report --design DIR` reads the folder a
`flighttrain design` run wrote and puts its section on the page."""

import json
import shutil
from pathlib import Path

import pytest

from flighttrain.cli import main
from flighttrain.errors import FlightTrainError
from flighttrain.report import _design_html, load_designs

RESULTS = Path(__file__).parents[1] / "experiments" / "results" / "design"
SET_01 = Path(__file__).parent / "data" / "blind_ci" / "set_01"


def _design_folder(tmp_path: Path, name: str = "spb2_pm6") -> Path:
    folder = tmp_path / name
    folder.mkdir()
    shutil.copy(RESULTS / f"{name}_design.json", folder / "design.json")
    shutil.copy(RESULTS / f"{name}_design.png", folder / "design.png")
    return folder


def test_design_section_on_the_page(tmp_path):
    folder = _design_folder(tmp_path)
    entries, figs = load_designs([folder])
    assert entries[0]["folder"] == str(folder.resolve())
    d = json.loads((folder / "design.json").read_text())
    assert entries[0]["result"] == d
    assert set(figs) == {"design_0"}
    page = "\n".join(_design_html(entries, figs))
    assert f"design-{d['system']}-{d['scenario']}" in page
    assert "data:image/png;base64," in page
    # every profile of the run has its row, with its nonlinear start P-P as written
    for name, prof in d["profiles"].items():
        assert f"<td>{name}</td>" in page
        assert f"{prof['nominal_start_pp_deg']:.3g}" in page
    assert _design_html([], {}) == []


def test_design_folder_without_design_json_is_refused(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(FlightTrainError, match="cannot read design.json"):
        load_designs([empty])
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "design.json").write_text(json.dumps({"system": "spb2"}))
    with pytest.raises(FlightTrainError, match="not a design.json"):
        load_designs([broken])


def test_report_cli_refuses_a_bad_design_before_writing(tmp_path, capsys):
    out = tmp_path / "rep"
    code = main(["report", str(SET_01), "--design", str(tmp_path / "nothing"),
                 "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert "design.json" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_run_design_requests():
    """``--run-design SYSTEM[:MOVE]``: the folder `flighttrain design` names, the thesis
    default without a move, and one clear error per bad request."""
    from flighttrain.design import DesignRequest

    assert DesignRequest.parse("spb2:p6m90").folder_name() == "design_spb2_p6m90"
    assert DesignRequest.parse("spb2").folder_name() == "design_spb2_pm6"
    assert DesignRequest.parse("quad").folder_name() == "design_quad_20rpm"
    assert DesignRequest.parse("single:4").folder_name() == "design_single_4rpm"
    assert DesignRequest.parse("quad:10").text == "quad:10"
    for bad, says in (("spb2:", "SYSTEM:MOVE"), ("spb2:xx", "scenarios"), ("quad:7", "rpm"),
                      ("quad:pm6", "rpm"), ("nosuch", "unknown system")):
        with pytest.raises(FlightTrainError, match=says) as err:
            DesignRequest.parse(bad).folder_name()
        assert str(err.value).startswith("--run-design")


def test_report_cli_refuses_a_bad_run_design_before_writing(tmp_path, capsys):
    out = tmp_path / "rep"
    code = main(["report", str(SET_01), "--run-design", "spb2:p7", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert "--run-design spb2:p7" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
    code = main(["report", str(SET_01), "--run-design", "spb2", "--run-design", "spb2:pm6",
                 "--out", str(out)])
    assert code == 2 and "same folder (design_spb2_pm6" in capsys.readouterr().err
    assert not out.exists()


def test_designs_run_by_the_report_follow_the_given_ones(tmp_path):
    """`pipeline._designs`: the folders given first (absolute paths), then each design the
    worker wrote (named relative to report.html), their figures numbered on from the
    given ones', the worker's time in the stage times."""
    from types import SimpleNamespace

    from flighttrain.pipeline import _designs
    from flighttrain.report.stages import Stages

    given = load_designs([_design_folder(tmp_path, "spb2_pm6")])
    report_dir = tmp_path / "report"
    report_dir.mkdir()
    ran = _design_folder(report_dir, "spb2_p6m90")
    job = SimpleNamespace(request=SimpleNamespace(text="spb2:p6m90"), out=ran,
                          wait=lambda: 12.5)
    stages, said = Stages(), []
    entries, figs = _designs(given, [job], stages, said.append)
    assert [e["folder"] for e in entries] == [given[0][0]["folder"], "spb2_p6m90/"]
    assert entries[1]["result"] == json.loads((ran / "design.json").read_text())
    assert set(figs) == {"design_0", "design_1"}
    assert figs["design_1"] == (ran / "design.png").read_bytes()
    assert stages.times["design"] == 12.5 and stages.times["design_wait"] >= 0
    assert said == ["waiting for the design spb2:p6m90"]
    page = "\n".join(_design_html(entries, figs))
    assert "<code>spb2_p6m90/</code>" in page
