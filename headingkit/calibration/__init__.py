"""Magnetometer calibration: the seed's block-reduced ellipsoid fit, robust geometric refinement, a model hierarchy,
alignment from the dip angle, coverage, sanity gates and the calibration file.

Public API::

    from headingkit.calibration import fit, Calibration
    cal = fit(mag, accel=acc, model="auto", field_strength=50.0)
    cal.apply(mag)            # rotation @ soft_iron @ (raw − hard_iron)
    cal.save("cal.toml"); Calibration.load("cal.toml")
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from headingkit._lazy import lazy_exports
from headingkit.errors import CalibrationError

__all__ = ["FIT_MODELS", "MODELS", "Calibration", "CalibrationError", "FitSettings", "fit"]

if TYPE_CHECKING:
    from headingkit.calibration.fitting import FitSettings, fit
    from headingkit.calibration.models import FIT_MODELS, MODELS
    from headingkit.calibration.result import Calibration

__getattr__ = lazy_exports(
    __name__,
    {
        "FIT_MODELS": "models",
        "FitSettings": "fitting",
        "fit": "fitting",
        "MODELS": "models",
        "Calibration": "result",
    },
)
