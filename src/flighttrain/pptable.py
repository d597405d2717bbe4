"""Calibration on the published P-P table: re-exported from `flighttrain.data.pp_table`."""

from .data.pp_table import PP_K_GRID, _pp_unit_rows, pp_table_calibration  # noqa: F401
