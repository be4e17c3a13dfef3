"""Names of the offline recalibration models and attitude sources — a light module, so the command line lists
them without loading the fits."""

from headingkit.calibration.result import FIT_MODELS

OFFLINE_MODELS = (*FIT_MODELS, "earth", "hard-iron")
"""Models ``headingkit recalibrate --model`` accepts: the calibration stage's, the earth-frame field fit, and the
hard-iron update of the current calibration (its soft iron and alignment kept)."""

ATTITUDE_SOURCES: tuple[str, ...] = ("filtered", "truth")
"""Attitudes an offline fit can use (:func:`headingkit.offline.attitude.fit_attitude`)."""
