"""Names of the calibration models — a light module, so the command line lists them without loading the fits."""

from __future__ import annotations

MODELS = ("identity", "offset", "diag", "full", "planar", "ground")
"""Every model name a calibration can carry."""

FIT_MODELS = ("auto", "offset", "diag", "full", "planar", "ground")
"""Model names accepted by :func:`headingkit.calibration.fit` (``auto`` chooses)."""
