"""Names of the offline recalibration models — a light module, so the command line lists them without loading
the fits."""

from headingkit.calibration.result import FIT_MODELS

OFFLINE_MODELS = (*FIT_MODELS, "earth", "hard-iron")
"""Models ``headingkit recalibrate --model`` accepts: the calibration stage's, the earth-frame field fit, and the
hard-iron update of the current calibration (its soft iron and alignment kept)."""
