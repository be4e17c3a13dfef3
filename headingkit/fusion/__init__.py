"""headingkit.fusion: tilt-compensated heading, WMM declination, the error-state EKF (filterpy) and its smoother.

Conventions (see :mod:`headingkit.conventions`): body FRD, world NED, heading clockwise from north in [0, 360),
quaternions w-first body → world. Units: s, rad/s, m/s² specific force, field in the calibration's units.

The names below are imported on first use, so that ``headingkit.fusion.wmm`` (needed by the simulator and the
config) does not pull in filterpy and scipy.stats: the command line starts faster.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from headingkit._lazy import lazy_exports

if TYPE_CHECKING:
    from headingkit.fusion.filter import FilterState, HeadingFilter, estimate
    from headingkit.fusion.result import HeadingResult, HeadingSample
    from headingkit.fusion.settings import FusionSettings
    from headingkit.fusion.smoother import smooth
    from headingkit.fusion.tilt import TiltHeading, roll_pitch, tilt_heading
    from headingkit.fusion.wmm import EarthField, earth_field

__getattr__ = lazy_exports(
    __name__,
    {
        "FilterState": "filter",
        "HeadingFilter": "filter",
        "estimate": "filter",
        "HeadingResult": "result",
        "HeadingSample": "result",
        "FusionSettings": "settings",
        "smooth": "smoother",
        "TiltHeading": "tilt",
        "roll_pitch": "tilt",
        "tilt_heading": "tilt",
        "EarthField": "wmm",
        "earth_field": "wmm",
    },
)

__all__ = [
    "EarthField",
    "FilterState",
    "FusionSettings",
    "HeadingFilter",
    "HeadingResult",
    "HeadingSample",
    "TiltHeading",
    "earth_field",
    "estimate",
    "roll_pitch",
    "smooth",
    "tilt_heading",
]
