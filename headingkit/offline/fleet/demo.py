"""A simulated fleet of MCAP recordings: vans with their own sensor errors, one log per simulated day.

For trying the fleet commands without vehicles, and for the tests and the benchmark. Each vehicle gets a config
(a copy of the built-in simulated van's, with its own name and calibration file, online recalibration off so that
a stale calibration stays live and shows in the residual) and the ideal calibration of its simulated sensor
errors. Each log is one simulated drive, run through :class:`~headingkit.pipeline.Pipeline` and recorded with the
:class:`~headingkit.recording.Recorder` as ``headingkit run`` records it (``/imu/raw`` with wheel speed, every
derived topic, the calibration as an attachment, the vehicle config as metadata) plus the simulator's truth on
``/truth/pose`` and ``/truth/sensor``; only ``/can/rx`` is left out (no bus is simulated).

A vehicle can drift: from log ``drift_from_log`` on, a persistent hard-iron change (a toolbox stowed near the
sensor) of ``drift_fraction`` × H is in every drive, while its calibration file stays as it was.
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tomli_w

from headingkit.calibration import Calibration
from headingkit.config import VehicleConfig, load_config
from headingkit.conventions import FloatArray
from headingkit.errors import ConfigError
from headingkit.pipeline import Pipeline
from headingkit.recording import Recorder, RecordingSettings
from headingkit.session import TruthWriter
from headingkit.simulation import SensorErrors, SimulatedDrive, simulate, vehicle_errors
from headingkit.vehicle import data_decimal_year

__all__ = ["DemoFleet", "DemoVehicle", "make_demo_fleet", "record_drive"]

SIMULATED_CONFIG = Path(__file__).resolve().parents[2] / "configs" / "simulated.toml"
"""The built-in simulated van's config (package data), the template of every demo vehicle."""

DEFAULT_START_UTC = 1_783_000_000.0
"""Data time of the first demo log, UNIX s (2026-07-02, inside WMM2025's validity)."""

BLOCK_S = 1.0
"""Seconds of data per pipeline block and recorded chunk (as a live run records)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class DemoVehicle:
    """One simulated vehicle of a demo fleet.

    Attributes:
        name: vehicle name (``[vehicle] name``; letters, digits, ``._-``).
        errors_seed: seed of its simulated sensor errors (:func:`headingkit.simulation.vehicle_errors`).
        drift_from_log: index (0-based) of its first log recorded after a hard-iron change; None: no drift.
        drift_fraction: size of that change, fraction of the field strength H (default 0.2).
        drift_seed: seed of the change's direction (default 0).
    """

    name: str
    errors_seed: int
    drift_from_log: int | None = None
    drift_fraction: float = 0.2
    drift_seed: int = 0


@dataclass(slots=True)
class DemoFleet:
    """What :func:`make_demo_fleet` wrote: per vehicle its config, calibration file and logs (in log order)."""

    directory: Path
    configs: dict[str, Path] = field(default_factory=dict)
    calibrations: dict[str, Path] = field(default_factory=dict)
    logs: dict[str, list[Path]] = field(default_factory=dict)
    errors: dict[str, list[SensorErrors]] = field(default_factory=dict)

    @property
    def all_logs(self) -> list[Path]:
        """Every log of every vehicle."""
        return [p for paths in self.logs.values() for p in paths]


def ideal_calibration(errors: SensorErrors, field_strength_ut: float, *, created_utc: str) -> Calibration:
    """The calibration that exactly undoes ``errors`` (what a perfect commissioning calibration gives)."""
    return Calibration(
        soft_iron=np.asarray(np.linalg.inv(errors.soft_iron), dtype=float),
        hard_iron=errors.hard_iron,
        rotation=errors.misalignment.T,
        field_strength=field_strength_ut,
        model="full",
        residual_rms=errors.mag_noise_ut,
        coverage=1.0,
        units="uT",
        created_utc=created_utc,
        reason="ideal calibration of the simulated sensor errors (demo fleet)",
    )


def record_drive(
    drive: SimulatedDrive, config: VehicleConfig, calibration: Calibration, directory: Path, *, t0: float
) -> list[Path]:
    """Run ``drive`` (data time ``t0`` + its own) through the pipeline and record it under ``directory/<name>/``;
    returns the files written."""
    settings = RecordingSettings(directory=str(directory), max_duration_s=0.0, max_file_size_mb=0.0, fsync="never")
    truth = TruthWriter(drive, t0)
    step = max(1, round(BLOCK_S * drive.rate_hz))
    with Recorder(vehicle=config.name, config=config.to_dict(), settings=settings, handle_signals=False) as rec:
        pipeline = Pipeline(config, calibration, recorder=rec, persist=False)
        for a in range(0, len(drive), step):
            b = min(a + step, len(drive))
            t = t0 + drive.t[a:b]
            pipeline.process(t, drive.gyr[a:b], drive.acc[a:b], drive.mag[a:b], drive.speed_mps[a:b])
            truth.write(rec, t)
    return list(rec.paths)


def _write_config(directory: Path, vehicle: DemoVehicle) -> Path:
    doc = tomllib.loads(SIMULATED_CONFIG.read_text(encoding="utf-8"))
    doc["vehicle"] = {"name": vehicle.name, "description": f"demo fleet van (sensor-error seed {vehicle.errors_seed})"}
    doc["calibration"] = {"file": f"{vehicle.name}.cal.toml"}
    doc["can_output"] = {"enabled": False}
    doc["recalibration"] = {"enabled": False}
    doc.setdefault("can", {}).pop("dbc_path", None)  # the packaged DBC (the default)
    path = directory / f"{vehicle.name}.toml"
    path.write_text(tomli_w.dumps(doc), encoding="utf-8")
    return path


def _drifted(errors: SensorErrors, vehicle: DemoVehicle, field_strength_ut: float) -> SensorErrors:
    rng = np.random.default_rng(np.random.SeedSequence([vehicle.drift_seed, 0xD21F7]))
    direction: FloatArray = rng.normal(size=3)
    shift = vehicle.drift_fraction * field_strength_ut * direction / np.linalg.norm(direction)
    return dataclasses.replace(errors, hard_iron=errors.hard_iron + shift)


def make_demo_fleet(
    directory: str | Path,
    vehicles: Sequence[DemoVehicle],
    *,
    logs_per_vehicle: int = 6,
    duration_s: float = 90.0,
    scenario: str = "drive",
    start_utc: float = DEFAULT_START_UTC,
    log_interval_s: float = 86_400.0,
    seed: int = 0,
) -> DemoFleet:
    """Write configs, calibrations and ``logs_per_vehicle`` simulated drives per vehicle under ``directory``
    (``configs/`` and ``logs/<vehicle>/``); log ``k`` starts at ``start_utc + k × log_interval_s`` (UNIX s).

    Raises:
        ConfigError: a bad vehicle name, scenario or duration (as the simulator and the config name them).
    """
    root = Path(directory)
    if len({v.name for v in vehicles}) != len(vehicles):
        raise ConfigError("demo fleet: vehicle names must be unique")
    (root / "configs").mkdir(parents=True, exist_ok=True)
    fleet = DemoFleet(directory=root)
    for n, vehicle in enumerate(vehicles):
        config_path = _write_config(root / "configs", vehicle)
        config = load_config(config_path)
        errors = vehicle_errors(vehicle.errors_seed)
        fleet.configs[vehicle.name] = config_path
        fleet.calibrations[vehicle.name] = config.calibration_path
        fleet.logs[vehicle.name] = []
        fleet.errors[vehicle.name] = []
        calibration: Calibration | None = None
        for k in range(logs_per_vehicle):
            t0 = start_utc + k * log_interval_s + n * 3600.0
            year = data_decimal_year(t0)
            drifted = vehicle.drift_from_log is not None and k >= vehicle.drift_from_log
            probe = simulate(scenario, duration_s=1.0, errors=errors, decimal_year=year or 2026.5)
            strength = float(probe.field.field_strength_ut)
            if calibration is None:
                created = _utc(start_utc - 7 * 86_400.0)
                calibration = ideal_calibration(errors, strength, created_utc=created)
                calibration.save(config.calibration_path)
            log_errors = _drifted(errors, vehicle, strength) if drifted else errors
            drive = simulate(
                scenario,
                duration_s=duration_s,
                seed=seed * 10_000 + n * 100 + k,
                errors=log_errors,
                decimal_year=year or 2026.5,
            )
            fleet.logs[vehicle.name] += record_drive(drive, config, calibration, root / "logs", t0=t0)
            fleet.errors[vehicle.name].append(log_errors)
    return fleet


def _utc(t: float) -> str:
    import datetime as _dt

    return _dt.datetime.fromtimestamp(t, _dt.UTC).replace(microsecond=0).isoformat().replace("+00:00", "Z")
