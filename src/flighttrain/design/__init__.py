"""Move design: telescope slew profiles that leave the gondola still (issue 15).

`move_for` builds the commanded move; `run_design` searches the profile by gradient through
the exact linear engine, builds the baselines (thesis trapezoid, ZV / ZVD / EI shapers,
S-curve) and checks every one with the nonlinear solve; `write_outputs` writes the CSVs,
``design.json`` and ``design.png``; `report_section` renders a result as HTML;
`DesignRequest` names a nominal design as ``SYSTEM[:MOVE]`` and `run_request` runs and
writes it (what ``flighttrain report --run-design`` runs in its worker process).
"""

from .move import Move, move_for
from .pipeline import DesignOptions, DesignRun, run_design
from .render import report_section, write_outputs
from .request import DesignRequest, run_request
from .result import DesignResult, ParetoPoint, ProfileResult, read_profile_csv

__all__ = [
    "DesignOptions",
    "DesignRequest",
    "DesignResult",
    "DesignRun",
    "Move",
    "ParetoPoint",
    "ProfileResult",
    "move_for",
    "read_profile_csv",
    "report_section",
    "run_design",
    "run_request",
    "write_outputs",
]
