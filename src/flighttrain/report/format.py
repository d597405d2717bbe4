"""HTML formatting of numbers, intervals, tables and figures; the page's style."""

from __future__ import annotations

import base64
import html

import numpy as np

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1180px;
margin:2em auto;padding:0 1em;color:#222;line-height:1.4}
h1{font-size:1.6em}h2{border-bottom:2px solid #ddd;padding-bottom:.2em;margin-top:2em}
table{border-collapse:collapse;margin:.8em 0;font-size:.88em}
th,td{border:1px solid #ccc;padding:.25em .5em;text-align:right}
th{background:#f3f3f3}td.l,th.l{text-align:left}
img{max-width:100%;border:1px solid #eee;margin:.5em 0}
.answer{background:#eef6ee;border:1px solid #9c9;padding:.8em 1em;border-radius:6px}
.warn{background:#fff6e6;border:1px solid #e9b949;padding:.6em 1em;border-radius:6px}
.note{color:#555;font-size:.9em}
"""


def _f(x, digits=4) -> str:
    if x is None:
        return "-"
    if isinstance(x, str):
        return html.escape(x)
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    x = float(x)
    if not np.isfinite(x):
        return "-"
    if x == 0:
        return "0"
    if abs(x) >= 1e4 or abs(x) < 1e-3:
        return f"{x:.{max(digits - 1, 1)}e}"
    return f"{x:.{digits}g}"


def _iv(d: dict, digits=4) -> str:
    return f"{_f(d['median'], digits)} [{_f(d['lo90'], digits)}, {_f(d['hi90'], digits)}]"


def _table(header, rows, left=(0,)) -> str:
    h = "".join(
        f"<th class='{'l' if i in left else ''}'>{html.escape(str(c))}</th>"
        for i, c in enumerate(header)
    )
    body = "".join(
        "<tr>"
        + "".join(f"<td class='{'l' if i in left else ''}'>{c}</td>" for i, c in enumerate(r))
        + "</tr>"
        for r in rows
    )
    return f"<table><tr>{h}</tr>{body}</table>"


def _img(figures: dict[str, bytes], key: str, alt: str) -> str:
    """The figure ``key`` (PNG bytes) embedded in the page (base64), or nothing."""
    if key not in figures:
        return ""
    b64 = base64.b64encode(figures[key]).decode("ascii")
    return f"<img alt='{html.escape(alt)}' src='data:image/png;base64,{b64}'>"


SETTLE_HORIZON_S = 1e6  # a settle time beyond this is "does not settle"


def _settle_text(st: dict) -> str:
    """Settle time summary in s, or hours when long; "does not settle" past the horizon."""
    if st["median"] >= SETTLE_HORIZON_S:
        return f"{_f(st['median'] / 3600, 3)} h: does not settle within days"
    if st["hi90"] >= 3600:
        return (
            f"{_f(st['median'] / 3600, 3)} h [{_f(st['lo90'] / 3600, 3)}, "
            f"{_f(st['hi90'] / 3600, 3) if st['hi90'] < SETTLE_HORIZON_S else 'never'} h]"
        )
    return _iv(st, 3)


def _trend_word(r2: float) -> str:
    """How linear a trend with coefficient of determination ``r2`` is (0.999: the
    thesis's criterion)."""
    if r2 >= 0.999:
        return "linear"
    if r2 >= 0.99:
        return "nearly linear"
    return "not linear"

