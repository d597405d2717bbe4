"""IMU data folders: re-exported from `flighttrain.data.imu` (the folder contract)."""

from .data.imu import (  # noqa: F401
    ANGLE_COLUMNS,
    DIRECTIONS,
    GYRO_COLUMNS,
    MANIFEST,
    OPTIONAL_MANIFEST_COLUMNS,
    OUTLIER_LEVEL_Z,
    OUTLIER_MODES,
    OUTLIER_WINDOW,
    OUTLIER_Z,
    REQUIRED_MANIFEST_COLUMNS,
    SUSPENSIONS,
    Dataset,
    Run,
    check_clock,
    load_folder,
    mask_window,
    outlier_samples,
    resample_uniform,
)

__all__ = ["Dataset", "Run", "load_folder", "mask_window", "resample_uniform"]
