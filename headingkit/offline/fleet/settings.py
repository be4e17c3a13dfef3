"""Settings of the fleet audit and recalibration (what the ``headingkit fleet`` options set)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from headingkit.errors import ConfigError
from headingkit.offline.attitude import ATTITUDE_SOURCES
from headingkit.offline.models import OFFLINE_MODELS

__all__ = ["FLEET_MODELS", "FleetSettings"]

FLEET_MODELS: tuple[str, ...] = OFFLINE_MODELS
"""Models of the fleet fit: the offline recalibration's (``auto`` weighs the hard-iron update against the offline
``auto`` fit, see :mod:`headingkit.offline.fleet.fit`)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class FleetSettings:
    """How logs are summarised, pooled, audited and fitted.

    Fields:
        attitude: the attitude pooled samples carry (binning, gravity, the fits): ``None`` (default) for the offline
            default (:data:`headingkit.offline.attitude.DEFAULT_ATTITUDE`, the logged EKF attitude), or one of
            :data:`headingkit.offline.attitude.ATTITUDE_SOURCES`; ``"truth"`` (``/truth/pose``) only when asked.
        model: fit model, one of :data:`FLEET_MODELS` (default ``"auto"``).
        since_ns: logs that end before this UNIX time (ns) are skipped unread; ``None`` (default): all.
        pool_rate_hz: samples per second of data a log offers to its pool, Hz (default 5).
        direction_bands: equal-area bands of the pool's direction grid (default 6).
        ring_sectors: azimuth sectors of the pool's direction grid (default 36, 10° each).
        bin_capacity: samples kept per direction bin, per log and per vehicle (default 64), so a log's pool and a
            vehicle's pooled fit input hold at most ``direction_bands × ring_sectors × bin_capacity`` samples.
        residual_bin_s: length of the windows the residual statistics of a log are kept in, s (default 10).
        drift_threshold: residual level (RMS of ‖h‖/H − 1, fraction of H) above which a log counts as drifted
            (default 0.02); a calibration whose own fit residual is larger raises it to ``drift_sigmas`` × that.
        drift_sigmas: factor on the calibration's own relative fit residual (default 4).
        drift_persist_logs: consecutive drifted logs (or every log since the first drifted one, when fewer) that
            flag a vehicle (default 2).
    """

    attitude: str | None = None
    model: str = "auto"
    since_ns: int | None = None
    pool_rate_hz: float = 5.0
    direction_bands: int = 6
    ring_sectors: int = 36
    bin_capacity: int = 64
    residual_bin_s: float = 10.0
    drift_threshold: float = 0.02
    drift_sigmas: float = 4.0
    drift_persist_logs: int = 2

    def __post_init__(self) -> None:
        if self.attitude is not None and self.attitude not in ATTITUDE_SOURCES:
            raise ConfigError(f"fleet.attitude (={self.attitude!r}) must be one of {', '.join(ATTITUDE_SOURCES)}")
        if self.model not in FLEET_MODELS:
            raise ConfigError(f"fleet.model (={self.model!r}) must be one of {', '.join(FLEET_MODELS)}")
        _check_range("pool_rate_hz", self.pool_rate_hz, 0.0, 1000.0, "(0, 1000]", open_low=True)
        _check_range("direction_bands", self.direction_bands, 1, 90, "[1, 90]", integer=True)
        _check_range("ring_sectors", self.ring_sectors, 4, 360, "[4, 360]", integer=True)
        _check_range("bin_capacity", self.bin_capacity, 1, 10_000, "[1, 10000]", integer=True)
        _check_range("residual_bin_s", self.residual_bin_s, 0.0, 86_400.0, "(0, 86400]", open_low=True)
        _check_range("drift_threshold", self.drift_threshold, 0.0, 1.0, "(0, 1]", open_low=True)
        _check_range("drift_sigmas", self.drift_sigmas, 0.0, 100.0, "(0, 100]", open_low=True)
        _check_range("drift_persist_logs", self.drift_persist_logs, 1, 1000, "[1, 1000]", integer=True)

    @property
    def n_bins(self) -> int:
        """Bins of the pool's direction grid."""
        return self.direction_bands * self.ring_sectors


def _check_range(
    name: str, value: object, low: float, high: float, allowed: str, *, open_low: bool = False, integer: bool = False
) -> None:
    number = int | float if not integer else int
    if isinstance(value, bool) or not isinstance(value, number) or (isinstance(value, float) and math.isnan(value)):
        kind = "an integer" if integer else "a number"
        raise ConfigError(f"fleet.{name} (={value!r}) must be {kind} in {allowed}")
    if value < low or value > high or (open_low and value == low):
        raise ConfigError(f"fleet.{name} (={value!r}) must be in {allowed}")
