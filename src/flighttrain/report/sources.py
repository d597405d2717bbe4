"""The calibration sources (the folder's fit, the published P-P table) and the torque
transfer variants carried to SPB2."""

from __future__ import annotations

from typing import Any


def calibration_sources(data_dir, prov, folder_cal, pp_table, pp_cal, main_susp) -> list[dict]:
    """The calibration sources, the one the answer uses marked ``used_for_answer``.

    The folder's fit of ``main_susp``; with a P-P table, its calibration of the quad rope
    when identified there, else of the single rope. The answer comes from the table when
    the folder is synthetic (its truth is not data), else from the folder.
    """
    folder = dict(
        id="folder",
        kind="imu_folder",
        label=f"fit of {data_dir} ({prov['label']})",
        path=str(data_dir),
        synthetic=prov["synthetic"],
        calibrated=folder_cal,
        transferred_suspension=main_susp,
    )
    sources = [folder]
    usable = [s for s in ("quad", "single") if pp_cal.get(s, {}).get("identified")]
    if usable:
        pick = usable[0]
        sources.append(
            dict(
                id="pp_table",
                kind="published_thesis_table",
                label=f"published thesis table {pp_table} (Tables 4.6/4.8), {pick} rope",
                path=str(pp_table),
                synthetic=False,
                calibrated=pp_cal[pick]["calibrated"],
                transferred_suspension=pick,
                why_suspension=(
                    f"k is identified on the table's {pick} rows"
                    + ("" if pick == "quad" else "; the quad rows do not identify k (its profile "
                       "stays within the 90% threshold over the whole grid)")
                ),
            )
        )
    table = sources[-1] if len(sources) > 1 else None
    if prov["synthetic"] and table is not None:
        table["used_for_answer"] = True
        table["why"] = (
            "the folder is synthetic (" + "; ".join(prov["decided_by"][:1]) + "): its "
            "calibration recovers the generator's truth, not the rig; the published table is "
            "the only real data"
        )
        folder["used_for_answer"] = False
    else:
        folder["used_for_answer"] = True
        folder["why"] = (
            "the folder is not marked synthetic: its own traces calibrate the rig"
            if not prov["synthetic"]
            else "no real-data source was given (--pp-table): the answer rests on SYNTHETIC data"
        )
        if table is not None:
            table["used_for_answer"] = False
    for src in sources:
        src.setdefault("why", "shown beside the answer's source")
    return sources


def torque_variants(cals, pp_cal, n_draws, seed) -> dict:
    """Torque-transfer variants: f = 1, f of each folder suspension, f of each table
    suspension (draws from each calibration's Laplace approximation)."""
    from ..uncertainty import draw_calibrated

    out: dict[str, Any] = {"f = 1 (Euler-equation torque)": 1.0}
    for s, c in cals.items():
        out[f"f of the folder fit ({s})"] = draw_calibrated(c, n_draws, seed + 1)[1]
    for s, d in pp_cal.items():
        tag = "" if d["identified"] else ", k not identified"
        out[f"f of the published thesis table ({s}{tag})"] = draw_calibrated(
            d["calibrated"], n_draws, seed + 2
        )[1]
    return out

