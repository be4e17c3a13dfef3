"""The per-log step of the fleet map: one recording → a :class:`~headingkit.offline.fleet.summary.LogSummary`.

Pure apart from reading its one file (through headingkit's reader: :func:`~headingkit.recording.open_recording`,
:func:`~headingkit.offline.load_drive`, :func:`~headingkit.recording.read_calibrations`), so it runs anywhere Dask
puts it. It never raises for a bad log: an unreadable one comes back with ``status="unreadable"`` and the reason, an
unfinished one (a crash, a copy cut short) as ``"truncated"`` with its complete chunks used.
"""

from __future__ import annotations

import json
import tomllib
from typing import Any

import numpy as np

from headingkit.calibration import Calibration
from headingkit.config import VehicleConfig, parse_config
from headingkit.conventions import FloatArray
from headingkit.errors import ConfigError, HeadingkitError
from headingkit.offline.attitude import fit_attitude
from headingkit.offline.data import DriveData, load_drive
from headingkit.offline.fleet.pool import SamplePool, log_hash, pool_samples
from headingkit.offline.fleet.settings import FleetSettings
from headingkit.offline.fleet.sources import local_file
from headingkit.offline.fleet.summary import LogRecord, LogSummary, ResidualSeries
from headingkit.recording import SalvageReport, open_recording, read_calibrations, read_messages
from headingkit.recording.recorder import CONFIG_METADATA
from headingkit.vehicle import data_decimal_year, vehicle_earth_field

__all__ = ["stored_config", "summarize_log"]

DEFAULT_DIP_DEG = 60.0
"""Dip used to bin the pool of a vehicle without a configured location and calibration dip, deg."""

_IGNORED_SECTIONS = ("can", "can_output")
"""Sections of a stored config the fleet does not need (no CAN is decoded; a DBC path of the recording machine)."""


def stored_config(document: dict[str, Any], source: str) -> VehicleConfig:
    """The vehicle config stored in a recording (its CAN sections left out), validated like a config file.

    Raises:
        ConfigError: naming the log, the key and what was expected.
    """
    doc = {k: v for k, v in document.items() if k not in _IGNORED_SECTIONS}
    return parse_config(doc, source=f"{source} (stored vehicle config)")


def _stored_document(metadata: dict[str, str], source: str) -> dict[str, Any]:
    if "config_json" in metadata:
        doc = json.loads(metadata["config_json"])
    elif "config_toml" in metadata:
        doc = tomllib.loads(metadata["config_toml"])
    else:
        raise ConfigError(f"{source}: the recording stores no vehicle config ({CONFIG_METADATA} metadata)")
    if not isinstance(doc, dict):
        raise ConfigError(f"{source}: the stored vehicle config is not a table")
    return doc


def _salvage_reason(report: SalvageReport) -> str:
    why = f": {report.problem}" if report.problem else ""
    return f"unfinished recording, {report.chunks_kept} complete chunks used, {report.chunks_dropped} dropped{why}"


def _calibrations(path: Any, source: str) -> list[tuple[int, Calibration, str]]:
    out = []
    for t_ns, text in read_calibrations([path]):
        out.append((t_ns, Calibration.from_toml(text, source=f"{source} (attached calibration)"), text))
    return out


def _events(path: Any) -> tuple[tuple[int, str, str], ...]:
    return tuple(
        (m.t_ns, str(m.data.get("kind", "")), str(m.data.get("reason", "")))
        for m in read_messages([path], "/calibration/events")
    )


def residual_series(
    t_ns: np.ndarray, mag_body: FloatArray, calibrations: list[tuple[int, Calibration, str]], window_s: float
) -> ResidualSeries:
    """``‖h_cal‖/H − 1`` with the calibration live at each sample, in windows of ``window_s`` from the first one."""
    if not calibrations or t_ns.size == 0:
        return ResidualSeries.empty()
    starts = np.array([c[0] for c in calibrations], dtype=np.int64)
    live = np.clip(np.searchsorted(starts, t_ns, side="right") - 1, 0, len(calibrations) - 1)
    r = np.full(t_ns.size, np.nan)
    for k, (_, cal, _) in enumerate(calibrations):
        mine = live == k
        r[mine] = np.linalg.norm(cal.apply(mag_body[mine]), axis=1) / cal.field_strength - 1.0
    ok = np.isfinite(r)
    width = round(window_s * 1e9)
    window = (t_ns - t_ns[0]) // width
    n_windows = int(window[-1]) + 1
    n = np.bincount(window[ok], minlength=n_windows)
    total = np.bincount(window[ok], weights=r[ok], minlength=n_windows)
    squares = np.bincount(window[ok], weights=r[ok] ** 2, minlength=n_windows)
    used = n > 0
    mean = total[used] / n[used]
    rms = np.sqrt(squares[used] / n[used])
    return ResidualSeries(t_ns[0] + np.flatnonzero(used).astype(np.int64) * width, n[used], mean, rms)


def _decimated(t_ns: np.ndarray, rate_hz: float) -> np.ndarray:
    """Indices of the first sample in each ``1/rate_hz`` slot of UNIX time (the same slots for every log)."""
    slot = t_ns // round(1e9 / rate_hz)
    return np.flatnonzero(np.r_[True, slot[1:] != slot[:-1]])


def _dip_deg(config: VehicleConfig, t0_s: float, calibrations: list[tuple[int, Calibration, str]]) -> float:
    earth = vehicle_earth_field(config, decimal_year=data_decimal_year(t0_s))
    if earth is not None:
        return float(earth.dip_deg)
    dips = [c[1].dip_deg for c in calibrations if c[1].dip_deg is not None]
    return float(dips[-1]) if dips else DEFAULT_DIP_DEG


def _pool(
    drive: DriveData, config: VehicleConfig, cals: list[tuple[int, Calibration, str]], vehicle: str, s: FleetSettings
) -> SamplePool:
    t_ns = np.rint(drive.t * 1e9).astype(np.int64)
    gyr, acc, mag = drive.body(config.mounting.rotation)
    att = drive.truth if drive.truth is not None else drive.attitude
    if att is None or t_ns.size == 0:
        return SamplePool.empty(s.bin_capacity)
    k = _decimated(t_ns, s.pool_rate_hz)
    speed = None if drive.speed_mps is None else drive.speed_mps[k]
    attitude = (att.roll_deg[k], att.pitch_deg[k], att.heading_deg[k], att.true_heading_deg[k])
    return pool_samples(
        t_ns[k],
        gyr[k],
        acc[k],
        mag[k],
        attitude,
        speed,
        log=log_hash(f"{vehicle}@{int(t_ns[0])}"),
        log_start_ns=int(t_ns[0]),
        dip_deg=_dip_deg(config, drive.t[0], cals),
        bands=s.direction_bands,
        sectors=s.ring_sectors,
        capacity=s.bin_capacity,
    )


def _summarize(source: str, path: Any, s: FleetSettings) -> LogSummary:
    contents = open_recording(path)
    metadata = {m.name: dict(m.metadata) for m in contents.metadata}.get(CONFIG_METADATA, {})
    vehicle = metadata.get("vehicle")
    empty = SamplePool.empty(s.bin_capacity)
    if s.since_ns is not None and contents.end_ns is not None and contents.end_ns < s.since_ns:
        reason = "ended before --since"
        return LogSummary(LogRecord(source, "skipped", reason, vehicle, start_ns=contents.start_ns), empty)
    document = _stored_document(metadata, source)
    config = stored_config(document, source)
    truncated = _salvage_reason(contents.report) if contents.report is not None else ""
    drive = load_drive([path], config)
    cals = _calibrations(path, source)
    drive = fit_attitude(drive, config, cals[-1][1] if cals else None, s.attitude)
    t_ns = np.rint(drive.t * 1e9).astype(np.int64)
    _, _, mag = drive.body(config.mounting.rotation)
    att = drive.truth if drive.truth is not None else drive.attitude
    record = LogRecord(
        source=source,
        status="truncated" if truncated else "ok",
        reason=truncated,
        vehicle=config.name,
        config=document,
        start_ns=int(t_ns[0]),
        end_ns=int(t_ns[-1]),
        n_samples=int(t_ns.size),
        residual=residual_series(t_ns, mag, cals, s.residual_bin_s),
        calibrations=tuple((t, text) for t, _, text in cals),
        events=_events(path),
        attitude=att.source if att is not None else "",
        notes=() if cals else ("no calibration attached: no residual",),
    )
    return LogSummary(record, _pool(drive, config, cals, config.name, s))


def _reason(err: Exception) -> str:
    if isinstance(err, HeadingkitError):
        return str(err)
    if isinstance(err, OSError | ValueError | KeyError):
        return f"{type(err).__name__}: {err}"
    return f"unexpected {type(err).__name__} (please report): {err}"


def summarize_log(source: str, settings: FleetSettings | None = None) -> LogSummary:
    """Summarise one recording (a path or fsspec URL); never raises for a bad log (see module docstring)."""
    s = settings if settings is not None else FleetSettings()
    try:
        with local_file(source) as path:
            try:
                return _summarize(source, path, s)
            except Exception as err:  # a fleet job never stops on one log: the reason goes into the summary
                reason = _reason(err).replace(str(path), source)  # a remote log's temporary copy → its URL
    except HeadingkitError as err:  # the log could not be fetched
        reason = str(err)
    return LogSummary(LogRecord(source, "unreadable", reason), SamplePool.empty(s.bin_capacity))
