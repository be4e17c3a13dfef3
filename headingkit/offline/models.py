"""Names of the offline recalibration models, attitude sources and sample-filter fields — a light module, so the
command line lists them without loading the fits."""

from headingkit.calibration.models import FIT_MODELS

OFFLINE_MODELS = (*FIT_MODELS, "earth", "hard-iron")
"""Models ``headingkit recalibrate --model`` accepts: the calibration stage's, the earth-frame field fit, and the
hard-iron update of the current calibration (its soft iron and alignment kept)."""

ATTITUDE_SOURCES: tuple[str, ...] = ("filtered", "truth")
"""Attitudes an offline fit can use (:func:`headingkit.offline.attitude.fit_attitude`)."""

FIELDS: dict[str, str] = {
    "t": "time since the start of the drive, s",
    "speed_mps": "forward speed, m/s (wheel speed on /imu/raw, else /truth/pose)",
    "gyro_norm": "angular rate norm, rad/s",
    "gyro_norm_dps": "angular rate norm, deg/s",
    "yaw_rate_dps": "angular rate about the body z axis, deg/s",
    "acc_norm": "specific force norm, m/s²",
    "acc_dev": "|specific force| − g, m/s²",
    "mag_norm": "raw field norm, µT",
    "at_rest": "the EKF's at-rest flag (logged /heading), bool",
    "moving": "not at_rest, bool",
    "roll_deg": "roll, deg (logged attitude)",
    "pitch_deg": "pitch, deg (logged attitude)",
    "tilt_deg": "tilt from level, deg (logged attitude, else from the accelerometer)",
    "heading_deg": "magnetic heading, deg (logged attitude)",
}
"""Per-sample fields an expression may use, with their meaning and unit."""
