"""Everything about a vehicle that is not the pipeline: its earth field, its calibration file, its date.

A :class:`~headingkit.config.VehicleConfig` says where the vehicle is and where its calibration lives; these
helpers turn that into what the stages take: the WMM field at its location on the date of the data, its fusion
settings with the location filled in, and its calibration (or a named error telling how to make one). The
built-in simulated vehicle (``configs/simulated.toml``) and its sensor-error seed are defined here too, so that
``run --simulate`` and ``simulate`` make the same vehicle.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
from pathlib import Path

from headingkit.calibration import Calibration
from headingkit.config import VehicleConfig
from headingkit.errors import CalibrationError, ConfigError
from headingkit.fusion.settings import FusionSettings
from headingkit.fusion.wmm import EarthField, decimal_year, earth_field

WMM_VALID_FROM, WMM_VALID_UNTIL = 2025.0, 2030.0
"""Validity of the WMM2025 model, decimal years."""

DEFAULT_SIM_VEHICLE = Path("configs/simulated.toml")
"""Vehicle config of the built-in simulated van (``run --simulate`` without ``--vehicle``)."""

SIMULATED_VEHICLE_ERRORS_SEED = 0
"""Sensor-error seed of the built-in simulated vehicle (its shipped calibration was fitted for these errors)."""


def default_sim_vehicle() -> Path:
    """``configs/simulated.toml`` of the working directory, else the one installed with the package
    (``headingkit/configs``), so that ``headingkit run --simulate`` works from any directory."""
    if DEFAULT_SIM_VEHICLE.is_file():
        return DEFAULT_SIM_VEHICLE
    shipped = Path(__file__).resolve().parent / DEFAULT_SIM_VEHICLE
    return shipped if shipped.is_file() else DEFAULT_SIM_VEHICLE


def data_decimal_year(t0: float) -> float | None:
    """Decimal year of a UNIX timestamp (s) when it lies inside WMM2025's validity, else None (= today)."""
    if not math.isfinite(t0):
        return None
    year = decimal_year(_dt.datetime.fromtimestamp(t0, _dt.UTC)) if t0 > 0 else 0.0
    return year if WMM_VALID_FROM <= year < WMM_VALID_UNTIL else None


def vehicle_earth_field(config: VehicleConfig, *, decimal_year: float | None = None) -> EarthField | None:
    """WMM field at the vehicle's location on ``decimal_year`` (None: today); None without a position."""
    loc = config.location
    if loc.lat_deg is None or loc.lon_deg is None:
        return None
    return earth_field(loc.lat_deg, loc.lon_deg, loc.alt_m, decimal_year)


def fusion_settings_for(config: VehicleConfig, *, decimal_year: float | None = None) -> FusionSettings:
    """The vehicle's ``[fusion]`` settings with its ``[location]`` filled in (the single source of position)."""
    loc = config.location
    return dataclasses.replace(
        config.fusion,
        declination_deg=loc.declination_deg,
        latitude_deg=loc.lat_deg if loc.declination_deg is None else None,
        longitude_deg=loc.lon_deg if loc.declination_deg is None else None,
        altitude_m=loc.alt_m,
        decimal_year=decimal_year if decimal_year is not None else config.fusion.decimal_year,
    )


def load_vehicle_calibration(config: VehicleConfig) -> Calibration:
    """The vehicle's calibration file, or a :class:`ConfigError` naming the file and telling how to make one."""
    path = config.calibration_path
    if not path.exists():
        raise ConfigError(
            f"{config.path or 'vehicle config'}: calibration file {path} does not exist "
            "(create it with `headingkit calibrate DATA.csv --out` or `headingkit recalibrate LOG --write`)"
        )
    try:
        return Calibration.load(path)
    except CalibrationError as err:
        raise ConfigError(f"{path}: {err}") from err
