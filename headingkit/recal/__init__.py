"""Online recalibration: residual monitor, drift detector, coverage buffer, gates, swap and rollback.

Public API::

    from headingkit.recal import Recalibrator, RecalSettings
    recal = Recalibrator(calibration, RecalSettings(), earth_field=field, persist_path="vehicle.cal.toml")
    update = recal.step(t, mag_raw, acc, dynamics_ok=not acc_rejected)
    # update.calibration → use from the next sample; update.force_mag_rejected → tell the EKF;
    # update.events → CalibrationEvent objects (kind: EventKind); update.state → a RecalState
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from headingkit._lazy import lazy_exports

__all__ = [
    "EVENT_KINDS",
    "STATES",
    "CalibrationEvent",
    "EventKind",
    "RecalSettings",
    "RecalState",
    "RecalUpdate",
    "Recalibrator",
    "calibration_params",
]

if TYPE_CHECKING:
    from headingkit.recal.events import CalibrationEvent, EventKind, RecalState, calibration_params
    from headingkit.recal.recalibrator import EVENT_KINDS, STATES, Recalibrator, RecalUpdate
    from headingkit.recal.settings import RecalSettings

__getattr__ = lazy_exports(
    __name__,
    {
        "EVENT_KINDS": "recalibrator",
        "STATES": "recalibrator",
        "Recalibrator": "recalibrator",
        "RecalUpdate": "recalibrator",
        "calibration_params": "events",
        "CalibrationEvent": "events",
        "EventKind": "events",
        "RecalState": "events",
        "RecalSettings": "settings",
    },
)
