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
import os
import shutil
import tomllib
from pathlib import Path

from headingkit.calibration import Calibration
from headingkit.calibration.result import suggest_units
from headingkit.config import VehicleConfig
from headingkit.conventions import PLAUSIBLE_EARTH_FIELD_UT, FloatArray
from headingkit.errors import CalibrationError, ConfigError
from headingkit.fusion.settings import FusionSettings
from headingkit.fusion.wmm import EarthField, decimal_year, earth_field

WMM_VALID_FROM, WMM_VALID_UNTIL = 2025.0, 2030.0
"""Validity of the WMM2025 model, decimal years."""

DEFAULT_SIM_VEHICLE = Path("configs/simulated.toml")
"""Vehicle config of the built-in simulated van (``run --simulate`` without ``--vehicle``)."""

SIMULATED_VEHICLE_ERRORS_SEED = 0
"""Sensor-error seed of the built-in simulated vehicle (its shipped calibration was fitted for these errors)."""

BUS_UNITS = "uT"
"""Unit of the magnetometer samples the bus layer delivers (it converts every DBC unit to µT)."""

FIELD_STRENGTH_TOLERANCE = 0.3
"""Largest relative difference between a calibration's field strength H and the WMM field at the vehicle's
location that ``run`` and ``config check`` accept (±30 %: local anomalies and a sensor's scale error stay well
inside it; a unit mistake is a factor of 10 or more)."""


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


def vehicle_calibration(config: VehicleConfig, *, decimal_year: float | None = None) -> Calibration:
    """The vehicle's calibration as ``run`` uses it — the one check shared by ``run`` and ``config check``.

    Loads the file (:func:`load_vehicle_calibration`), converts it to the bus's unit (µT; a calibration says in
    which unit it was fitted) and compares its field strength H with the WMM field at the vehicle's location on
    ``decimal_year`` (None: today) — or, without a position, with the range an Earth field can have.

    Raises:
        ConfigError: the file is missing or invalid, its unit is unknown, or H does not fit the vehicle's field
            (beyond :data:`FIELD_STRENGTH_TOLERANCE`; the message suggests the unit the numbers look like).
    """
    path = config.calibration_path
    cal = load_vehicle_calibration(config)
    try:
        bus = cal.in_units(BUS_UNITS)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from err
    field = vehicle_earth_field(config, decimal_year=decimal_year)
    label = cal.units or BUS_UNITS
    shown = f"H = {cal.field_strength:.4g} {label}" + (
        "" if label in ("uT", "µT") else f" ({bus.field_strength:.4g} µT)"
    )
    if field is not None:
        expected = field.field_strength_ut
        off = bus.field_strength / expected - 1.0
        if abs(off) > FIELD_STRENGTH_TOLERANCE:
            raise ConfigError(
                f"{path}: calibration field strength {shown} differs from the WMM field {expected:.2f} µT at the "
                f"vehicle's location by {off:+.0%} (tolerance ±{FIELD_STRENGTH_TOLERANCE:.0%})"
                + _unit_hint(cal, expected)
            )
    else:
        low, high = PLAUSIBLE_EARTH_FIELD_UT
        if not low <= bus.field_strength <= high:
            raise ConfigError(
                f"{path}: calibration field strength {shown} is not an Earth field ({low:g}–{high:g} µT)"
                + _unit_hint(cal, None)
            )
    return bus


def _unit_hint(cal: Calibration, expected_ut: float | None) -> str:
    label = cal.units or BUS_UNITS
    unit = suggest_units(cal.field_strength, label, expected_ut=expected_ut)
    if unit is None:
        return "; refit it for this vehicle"
    return (
        f"; its numbers look like {unit}, not {label}: refit with `headingkit calibrate --units {unit}` (or fix the "
        "file's units)"
    )


def write_mounting(config: VehicleConfig, rotation: FloatArray) -> Path:
    """Replace the ``[mounting]`` of the vehicle's config file with ``rotation`` (``R_bs``), keeping everything else.

    The file is edited with tomlkit, so comments and the other tables stay as they are; the mounting is written as
    ``roll_deg``/``pitch_deg``/``yaw_deg`` (ZYX, as the file gives it) or as ``matrix`` when the file uses one. The
    edited document is validated as a vehicle config before the old file is touched; the old file is kept beside
    it as ``<name>.<UTC time>.toml`` and the new one is moved into place atomically.

    Returns:
        The path of the kept old file.

    Raises:
        ConfigError: the config has no file, or the edited document does not validate, or it cannot be written.
    """
    import numpy as np
    import tomlkit

    from headingkit.config import parse_config

    path = config.path
    if path is None:
        raise ConfigError("the vehicle config has no file to write the mounting to")
    try:
        text = path.read_text(encoding="utf-8")
        doc = tomlkit.parse(text)
    except (OSError, tomlkit.exceptions.ParseError) as err:
        raise ConfigError(f"{path}: cannot read the vehicle config to update [mounting]: {err}") from err
    table = doc.get("mounting")
    if table is None:
        table = tomlkit.table()
        doc["mounting"] = table
    r = np.asarray(rotation, dtype=float)
    if "matrix" in table:
        table["matrix"] = [[round(float(v), 9) for v in row] for row in r]
    else:
        roll = math.degrees(math.atan2(float(r[2, 1]), float(r[2, 2])))
        pitch = math.degrees(math.asin(max(-1.0, min(1.0, -float(r[2, 0])))))
        yaw = math.degrees(math.atan2(float(r[1, 0]), float(r[0, 0])))
        for key, value in (("roll_deg", roll), ("pitch_deg", pitch), ("yaw_deg", yaw)):
            table[key] = round(value, 4)
    new_text = tomlkit.dumps(doc)
    parse_config(tomllib.loads(new_text), source=str(path), path=path)  # raises ConfigError: nothing written
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%S%fZ")
    backup = path.with_name(f"{path.stem}.{stamp}{path.suffix}")
    tmp = path.with_name(f".{path.name}.partial")
    try:
        shutil.copy2(path, backup)
        with tmp.open("w", encoding="utf-8") as fh:
            fh.write(new_text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise ConfigError(f"cannot write {path} (the old file is unchanged): {err}") from err
    return backup
