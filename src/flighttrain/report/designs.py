"""Move-design results (`flighttrain design` folders) read for the page and rendered."""

from __future__ import annotations

import html
import json
from collections.abc import Sequence
from pathlib import Path

from ..errors import FlightTrainError


def load_designs(folders: Sequence[str | Path], first: int = 0
                 ) -> tuple[list[dict], dict[str, bytes]]:
    """Read the results of ``flighttrain design`` runs for the page: per folder its
    absolute path and ``design.json`` (checked by `DesignResult.from_json`), and
    ``design.png`` as figure ``design_<i>`` (PNG bytes; `i` counts from `first`). A
    folder without them raises `FlightTrainError` naming it, before any other stage runs."""
    from ..design.result import DesignResult

    entries, figs = [], {}
    for i, folder in enumerate(folders, start=first):
        folder = Path(folder).resolve()
        path = folder / "design.json"
        try:
            d = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as err:
            raise FlightTrainError(f"--design {folder}: cannot read design.json ({err})")
        DesignResult.from_json(d, source=str(path))
        entries.append(dict(folder=str(folder), result=d))
        png = folder / "design.png"
        if png.is_file():
            figs[f"design_{i}"] = png.read_bytes()
    return entries, figs


def _design_html(designs: list[dict], figures: dict[str, bytes]) -> list[str]:
    """The move-design sections (`flighttrain.design.report_section`), one per run."""
    if not designs:
        return []
    from ..design.render import report_section
    from ..design.result import DesignResult

    parts = []
    for i, entry in enumerate(designs):
        png = figures.get(f"design_{i}")
        parts.append(report_section(DesignResult.from_json(entry["result"]), png))
        parts.append(f"<p class='note'>From <code>{html.escape(entry['folder'])}</code> "
                     "(<code>flighttrain design</code>; its profile CSVs are there).</p>")
    return parts

