"""Markdown renderings of report pieces (the P-P comparison)."""

from __future__ import annotations


def pp_markdown(rows: list[dict]) -> str:
    """The P-P comparison as a markdown table (deg)."""
    lines = ["| suspension | rpm | peak | published thesis table | error | measured in this folder "
             "| uncalibrated (k=9, f=1) | calibrated |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        folder = r.get("folder_measured_deg")
        lines.append(f"| {r['suspension']} | {r['rpm']:g} | {r['peak']} | "
                     f"{r['measured_deg']:.3f} | "
                     f"{r['measured_err_deg']:.3f} | "
                     f"{'-' if folder is None else f'{folder:.3f}'} | {r['uncalibrated_deg']:.4f} "
                     f"({r['uncalibrated_z']:+.1f} err) | {r['calibrated_deg']:.4f} "
                     f"({r['calibrated_z']:+.1f} err) |")
    chi_u = sum(r["uncalibrated_z"] ** 2 for r in rows)
    chi_c = sum(r["calibrated_z"] ** 2 for r in rows)
    lines.append("")
    lines.append(f"sum of squared errors in units of the table's error: uncalibrated {chi_u:.1f}, "
                 f"calibrated {chi_c:.1f} ({len(rows)} rows)")
    return "\n".join(lines) + "\n"

