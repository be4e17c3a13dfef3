"""The offline recalibration workflow: selected samples of a drive → a checked calibration and what a person needs
to decide whether to use it (model and why, coverage, residual before/after, expected heading accuracy, change vs
the current calibration, warnings).

Model choice (``model="auto"``):

* yaw-only drive (planar raw field), WMM known, and a *reference* attitude with heading in the log
  (``/truth/pose``) → ``earth``: the field-vector fit of :mod:`headingkit.offline.earth`, which also recovers the
  misalignment rotation;
* otherwise :func:`headingkit.calibration.fit` ``auto`` with the accelerometer (or the logged attitude's gravity
  direction), WMM field strength and dip: ``ground`` for a yaw-only drive, a sphere model for tilted data.

``hard-iron`` (asked for by name): the current calibration with only its hard iron refitted, its soft iron and
alignment kept — the online recalibration's ring update; well determined from a ring of headings, and right when
the iron near the sensor changed (a toolbox, a new load) but the sensor and its mounting did not.

The gravity direction handed to the ground model comes, in order of preference, from the reference attitude, the
logged EKF attitude, or the accelerometer (centripetal and longitudinal acceleration removed when speed is logged).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from headingkit.calibration import Calibration, FitSettings, fit
from headingkit.calibration.coverage import coverage, spread
from headingkit.calibration.gravity import estimate_gravity
from headingkit.calibration.sampling import tilt_heading_deg
from headingkit.config import VehicleConfig
from headingkit.conventions import (
    STANDARD_GRAVITY,
    FloatArray,
    quat_from_euler,
    quat_to_matrix,
    rotation_z,
    wrap_180,
)
from headingkit.errors import CalibrationError, ConfigError, InputError
from headingkit.fusion.wmm import EarthField
from headingkit.gnss import GnssCourse, course_references, heading_offset
from headingkit.offline.data import Attitude, DriveData
from headingkit.offline.earth import azimuth_coverage, body_field, fit_earth
from headingkit.offline.gnss_yaw import GnssHeading, euler_deg_zyx, gnss_heading, in_turned_body, mounting_yaw
from headingkit.offline.models import OFFLINE_MODELS
from headingkit.recal.buffer import BufferData
from headingkit.recal.persist import persist_calibration
from headingkit.recal.refit import fit_hard_iron_update
from headingkit.vehicle import data_decimal_year, vehicle_earth_field

__all__ = ["OFFLINE_MODELS", "RecalibrationResult", "recalibrate", "write_calibration"]


MIN_DURATION_S = 60.0
"""Below this much selected data a warning is given."""

PLANAR_RATIO = 0.15
"""Raw point cloud counts as yaw-only below this extent ratio (as :class:`FitSettings`)."""


@dataclass(slots=True)
class RecalibrationResult:
    """Outcome of :func:`recalibrate` (see module docstring). Arrays are over the used samples, body frame."""

    calibration: Calibration
    current: Calibration | None
    model: str
    reason: str
    selection: str
    n_samples: int
    duration_s: float
    gravity_source: str
    attitude_source: str
    earth: EarthField | None
    azimuth_coverage: float
    residual_before: dict[str, float]
    residual_after: dict[str, float]
    change: dict[str, Any]
    heading_vs_reference: dict[str, float]
    warnings: list[str] = field(default_factory=list)
    t: FloatArray = field(default_factory=lambda: np.zeros(0))
    mag: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    heading_old: FloatArray = field(default_factory=lambda: np.zeros(0))
    heading_new: FloatArray = field(default_factory=lambda: np.zeros(0))
    heading_reference: FloatArray | None = None
    yaw_reference: str = "none: the calibration's rotation about the vertical is a frame convention"
    mounting: MountingFit | None = None
    mounting_note: str = ""
    course_offset: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (no per-sample arrays)."""
        cal = self.calibration
        mount = self.mounting
        out: dict[str, Any] = {
            "model": self.model,
            "reason": self.reason,
            "selection": self.selection,
            "n_samples": self.n_samples,
            "duration_s": self.duration_s,
            "gravity_source": self.gravity_source,
            "attitude_source": self.attitude_source,
            "coverage": cal.coverage,
            "azimuth_coverage": self.azimuth_coverage,
            "residual_before": self.residual_before,
            "residual_after": self.residual_after,
            "expected_heading_error_deg": cal.expected_heading_error_deg,
            "change": self.change,
            "heading_vs_reference": self.heading_vs_reference,
            "warnings": self.warnings,
            "calibration": cal.to_dict(),
            "yaw_reference": self.yaw_reference,
            "yaw_observable": not self.yaw_reference.startswith("none"),
            "mounting_yaw_deg": None if mount is None else mount.yaw_deg,
            "mounting_yaw_sigma_deg": None if mount is None else mount.sigma_deg,
            "mounting_yaw_change_deg": None if mount is None else mount.change_deg,
            "mounting_fitted": mount is not None and mount.applied,
            "mounting_note": self.mounting_note,
            "course_offset": self.course_offset,
        }
        if self.earth is not None:
            out["earth_field"] = {
                "field_strength_ut": self.earth.field_strength_ut,
                "dip_deg": self.earth.dip_deg,
                "declination_deg": self.earth.declination_deg,
            }
        return out


@dataclass(frozen=True, slots=True)
class MountingFit:
    """The IMU's mounting yaw fitted against GNSS (:func:`headingkit.offline.gnss_yaw.mounting_yaw`).

    Attributes:
        yaw_deg: the yaw of the corrected mounting (the ``[mounting] yaw_deg`` to configure), deg.
        change_deg: the correction ``ε`` turning the configured body into the vehicle's axes, deg.
        sigma_deg: its standard error, deg. windows: 1 s windows it rests on.
        rotation: the corrected ``R_bs`` (3 × 3). applied: the calibration was expressed in the corrected body
            frame (``fit_mounting``): it must then be used with this mounting.
    """

    yaw_deg: float
    change_deg: float
    sigma_deg: float
    windows: int
    rotation: FloatArray
    applied: bool = False


def _rotation_nb(att: Attitude, *, with_heading: bool) -> FloatArray:
    yaw = np.radians(att.true_heading_deg) if with_heading else np.zeros_like(att.roll_deg)
    return quat_to_matrix(quat_from_euler(np.radians(att.roll_deg), np.radians(att.pitch_deg), yaw))


def _has(att: Attitude | None, *, heading: bool = False) -> bool:
    if att is None:
        return False
    cols = [att.roll_deg, att.pitch_deg] + ([att.true_heading_deg] if heading else [])
    return bool(np.mean(np.all(np.isfinite(np.column_stack(cols)), axis=1)) > 0.9)


def _gravity(drive: DriveData, acc: FloatArray, gyr: FloatArray) -> tuple[FloatArray, str, Attitude | None]:
    """Specific force of gravity alone in body axes (N, 3), where it came from, and the attitude used."""
    for att in (drive.truth, drive.attitude):
        if _has(att):
            assert att is not None  # narrowed by _has
            r_nb = _rotation_nb(att, with_heading=False)
            grav = np.einsum("nji,j->ni", r_nb, np.array([0.0, 0.0, -STANDARD_GRAVITY]))
            return grav, f"attitude {att.source}", att
    if drive.speed_mps is not None and np.mean(np.isfinite(drive.speed_mps)) > 0.9 and drive.t.size > 2:
        v = np.interp(drive.t, drive.t[np.isfinite(drive.speed_mps)], drive.speed_mps[np.isfinite(drive.speed_mps)])
        vdot = np.gradient(v, drive.t)
        comp = acc.copy()
        comp[:, 0] -= vdot
        comp[:, 1] -= gyr[:, 2] * v  # centripetal: ω × (v, 0, 0)
        comp[:, 2] += gyr[:, 1] * v
        return comp, "accelerometer, centripetal and longitudinal acceleration removed (logged speed)", None
    return acc, "accelerometer", None


MIN_TURN_DEG = 270.0
"""A ground vehicle (tilt ≤ 15°) must turn through at least this much heading range (¾ of the compass)."""


HEADING_SECTOR_DEG = 10.0
"""Sector width of the heading coverage of pooled samples (which are not contiguous in time), deg."""


def _heading_range_deg(drive: DriveData, gyr: FloatArray) -> float:
    """How far the vehicle turned, deg: the range of the gyro-integrated yaw of a contiguous drive; for pooled
    samples (many logs, not contiguous in time) the heading sectors of their attitude that hold a sample."""
    if drive.kind == "pooled":
        att = drive.truth if _has(drive.truth, heading=True) else drive.attitude
        if att is None:
            return 0.0
        h = att.true_heading_deg[np.isfinite(att.true_heading_deg)]
        sectors = np.unique(np.floor(np.mod(h, 360.0) / HEADING_SECTOR_DEG).astype(int))
        return float(sectors.size * HEADING_SECTOR_DEG)
    t = drive.t
    dt = np.diff(t, prepend=t[0])
    yaw = np.degrees(np.cumsum(gyr[:, 2] * np.clip(dt, 0.0, 1.0)))
    return float(yaw.max() - yaw.min())


def _check_turns(drive: DriveData, gyr: FloatArray, acc: FloatArray, model: str) -> None:
    """Refuse early, with the reason a person can act on, when a ground vehicle did not turn enough."""
    if model in ("offset", "diag", "full") or drive.t.size < 2:
        return
    att = drive.attitude
    if att is not None and np.isfinite(att.roll_deg).any():
        # the attitude's tilt: the raw accelerometer's also holds the vehicle's own acceleration (a turn at speed)
        tilt = np.degrees(np.arccos(np.cos(np.radians(att.roll_deg)) * np.cos(np.radians(att.pitch_deg))))
        tilt = tilt[np.isfinite(tilt)]
    else:
        tilt = np.degrees(np.arctan2(np.hypot(acc[:, 0], acc[:, 1]), -acc[:, 2]))
    if np.percentile(np.abs(tilt), 95) > 15.0:
        return  # tumbled / tilted data: the fit's own coverage gates apply
    turned = _heading_range_deg(drive, gyr)
    if turned < MIN_TURN_DEG:
        raise CalibrationError(
            "insufficient_coverage",
            f"the vehicle turned through only {turned:.0f}° of heading in the selected data (at least "
            f"{MIN_TURN_DEG:.0f}° needed): drive a full circle, or select more of the drive",
        )


def ekf_attitude(drive: DriveData, config: VehicleConfig, calibration: Calibration | None) -> Attitude:
    """Attitude of the drive from the vehicle's EKF (with wheel speed when logged; no online recalibration).

    For logs without a recorded attitude (CAN logs): the EKF's roll and pitch use the gyro and, with speed, remove
    turn and brake accelerations, so they are a far better gravity reference than the raw accelerometer.
    """
    from headingkit.pipeline import Pipeline

    cal = calibration if calibration is not None else Calibration.identity(50.0)
    pipe = Pipeline(config, cal, recalibration=False, persist=False)
    speed = drive.speed_mps
    out = pipe.process(drive.t, drive.gyr, drive.acc, drive.mag, speed)
    h = out.heading
    return Attitude(h.roll_deg, h.pitch_deg, h.heading_deg, h.true_heading_deg, "ekf (computed offline)")


def _residual(cal: Calibration | None, mag: FloatArray) -> dict[str, float]:
    if cal is None:
        return {}
    n = np.linalg.norm(cal.apply(mag), axis=1)
    dev = n - cal.field_strength
    rms = float(np.sqrt(np.mean(dev**2)))
    return {"rms_ut": rms, "relative": rms / cal.field_strength, "field_strength_ut": float(cal.field_strength)}


def _heading(cal: Calibration, mag: FloatArray, roll_rad: FloatArray, pitch_rad: FloatArray) -> FloatArray:
    return tilt_heading_deg(cal.apply(mag), roll_rad, pitch_rad)


def _stats(diff: FloatArray) -> dict[str, float]:
    d = diff[np.isfinite(diff)]
    if d.size == 0:
        return {}
    rms = float(np.sqrt(np.mean(d**2)))
    return {"mean_deg": float(d.mean()), "rms_deg": rms, "max_abs_deg": float(np.abs(d).max())}


def recalibrate(
    drive: DriveData,
    config: VehicleConfig,
    current: Calibration | None,
    *,
    model: str = "auto",
    selection: str = "",
    settings: FitSettings | None = None,
    fit_mounting: bool = False,
) -> RecalibrationResult:
    """Fit a calibration (body frame) from the drive's samples and compare it with ``current``.

    With GNSS course in the log the yaw is observable (:mod:`headingkit.offline.gnss_yaw`): ``auto`` (and
    ``earth``) fit against a heading from the gyro anchored to the course — never ``/truth/*`` — and the mounting
    yaw is estimated from the accelerations; ``fit_mounting`` expresses the calibration in the corrected body frame
    (the result's :attr:`RecalibrationResult.mounting` then says which mounting it needs).

    Raises:
        ConfigError: unknown model.
        InputError: no usable samples.
        CalibrationError: the fit refused (named reason: too little coverage, not an ellipse, ...).
    """
    if model not in OFFLINE_MODELS:
        raise ConfigError(f"model (={model!r}) must be one of {', '.join(OFFLINE_MODELS)}")
    if model == "hard-iron" and current is None:
        raise CalibrationError("missing_reference", "the hard-iron model updates a current calibration; none given")
    settings = settings or FitSettings(field_range=(10.0, 100.0))
    warnings: list[str] = list(drive.notes)
    drive, gyr, acc, mag = _usable_samples(drive, config, current, warnings)
    earth = vehicle_earth_field(config, decimal_year=data_decimal_year(float(drive.t[0])))
    grav, gravity_source, att_used = _gravity(drive, acc, gyr)
    reference = drive.truth if _has(drive.truth, heading=True) else None
    _check_turns(drive, gyr, acc, model)
    cal, chosen, why, yaw_reference = _choose_fit(drive, config, current, gyr, mag, grav, model, earth, reference,
                                                  settings, warnings)  # fmt: skip
    mounting, mounting_note = _mounting(drive, config, gyr, acc, fit_mounting)
    if mounting is not None and fit_mounting:
        cal = in_turned_body(cal, math.radians(mounting.change_deg))
    warnings.extend(cal.warnings)
    # attitude for heading comparisons: the one used for gravity, else tilt from the accelerometer
    if att_used is not None:
        roll, pitch = np.radians(att_used.roll_deg), np.radians(att_used.pitch_deg)
    else:
        roll = np.arctan2(-acc[:, 1], -acc[:, 2])
        pitch = np.arctan2(acc[:, 0], np.hypot(acc[:, 1], acc[:, 2]))
    h_new = _heading(cal, mag, roll, pitch)
    h_old = _heading(current, mag, roll, pitch) if current is not None else np.full(len(mag), np.nan)
    change = _change(cal, current, h_new, h_old, warnings)
    vs_ref: dict[str, float] = {}
    h_ref = None
    if reference is not None:
        h_ref = reference.heading_deg
        new = _stats(wrap_180(h_new - h_ref))
        vs_ref = {"new_rmse_deg": new.get("rms_deg", float("nan"))}
        if current is not None:
            vs_ref["old_rmse_deg"] = _stats(wrap_180(h_old - h_ref)).get("rms_deg", float("nan"))
    duration = drive.duration_s
    if duration < MIN_DURATION_S:
        warnings.append(f"only {duration:.0f} s of data selected (≥ {MIN_DURATION_S:.0f} s recommended)")
    return RecalibrationResult(
        calibration=cal,
        current=current,
        model=chosen if chosen in ("earth", "hard-iron") else cal.model,
        reason=why,
        selection=selection or f"{len(drive)} samples",
        n_samples=len(mag),
        duration_s=duration,
        gravity_source=gravity_source,
        attitude_source=att_used.source if att_used is not None else "accelerometer tilt",
        earth=earth,
        azimuth_coverage=azimuth_coverage(cal.apply(mag)),
        residual_before=_residual(current, mag),
        residual_after=_residual(cal, mag),
        change=change,
        heading_vs_reference=vs_ref,
        warnings=warnings,
        t=drive.t - drive.t[0],
        mag=mag,
        heading_old=h_old,
        heading_new=h_new,
        heading_reference=h_ref,
        yaw_reference=yaw_reference,
        mounting=mounting,
        mounting_note=mounting_note,
        course_offset=_course_offsets(drive, config, current, cal, mounting, mag, gyr, earth),
    )


def _usable_samples(
    drive: DriveData, config: VehicleConfig, current: Calibration | None, warnings: list[str]
) -> tuple[DriveData, FloatArray, FloatArray, FloatArray]:
    """The samples with both magnetometer and accelerometer data, body frame (gyr, acc, mag), and an attitude (the
    EKF's with the current calibration when the log has none)."""
    gyr, acc, mag = drive.body(config.mounting.rotation)
    ok = np.all(np.isfinite(mag), axis=1) & np.all(np.isfinite(acc), axis=1)
    if not ok.any():
        raise InputError("no samples with both magnetometer and accelerometer data in the selection")
    if not ok.all():
        warnings.append(f"{int((~ok).sum())} samples without magnetometer/accelerometer data left out")
    drive = drive.select(ok)
    if drive.attitude is None and drive.truth is None:
        drive.attitude = ekf_attitude(drive, config, current)
        warnings.append("no attitude in the log: attitude computed here by the EKF with the current calibration")
    return drive, gyr[ok], acc[ok], mag[ok]


def _fit(
    drive: DriveData,
    mag: FloatArray,
    grav: FloatArray,
    model: str,
    earth: EarthField | None,
    reference: Attitude | None,
    settings: FitSettings,
    warnings: list[str],
) -> tuple[Calibration, str, str]:
    """The fit of ``model`` (``auto``: the earth-frame fit for a yaw-only drive with a reference attitude and WMM,
    else :func:`headingkit.calibration.fit` auto): the calibration, the model chosen and why."""
    planar = spread(mag).planarity < settings.planar_ratio
    chosen, why = model, ""
    if model == "auto" and earth is not None and planar and reference is not None:
        chosen = "earth"
        why = (
            f"auto: yaw-only drive with a reference attitude ({reference.source}) and WMM known → earth-frame "
            "field-vector fit (hard iron incl. z, soft iron and misalignment)"
        )
    if chosen == "earth":
        ekf = drive.attitude if _has(drive.attitude, heading=True) else None
        try:
            cal = _fit_earth_frame(mag, earth, reference or ekf, ekf, warnings)
            return dataclasses.replace(cal, reason=why or cal.reason), chosen, why or cal.reason
        except CalibrationError as err:
            if model == "earth":
                raise
            warnings.append(f"earth-frame fit refused ({err.reason}); falling back to calibration.fit auto")
            chosen = "auto"
    h_wmm = earth.field_strength_ut if earth is not None else None
    dip = earth.dip_deg if earth is not None else None
    cal = fit(mag, accel=grav, model=chosen, field_strength=h_wmm, dip_deg=dip, settings=settings, units="uT")
    if cal.model == "ground":
        warnings.append(
            "ground model: the yaw part of the soft-iron/misalignment rotation is not observable from a yaw-only "
            "drive (lower-triangular convention); a constant heading offset may remain — use --model earth with "
            "a reference attitude, or correct it with the mounting yaw"
        )
    return cal, chosen, cal.reason


def _fit_hard_iron(
    t: FloatArray, mag: FloatArray, grav: FloatArray, current: Calibration | None, earth: EarthField | None
) -> Calibration:
    """The ``hard-iron`` model: the current calibration with only its hard iron refitted (the online
    recalibration's ring update, :func:`headingkit.recal.refit.fit_hard_iron_update`), against the WMM field
    strength and dip when the location is known (else the current calibration's)."""
    if current is None:
        raise CalibrationError("missing_reference", "the hard-iron model updates a current calibration; none given")
    dip_deg = earth.dip_deg if earth is not None else current.dip_deg
    updated = fit_hard_iron_update(
        BufferData(t, mag, grav, np.ones(len(t), dtype=bool)),
        current,
        field_strength=earth.field_strength_ut if earth is not None else None,
        dip_rad=None if dip_deg is None else float(np.radians(dip_deg)),
    )
    assert isinstance(updated, Calibration)  # fit_hard_iron_update returns the incumbent's own type
    return dataclasses.replace(
        updated,
        coverage=coverage(updated.apply(mag)),
        reason="hard-iron update of the current calibration (soft iron and alignment kept)",
    )


def _fit_earth_frame(
    mag: FloatArray, earth: EarthField | None, att: Attitude | None, ekf: Attitude | None, warnings: list[str]
) -> Calibration:
    """The earth-frame field-vector fit against WMM with the attitude ``att`` (a reference, else the EKF's)."""
    if earth is None:
        raise CalibrationError("missing_reference", "the earth model needs the vehicle's [location] for WMM")
    if att is None:
        raise CalibrationError(
            "missing_reference", "the earth model needs a logged attitude with heading (/heading or /truth/pose)"
        )
    if att is ekf:
        warnings.append(
            "earth fit against the logged EKF attitude: its heading comes from the magnetometer, so the yaw "
            "misalignment is not observable (kept as the EKF saw it)"
        )
    expected = body_field(att.roll_deg, att.pitch_deg, att.true_heading_deg, earth.ned_ut(magnetic=False))
    cal = fit_earth(mag, expected, field_strength=earth.field_strength_ut, dip_deg=earth.dip_deg)
    return dataclasses.replace(
        cal, reason=f"earth requested: field-vector fit against WMM with the {att.source} attitude"
    )


def _change(
    cal: Calibration, current: Calibration | None, h_new: FloatArray, h_old: FloatArray, warnings: list[str]
) -> dict[str, Any]:
    """How the new calibration differs from ``current`` (hard iron, matrix, heading), with a warning on a big move."""
    if current is None:
        return {}
    db = cal.hard_iron - current.hard_iron
    change: dict[str, Any] = {
        "hard_iron_delta_ut": db.tolist(),
        "hard_iron_delta_rel": float(np.linalg.norm(db) / cal.field_strength),
        "matrix_delta_max": float(np.abs(cal.matrix / cal.field_strength - current.matrix / current.field_strength)
                                  .max() * cal.field_strength),
        "heading_change": _stats(wrap_180(h_new - h_old)),
    }  # fmt: skip
    if change["hard_iron_delta_rel"] > 0.2:
        warnings.append(
            f"hard iron moved by {change['hard_iron_delta_rel']:.0%} of H: check the drive for magnetic "
            "disturbances (parked next to steel, a new load) before using it"
        )
    return change


def write_calibration(calibration: Calibration, path: Path) -> Path | None:
    """Replace ``path`` atomically with ``calibration``, keeping the old file as ``<stem>.<UTC time>.toml`` beside
    it (never overwriting anything; the same versioning as online recalibration). Returns the backup path (None
    when there was no old file)."""
    try:
        return persist_calibration(calibration, path)
    except OSError as err:
        raise ConfigError(f"cannot replace the calibration {path} (old one kept): {err}") from err


# ------------------------------------------------------------------------------------------------ GNSS yaw
def _course(drive: DriveData, config: VehicleConfig, gyr: FloatArray) -> GnssCourse | None:
    """The drive's fixes judged as heading references (yaw rate from the gyro at each fix), or None without."""
    if drive.gnss is None or not len(drive.gnss):
        return None
    k = np.clip(np.searchsorted(drive.t, drive.gnss.t), 0, len(drive.t) - 1)
    return course_references(drive.gnss, gyr[k, 2], config.gnss)


def _gnss_heading(
    drive: DriveData,
    config: VehicleConfig,
    gyr: FloatArray,
    earth: EarthField | None,
    current: Calibration | None,
    warnings: list[str],
) -> tuple[Attitude, GnssHeading] | None:
    """The EKF's roll and pitch with a true heading from the gyro anchored to GNSS course, or None (no GNSS,
    no location, or too few straight stretches: said in a warning)."""
    course = _course(drive, config, gyr)
    if course is None or earth is None:
        return None
    att = drive.attitude if drive.attitude is not None and _has(drive.attitude) else None
    if att is None:
        att = ekf_attitude(drive, config, current)
    anchored = gnss_heading(drive.t, gyr, att.roll_deg, att.pitch_deg, course)
    if anchored is None or anchored.covered.sum() < 100:
        warnings.append(
            f"GNSS course: {int(course.valid.sum())} usable fixes in fewer than two straight stretches: not enough "
            "to anchor the heading (drive straight at ≥ 3 m/s between the turns)"
        )
        return None
    return att, anchored


def _fit_gnss(
    mag: FloatArray, earth: EarthField | None, anchored: tuple[Attitude, GnssHeading], warnings: list[str]
) -> tuple[Calibration, str, str]:
    """The earth-frame fit against the GNSS-anchored heading (the samples it covers)."""
    if earth is None:  # pragma: no cover - _gnss_heading returns None without a location
        raise CalibrationError("missing_reference", "the earth model needs the vehicle's [location] for WMM")
    att, heading = anchored
    use = heading.covered
    expected = body_field(att.roll_deg[use], att.pitch_deg[use], heading.heading_deg[use], earth.ned_ut(magnetic=False))
    cal = fit_earth(mag[use], expected, field_strength=earth.field_strength_ut, dip_deg=earth.dip_deg)
    why = (
        f"auto: GNSS course in the log → earth-frame field-vector fit against WMM with the {att.source} roll and "
        f"pitch and a heading from the gyro anchored to the course ({heading.stretches} straight stretches, anchor "
        f"RMS {heading.anchor_rms_deg:.2f}°): hard iron incl. z, soft iron and the full rotation, yaw included"
    )
    if not use.all():
        warnings.append(f"{int((~use).sum())} samples before the first / after the last straight stretch left out")
    return dataclasses.replace(cal, reason=why), "earth", why


def _yaw_reference(chosen: str, reference: Attitude | None) -> str:
    if chosen == "earth" and reference is not None:
        return f"{reference.source} (a reference attitude: simulation truth or an external INS)"
    return "none: no GNSS course — the calibration's rotation about the vertical is a frame convention (unobservable)"


def _mounting(
    drive: DriveData, config: VehicleConfig, gyr: FloatArray, acc: FloatArray, fit: bool
) -> tuple[MountingFit | None, str]:
    """The mounting yaw from the accelerations against GNSS speed (None and why when it cannot be had)."""
    if drive.gnss is None or not len(drive.gnss):
        note = "unobservable: no GNSS course and speed in the log (the mounting yaw needs them)"
    else:
        # Gravity from the gyro-aided estimate, not the EKF: an EKF that removes the turn and brake accelerations
        # along the wrongly mounted axes tilts with them, and that tilt would pull the estimate back towards zero.
        down = estimate_gravity(drive.t, gyr, acc).down
        roll = np.degrees(np.arctan2(down[:, 1], down[:, 2]))
        pitch = np.degrees(np.arctan2(-down[:, 0], np.hypot(down[:, 1], down[:, 2])))
        est = mounting_yaw(drive.t, gyr, acc, roll, pitch, drive.gnss)
        if est is not None:
            r_new = rotation_z(est.change_rad) @ np.asarray(config.mounting.rotation, dtype=float)
            fitted = MountingFit(
                yaw_deg=euler_deg_zyx(r_new)[2],
                change_deg=math.degrees(est.change_rad),
                sigma_deg=math.degrees(est.sigma_rad),
                windows=est.windows,
                rotation=r_new,
                applied=fit,
            )
            return fitted, ""
        note = "unobservable: too few manoeuvres at speed with GNSS (brake, accelerate and turn both ways)"
    if fit:
        raise CalibrationError("missing_reference", f"cannot fit the mounting yaw: {note}")
    return None, note


def _course_offsets(
    drive: DriveData,
    config: VehicleConfig,
    current: Calibration | None,
    new: Calibration,
    mounting: MountingFit | None,
    mag: FloatArray,
    gyr: FloatArray,
    earth: EarthField | None,
) -> dict[str, float]:
    """Course − tilt heading (deg, robust mean ± σ) at the usable fixes, with the current and the new calibration."""
    course = _course(drive, config, gyr)
    att = drive.attitude if _has(drive.attitude) else None
    if course is None or att is None or not course.valid.any():
        return {}
    k = np.clip(np.searchsorted(drive.t, course.t[course.valid]), 0, len(drive.t) - 1)
    roll, pitch = np.radians(att.roll_deg[k]), np.radians(att.pitch_deg[k])
    fixed = config.location.declination_deg
    decl = math.radians(fixed if fixed is not None else (earth.declination_deg if earth is not None else 0.0))
    out: dict[str, float] = {"fixes": float(k.size)}
    new_mag = (
        mag[k] if mounting is None or not mounting.applied else mag[k] @ rotation_z(math.radians(mounting.change_deg)).T
    )
    for name, cal, m in (("current", current, mag[k]), ("new", new, new_mag)):
        if cal is None:
            continue
        heading = np.radians(_heading(cal, m, roll, pitch)) + decl
        off = heading_offset(course.t[course.valid], course.course_rad[course.valid] - heading)
        out[f"{name}_deg"] = math.degrees(off.offset_rad)
        out[f"{name}_sigma_deg"] = math.degrees(off.sigma_rad)
    return out


def _choose_fit(
    drive: DriveData,
    config: VehicleConfig,
    current: Calibration | None,
    gyr: FloatArray,
    mag: FloatArray,
    grav: FloatArray,
    model: str,
    earth: EarthField | None,
    reference: Attitude | None,
    settings: FitSettings,
    warnings: list[str],
) -> tuple[Calibration, str, str, str]:
    """The fit of ``model``: ``(calibration, model chosen, why, where its yaw came from)`` — GNSS course when the
    log has it (``auto``/``earth``), else :func:`_fit` (or the hard-iron refit)."""
    if model == "hard-iron":
        cal = _fit_hard_iron(drive.t, mag, grav, current, earth)
        return cal, model, cal.reason, "the current calibration's (only the hard iron is refitted)"
    anchored = _gnss_heading(drive, config, gyr, earth, current, warnings) if model in ("auto", "earth") else None
    if anchored is not None:
        cal, chosen, why = _fit_gnss(mag, earth, anchored, warnings)
        return cal, chosen, why, f"GNSS course ({anchored[1].stretches} straight stretches, {anchored[1].fixes} fixes)"
    cal, chosen, why = _fit(drive, mag, grav, model, earth, reference, settings, warnings)
    return cal, chosen, why, _yaw_reference(chosen, reference)
