"""The audit of one vehicle: its logs' residual levels over calendar time, the drift test, the trend, and the
calibrations it drove with.

Drift test (per log, then per vehicle): a log's level is the median over its windows of the RMS of the residual
sphere deviation ``‖h_cal‖/H − 1`` with the calibration that was live (:attr:`ResidualSeries.level`); the log counts
as drifted when that level exceeds ``max(drift_threshold, drift_sigmas × the calibration's own fit residual / H)``.
The vehicle is flagged ``drifted`` when the newest ``drift_persist_logs`` logs (or more) in a row are drifted — from
the first log of that run on — and ``suspect`` when the run up to the newest log is shorter. Earlier runs that ended
(a recalibration, a load taken out again) are listed as episodes. The trend is the Theil–Sen slope of the levels
over time, with its 95 % interval.
"""

from __future__ import annotations

import datetime as _dt
import math
import tomllib
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.stats import theilslopes

from headingkit.offline.fleet.settings import FleetSettings
from headingkit.offline.fleet.summary import LogRecord, VehicleSummary, utc

__all__ = ["CalibrationChange", "DriftVerdict", "LogLevel", "VehicleAudit", "audit_vehicle"]

DRIFT_STATES: tuple[str, ...] = ("ok", "suspect", "drifted")


@dataclass(frozen=True, slots=True)
class LogLevel:
    """A log's residual level (fraction of H) against its threshold."""

    source: str
    start_ns: int
    end_ns: int
    level: float
    threshold: float
    drifted: bool
    status: str


@dataclass(frozen=True, slots=True)
class DriftVerdict:
    """The vehicle's drift state (one of :data:`DRIFT_STATES`) and since when; ``episodes``: (first, last log
    start ns, logs) of every run of drifted logs."""

    state: str
    since_source: str | None
    since_ns: int | None
    test: str
    episodes: tuple[tuple[int, int, int], ...]

    @property
    def flagged(self) -> bool:
        """Drift confirmed."""
        return self.state == "drifted"


@dataclass(frozen=True, slots=True)
class CalibrationChange:
    """A calibration that took over: online (inside a log) or between logs (a new calibration file)."""

    t_ns: int
    source: str
    kind: str
    created_utc: str | None


@dataclass(frozen=True, slots=True)
class VehicleAudit:
    """What ``headingkit fleet audit`` reports per vehicle."""

    vehicle: str
    levels: tuple[LogLevel, ...]
    truncated: tuple[tuple[str, str], ...]
    hours: float
    samples: int
    drift: DriftVerdict
    trend: dict[str, float]
    current: dict[str, Any]
    changes: tuple[CalibrationChange, ...]

    def to_dict(self) -> dict[str, Any]:
        d = self.drift
        return {
            "logs": len(self.levels),
            "hours": self.hours,
            "samples": self.samples,
            "first_utc": utc(self.levels[0].start_ns) if self.levels else None,
            "last_utc": utc(self.levels[-1].end_ns) if self.levels else None,
            "truncated": [{"source": s, "reason": r} for s, r in self.truncated],
            "residual": {
                "per_log": [
                    {
                        "source": v.source,
                        "start_utc": utc(v.start_ns),
                        "level": _finite(v.level),
                        "threshold": v.threshold,
                        "drifted": v.drifted,
                    }
                    for v in self.levels
                ],
                "trend": self.trend,
            },
            "drift": {
                "flagged": d.flagged,
                "state": d.state,
                "since_log": d.since_source,
                "since_utc": utc(d.since_ns),
                "test": d.test,
                "episodes": [{"from_utc": utc(a), "to_utc": utc(b), "logs": n} for a, b, n in d.episodes],
            },
            "calibration": {
                "current": self.current,
                "changes": [
                    {"utc": utc(c.t_ns), "log": c.source, "kind": c.kind, "created_utc": c.created_utc}
                    for c in self.changes
                ],
            },
        }


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _calibration_table(text: str) -> dict[str, Any]:
    try:
        table = tomllib.loads(text).get("calibration", {})
    except tomllib.TOMLDecodeError:
        return {}
    return table if isinstance(table, dict) else {}


def _threshold(record: LogRecord, s: FleetSettings) -> float:
    """The log's drift threshold: the setting, raised by the live calibration's own relative fit residual."""
    if not record.calibrations:
        return s.drift_threshold
    table = _calibration_table(record.calibrations[-1][1])
    try:
        own = float(table["residual_rms"]) / float(table["field_strength"])
    except (KeyError, TypeError, ValueError, ZeroDivisionError):
        own = 0.0
    return max(s.drift_threshold, s.drift_sigmas * own) if math.isfinite(own) else s.drift_threshold


def _levels(records: tuple[LogRecord, ...], s: FleetSettings) -> tuple[LogLevel, ...]:
    out = []
    for r in records:
        if not r.usable or r.start_ns is None or r.end_ns is None:
            continue
        level, threshold = r.residual.level, _threshold(r, s)
        out.append(LogLevel(r.source, r.start_ns, r.end_ns, level, threshold, bool(level > threshold), r.status))
    return tuple(out)


def drift_test_text(s: FleetSettings) -> str:
    """The drift test in words (goes into the summary)."""
    return (
        f"per-log residual level (median over {s.residual_bin_s:g} s windows of the RMS of |h|/H - 1 with the live "
        f"calibration) above max({s.drift_threshold:.1%}, {s.drift_sigmas:g} x the calibration's own fit residual); "
        f"drifted when the newest {s.drift_persist_logs} or more logs in a row are, suspect when fewer"
    )


def drift_verdict(levels: tuple[LogLevel, ...], s: FleetSettings) -> DriftVerdict:
    """The drift state from the per-log levels in time order (module docstring)."""
    runs: list[list[LogLevel]] = []
    for i, v in enumerate(levels):
        if v.drifted:
            if i > 0 and levels[i - 1].drifted:
                runs[-1].append(v)
            else:
                runs.append([v])
    episodes = tuple((run[0].start_ns, run[-1].start_ns, len(run)) for run in runs)
    state, since = "ok", None
    if runs and levels and runs[-1][-1] is levels[-1]:
        since = runs[-1][0]
        state = "drifted" if len(runs[-1]) >= s.drift_persist_logs else "suspect"
    return DriftVerdict(
        state, since.source if since else None, since.start_ns if since else None, drift_test_text(s), episodes
    )


def trend(levels: tuple[LogLevel, ...]) -> dict[str, float]:
    """Theil–Sen slope of the levels over time, per day, and its 95 % interval (empty below three logs)."""
    ok = [v for v in levels if math.isfinite(v.level)]
    if len({v.start_ns for v in ok}) < 3:
        return {}
    days = np.array([v.start_ns for v in ok], dtype=float) / 86_400e9
    res = theilslopes(np.array([v.level for v in ok]), days - days[0], alpha=0.95)
    return {
        "slope_per_day": float(res.slope),
        "low_per_day": float(res.low_slope),
        "high_per_day": float(res.high_slope),
    }


def _changes(records: tuple[LogRecord, ...]) -> tuple[CalibrationChange, ...]:
    out: list[CalibrationChange] = []
    previous: str | None = None
    for r in records:
        for t_ns, text in r.calibrations:
            if previous is not None and text != previous:
                kind = "online" if r.start_ns is not None and t_ns > r.start_ns else "between logs"
                created = _calibration_table(text).get("created_utc")
                out.append(CalibrationChange(t_ns, r.source, kind, str(created) if created else None))
            previous = text
    return tuple(out)


def _current(records: tuple[LogRecord, ...], newest: LogRecord) -> dict[str, Any]:
    """The calibration live at the end of the newest log, and its age then (days)."""
    if not newest.calibrations:
        return {}
    t_ns, text = newest.calibrations[-1]
    table = _calibration_table(text)
    created = table.get("created_utc")
    age = None
    if isinstance(created, str) and newest.end_ns is not None:
        try:
            when = _dt.datetime.fromisoformat(created.replace("Z", "+00:00"))
            age = (newest.end_ns / 1e9 - when.timestamp()) / 86_400.0
        except ValueError:
            age = None
    first = min((t for r in records for t, txt in r.calibrations if txt == text), default=t_ns)
    return {
        "created_utc": created,
        "age_days": age,
        "live_since_utc": utc(first),
        "model": table.get("model"),
        "field_strength_ut": table.get("field_strength"),
        "hard_iron_ut": table.get("hard_iron"),
    }


def audit_vehicle(summary: VehicleSummary, settings: FleetSettings | None = None) -> VehicleAudit:
    """Audit one vehicle's logs (module docstring)."""
    s = settings if settings is not None else FleetSettings()
    levels = _levels(summary.logs, s)
    usable = [r for r in summary.logs if r.usable]
    return VehicleAudit(
        vehicle=summary.vehicle,
        levels=levels,
        truncated=tuple((r.source, r.reason) for r in summary.logs if r.status == "truncated"),
        hours=sum(r.duration_s for r in usable) / 3600.0,
        samples=sum(r.n_samples for r in usable),
        drift=drift_verdict(levels, s),
        trend=trend(levels),
        current=_current(summary.logs, summary.newest),
        changes=_changes(summary.logs),
    )
