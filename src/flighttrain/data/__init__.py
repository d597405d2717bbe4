"""Data the package reads: IMU data folders (`imu`: the folder contract; `table`: its
strict CSV reading) and the published P-P table (`pp_table`); ``measured_pp.csv`` is the
package's copy of that table."""
