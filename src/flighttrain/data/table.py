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
    text = _decode(data, label)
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
            header, header_row = _header(cells, label, lineno), lineno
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


def _decode(data: bytes, label: str) -> str:
    """UTF-8 text without a leading byte-order mark; other bytes name their row."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        lineno = data.count(b"\n", 0, e.start) + 1
        raise FlightTrainError(
            f"{label}: row {lineno}: not UTF-8 text (byte {e.start} is "
            f"{data[e.start : e.start + 1]!r}); export or save the file as UTF-8 CSV"
        ) from None
    return text[1:] if text.startswith("\ufeff") else text  # spreadsheets write a BOM


def _header(cells: list[str], label: str, lineno: int) -> list[str]:
    """The header's column names (stripped); a name given twice is an error."""
    header = [c.strip() for c in cells]
    seen: dict[str, int] = {}
    for i, name in enumerate(header, start=1):
        if name in seen:
            raise FlightTrainError(
                f"{label}: row {lineno}: header names column {name!r} twice "
                f"(columns {seen[name]} and {i}); rename one"
            )
        seen[name] = i
    return header


def read_numeric_table(data: bytes, label: str):
    """`read_table` and `parse_numbers` of every column at once, for the common plain
    table: ``(header, header_row, values (R, C) float64, row_numbers)``, or ``None``
    when the file needs `read_table`'s row-by-row reading (or would fail it).

    Plain: after the comment lines and the header, every line is ``C`` ASCII decimal
    numbers separated by commas, with no spaces, quotes, carriage returns, missing cells,
    comment or blank lines (one final newline allowed), and every number finite. Such a
    file reads to the same header, numbers and row numbers both ways (one regular
    expression over the body and one conversion instead of a split per line)."""
    text = _decode(data, label)
    lineno, pos = 1, 0
    while True:  # the comment and blank lines before the header
        end = text.find("\n", pos)
        line = text[pos:] if end < 0 else text[pos:end]
        if not (line.startswith("#") or not line.strip()):
            break
        if end < 0:
            return None
        lineno, pos = lineno + 1, end + 1
    if end < 0 or '"' in line or "\r" in line:
        return None
    header = _header(line.split(","), label, lineno)
    body = text[end + 1 :]
    row = rf"{_NUMBER}(?:,{_NUMBER}){{{len(header) - 1}}}"
    if not body or not re.fullmatch(rf"(?:{row}\n)*{row}\n?", body, re.ASCII):
        return None
    cells = body[:-1] if body.endswith("\n") else body
    values = np.array(cells.replace("\n", ",").split(","), dtype=np.float64)
    if not np.isfinite(values).all():
        return None
    values = values.reshape(-1, len(header))
    return header, lineno, values, list(range(lineno + 1, lineno + 1 + len(values)))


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
