r"""A published start/stop peak-to-peak (P-P) table of the small-scale rig, read and
checked once.

The thesis published no recordings, only its P-P table (Tables 4.6/4.8,
``data/thesis/measured_pp.csv``): the only real data. A P-P table is a CSV file with the
columns ``suspension`` (``quad`` or ``single``), ``advertised_rpm`` (a rig motor,
`flighttrain.drive.SMALLSCALE_MOTORS`), ``peak`` (``start`` or ``stop``),
``measured_deg`` (the P-P, deg) and ``measured_err_deg`` (its error, deg, > 0); other
columns (``load_rpm``, ``sim_deg``) are carried along. A ``#`` outside a quoted cell
starts a comment to the end of its line, a whole line or after a row's cells (as pandas'
``read_csv(comment="#")`` read them). `read_pp_table` reads one into a pandas frame,
`pp_rows` gives a frame's rows as `PPRow` records; both check every row and name the file
and row of the first bad one.
What is fitted to a table lives in `flighttrain.calibrate.pp_table`.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from ..constants import SUSPENSIONS
from ..drive import SMALLSCALE_MOTORS
from ..errors import FlightTrainError
from .table import parse_numbers, read_bytes, read_table, short

#: the columns a P-P table must have
PP_COLUMNS = ("suspension", "advertised_rpm", "peak", "measured_deg", "measured_err_deg")
#: the columns read as numbers where present
_NUMERIC = ("advertised_rpm", "load_rpm", "sim_deg", "measured_deg", "measured_err_deg")
PEAKS = ("start", "stop")


@dataclasses.dataclass(frozen=True)
class PPRow:
    """One checked row of a P-P table: the rig's ``suspension``, motor ``rpm``
    (advertised), ``peak`` (``start`` or ``stop``), the measured P-P ``measured_deg`` and
    its error ``measured_err_deg`` (deg, > 0); ``where`` names the file and row."""

    suspension: str
    rpm: int
    peak: str
    measured_deg: float
    measured_err_deg: float
    where: str = "P-P table"

    def __post_init__(self):
        if self.suspension not in SUSPENSIONS:
            self._fail(f"suspension {short(str(self.suspension))} is not one of the rig's "
                       f"{', '.join(SUSPENSIONS)}")
        if self.rpm not in SMALLSCALE_MOTORS:
            self._fail(f"advertised_rpm {self.rpm} is not one of the rig's "
                       f"{sorted(SMALLSCALE_MOTORS)} rpm motors")
        if self.peak not in PEAKS:
            self._fail(f"peak {short(str(self.peak))} must be 'start' or 'stop'")
        if not math.isfinite(self.measured_deg):
            self._fail(f"measured_deg must be a number, got {self.measured_deg}")
        if not (math.isfinite(self.measured_err_deg) and self.measured_err_deg > 0):
            self._fail(f"measured_err_deg must be > 0, got {self.measured_err_deg}")

    def _fail(self, what: str):
        raise FlightTrainError(f"{self.where}: {what}")


def read_pp_table(path: str | Path | None = None):
    """The P-P table at ``path`` (default the thesis's, Tables 4.6 and 4.8) as a pandas
    frame, every row checked (`pp_rows`); ``attrs`` hold ``source`` (the path) and
    ``lines`` (each row's line number in the file, by frame index)."""
    from importlib import resources

    import pandas as pd

    if path is None:
        path = Path(str(resources.files("flighttrain") / "data" / "measured_pp.csv"))
    path = Path(path)
    header, _, cells, lines = read_table(_drop_comments(read_bytes(path)), str(path))
    missing = sorted(set(PP_COLUMNS) - set(header))
    if missing:
        raise FlightTrainError(f"{path}: P-P table lacks columns {missing}")
    if not cells:
        raise FlightTrainError(f"{path}: P-P table has no rows")
    columns = {}
    for j, name in enumerate(header):
        col = [row[j].strip() for row in cells]
        columns[name] = parse_numbers(col, lines, str(path), name) if name in _NUMERIC else col
    table = pd.DataFrame(columns)
    table.attrs.update(source=str(path), lines=dict(enumerate(lines)))
    pp_rows(table)
    return table


def _drop_comments(data: bytes) -> bytes:
    """``data`` with each line's ``#`` comment cut, with the blanks before it (`_comment_at`);
    line breaks are kept, so rows keep their line numbers. Bytes that are not UTF-8 text
    come back as they are, for `read_table` to name."""
    try:
        text = data.decode("utf-8").removeprefix("\ufeff")
    except UnicodeDecodeError:
        return data
    lines = text.split("\n")
    for n, line in enumerate(lines):
        at = _comment_at(line)
        if at is not None:
            lines[n] = line[:at].rstrip(" \t")
    return "\n".join(lines).encode("utf-8")


def _comment_at(line: str) -> int | None:
    """Where the comment on a CSV ``line`` starts: its first ``#`` outside a quoted cell (a
    cell quoted from its first character, ``""`` a quote inside it), else None."""
    quoted = closed = False  # inside a quoted cell; just after its closing quote
    cell_start = True
    for at, ch in enumerate(line):
        if quoted:
            quoted = ch != '"'
            closed = not quoted
            continue
        if closed and ch == '"':  # a doubled quote: still inside the cell
            quoted, closed = True, False
            continue
        closed = False
        if ch == "#":
            return at
        quoted = ch == '"' and cell_start
        cell_start = ch == ","
    return None


def pp_rows(table, suspension: str | None = None, source: str | None = None) -> list[PPRow]:
    """The rows of a P-P frame (`read_pp_table`'s, or one with its columns), those of
    ``suspension`` only if given, as checked `PPRow` records. Errors name ``source``
    (default the frame's file) and the row: its line in the file, else its 1-based
    position in the frame."""
    source = source or table.attrs.get("source") or "P-P table"
    lines = table.attrs.get("lines") or {}
    missing = sorted(set(PP_COLUMNS) - set(table.columns))
    if missing:
        raise FlightTrainError(f"{source}: P-P table lacks columns {missing}")
    rows = []
    for pos, (index, r) in enumerate(table.iterrows(), start=1):
        if suspension is not None and r["suspension"] != suspension:
            continue
        where = f"{source}: row {lines.get(index, pos)}"
        rpm = float(r["advertised_rpm"])
        if not (math.isfinite(rpm) and rpm == round(rpm)):
            raise FlightTrainError(f"{where}: advertised_rpm {rpm} is not one of the rig's "
                                   f"{sorted(SMALLSCALE_MOTORS)} rpm motors")
        rows.append(PPRow(suspension=str(r["suspension"]), rpm=int(rpm), peak=str(r["peak"]),
                          measured_deg=float(r["measured_deg"]),
                          measured_err_deg=float(r["measured_err_deg"]), where=where))
    return rows


def __getattr__(name: str):
    """The calibration on a P-P table that lived here (`flighttrain.calibrate.pp_table`)."""
    if name in ("PP_K_GRID", "pp_table_calibration", "_pp_unit_rows"):
        from ..calibrate import pp_table

        return getattr(pp_table, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
