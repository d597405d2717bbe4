"""The ``flighttrain`` command line (typer + rich): parse, call the pipeline, print.

The library never prints or exits; this package turns `FlightTrainError` and bad
arguments into one clear line on stderr and exit code 2, a fit that leaves parameters
at a bound into exit code 3 (unless ``--allow-bounds``), Ctrl-C into exit code 130,
shows progress, and prints where it wrote its outputs.

Every command writes its result set into a temporary sibling of ``--out`` and renames
it into place when complete (`flighttrain.outputs.staged_out_dir`): an output folder
holds one complete result set or none. Arguments are checked before anything heavy is
imported (JAX is imported only inside the commands that compute), so ``--help``,
``--version`` and bad arguments answer at once.

One module a command group: `app` (the application and `main`), `common` (shared
options and checks), `simulation` (simulate, modes, sweep), `fitting` (fit,
transfer), `diagnosis` (diagnose), `reporting` (report, design).
"""

from __future__ import annotations

import sys

from ..constants import (
    MODES,
    SETTLE_THRESHOLD_DEG,
    SMALLSCALE_RPM,
    SPB2_SCENARIO_NAMES,
    TIME_UNITS,
    TRANSFER_RULES,
)

# importing them registers the commands, in this order (`flighttrain --help` lists them so)
from . import common, simulation, fitting, diagnosis, reporting  # noqa: F401  # isort: skip
from .app import app, main
from .common import console

__all__ = [
    "MODES",
    "SETTLE_THRESHOLD_DEG",
    "SMALLSCALE_RPM",
    "SPB2_SCENARIO_NAMES",
    "TIME_UNITS",
    "TRANSFER_RULES",
    "app",
    "console",
    "main",
    "pp_markdown",
]



def __getattr__(name):
    """`pp_markdown` (`flighttrain.report.markdown`), imported on first use: the report
    package imports numpy, which ``--help`` does without."""
    if name == "pp_markdown":
        from ..report.markdown import pp_markdown

        return pp_markdown
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
