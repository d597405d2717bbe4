"""The report: from an IMU folder to an SPB2 prediction with its uncertainty, on one page.

`build_report` (in `flighttrain.pipeline`, re-exported here) runs every stage from
scratch (no cached results): load the data, fit (`flighttrain.fit`), profile likelihoods
(`flighttrain.uncertainty`), the sim-to-real diagnosis (`flighttrain.diagnose`),
transfer to SPB2 (`flighttrain.transfer`), propagation of the parameter uncertainty and
the structural variants, sweeps (`flighttrain.sweep`), figures. It writes
``report.json`` (every number the page shows: the page is rendered from it alone) and
``report.html`` (self-contained: figures embedded as base64 PNG, no script, no network),
plus ``calibration.json`` and the sweep CSVs.

Key numbers: ``spb2.<scenario>.<rule>.start_pp_deg`` / ``.stop_pp_deg`` (each
``{"median", "lo90", "hi90"}``, deg) and ``spb2.<scenario>.<rule>.p_exceed_0p1deg``.

The package, one concept a module: `serialize` (report.json's pieces), `sources` (the
calibration sources and torque variants), `findings` (the bottom line, finding 3, the
assumptions), `diagnosis_view` (the report's view of the diagnosis), `figures`,
`designs` (move-design sections), `format` (HTML numbers and tables), `html` and
`html_answer` (the page), `stages` (wall times).
"""

from .designs import _design_html, load_designs  # noqa: F401 (re-exported for tests)
from .diagnosis_view import RANKING_KEYS, DiagnosisView, diagnose_available, diagnosed_calibration
from .figures import (
    data_figure,
    draws_figure,
    k_sweep_figure,
    prediction_figure,
    profile_figure,
    section51_figure,
    trajectory_figure,
)
from .format import CSS, _f, _iv, _table  # noqa: F401
from .html import _modes_table, render_html  # noqa: F401
from .serialize import SCENARIO_LABELS, SCENARIOS, SUMMARY_KEYS, THRESHOLD_DEG
from .stages import Stages


def __getattr__(name):
    """`build_report` lives in `flighttrain.pipeline`, `DIAGNOSIS_TIMEOUT_S` in
    `flighttrain.worker` (imported on first use: both import this package)."""
    if name == "build_report":
        from .. import pipeline

        return pipeline.build_report
    if name == "DIAGNOSIS_TIMEOUT_S":
        from .. import worker

        return worker.DIAGNOSIS_TIMEOUT_S
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "CSS",
    "DiagnosisView",
    "RANKING_KEYS",
    "SCENARIOS",
    "SCENARIO_LABELS",
    "SUMMARY_KEYS",
    "THRESHOLD_DEG",
    "Stages",
    "build_report",
    "data_figure",
    "diagnose_available",
    "diagnosed_calibration",
    "draws_figure",
    "k_sweep_figure",
    "load_designs",
    "prediction_figure",
    "profile_figure",
    "render_html",
    "section51_figure",
    "trajectory_figure",
]
