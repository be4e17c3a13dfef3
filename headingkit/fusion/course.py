"""The GNSS course over ground as a measurement of the true heading (``FusionSettings.gnss_course``).

A ground vehicle that drives straight without slipping moves where it points, so a course over ground that
:func:`headingkit.gnss.course_references` passed (speed, steadiness, σ from speed) measures the *true* heading of
the body's forward axis. The EKF's attitude is magnetic, so with ``D`` the declination

    z = course − D ≈ ψ(q_k) + h δθ_k,   h = [−f_z f_x / (f_x² + f_y²), −f_z f_y / (f_x² + f_y²), 1]

with ``f = R(q_k) e_x`` the forward axis in NED and ``q_k`` the attitude at the IMU sample the fix belongs to (the
first sample at or after its time), ``q_k = Exp(−G_k b̂) ⊗ q_s ⊗ P_k`` as for the per-sample outputs. The update
happens at the end of that sample's block, where ``δθ_k = δθ_end + (G_end − G_k) δb``, so

    H = [h | h (G_end − G_k) | 0, 0 | 0],   y = wrap_pi(z − ψ(q_k)) − H x,   R = σ²

(``x`` the error the block's earlier updates already estimated). Unlike the magnetometer, the course sees the
true heading and not ``heading + β``: its correlation with ``β`` in ``P`` teaches the filter the local field
direction while GNSS is there, and holds the heading while the field is disturbed. The gain leaves roll, pitch and
the accelerometer bias untouched (as for the magnetometer). A fix is evaluated only while the bias-corrected block
mean yaw rate is below ``[gnss] max_yaw_rate_dps`` (in turns the body slips and the receiver's course lags); a χ²
gate refuses outliers, and usable courses refused for ``gnss_max_rejection_s`` re-acquire the heading.

Fixes are queued in the filter state (:class:`CourseQueue`) and attached to their sample when it is processed,
so the numbers do not depend on how the samples (and the fixes with them) are split into calls, provided every fix
is passed no later than the call holding its sample. A fix passed later is attached to the first sample of the
call it comes with, and dropped when that sample is more than ``max_gap_s`` after it. Fixes not newer than the
newest one already passed are ignored (a repeat: a block's fixes may be passed again, a run may continue with all
fixes of the recording).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from headingkit.conventions import FloatArray, quat_from_rotvec, quat_multiply, unit_quat_to_matrix
from headingkit.fusion import ekf
from headingkit.fusion import preintegration as pi
from headingkit.fusion.ekf import ErrorStateEKF
from headingkit.gnss import GnssCourse

if TYPE_CHECKING:
    from headingkit.fusion.update import NavState, Propagation


@dataclass(frozen=True, slots=True)
class CourseFix:
    """One usable course attached to the IMU sample it belongs to.

    Attributes:
        t: fix time, s. course_rad: the course turned magnetic (true − declination), rad. sigma_rad: its 1σ, rad.
        prefix: (4,) the block's gyro prefix ``P_k`` at the sample. a_mat: (9,) ``A_k = ∑ R(P_j) dt_j`` up to it, s.
    """

    t: float
    course_rad: float
    sigma_rad: float
    prefix: FloatArray
    a_mat: FloatArray


@dataclass(slots=True)
class CourseQueue:
    """Usable courses (magnetic) waiting for their sample, and those attached to a sample of the open block."""

    t: FloatArray = field(default_factory=lambda: np.zeros(0))
    course_rad: FloatArray = field(default_factory=lambda: np.zeros(0))
    sigma_rad: FloatArray = field(default_factory=lambda: np.zeros(0))
    attached: list[CourseFix] = field(default_factory=list)
    newest: float = -math.inf  # time of the newest fix ever passed, s

    def copy(self) -> CourseQueue:
        """An independent copy (the attached fixes are immutable and shared)."""
        return CourseQueue(
            self.t.copy(), self.course_rad.copy(), self.sigma_rad.copy(), list(self.attached), self.newest
        )

    def add(self, course: GnssCourse, declination_rad: float) -> None:
        """Queue the valid fixes of ``course`` newer than any passed before (true courses; turned magnetic here);
        the others are ignored."""
        new = np.isfinite(course.t) & (course.t > self.newest)
        if new.any():
            self.newest = float(np.max(course.t[new]))
        keep = new & course.valid & np.isfinite(course.course_rad) & np.isfinite(course.sigma_rad)
        if not keep.any():
            return
        t = np.concatenate([self.t, course.t[keep]])
        order = np.argsort(t, kind="stable")
        self.t = t[order]
        self.course_rad = np.concatenate([self.course_rad, course.course_rad[keep] - declination_rad])[order]
        self.sigma_rad = np.concatenate([self.sigma_rad, course.sigma_rad[keep]])[order]

    def attach(self, t_run: FloatArray, pre: pi.Preintegrated, max_age_s: float) -> list[list[CourseFix]]:
        """The fixes of each block this call completes (``pre``'s rows but the last), in time order.

        ``t_run`` (n,) is the running maximum of the call's sample times (s). A waiting fix belongs to the first
        sample with ``t_run ≥ t``; one that is still in the open block stays attached for the next call, one more
        than ``max_age_s`` before its sample is dropped, one without a sample yet keeps waiting.
        """
        n_rows = pre.row_sums.shape[0]
        rows: list[list[CourseFix]] = [[] for _ in range(n_rows - 1)]
        still_open = self.attached if n_rows == 1 else []
        if n_rows > 1:
            rows[0].extend(self.attached)
        k = np.searchsorted(t_run, self.t, side="left")
        found = k < t_run.shape[0]
        for j in np.flatnonzero(found).tolist():
            kj = int(k[j])
            if t_run[kj] - self.t[j] > max_age_s:
                continue
            fix = CourseFix(float(self.t[j]), float(self.course_rad[j]), float(self.sigma_rad[j]),
                            pre.prefix[kj].copy(), pre.cumsum[kj, pi.A_MAT].copy())  # fmt: skip
            row = int(pre.row[kj])
            (rows[row] if row < n_rows - 1 else still_open).append(fix)
        self.t, self.course_rad, self.sigma_rad = self.t[~found], self.course_rad[~found], self.sigma_rad[~found]
        self.attached = still_open
        for block in rows:
            block.sort(key=lambda f: f.t)
        return rows


@dataclass(slots=True)
class CourseMemory:
    """What the course update remembers between blocks."""

    refused_since: float = math.nan  # time of the first usable course of the current run of refusals, s
    refused_last: float = math.nan  # time of its latest refusal, s

    def copy(self) -> CourseMemory:
        return CourseMemory(self.refused_since, self.refused_last)


@dataclass(frozen=True, slots=True)
class CourseGate:
    """The course update's settings, in radians: χ² gate, refusal time before re-acquisition (s), yaw rate (rad/s)."""

    chi2: float
    max_rejection_s: float
    max_yaw_rate: float


@dataclass(frozen=True, slots=True)
class CourseOutcome:
    """What the course update did in one block: the last evaluated fix's innovation (rad, NaN if none was
    evaluated) and whether any fix was applied."""

    innovation: float = math.nan
    used: bool = False


def course_update(
    kf: ErrorStateEKF,
    nav: NavState,
    prop: Propagation,
    fixes: list[CourseFix],
    mem: CourseMemory,
    gate: CourseGate,
) -> CourseOutcome:
    """Apply the block's course fixes one after another (module docstring); ``kf.x``/``kf.P`` updated in place."""
    if not fixes:
        return CourseOutcome()
    n_g = float(prop.sums[pi.GYR_N])
    if n_g > 0.0:
        yaw_rate = float(prop.sums[pi.GYR][2]) / n_g - float(nav.gyro_bias[2])
        if abs(yaw_rate) > gate.max_yaw_rate:
            return CourseOutcome()  # turning: the body slips and the receiver's course lags
    innovation, used = math.nan, False
    for fix in fixes:
        h, predicted = course_model(prop, nav, fix)
        y = math.remainder(fix.course_rad - predicted - float(h @ kf.x), 2.0 * math.pi)
        variance = fix.sigma_rad * fix.sigma_rad
        s = float(kf.innovation_covariance(h[None, :], np.array([[variance]]))[0, 0])
        innovation = y
        if y * y > gate.chi2 * s:
            # a run of refusals: no fix used in between, none more than max_rejection_s after the previous one
            if math.isnan(mem.refused_since) or fix.t - mem.refused_last > gate.max_rejection_s:
                mem.refused_since = fix.t
            mem.refused_last = fix.t
            if fix.t - mem.refused_since < gate.max_rejection_s:
                continue
            kf.inflate(2, y * y)  # refused for long: the heading is the suspect, re-acquire it from the course
        mem.refused_since = mem.refused_last = math.nan
        kf.update_constrained(np.array([y]), h[None, :], np.array([[variance]]), ekf.FREEZE_TILT)
        used = True
    return CourseOutcome(innovation, used)


def course_model(prop: Propagation, nav: NavState, fix: CourseFix) -> tuple[FloatArray, float]:
    """``(H (DIM_X,), ψ(q_k))`` of a fix: the measurement row against the block-end error state and the predicted
    magnetic heading (rad) at the fix's sample (module docstring)."""
    g_k = prop.rotation @ fix.a_mat.reshape(3, 3)
    q_k = quat_multiply(quat_from_rotvec(-(g_k @ nav.gyro_bias)), quat_multiply(nav.quat, fix.prefix))
    forward = unit_quat_to_matrix(q_k / np.linalg.norm(q_k))[:, 0]
    fx, fy, fz = float(forward[0]), float(forward[1]), float(forward[2])
    horizontal2 = max(fx * fx + fy * fy, 1e-12)
    h_att = np.array([-fz * fx / horizontal2, -fz * fy / horizontal2, 1.0])
    h = np.zeros(ekf.DIM_X)
    h[ekf.ATTITUDE] = h_att
    h[ekf.GYRO_BIAS] = h_att @ (prop.g_mat - g_k)
    return h, math.atan2(fy, fx)
