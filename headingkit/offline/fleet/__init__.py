"""Fleet scale: audit and recalibrate many vehicles' logs — a map over logs, a keyed reduction per vehicle.

Public API::

    from headingkit.offline.fleet import FleetSettings, expand_sources, run_fleet, summarize_log

    summary = summarize_log("logs/van-7/2026-07-02T08-00-00.000Z.mcap")   # LogSummary: one log, bounded size
    urls = expand_sources(["logs/", "s3://fleet-logs/2026/**/*.mcap"])
    result = run_fleet(urls, FleetSettings(), scheduler="local", workers=4, fit=True)
    result.vehicles["van-7"].audit.drift.flagged, result.vehicles["van-7"].fit.calibration

Modules: :mod:`~.read` (the per-log step), :mod:`~.pool` (the bounded coverage-balanced sample and its merge),
:mod:`~.summary` (records and the per-vehicle merge), :mod:`~.audit` (drift test, trend), :mod:`~.fit` (the
per-vehicle recalibration), :mod:`~.engine` (schedulers), :mod:`~.sources` (paths, globs, fsspec URLs),
:mod:`~.output` (summary.json, residual.png, calibration.toml), :mod:`~.demo` (a simulated fleet). Dask,
distributed and fsspec come with the optional extra: ``pip install 'headingkit[fleet]'``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from headingkit._lazy import lazy_exports

__all__ = [
    "FleetResult",
    "FleetSettings",
    "LogSummary",
    "SamplePool",
    "VehicleAudit",
    "VehicleFit",
    "VehicleSummary",
    "audit_vehicle",
    "expand_sources",
    "fit_vehicle",
    "merge_vehicle",
    "run_fleet",
    "summarize_log",
]

if TYPE_CHECKING:
    from headingkit.offline.fleet.audit import VehicleAudit, audit_vehicle
    from headingkit.offline.fleet.engine import FleetResult, run_fleet
    from headingkit.offline.fleet.fit import VehicleFit, fit_vehicle
    from headingkit.offline.fleet.pool import SamplePool
    from headingkit.offline.fleet.read import summarize_log
    from headingkit.offline.fleet.settings import FleetSettings
    from headingkit.offline.fleet.sources import expand_sources
    from headingkit.offline.fleet.summary import LogSummary, VehicleSummary, merge_vehicle

__getattr__ = lazy_exports(
    __name__,
    {
        "VehicleAudit": "audit",
        "audit_vehicle": "audit",
        "FleetResult": "engine",
        "run_fleet": "engine",
        "VehicleFit": "fit",
        "fit_vehicle": "fit",
        "SamplePool": "pool",
        "summarize_log": "read",
        "FleetSettings": "settings",
        "expand_sources": "sources",
        "LogSummary": "summary",
        "VehicleSummary": "summary",
        "merge_vehicle": "summary",
    },
)
