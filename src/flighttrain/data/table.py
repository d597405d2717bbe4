"""The CSV tables of a data folder, read strictly: header, rows and their line numbers,
numbers in ASCII decimal notation (no hex, ``1_000`` or ``inf``), NaN tokens; errors name
the file and row (1-based line numbers as an editor shows them)."""

from __future__ import annotations

import csv
import math
import re
from pathlib import Path

import numpy as np

from ..errors import FlightTrainError

# Cells read as a missing sample (NaN), compared case-insensitively.
_NAN_TOKENS = frozenset({"", "nan", "na", "n/a", "null"})
# A decimal number in ASCII: no hex, no `1_000`, no `inf`, no non-ASCII digits.
_NUMBER = r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?"
NUMBER_RE = re.compile(_NUMBER, re.ASCII)
_NUMBER_LINES_RE = re.compile(rf"{_NUMBER}(?:\n{_NUMBER})*", re.ASCII)
_MAX_LISTED_ROWS = 20


def read_bytes(path: Path) -> bytes:
    """The bytes of ``path``; an unreadable file is a `FlightTrainError` naming it."""
    try:
        return path.read_bytes()
    except OSError as e:
        raise FlightTrainError(f"{path}: cannot be read ({e.strerror or e})") from None


def _split_line(line: str, label: str, lineno: int) -> list[str]:
    """Split one physical CSV line into cells (quotes allowed, but not across lines)."""
    if '"' not in line and "\r" not in line:
        return line.split(",")
    try:
        return next(csv.reader([line], strict=True))
    except (csv.Error, StopIteration) as e:
        raise FlightTrainError(
            f"{label}: row {lineno}: not parseable as CSV ({e}); check the quotes on that "
            "line (a quoted cell must close on the same line)"
        ) from None


def read_table(data: bytes, label: str) -> tuple[list[str], int, list[list[str]], list[int]]:
    """Decode and split a CSV file: `(header, header_row, rows, row_numbers)`.

    Skips `#` comment lines and blank lines; row numbers are physical line numbers.
    Every data row has as many cells as the header.
    """
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        lineno = data.count(b"\n", 0, e.start) + 1
        raise FlightTrainError(
            f"{label}: row {lineno}: not UTF-8 text (byte {e.start} is "
            f"{data[e.start : e.start + 1]!r}); export or save the file as UTF-8 CSV"
        ) from None
    if text.startswith("\ufeff"):  # a byte-order mark, as spreadsheet programs write
        text = text[1:]
    header: list[str] | None = None
    header_row = 0
    rows: list[list[str]] = []
    linenos: list[int] = []
    for lineno, line in enumerate(text.split("\n"), start=1):
        if line.endswith("\r"):
            line = line[:-1]
        if line.startswith("#") or not line.strip():
            continue
        cells = _split_line(line, label, lineno)
        if header is None:
            header = [c.strip() for c in cells]
            header_row = lineno
            seen: dict[str, int] = {}
            for i, name in enumerate(header, start=1):
                if name in seen:
                    raise FlightTrainError(
                        f"{label}: row {lineno}: header names column {name!r} twice "
                        f"(columns {seen[name]} and {i}); rename one"
                    )
                seen[name] = i
            continue
        if len(cells) != len(header):
            raise FlightTrainError(
                f"{label}: row {lineno}: {len(cells)} cells, but the header (row {header_row}) "
                f"has {len(header)} columns"
            )
        rows.append(cells)
        linenos.append(lineno)
    if header is None:
        raise FlightTrainError(f"{label}: empty: no header row (only blank or # comment lines)")
    return header, header_row, rows, linenos


def row_list(linenos) -> str:
    linenos = list(linenos)
    shown = ", ".join(str(n) for n in linenos[:_MAX_LISTED_ROWS])
    if len(linenos) > _MAX_LISTED_ROWS:
        shown += f", ... and {len(linenos) - _MAX_LISTED_ROWS} more"
    return ("row " if len(linenos) == 1 else "rows ") + shown


def parse_numbers(tokens: list[str], linenos: list[int], label: str, col: str) -> np.ndarray:
    """Cells -> float64 array; missing cells (empty, nan, NA, null) become NaN.

    Raises on any other non-numeric cell and on non-finite numbers, naming the row.
    """
    tokens = [tok.strip() for tok in tokens]
    # Fast path: one regex pass over the whole column.
    if tokens and _NUMBER_LINES_RE.fullmatch("\n".join(tokens)):
        values = np.array(tokens, dtype=np.float64)
    else:
        values = np.empty(len(tokens), dtype=np.float64)
        for i, (tok, lineno) in enumerate(zip(tokens, linenos)):
            if tok.lower() in _NAN_TOKENS:
                values[i] = math.nan
            elif NUMBER_RE.fullmatch(tok):
                values[i] = float(tok)
            else:
                raise FlightTrainError(
                    f"{label}: row {lineno}, column {col}: {short(tok)} is not a number"
                )
    bad = np.isinf(values)
    if bad.any():
        i = int(np.argmax(bad))
        raise FlightTrainError(
            f"{label}: row {linenos[i]}, column {col}: {short(tokens[i])} is not a finite number"
        )
    return values


def short(tok: str) -> str:
    return repr(tok if len(tok) <= 40 else tok[:37] + "...")
