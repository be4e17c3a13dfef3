"""What one log contributes to the fleet audit and refit, and the merge of those per vehicle.

A :class:`LogSummary` is a :class:`LogRecord` (identity, time span, residual statistics, the calibrations that were
live, the online recalibration events — a few kB) plus a bounded :class:`~headingkit.offline.fleet.pool.SamplePool`.
:func:`merge_vehicle` combines the summaries of one vehicle: records are kept as a set ordered by (start, source),
pools merge by :func:`~headingkit.offline.fleet.pool.merge_pools`. Both are exactly associative and commutative, so
a tree reduction in any grouping and order gives the same :class:`VehicleSummary`.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from headingkit.errors import InputError
from headingkit.offline.fleet.pool import SamplePool, merge_pools

__all__ = ["LOG_STATUSES", "LogRecord", "LogSummary", "ResidualSeries", "VehicleSummary", "merge_vehicle", "utc"]

LOG_STATUSES: tuple[str, ...] = ("ok", "truncated", "unreadable", "skipped")
"""``ok``; ``truncated`` (an unfinished file, its complete chunks used); ``unreadable`` (nothing usable, with the
reason); ``skipped`` (ended before ``--since``, not read)."""


def utc(t_ns: int | None) -> str | None:
    """ISO-8601 UTC time of a UNIX time in ns (None stays None)."""
    if t_ns is None:
        return None
    t = _dt.datetime.fromtimestamp(t_ns / 1e9, _dt.UTC)
    return t.isoformat(timespec="seconds").replace("+00:00", "Z")


@dataclass(frozen=True, slots=True, eq=False)
class ResidualSeries:
    """Residual sphere deviation ``r = ‖h_cal‖/H − 1`` (the calibration live at each sample) in windows of a log.

    Arrays of one entry per window: ``t_ns`` window start (UNIX ns), ``n`` samples, ``mean`` and ``rms`` of ``r``.
    """

    t_ns: np.ndarray
    n: np.ndarray
    mean: np.ndarray
    rms: np.ndarray

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ResidualSeries):
            return NotImplemented
        return all(np.array_equal(a, b, equal_nan=True) for a, b in zip(self._arrays(), other._arrays(), strict=True))

    def __hash__(self) -> int:
        return hash(tuple(a.tobytes() for a in self._arrays()))

    def _arrays(self) -> tuple[np.ndarray, ...]:
        return (self.t_ns, self.n, self.mean, self.rms)

    @staticmethod
    def empty() -> ResidualSeries:
        z = np.zeros(0)
        return ResidualSeries(np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), z, z.copy())

    @property
    def level(self) -> float:
        """The log's residual level: median window RMS over the windows at least half as full as the fullest
        (a transient disturbance shorter than half the log cannot raise it); NaN without data."""
        if self.n.size == 0 or self.n.max() == 0:
            return float("nan")
        full = self.n >= 0.5 * self.n.max()
        return float(np.median(self.rms[full]))

    def to_dict(self) -> dict[str, Any]:
        return {"t_ns": self.t_ns.tolist(), "n": self.n.tolist(), "mean": self.mean.tolist(), "rms": self.rms.tolist()}


@dataclass(frozen=True, slots=True)
class LogRecord:
    """One log's identity and statistics (no samples).

    Attributes:
        source: the path or URL as found. status: one of :data:`LOG_STATUSES`; reason: why, for all but ``ok``.
        vehicle: the stored ``[vehicle] name`` (None when unknown). config: the stored vehicle config (JSON form).
        start_ns, end_ns: first and last IMU sample, UNIX ns. n_samples: IMU samples read.
        residual: :class:`ResidualSeries`. calibrations: ``(from t_ns, TOML)`` of every calibration live in the
            log, in time order. events: ``(t_ns, kind, reason)`` of the online recalibration's events.
        attitude: where the pooled samples' attitude came from. notes: what a person should know.
    """

    source: str
    status: str
    reason: str = ""
    vehicle: str | None = None
    config: dict[str, Any] | None = field(default=None, compare=False, hash=False)
    start_ns: int | None = None
    end_ns: int | None = None
    n_samples: int = 0
    residual: ResidualSeries = field(default_factory=ResidualSeries.empty)
    calibrations: tuple[tuple[int, str], ...] = ()
    events: tuple[tuple[int, str, str], ...] = ()
    attitude: str = ""
    notes: tuple[str, ...] = ()

    @property
    def order_key(self) -> tuple[int, str]:
        """Records are kept in (start time, source) order."""
        return (self.start_ns if self.start_ns is not None else -1, self.source)

    @property
    def duration_s(self) -> float:
        """Time covered, s."""
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9

    @property
    def usable(self) -> bool:
        """Read (``ok`` or ``truncated``) with samples."""
        return self.status in ("ok", "truncated") and self.n_samples > 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (residual windows and calibrations left out: see the vehicle audit)."""
        return {
            "source": self.source,
            "status": self.status,
            "reason": self.reason,
            "vehicle": self.vehicle,
            "start_utc": utc(self.start_ns),
            "end_utc": utc(self.end_ns),
            "duration_s": self.duration_s,
            "samples": self.n_samples,
            "residual_level": self.residual.level if self.usable else None,
            "calibrations": len(self.calibrations),
            "events": [{"utc": utc(t), "kind": k, "reason": r} for t, k, r in self.events],
            "attitude": self.attitude,
            "notes": list(self.notes),
        }


@dataclass(frozen=True, slots=True)
class LogSummary:
    """What :func:`~headingkit.offline.fleet.read.summarize_log` returns: the record and the log's sample pool."""

    record: LogRecord
    pool: SamplePool

    @property
    def vehicle(self) -> str | None:
        """The vehicle the log belongs to (None for a log that could not be read)."""
        return self.record.vehicle if self.record.usable else None


@dataclass(frozen=True, slots=True)
class VehicleSummary:
    """Every log of one vehicle (records in (start, source) order) and their merged sample pool."""

    vehicle: str
    logs: tuple[LogRecord, ...]
    pool: SamplePool

    @staticmethod
    def of(summary: LogSummary) -> VehicleSummary:
        """The vehicle summary of one readable log."""
        if summary.vehicle is None:
            raise InputError(f"{summary.record.source}: a log that could not be read belongs to no vehicle")
        return VehicleSummary(summary.vehicle, (summary.record,), summary.pool)

    @property
    def newest(self) -> LogRecord:
        """The log that ends last (ties: the later source)."""
        return max(self.logs, key=lambda r: (r.end_ns if r.end_ns is not None else -1, r.source))

    def without_pool(self) -> VehicleSummary:
        """The same records with an empty pool (what a report needs)."""
        return dataclasses.replace(self, pool=SamplePool.empty(self.pool.capacity))


def merge_vehicle(a: VehicleSummary | LogSummary, b: VehicleSummary | LogSummary) -> VehicleSummary:
    """Combine two summaries of one vehicle (associative and commutative)."""
    va = a if isinstance(a, VehicleSummary) else VehicleSummary.of(a)
    vb = b if isinstance(b, VehicleSummary) else VehicleSummary.of(b)
    if va.vehicle != vb.vehicle:
        raise InputError(f"cannot merge the logs of vehicle {va.vehicle!r} with those of {vb.vehicle!r}")
    records = {r.order_key: r for r in (*va.logs, *vb.logs)}
    logs = tuple(records[k] for k in sorted(records))
    return VehicleSummary(va.vehicle, logs, merge_pools(va.pool, vb.pool))
