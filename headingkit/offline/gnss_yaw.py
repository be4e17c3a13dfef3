"""Yaw from GNSS course for offline recalibration: a heading reference for the earth-frame fit, and the mounting yaw.

A yaw-only drive cannot show the magnetometer's rotation about the vertical, nor the IMU's mounting yaw: both turn
every heading by a constant. GNSS course over ground at speed is the vehicle's true heading (see
:mod:`headingkit.gnss`), and it separates the two:

**Heading reference.** The gyro's rate about the vertical, ``ψ̇ = (q sin φ + r cos φ) / cos θ`` (body rates
``p, q, r``, roll ``φ`` and pitch ``θ``), integrated over the drive, follows every turn but drifts with the gyro
bias. At each straight stretch of usable course (fixes less than 2 s apart) the offset ``course − ∫ψ̇`` is measured
(median over the stretch); between stretches it is interpolated linearly, which removes a constant (or slowly
changing) bias exactly. The result is a true heading at every sample between the first and the last stretch,
independent of the magnetometer — what the earth-frame field-vector fit (:mod:`headingkit.offline.earth`) needs to
determine the full soft-iron rotation, yaw included. The IMU's mounting yaw error goes into that rotation too (the
magnetometer is then calibrated into the *vehicle's* axes).

**Mounting yaw.** The vehicle accelerates along its own axes: forward ``dv/dt`` (from the speed over ground) and
sideways ``v ψ̇`` (centripetal, to the right when turning right). The accelerometer's horizontal dynamic specific
force (gravity removed with the attitude's roll and pitch) shows the same vector in the IMU's body axes, turned by
the mounting yaw error ``ε``. Per window of :data:`WINDOW_S` the two are averaged; the linear least-squares fit
``f_imu = R(−ε) f_vehicle + b`` (``b`` absorbs the accelerometer bias and a constant tilt error) gives ``ε`` and its
standard error. Braking, accelerating and turning both ways excite it; a drive at constant speed straight ahead
does not (the σ says so).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from headingkit.calibration import Calibration
from headingkit.conventions import (
    STANDARD_GRAVITY,
    FloatArray,
    quat_from_euler,
    quat_to_matrix,
    rotation_z,
    wrap_pi,
)
from headingkit.gnss import GnssCourse, GnssFixes
from headingkit.offline.earth import split_rotation

__all__ = [
    "GnssHeading",
    "MountingYaw",
    "euler_deg_zyx",
    "gnss_heading",
    "in_turned_body",
    "mounting_yaw",
    "vertical_rate",
]

STRETCH_GAP_S = 2.0
"""Usable fixes further apart than this start a new straight stretch, s."""
MIN_STRETCH_FIXES = 5
"""Fixes a stretch needs to anchor the heading."""
WINDOW_S = 1.0
"""Averaging window of the mounting-yaw fit, s (long enough to average the speed noise, short against manoeuvres)."""
MIN_WINDOWS = 30
"""Windows the mounting-yaw fit needs."""


def vertical_rate(gyr: FloatArray, roll_deg: FloatArray, pitch_deg: FloatArray) -> FloatArray:
    """Rate of heading change ``ψ̇ = (q sin φ + r cos φ) / cos θ`` (rad/s, clockwise positive) of body rates (N, 3)."""
    phi, theta = np.radians(roll_deg), np.radians(pitch_deg)
    rate = (gyr[:, 1] * np.sin(phi) + gyr[:, 2] * np.cos(phi)) / np.cos(theta)
    return np.where(np.isfinite(rate), rate, 0.0)


@dataclass(frozen=True, slots=True)
class GnssHeading:
    """A true heading from the gyro anchored to GNSS course (see the module docstring).

    Attributes:
        heading_deg: (N,) true heading, deg in [0, 360) (NaN outside the anchored span).
        covered: (N,) between the first and the last anchoring stretch (the heading is trustworthy there).
        stretches: straight stretches that anchored it. fixes: usable fixes in them.
        anchor_rms_deg: RMS of the stretch offsets about the interpolated line, deg (how well the gyro held).
    """

    heading_deg: FloatArray
    covered: np.ndarray
    stretches: int
    fixes: int
    anchor_rms_deg: float


def _stretches(t: FloatArray) -> list[np.ndarray]:
    """Index groups of consecutive fixes no more than :data:`STRETCH_GAP_S` apart."""
    if t.size == 0:
        return []
    cuts = np.flatnonzero(np.diff(t) > STRETCH_GAP_S) + 1
    return [g for g in np.split(np.arange(t.size), cuts) if g.size >= MIN_STRETCH_FIXES]


def gnss_heading(
    t: FloatArray, gyr: FloatArray, roll_deg: FloatArray, pitch_deg: FloatArray, course: GnssCourse
) -> GnssHeading | None:
    """The gyro-integrated heading anchored to the usable GNSS courses; None with fewer than two stretches.

    Args:
        t: (N,) sample times, s. gyr: (N, 3) body rates, rad/s. roll_deg, pitch_deg: (N,) attitude, deg.
        course: the fixes judged as heading references (:func:`headingkit.gnss.course_references`).
    """
    use = course.usable()
    dt = np.diff(t, prepend=t[0])
    dt = np.where((dt > 0.0) & (dt < 1.0), dt, 0.0)
    integrated = np.cumsum(vertical_rate(gyr, roll_deg, pitch_deg) * dt)  # rad, unwrapped
    at_fix = np.interp(use.t, t, integrated)
    offset = wrap_pi(use.course_rad - at_fix)
    groups = _stretches(use.t)
    if len(groups) < 2:
        return None
    anchor_t = np.array([float(np.median(use.t[g])) for g in groups])
    # median on the circle of each stretch's offsets, then unwrapped along the drive
    anchor = np.array([_circular_median(offset[g]) for g in groups])
    anchor = np.unwrap(anchor)
    line = np.interp(t, anchor_t, anchor)
    heading = np.degrees(integrated + line) % 360.0
    first = use.t[groups[0][0]]
    last = use.t[groups[-1][-1]]
    covered = (t >= first) & (t <= last)
    fit = np.interp(anchor_t, anchor_t, anchor)  # the line passes through every anchor: residual from neighbours
    resid = _leave_one_out(anchor_t, anchor) if len(groups) >= 3 else fit - anchor
    return GnssHeading(
        heading_deg=np.where(covered, heading, np.nan),
        covered=covered,
        stretches=len(groups),
        fixes=int(sum(g.size for g in groups)),
        anchor_rms_deg=float(np.degrees(np.sqrt(np.mean(resid**2)))),
    )


def _circular_median(angles: FloatArray) -> float:
    centre = math.atan2(float(np.mean(np.sin(angles))), float(np.mean(np.cos(angles))))
    return float(wrap_pi(centre + float(np.median(wrap_pi(angles - centre)))))


def _leave_one_out(x: FloatArray, y: FloatArray) -> FloatArray:
    """Residual of each inner anchor against the line through its two neighbours (the gyro's drift check)."""
    inner = np.arange(1, x.size - 1)
    predicted = y[inner - 1] + (y[inner + 1] - y[inner - 1]) * (x[inner] - x[inner - 1]) / (x[inner + 1] - x[inner - 1])
    return y[inner] - predicted


@dataclass(frozen=True, slots=True)
class MountingYaw:
    """The IMU's mounting yaw error from accelerations (see the module docstring).

    Attributes:
        change_rad: ``ε``, the yaw by which the configured mounting must be turned (body z, clockwise seen from
            above) to match the vehicle's axes, rad.
        sigma_rad: its standard error, rad.
        windows: averaging windows used. excitation_mps2: RMS of the vehicle's horizontal acceleration over them.
        residual_mps2: RMS residual of the fit per axis, m/s².
    """

    change_rad: float
    sigma_rad: float
    windows: int
    excitation_mps2: float
    residual_mps2: float


def _window_means(t: FloatArray, columns: FloatArray, width_s: float) -> tuple[FloatArray, np.ndarray]:
    """Means of ``columns`` (N, k) over consecutive windows of ``width_s``, and the samples in each window."""
    w = np.floor((t - t[0]) / width_s).astype(np.int64)
    counts = np.bincount(w)
    sums = np.stack([np.bincount(w, weights=columns[:, j], minlength=counts.size) for j in range(columns.shape[1])], 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return sums / counts[:, None], counts


def mounting_yaw(
    t: FloatArray,
    gyr: FloatArray,
    acc: FloatArray,
    roll_deg: FloatArray,
    pitch_deg: FloatArray,
    fixes: GnssFixes,
    *,
    min_speed_mps: float = 2.0,
) -> MountingYaw | None:
    """The mounting yaw error from the accelerometer against GNSS speed and the gyro's turn rate.

    Args:
        t: (N,) sample times, s. gyr, acc: (N, 3) body rates (rad/s) and specific force (m/s²) in the configured
            body frame. roll_deg, pitch_deg: (N,) attitude, deg (gravity is removed with it).
        fixes: GNSS fixes (speed over ground).
        min_speed_mps: windows slower than this are left out (the speed is poorly known near standstill).

    Returns:
        The estimate, or None with fewer than :data:`MIN_WINDOWS` usable windows.
    """
    ok = np.isfinite(fixes.speed_mps) & np.isfinite(fixes.t)
    if ok.sum() < 4:
        return None
    ft, fv = fixes.t[ok], fixes.speed_mps[ok]
    inside = (t >= ft[0]) & (t <= ft[-1]) & np.all(np.isfinite(acc), axis=1) & np.all(np.isfinite(gyr), axis=1)
    if inside.sum() < 10:
        return None
    ts, accs, gyrs = t[inside], acc[inside], gyr[inside]
    r_nb = quat_to_matrix(
        quat_from_euler(np.radians(roll_deg[inside]), np.radians(pitch_deg[inside]), np.zeros(inside.sum()))
    )
    gravity = np.einsum("nji,j->ni", r_nb, np.array([0.0, 0.0, -STANDARD_GRAVITY]))  # specific force of gravity
    dynamic = accs - gravity
    speed = np.interp(ts, ft, fv)
    turn = vertical_rate(gyrs, roll_deg[inside], pitch_deg[inside])
    means, counts = _window_means(ts, np.column_stack([dynamic[:, :2], speed * turn, speed, ts]), WINDOW_S)
    full = counts >= 0.8 * np.median(counts[counts > 0])
    # forward acceleration of each window from the speed at its edges (the speed's own noise averaged by the window)
    w_start = ts[0] + np.arange(counts.size) * WINDOW_S
    v0, v1 = np.interp(w_start, ft, fv), np.interp(w_start + WINDOW_S, ft, fv)
    forward = (v1 - v0) / WINDOW_S
    use = full & (means[:, 3] >= min_speed_mps) & np.all(np.isfinite(means), axis=1)
    if use.sum() < MIN_WINDOWS:
        return None
    f_imu = means[use, :2]
    f_veh = np.column_stack([forward[use], means[use, 2]])
    # f_imu = [[c, −s], [s, c]] f_veh + b   (linear in c, s, b_x, b_y)
    n = f_veh.shape[0]
    design = np.zeros((2 * n, 4))
    design[0::2, 0], design[0::2, 1], design[0::2, 2] = f_veh[:, 0], -f_veh[:, 1], 1.0
    design[1::2, 0], design[1::2, 1], design[1::2, 3] = f_veh[:, 1], f_veh[:, 0], 1.0
    obs = f_imu.reshape(-1)
    sol, *_ = np.linalg.lstsq(design, obs, rcond=None)
    c, s = sol[0], sol[1]
    residual = obs - design @ sol
    sigma2 = float(residual @ residual) / max(2 * n - 4, 1)
    cov = sigma2 * np.linalg.inv(design.T @ design)
    scale = math.hypot(c, s)
    angle = math.atan2(s, c)  # f_imu is f_vehicle turned by this: the configured body is turned by −ε from the vehicle
    # σ of the angle: the covariance of (c, s) projected on the direction across (c, s)
    across = np.array([-s, c]) / max(scale * scale, 1e-12)
    sigma_angle = math.sqrt(max(float(across @ cov[:2, :2] @ across), 0.0))
    return MountingYaw(
        change_rad=-angle,
        sigma_rad=sigma_angle,
        windows=int(n),
        excitation_mps2=float(np.sqrt(np.mean(np.sum(f_veh**2, axis=1)))),
        residual_mps2=math.sqrt(sigma2),
    )


def euler_deg_zyx(r: FloatArray) -> tuple[float, float, float]:
    """``(roll, pitch, yaw)`` in deg of ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (the mounting's form)."""
    roll = math.degrees(math.atan2(float(r[2, 1]), float(r[2, 2])))
    pitch = math.degrees(math.asin(max(-1.0, min(1.0, -float(r[2, 0])))))
    yaw = math.degrees(math.atan2(float(r[1, 0]), float(r[0, 0])))
    return roll, pitch, yaw


def in_turned_body(calibration: Calibration, yaw_rad: float) -> Calibration:
    """The calibration for a body frame turned by ``yaw_rad`` about z (``v_new = R_z(yaw) v_old``), giving the same
    calibrated field: ``K' = K R_zᵀ``, ``b' = R_z b``, re-split into rotation × lower-triangular soft iron."""
    r = rotation_z(yaw_rad)
    rot, lower = split_rotation(calibration.matrix @ r.T)
    return dataclasses.replace(calibration, soft_iron=lower, rotation=rot, hard_iron=r @ calibration.hard_iron)
