"""Move design: telescope slew profiles that leave the gondola still (issue 15).

`move_for` builds the commanded move; `run_design` searches the profile by gradient through
the exact linear engine, builds the baselines (thesis trapezoid, ZV / ZVD / EI shapers,
S-curve) and checks every one with the nonlinear solve; `write_outputs` writes the CSVs,
``design.json`` and ``design.png``; `report_section` renders a result as HTML.
"""

from .move import Move, move_for
from .pipeline import DesignOptions, DesignRun, run_design
from .render import report_section, write_outputs
from .result import DesignResult, ParetoPoint, ProfileResult, read_profile_csv

__all__ = [
    "DesignOptions",
    "DesignResult",
    "DesignRun",
    "Move",
    "ParetoPoint",
    "ProfileResult",
    "move_for",
    "read_profile_csv",
    "report_section",
    "run_design",
    "write_outputs",
]
