"""Per-vehicle configuration: one TOML file per vehicle in ``configs/``, validated strictly.

The file is built from the stages' own settings objects (one TOML table each); unknown keys are refused and every
error names the file, the key and what was expected. Example (see ``configs/example-van.toml``)::

    [vehicle]
    name = "example-van"

    [mounting]            # sensor → body (FRD) rotation, ZYX Euler angles in degrees
    roll_deg = 0.0
    pitch_deg = 0.0
    yaw_deg = 0.0

    [location]            # for WMM declination/field, or give declination_deg instead
    lat_deg = 52.52
    lon_deg = 13.40
    alt_m = 34.0

    [calibration]
    file = "example-van.cal.toml"   # relative to this config file

    [can] / [can_output] / [fusion] / [recalibration] / [recording]   # the stages' settings
    [gnss]                # when a GNSS course is a heading reference (receiver: [can.gnss])
    [foxglove]            # the live stream of `run` (enabled, host, port)
"""

from __future__ import annotations

import dataclasses
import re
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from headingkit.canbus.settings import CanOutputSettings, CanSettings
from headingkit.conventions import FloatArray, matrix_from_euler_deg
from headingkit.errors import ConfigError
from headingkit.fusion.settings import FusionSettings
from headingkit.gnss import GnssSettings
from headingkit.ranges import check_range
from headingkit.recal.settings import RecalSettings
from headingkit.recording.settings import FoxgloveSettings, RecordingSettings
from headingkit.settings_schema import build_settings, section_model, settings_to_dict

_NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")


@dataclasses.dataclass(frozen=True, slots=True, kw_only=True)
class MountingSettings:
    """Sensor → body (FRD) mounting rotation, ZYX Euler angles.

    Attributes:
        roll_deg: rotation about body x, deg (default 0).
        pitch_deg: rotation about body y, deg (default 0).
        yaw_deg: rotation about body z, deg (default 0).
        matrix: the rotation ``R_bs`` as 3 rows of 3 instead of the angles (default: none); must be a proper
            rotation (orthonormal, determinant +1).
    """

    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    yaw_deg: float = 0.0
    matrix: tuple[tuple[float, ...], ...] | None = None

    def __post_init__(self) -> None:
        for name in ("roll_deg", "pitch_deg", "yaw_deg"):
            check_range("mounting", name, getattr(self, name), -360.0, 360.0)
        if self.matrix is not None:
            try:
                m = np.asarray(self.matrix, dtype=float)
            except ValueError as err:
                raise ConfigError("mounting.matrix must be 3 rows of 3 numbers (rows of unequal length)") from err
            if m.shape != (3, 3) or not np.all(np.isfinite(m)):
                raise ConfigError(f"mounting.matrix must be 3 rows of 3 finite numbers, got shape {m.shape}")
            if not np.allclose(m @ m.T, np.eye(3), atol=1e-6) or np.linalg.det(m) < 0:
                raise ConfigError("mounting.matrix must be a proper rotation (orthonormal rows, determinant +1)")
            if any(getattr(self, n) != 0.0 for n in ("roll_deg", "pitch_deg", "yaw_deg")):
                raise ConfigError("mounting: give either matrix or roll_deg/pitch_deg/yaw_deg, not both")

    @property
    def rotation(self) -> FloatArray:
        """``R_bs``: ``v_body = R_bs @ v_sensor``."""
        if self.matrix is not None:
            return np.asarray(self.matrix, dtype=float)
        return matrix_from_euler_deg(self.roll_deg, self.pitch_deg, self.yaw_deg)


@dataclasses.dataclass(frozen=True, slots=True, kw_only=True)
class LocationSettings:
    """Where the vehicle operates: for WMM declination, field strength and dip — or a fixed declination.

    Attributes:
        lat_deg: geodetic latitude, deg, [-90, 90] (default: none).
        lon_deg: longitude, deg, [-180, 180] (default: none).
        alt_m: altitude above the WGS 84 ellipsoid, m (default 0).
        declination_deg: fixed magnetic declination, deg east-positive; used instead of WMM when given
            (default: none).
    """

    lat_deg: float | None = None
    lon_deg: float | None = None
    alt_m: float = 0.0
    declination_deg: float | None = None

    def __post_init__(self) -> None:
        if (self.lat_deg is None) != (self.lon_deg is None):
            raise ConfigError("location: give both lat_deg and lon_deg, or neither")
        for name, low, high in (
            ("lat_deg", -90.0, 90.0),
            ("lon_deg", -180.0, 180.0),
            ("declination_deg", -180.0, 180.0),
        ):
            if getattr(self, name) is not None:
                check_range("location", name, getattr(self, name), low, high)
        check_range("location", "alt_m", self.alt_m, -1000.0, 850_000.0)

    @property
    def has_position(self) -> bool:
        """True when latitude and longitude are known (WMM can be asked)."""
        return self.lat_deg is not None


class VehicleSection(BaseModel):
    """``[vehicle]``: identity."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    name: str = Field(description="vehicle name; names the log directory logs/<name>/")
    description: str = ""

    @field_validator("name")
    @classmethod
    def _safe_name(cls, value: str) -> str:
        if not _NAME_PATTERN.match(value):
            raise ValueError("must be 1-64 characters of letters, digits, '.', '_' or '-' (it names a directory)")
        return value


class CalibrationSection(BaseModel):
    """``[calibration]``: where this vehicle's calibration file lives."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    file: str = Field(description="calibration TOML, relative to the config file's directory")


class VehicleFile(BaseModel):
    """The whole TOML document."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    vehicle: VehicleSection
    mounting: section_model(MountingSettings) = Field(default_factory=section_model(MountingSettings))  # type: ignore[valid-type]
    location: section_model(LocationSettings) = Field(default_factory=section_model(LocationSettings))  # type: ignore[valid-type]
    calibration: CalibrationSection
    can: section_model(CanSettings) = Field(default_factory=section_model(CanSettings))  # type: ignore[valid-type]
    can_output: section_model(CanOutputSettings) = Field(default_factory=section_model(CanOutputSettings))  # type: ignore[valid-type]
    fusion: section_model(FusionSettings) = Field(default_factory=section_model(FusionSettings))  # type: ignore[valid-type]
    recalibration: section_model(RecalSettings) = Field(default_factory=section_model(RecalSettings))  # type: ignore[valid-type]
    recording: section_model(RecordingSettings) = Field(default_factory=section_model(RecordingSettings))  # type: ignore[valid-type]
    gnss: section_model(GnssSettings) = Field(default_factory=section_model(GnssSettings))  # type: ignore[valid-type]
    foxglove: section_model(FoxgloveSettings) = Field(default_factory=section_model(FoxgloveSettings))  # type: ignore[valid-type]

    @model_validator(mode="before")
    @classmethod
    def _tables_are_tables(cls, data: Any) -> Any:
        if isinstance(data, dict):
            for key, value in data.items():
                if key in cls.model_fields and not isinstance(value, dict):
                    raise ValueError(f"[{key}] must be a table, got {type(value).__name__}")
        return data


@dataclasses.dataclass(frozen=True, slots=True, kw_only=True)
class VehicleConfig:
    """A validated vehicle: every stage's settings plus identity, mounting, location and calibration path."""

    name: str
    description: str
    path: Path | None
    mounting: MountingSettings
    location: LocationSettings
    calibration_path: Path
    can: CanSettings
    can_output: CanOutputSettings
    fusion: FusionSettings
    recalibration: RecalSettings
    recording: RecordingSettings
    gnss: GnssSettings = dataclasses.field(default_factory=GnssSettings)
    foxglove: FoxgloveSettings = dataclasses.field(default_factory=FoxgloveSettings)

    def to_dict(self) -> dict[str, Any]:
        """The config as a TOML-ready dict (what goes into MCAP metadata and back into a file)."""
        base = self.path.parent if self.path is not None else Path.cwd()
        try:
            cal = str(self.calibration_path.relative_to(base))
        except ValueError:
            cal = str(self.calibration_path)
        doc: dict[str, Any] = {"vehicle": {"name": self.name}}
        if self.description:
            doc["vehicle"]["description"] = self.description
        doc["mounting"] = settings_to_dict(self.mounting)
        doc["location"] = settings_to_dict(self.location)
        doc["calibration"] = {"file": cal}
        for key in ("can", "can_output", "fusion", "recalibration", "recording", "gnss", "foxglove"):
            doc[key] = settings_to_dict(getattr(self, key))
        return doc


def _format_validation_error(source: str, err: ValidationError) -> str:
    lines = [f"{source}: invalid vehicle config"]
    for item in err.errors():
        key = ".".join(str(p) for p in item["loc"]) or "(top level)"
        if item["type"] == "extra_forbidden":
            lines.append(f"  - unknown key '{key}' (check the spelling; see configs/example-van.toml)")
        elif item["type"] == "missing":
            lines.append(f"  - missing key '{key}'")
        else:
            got = item.get("input")
            shown = repr(got) if not isinstance(got, dict) else "a table"
            lines.append(f"  - key '{key}': {item['msg']} (got {shown})")
    return "\n".join(lines)


def parse_config(document: dict[str, Any], *, source: str = "<config>", path: Path | None = None) -> VehicleConfig:
    """Validate a parsed TOML document into a :class:`VehicleConfig`.

    Raises:
        ConfigError: naming ``source``, the key and what was expected.
    """
    try:
        doc = VehicleFile.model_validate(document)
    except ValidationError as err:
        raise ConfigError(_format_validation_error(source, err)) from err
    base = path.parent if path is not None else Path.cwd()
    try:
        return VehicleConfig(
            name=doc.vehicle.name,
            description=doc.vehicle.description,
            path=path,
            mounting=build_settings(MountingSettings, doc.mounting),
            location=build_settings(LocationSettings, doc.location),
            calibration_path=(base / doc.calibration.file),
            can=_resolve_dbc(build_settings(CanSettings, doc.can), base),
            can_output=build_settings(CanOutputSettings, doc.can_output),
            fusion=build_settings(FusionSettings, doc.fusion),
            recalibration=build_settings(RecalSettings, doc.recalibration),
            recording=build_settings(RecordingSettings, doc.recording),
            gnss=build_settings(GnssSettings, doc.gnss),
            foxglove=build_settings(FoxgloveSettings, doc.foxglove),
        )
    except ConfigError as err:
        raise ConfigError(f"{source}: {err}") from err


def _resolve_dbc(can: CanSettings, base: Path) -> CanSettings:
    """A relative ``can.dbc_path`` is relative to the config file's directory."""
    if can.dbc_path and not Path(can.dbc_path).is_absolute():
        can = dataclasses.replace(can, dbc_path=str(base / can.dbc_path))
    if can.profile == "dbc" or can.dbc_path:
        if not can.dbc_file.is_file():
            raise ConfigError(f"can.dbc_path: DBC file {can.dbc_file} not found")
    return can


def load_config(path: str | Path) -> VehicleConfig:
    """Read and validate ``configs/<vehicle>.toml``.

    Raises:
        ConfigError: the file is missing, not TOML, or invalid (the message names file, key and expectation).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as err:
        raise ConfigError(f"{path}: vehicle config not found") from err
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path}: cannot read vehicle config ({err})") from err
    try:
        document = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML ({err})") from err
    return parse_config(document, source=str(path), path=path.resolve())
