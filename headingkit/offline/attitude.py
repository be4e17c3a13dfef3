"""Which attitude an offline fit uses — chosen in one place, so every offline fit (one vehicle or a fleet) agrees.

* ``"filtered"`` (default): the logged EKF attitude (``/heading``); for a log without one (a CAN log), the vehicle's
  EKF computed here with the given calibration. Reference topics (``/truth/pose``) are dropped, so nothing
  downstream can take the simulator's truth — which is never available on a real vehicle — without being asked.
* ``"truth"``: the reference attitude logged on ``/truth/pose`` (the simulator's truth or an external INS), only when
  asked for; the fits then treat it as a reference with heading (the ``earth`` model becomes possible).
"""

from __future__ import annotations

import dataclasses

from headingkit.calibration import Calibration
from headingkit.config import VehicleConfig
from headingkit.errors import ConfigError, InputError
from headingkit.offline.data import DriveData
from headingkit.offline.models import ATTITUDE_SOURCES

__all__ = ["ATTITUDE_SOURCES", "DEFAULT_ATTITUDE", "fit_attitude"]

DEFAULT_ATTITUDE = "filtered"
"""What offline fits use unless told otherwise."""


def fit_attitude(
    drive: DriveData, config: VehicleConfig, calibration: Calibration | None, source: str | None = None
) -> DriveData:
    """``drive`` with the attitude of ``source`` (None: :data:`DEFAULT_ATTITUDE`) as its fit attitude.

    Raises:
        ConfigError: unknown source.
        InputError: ``"truth"`` asked for and the log has no ``/truth/pose``.
    """
    chosen = DEFAULT_ATTITUDE if source is None else source
    if chosen not in ATTITUDE_SOURCES:
        raise ConfigError(f"attitude (={chosen!r}) must be one of {', '.join(ATTITUDE_SOURCES)}")
    if chosen == "truth":
        if drive.truth is None:
            where = ", ".join(map(str, drive.paths)) or "the drive"
            raise InputError(f"attitude 'truth' asked for, but {where} has no /truth/pose")
        return drive
    attitude = drive.attitude
    if attitude is None:
        from headingkit.offline.workflow import ekf_attitude

        attitude = ekf_attitude(drive, config, calibration)
    return dataclasses.replace(drive, attitude=attitude, truth=None, notes=list(drive.notes))
