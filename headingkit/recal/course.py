"""GNSS course references for the online recalibration: a candidate must agree with the course where there is one.

At every GNSS fix whose course is a heading reference (:func:`headingkit.gnss.course_references`), the
recalibrator keeps the raw field, the EKF attitude and the course (turned magnetic with the declination). A
calibration's *course offset* on those references is the robust mean of ``course − ψ_cal`` (``ψ_cal`` the
tilt-compensated heading of the calibrated field at the EKF's roll and pitch).

A vehicle has an offset of its own even with a perfect calibration: a mounting yaw error, an antenna off the
centre line. So the offset of a candidate is compared with the *baseline*: the incumbent's offset on the references
collected while it was trusted (state ``ok``, nothing forced) up to the start of the detector's window before the
trigger, frozen when the drift triggers. The candidate is
judged on the references collected since the trigger (the field changed then). Without a baseline (no trusted
references yet) the candidate's offset itself is judged.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from headingkit.calibration.sampling import tilt_heading_deg
from headingkit.conventions import FloatArray, quat_to_euler
from headingkit.gnss import (
    GnssCourse,
    GnssFixes,
    GnssSettings,
    HeadingOffset,
    course_references,
    course_sigma_rad,
    heading_offset,
)
from headingkit.recal.residual import CalibrationLike

if TYPE_CHECKING:
    from headingkit.fusion.result import HeadingResult
    from headingkit.recal.recalibrator import Recalibrator

__all__ = ["CourseBook", "CourseCheck", "CourseFeed", "CourseReference", "calibration_heading_rad"]


@dataclass(frozen=True, slots=True)
class CourseReference:
    """One GNSS fix usable as a heading reference, with what the EKF and the magnetometer said then.

    Attributes:
        t: time, s. mag: (3,) raw field, body frame, µT. quat_nb: (4,) EKF attitude (magnetic NED).
        course_rad: course over ground turned magnetic (``true − declination``), rad. sigma_rad: its 1σ, rad.
    """

    t: float
    mag: FloatArray
    quat_nb: FloatArray
    course_rad: float
    sigma_rad: float


def calibration_heading_rad(calibration: CalibrationLike, mag: FloatArray, quat_nb: FloatArray) -> FloatArray:
    """Tilt-compensated magnetic heading (rad) of ``calibration.apply(mag)`` at the roll and pitch of ``quat_nb``."""
    roll, pitch, _ = quat_to_euler(np.asarray(quat_nb, dtype=float).reshape(-1, 4))
    field = np.asarray(calibration.apply(np.asarray(mag, dtype=float).reshape(-1, 3)), dtype=float).reshape(-1, 3)
    return np.radians(tilt_heading_deg(field, roll, pitch))


def _offset(calibration: CalibrationLike, refs: list[CourseReference]) -> HeadingOffset:
    mag = np.array([r.mag for r in refs])
    quat = np.array([r.quat_nb for r in refs])
    course = np.array([r.course_rad for r in refs])
    t = np.array([r.t for r in refs])
    return heading_offset(t, course - calibration_heading_rad(calibration, mag, quat))


@dataclass(frozen=True, slots=True)
class CourseCheck:
    """What the course gate needs: the references since the trigger and the incumbent's baseline offset.

    Attributes:
        references: course references collected since the drift triggered.
        baseline: the incumbent's course offset while trusted (None: no trusted references).
    """

    references: tuple[CourseReference, ...]
    baseline: HeadingOffset | None

    def judge(self, candidate: CalibrationLike, max_offset_deg: float, min_refs: int) -> tuple[bool, dict[str, float]]:
        """``(passes, metrics)``: the candidate's offset relative to the baseline is within ``max_offset_deg`` (or
        not significantly beyond it: 3σ of the two offsets' standard errors); passes when there are fewer than
        ``min_refs`` references (no GNSS, nothing to judge)."""
        metrics: dict[str, float] = {"course_refs": float(len(self.references))}
        if len(self.references) < min_refs:
            return True, metrics
        cand = _offset(candidate, list(self.references))
        base = self.baseline
        rel = cand.offset_rad - (base.offset_rad if base is not None else 0.0)
        rel = math.remainder(rel, 2.0 * math.pi)
        sigma = math.hypot(cand.sigma_rad, base.sigma_rad if base is not None else 0.0)
        metrics["course_offset_deg"] = math.degrees(rel)
        metrics["course_offset_sigma_deg"] = math.degrees(sigma)
        if base is not None:
            metrics["course_baseline_deg"] = math.degrees(base.offset_rad)
        excess = abs(rel) - math.radians(max_offset_deg)
        return not (excess > 0.0 and excess > 3.0 * sigma), metrics


class CourseBook:
    """The course references the recalibrator keeps (see the module docstring).

    Args:
        capacity: references kept per list (the newest), e.g. 2000 = 400 s of straight driving at 5 Hz.
        min_refs: references needed for a baseline.
    """

    def __init__(self, capacity: int = 2000, min_refs: int = 20) -> None:
        self.trusted: deque[CourseReference] = deque(maxlen=capacity)
        self.since_trigger: deque[CourseReference] = deque(maxlen=capacity)
        self.baseline: HeadingOffset | None = None
        self.min_refs = min_refs
        self.added = 0

    def add(self, ref: CourseReference, *, trusted: bool, collecting: bool) -> None:
        """Keep ``ref``: as a trusted one (the incumbent is trusted now), or as one since the trigger."""
        self.added += 1
        if trusted:
            self.trusted.append(ref)
        elif collecting:
            self.since_trigger.append(ref)

    def trigger(self, incumbent: CalibrationLike, t: float, guard_s: float) -> None:
        """The drift triggered at ``t`` (s): freeze the incumbent's baseline, start collecting references anew.

        The drift began before it was detected: references of the last ``guard_s`` (the detector's window and
        persistence) may already see the changed field and are left out of the baseline.
        """
        refs = [r for r in self.trusted if r.t <= t - guard_s]
        self.baseline = _offset(incumbent, refs) if len(refs) >= self.min_refs else None
        self.since_trigger.clear()

    def new_incumbent(self) -> None:
        """A calibration was swapped in (accepted or rolled back): the trusted references belong to the old one."""
        self.trusted.clear()
        self.since_trigger.clear()
        self.baseline = None

    def check(self) -> CourseCheck:
        """The references and baseline for the course gate."""
        return CourseCheck(tuple(self.since_trigger), self.baseline)


class CourseFeed:
    """The GNSS fixes of one block, handed to the recalibrator at their samples as the live loop would.

    Each fix belongs to the first IMU sample at or after its time (``k``); the speed, steadiness and σ tests of
    :func:`headingkit.gnss.course_references` are done up front, the yaw-rate test at ``k`` with the gyro bias the
    EKF has then. :meth:`feed_until` hands the usable ones over (course turned magnetic), :meth:`result` gives every
    fix's verdict for the recording.

    Args:
        fixes: the block's fixes (true courses), every one at or before the block's last sample.
        t: (N,) the block's sample times, s. gyr_z: (N,) body yaw rate (gyro z, body FRD), rad/s.
        settings: the vehicle's :class:`GnssSettings`. declination_rad: true − magnetic north, rad.
        previous: ``(t, course_rad)`` of the fix before the block (the steadiness test continues), or None.
    """

    def __init__(
        self,
        fixes: GnssFixes,
        t: FloatArray,
        gyr_z: FloatArray,
        settings: GnssSettings,
        declination_rad: float,
        previous: tuple[float, float] | None,
    ) -> None:
        n = len(fixes)
        self.fixes = fixes
        self.sample = np.minimum(np.searchsorted(t, fixes.t, side="left"), max(t.shape[0] - 1, 0))
        self.first = course_references(fixes, np.full(n, np.nan), settings, previous=previous)
        self.sigma = course_sigma_rad(fixes.speed_mps, settings)
        self.yaw = np.full(n, np.nan)
        self.gyr_z = gyr_z
        self.max_yaw = math.radians(settings.max_yaw_rate_dps)
        self.declination_rad = declination_rad
        self.done = 0
        self.next_sample = int(self.sample[0]) if n else 1 << 62

    def feed_until(self, k_last: int, recal: Recalibrator, res: HeadingResult, i0: int, mag: FloatArray) -> None:
        """Hand over every fix of samples ≤ ``k_last``; ``res`` holds the filter output from sample ``i0`` on."""
        n = len(self.fixes)
        while self.done < n and self.sample[self.done] <= k_last:
            j = self.done
            k = int(self.sample[j])
            bias = float(res.gyro_bias[k - i0, 2])
            yaw = float(self.gyr_z[k]) - (bias if math.isfinite(bias) else 0.0)
            self.yaw[j] = yaw
            if self.first.valid[j] and not abs(yaw) > self.max_yaw:
                course = float(self.fixes.course_rad[j]) - self.declination_rad
                ref = CourseReference(float(self.fixes.t[j]), mag[k].copy(), res.quat[k - i0].copy(), course,
                                      float(self.sigma[j]))  # fmt: skip
                recal.add_course_reference(ref)
            self.done += 1
        self.next_sample = int(self.sample[self.done]) if self.done < n else 1 << 62

    def result(self) -> GnssCourse:
        """Every fix of the block with its σ and verdict (all tests, the yaw rate included)."""
        valid = self.first.valid & ~(np.abs(self.yaw) > self.max_yaw)
        f = self.fixes
        return GnssCourse(f.t, f.course_rad, f.speed_mps, np.where(valid, self.sigma, np.inf), valid)
