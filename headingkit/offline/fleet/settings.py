"""Settings of the fleet audit and recalibration (what the ``headingkit fleet`` options set)."""

from __future__ import annotations

from dataclasses import dataclass

from headingkit.errors import ConfigError
from headingkit.offline.models import ATTITUDE_SOURCES, OFFLINE_MODELS
from headingkit.ranges import check_range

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
        owner = "fleet"
        check_range(owner, "pool_rate_hz", self.pool_rate_hz, 0.0, 1000.0, low_open=True)
        check_range(owner, "direction_bands", self.direction_bands, 1, 90, integer=True)
        check_range(owner, "ring_sectors", self.ring_sectors, 4, 360, integer=True)
        check_range(owner, "bin_capacity", self.bin_capacity, 1, 10_000, integer=True)
        check_range(owner, "residual_bin_s", self.residual_bin_s, 0.0, 86_400.0, low_open=True)
        check_range(owner, "drift_threshold", self.drift_threshold, 0.0, 1.0, low_open=True)
        check_range(owner, "drift_sigmas", self.drift_sigmas, 0.0, 100.0, low_open=True)
        check_range(owner, "drift_persist_logs", self.drift_persist_logs, 1, 1000, integer=True)

    @property
    def n_bins(self) -> int:
        """Bins of the pool's direction grid."""
        return self.direction_bands * self.ring_sectors
