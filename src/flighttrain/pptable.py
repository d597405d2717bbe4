"""Calibration on the published P-P table: re-exported from `flighttrain.calibrate.pp_table`."""

from .calibrate.pp_table import PP_K_GRID, _pp_unit_rows, pp_table_calibration  # noqa: F401
