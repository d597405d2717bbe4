"""Experiment scripts run on a clean clone: they read the repository's data, not paths
outside it (issue 16: make_reference_data read the thesis table from /work/shared)."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_make_reference_data_reads_the_repository_table():
    from experiments import make_reference_data as mrd

    src = (ROOT / "experiments" / "make_reference_data.py").read_text(encoding="utf-8")
    assert not re.search(r"""Path\(\s*["']/""", src), "an absolute path outside the repository"
    (default,) = mrd.read_measured.__defaults__
    assert Path(default) == ROOT / "data" / "thesis" / "measured_pp.csv"
    measured = mrd.read_measured()
    assert measured  # the thesis table's rows, read from data/thesis/measured_pp.csv
