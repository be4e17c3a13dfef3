"""The :class:`Calibration` result and its TOML file.

File layout (one ``[calibration]`` table, matrices as lists of rows)::

    [calibration]
    soft_iron = [[...], [...], [...]]     # K_c, 3 × 3
    hard_iron = [bx, by, bz]              # b, field unit
    rotation = [[...], [...], [...]]      # R, 3 × 3 (identity if not estimated)
    field_strength = 50.1                 # H, field unit
    model = "full"
    residual_rms = 0.08                   # field unit
    coverage = 0.93                       # 0..1
    expected_heading_error_deg = 0.02
    n_samples = 5000
    units = "uT"
    created_utc = "2026-12-13T13:40:00Z"

An optional ``[fit]`` table carries human context (why the model was chosen, warnings); :meth:`Calibration.load`
reads it when present and never requires it.
"""

from __future__ import annotations

import datetime as _dt
import os
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w
from numpy.typing import ArrayLike

from headingkit.calibration.models import MODELS
from headingkit.conventions import MAG_UNITS_UT, PLAUSIBLE_EARTH_FIELD_UT, FloatArray
from headingkit.errors import ConfigError, InputError
from headingkit.outputs import write_text
from headingkit.ranges import check_range

_REQUIRED = (
    "soft_iron",
    "hard_iron",
    "rotation",
    "field_strength",
    "model",
    "residual_rms",
    "coverage",
    "expected_heading_error_deg",
    "n_samples",
)
_OPTIONAL = ("units", "created_utc")


def _now_utc() -> str:
    return _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat().replace("+00:00", "Z")


@dataclass(frozen=True, slots=True, kw_only=True)
class Calibration:
    """A magnetometer calibration: ``calibrated = rotation @ soft_iron @ (raw − hard_iron)``.

    Attributes:
        soft_iron: ``K_c`` (3 × 3); lower-triangular for the ``full``/``ground``/``planar`` models (the frame
            convention), diagonal for ``diag``, identity for ``offset``.
        hard_iron: ``b`` (3,), field unit.
        rotation: ``R`` (3 × 3) magnetometer → accelerometer/body alignment, identity if not estimated.
        field_strength: ``H``, the radius of the calibrated sphere, field unit (for ``planar``: the horizontal
            field, the only part observable).
        model: one of :data:`MODELS`.
        residual_rms: RMS of ``‖calibrated‖ − H`` over the inlier samples, field unit.
        coverage: fraction of an equal-area direction grid hit by the calibrated samples, 0..1.
        expected_heading_error_deg: 1σ heading error (deg) propagated from the parameter covariance, level
            vehicle at the field's dip, RMS over headings.
        n_samples: number of valid samples used.
        units: field unit label (e.g. ``"uT"``), informational.
        created_utc: ISO-8601 creation time.
        reason: why this model was chosen (human-readable).
        warnings: things a person should know (unobservable terms, conventions assumed).
        dip_deg: the dip angle between gravity and calibrated field, deg (estimated or given), or ``None``.
        rotation_estimated: whether ``rotation`` was estimated from accelerometer data.
        n_dropped: non-finite samples dropped before fitting.
        n_outliers: samples the robust refinement treated as outliers.
    """

    soft_iron: FloatArray
    hard_iron: FloatArray
    rotation: FloatArray
    field_strength: float
    model: str
    residual_rms: float = 0.0
    coverage: float = 0.0
    expected_heading_error_deg: float = 0.0
    n_samples: int = 0
    units: str = ""
    created_utc: str = field(default_factory=_now_utc)
    reason: str = ""
    warnings: tuple[str, ...] = ()
    dip_deg: float | None = None
    rotation_estimated: bool = False
    n_dropped: int = 0
    n_outliers: int = 0

    def __post_init__(self) -> None:
        for name, shape in (("soft_iron", (3, 3)), ("hard_iron", (3,)), ("rotation", (3, 3))):
            value = np.array(getattr(self, name), dtype=float)
            if value.shape != shape:
                raise ConfigError(f"calibration {name} must have shape {shape}, got shape {value.shape}")
            if not np.all(np.isfinite(value)):
                shown = ", ".join(f"{v:.6g}" for v in value.ravel())
                raise ConfigError(f"calibration {name} has non-finite values: [{shown}]")
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        if not (np.isfinite(self.field_strength) and self.field_strength > 0.0):
            raise ConfigError(f"calibration field_strength (={self.field_strength}) must be finite and > 0")
        if self.model not in MODELS:
            raise ConfigError(f"calibration model (={self.model!r}) must be one of {', '.join(MODELS)}")
        check_range("calibration", "coverage", self.coverage, 0, 1)
        if abs(np.linalg.det(self.rotation) - 1.0) > 1e-6:
            raise ConfigError("calibration rotation must be a proper rotation matrix (det = +1)")
        if abs(np.linalg.det(self.soft_iron)) < 1e-12:
            raise ConfigError("calibration soft_iron must be invertible")

    # ------------------------------------------------------------------------------------------ use
    @property
    def matrix(self) -> FloatArray:
        """The combined ``rotation @ soft_iron`` (3 × 3)."""
        return self.rotation @ self.soft_iron

    def apply(self, mag: ArrayLike) -> FloatArray:
        """Calibrate raw samples: ``rotation @ soft_iron @ (raw − hard_iron)``, (N, 3) or (3,) → same shape."""
        raw = np.asarray(mag, dtype=float)
        if raw.shape[-1:] != (3,) or raw.ndim > 2:
            raise InputError(f"magnetometer samples must have shape (N, 3) or (3,), got {raw.shape}")
        return (raw - self.hard_iron) @ self.matrix.T

    def turned(self, yaw_rad: float, *, reason: str = "") -> Calibration:
        """The same calibration with its output turned about the body z axis so that every heading it gives grows
        by ``yaw_rad`` (clockwise seen from above): ``rotation ← R_z(yaw)ᵀ rotation``; soft and hard iron unchanged.

        A magnetometer misaligned in yaw (or a yaw-only drive's unobservable soft-iron rotation) is corrected this
        way once a heading reference (GNSS course) has measured the offset. ``reason`` is appended to the reason.
        """
        c, s = np.cos(yaw_rad), np.sin(yaw_rad)
        r_z = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        why = f"{self.reason}; {reason}" if self.reason and reason else (reason or self.reason)
        return replace(self, rotation=r_z.T @ self.rotation, reason=why)

    def invert(self, calibrated: ArrayLike) -> FloatArray:
        """The raw reading that calibrates to ``calibrated`` (N, 3) or (3,)."""
        cal = np.asarray(calibrated, dtype=float)
        return np.linalg.solve(self.matrix, cal.T).T + self.hard_iron

    @classmethod
    def identity(cls, field_strength: float = 50.0, *, units: str = "uT") -> Calibration:
        """The do-nothing calibration (``K_c = R = I``, ``b = 0``) for a field of strength ``field_strength``."""
        return cls(
            soft_iron=np.eye(3),
            hard_iron=np.zeros(3),
            rotation=np.eye(3),
            field_strength=float(field_strength),
            model="identity",
            units=units,
            reason="identity (no calibration)",
        )

    def with_units(self, units: str) -> Calibration:
        """A copy carrying a different unit label (the numbers unchanged; to convert, use :meth:`in_units`)."""
        return replace(self, units=units)

    def in_units(self, units: str) -> Calibration:
        """The same calibration for data in ``units`` (``uT``, ``G``, ``mG``, ``nT``, ``mT``, ``T``).

        ``hard_iron``, ``field_strength`` and ``residual_rms`` are scaled; ``soft_iron`` and ``rotation`` are
        dimensionless. A calibration without a unit label is taken as µT (files written before units were
        recorded).

        Raises:
            ConfigError: either unit is not a magnetic field unit.
        """
        k = unit_factor(self.units or "uT") / unit_factor(units)
        if k == 1.0 and self.units == units:
            return self
        return replace(
            self,
            hard_iron=self.hard_iron * k,
            field_strength=self.field_strength * k,
            residual_rms=self.residual_rms * k,
            units=units,
        )

    # ------------------------------------------------------------------------------------------ file
    def to_dict(self) -> dict[str, Any]:
        """The ``[calibration]`` table as plain Python values (matrices as lists of rows)."""
        return {
            "soft_iron": self.soft_iron.tolist(),
            "hard_iron": self.hard_iron.tolist(),
            "rotation": self.rotation.tolist(),
            "field_strength": float(self.field_strength),
            "model": self.model,
            "residual_rms": float(self.residual_rms),
            "coverage": float(self.coverage),
            "expected_heading_error_deg": float(self.expected_heading_error_deg),
            "n_samples": int(self.n_samples),
            "units": self.units,
            "created_utc": self.created_utc,
        }

    def fit_info(self) -> dict[str, Any]:
        """The optional ``[fit]`` table: reason, warnings, dip, counts."""
        info: dict[str, Any] = {
            "reason": self.reason,
            "warnings": list(self.warnings),
            "rotation_estimated": self.rotation_estimated,
            "n_dropped": int(self.n_dropped),
            "n_outliers": int(self.n_outliers),
        }
        if self.dip_deg is not None:
            info["dip_deg"] = float(self.dip_deg)
        return info

    def to_toml(self) -> str:
        """The calibration file text."""
        return tomli_w.dumps({"calibration": self.to_dict(), "fit": self.fit_info()})

    @classmethod
    def from_dict(cls, table: dict[str, Any], fit: dict[str, Any] | None = None, *, source: str = "") -> Calibration:
        """Build from a ``[calibration]`` table (and optional ``[fit]`` table); errors name ``source`` and key."""
        where = f"{source}: " if source else ""
        if not isinstance(table, dict):
            raise ConfigError(f"{where}[calibration] must be a table")
        missing = [k for k in _REQUIRED if k not in table]
        if missing:
            raise ConfigError(f"{where}[calibration] is missing {', '.join(missing)}")
        unknown = sorted(set(table) - set(_REQUIRED) - set(_OPTIONAL))
        if unknown:
            raise ConfigError(f"{where}[calibration] has unknown key(s) {', '.join(unknown)}")
        fit = fit or {}
        try:
            kwargs: dict[str, Any] = {
                "soft_iron": np.array(table["soft_iron"], dtype=float),
                "hard_iron": np.array(table["hard_iron"], dtype=float),
                "rotation": np.array(table["rotation"], dtype=float),
                "field_strength": float(table["field_strength"]),
                "model": str(table["model"]),
                "residual_rms": float(table["residual_rms"]),
                "coverage": float(table["coverage"]),
                "expected_heading_error_deg": float(table["expected_heading_error_deg"]),
                "n_samples": int(table["n_samples"]),
                "units": str(table.get("units", "")),
                "reason": str(fit.get("reason", "")),
                "warnings": tuple(str(w) for w in fit.get("warnings", ())),
                "rotation_estimated": bool(fit.get("rotation_estimated", False)),
                "n_dropped": int(fit.get("n_dropped", 0)),
                "n_outliers": int(fit.get("n_outliers", 0)),
                "dip_deg": float(fit["dip_deg"]) if "dip_deg" in fit else None,
            }
        except (TypeError, ValueError) as err:
            raise ConfigError(f"{where}[calibration] has a value of the wrong type: {err}") from err
        if "created_utc" in table:
            kwargs["created_utc"] = str(table["created_utc"])
        try:
            return cls(**kwargs)
        except ConfigError as err:
            raise ConfigError(f"{where}{err}") from err

    @classmethod
    def from_toml(cls, text: str, *, source: str = "") -> Calibration:
        """Parse calibration file text."""
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as err:
            raise ConfigError(f"{source or 'calibration'}: not valid TOML: {err}") from err
        if "calibration" not in doc:
            raise ConfigError(f"{source or 'calibration'}: no [calibration] table")
        return cls.from_dict(doc["calibration"], doc.get("fit"), source=source)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Calibration:
        """Read a calibration TOML file; :class:`ConfigError` names the file and the problem."""
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as err:
            raise ConfigError(f"{p}: cannot read calibration file: {err.strerror or err}") from err
        return cls.from_toml(text, source=str(p))

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write through :func:`headingkit.outputs.write_text` (temporary file in the same directory, fsync,
        rename; a replaced file keeps its permissions, a new one gets the umask's); returns the path.

        Raises:
            OutputError: the file cannot be written (its directory is missing or read-only, …).
        """
        return write_text(path, self.to_toml())


def unit_factor(units: str) -> float:
    """Size of one ``units`` in µT (:data:`headingkit.conventions.MAG_UNITS_UT`).

    Raises:
        ConfigError: not a magnetic field unit.
    """
    try:
        return MAG_UNITS_UT[units]
    except KeyError:
        raise ConfigError(
            f"calibration units (={units!r}) must be a magnetic field unit: {', '.join(MAG_UNITS_UT)}"
        ) from None


def suggest_units(field_strength: float, units: str, *, expected_ut: float | None = None) -> str | None:
    """The unit the data was probably in when a field strength of ``field_strength`` (read as ``units``) is not an
    Earth field: the unit that makes it one, or None when it already is one (or no unit does).

    ``expected_ut``: the local field (WMM), µT; without it the plausible range
    :data:`~headingkit.conventions.PLAUSIBLE_EARTH_FIELD_UT` is the test.
    """
    low, high = PLAUSIBLE_EARTH_FIELD_UT
    if expected_ut is not None:
        low, high = 0.7 * expected_ut, 1.3 * expected_ut
    if units in MAG_UNITS_UT and low <= field_strength * MAG_UNITS_UT[units] <= high:
        return None
    for candidate in ("G", "mG", "nT", "T", "uT"):
        if candidate != units and low <= field_strength * MAG_UNITS_UT[candidate] <= high:
            return candidate
    return None
