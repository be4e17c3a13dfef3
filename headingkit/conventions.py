"""Frames, units, quaternion order and angle wrapping — stated once, used everywhere.

Frames
------
* **Sensor frame**: the IMU's own axes as printed on its housing.
* **Body frame, FRD**: x forward, y right, z down. Sensor vectors are rotated into the body frame by the vehicle's
  configured mounting rotation ``R_bs`` (``v_body = R_bs @ v_sensor``).
* **World frame, NED**: x north, y east, z down.
* **Heading** (yaw): clockwise from north, degrees in [0, 360). Magnetic heading is measured from magnetic north,
  true heading from geographic north: ``true = magnetic + declination`` (declination east-positive).

Quaternions
-----------
w-first ``[w, x, y, z]``, Hamilton product, ``q_nb`` maps body vectors into NED: ``v_n = q ⊗ v_b ⊗ q*``.
Euler angles are the aerospace ZYX sequence: ``R_nb = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.

Units
-----
Canonical inside: seconds, radians, rad/s, m/s² (accelerometer = specific force, so a level sensor at rest reads
about ``[0, 0, -9.81]`` in FRD), magnetic field in µT (calibration is unit-agnostic: it works in whatever unit it is
given). Anything else carries a suffix: ``_deg``, ``_dps``, ``_hz``, ``_ms``, ``_ns``. MCAP log times are ``t_ns: int``.

All functions are vectorised: quaternions ``(..., 4)``, vectors ``(..., 3)``, matrices ``(..., 3, 3)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

STANDARD_GRAVITY = 9.80665
"""Standard gravity g₀ in m/s²."""

GRAVITY_NED = np.array([0.0, 0.0, STANDARD_GRAVITY])
"""Gravity vector in NED, m/s² (points down)."""

#: Rotation taking FLU/ENU-style z-up axes (x fwd, y left, z up) into FRD (x fwd, y right, z down).
R_FRD_FLU = np.diag([1.0, -1.0, -1.0])

MAG_UNITS_UT: dict[str, float] = {"uT": 1.0, "µT": 1.0, "nT": 1e-3, "mT": 1e3, "T": 1e6, "G": 100.0, "mG": 0.1}
"""Magnetic field units and their size in µT (the canonical unit inside headingkit): 1 G = 100 µT, 1 mG = 0.1 µT,
1 nT = 10⁻³ µT, 1 T = 10⁶ µT."""

PLAUSIBLE_EARTH_FIELD_UT = (10.0, 100.0)
"""A magnetic field strength that can be the Earth's (22–67 µT at the surface, with margin for local anomalies
and a sensor's scale error), µT."""

#: Rotation taking ENU world vectors into NED world vectors (``v_ned = R_NED_ENU @ v_enu``).
R_NED_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


# --------------------------------------------------------------------------------------------------- angles
def wrap_pi(angle_rad: ArrayLike) -> FloatArray:
    """Wrap an angle or angle difference (rad) to [-π, π). Used for every angle residual."""
    a = np.asarray(angle_rad, dtype=float)
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def wrap_180(angle_deg: ArrayLike) -> FloatArray:
    """Wrap an angle or angle difference (deg) to [-180, 180)."""
    a = np.asarray(angle_deg, dtype=float)
    return (a + 180.0) % 360.0 - 180.0


def wrap_360(angle_deg: ArrayLike) -> FloatArray:
    """Wrap a heading (deg) to [0, 360)."""
    a = np.asarray(angle_deg, dtype=float) % 360.0
    # -1e-15 % 360 == 360.0 in floating point; keep the half-open interval honest.
    return np.where(a >= 360.0, 0.0, a)


# ---------------------------------------------------------------------------------------------- quaternions
def quat_normalize(q: ArrayLike) -> FloatArray:
    """Unit quaternion(s), sign chosen so that w ≥ 0."""
    unit = np.asarray(q, dtype=float)
    unit = unit / np.linalg.norm(unit, axis=-1, keepdims=True)
    return np.where(unit[..., :1] < 0.0, -unit, unit)


def quat_multiply(p: ArrayLike, q: ArrayLike) -> FloatArray:
    """Hamilton product ``p ⊗ q`` (w-first)."""
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def quat_conjugate(q: ArrayLike) -> FloatArray:
    """Conjugate (= inverse for unit quaternions)."""
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_from_rotvec(rotvec: ArrayLike) -> FloatArray:
    """Quaternion of a rotation vector (axis × angle, rad)."""
    v = np.asarray(rotvec, dtype=float)
    angle = np.linalg.norm(v, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(x/2)/x with its series near zero so tiny gyro increments stay exact.
    small = angle < 1e-8
    safe = np.where(small, 1.0, angle)
    k = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / safe)
    return np.concatenate([np.cos(half), v * k], axis=-1)


def quat_to_matrix(q: ArrayLike) -> FloatArray:
    """Rotation matrix ``R`` with ``R @ v == q ⊗ v ⊗ q*`` (for ``q_nb``: body → NED)."""
    return unit_quat_to_matrix(quat_normalize(q))


def unit_quat_to_matrix(q: ArrayLike) -> FloatArray:
    """:func:`quat_to_matrix` for quaternions already of unit norm: no re-normalisation (the hot-path form)."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r = np.empty((*q.shape[:-1], 3, 3))
    r[..., 0, 0] = 1 - 2 * (y * y + z * z)
    r[..., 0, 1] = 2 * (x * y - w * z)
    r[..., 0, 2] = 2 * (x * z + w * y)
    r[..., 1, 0] = 2 * (x * y + w * z)
    r[..., 1, 1] = 1 - 2 * (x * x + z * z)
    r[..., 1, 2] = 2 * (y * z - w * x)
    r[..., 2, 0] = 2 * (x * z - w * y)
    r[..., 2, 1] = 2 * (y * z + w * x)
    r[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def quat_from_matrix(r: ArrayLike) -> FloatArray:
    """Unit quaternion (w ≥ 0) of rotation matrix/matrices (Shepperd's method, numerically robust)."""
    r = np.asarray(r, dtype=float)
    flat = r.reshape(-1, 3, 3)
    out = np.empty((flat.shape[0], 4))
    for i, m in enumerate(flat):
        tr = m[0, 0] + m[1, 1] + m[2, 2]
        if tr > 0:
            s = 2.0 * np.sqrt(tr + 1.0)
            out[i] = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
        elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
            s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
            out[i] = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
        elif m[1, 1] > m[2, 2]:
            s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
            out[i] = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
        else:
            s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
            out[i] = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    return quat_normalize(out.reshape((*r.shape[:-2], 4)))


def quat_rotate(q: ArrayLike, v: ArrayLike) -> FloatArray:
    """Rotate vector(s) ``v`` by ``q``: ``q ⊗ v ⊗ q*`` (body → NED for ``q_nb``)."""
    return np.einsum("...ij,...j->...i", quat_to_matrix(q), np.asarray(v, dtype=float))


def quat_from_euler(roll_rad: ArrayLike, pitch_rad: ArrayLike, yaw_rad: ArrayLike) -> FloatArray:
    """``q_nb`` from ZYX Euler angles (rad): ``R_nb = Rz(yaw) Ry(pitch) Rx(roll)``."""
    cr, sr = np.cos(np.asarray(roll_rad) / 2), np.sin(np.asarray(roll_rad) / 2)
    cp, sp = np.cos(np.asarray(pitch_rad) / 2), np.sin(np.asarray(pitch_rad) / 2)
    cy, sy = np.cos(np.asarray(yaw_rad) / 2), np.sin(np.asarray(yaw_rad) / 2)
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )


def quat_to_euler(q: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """ZYX Euler angles (roll, pitch, yaw) in rad of ``q_nb``; yaw in [-π, π)."""
    q = quat_normalize(q)
    w, x, y, z = np.moveaxis(q, -1, 0)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, wrap_pi(yaw)


def heading_deg_from_quat(q: ArrayLike) -> FloatArray:
    """Heading (deg, clockwise from north, [0, 360)) of ``q_nb``."""
    return wrap_360(np.degrees(quat_to_euler(q)[2]))


# ------------------------------------------------------------------------------------------------- rotations
def rotation_x(angle_rad: float) -> FloatArray:
    """Active rotation matrix about x by ``angle_rad``."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rotation_y(angle_rad: float) -> FloatArray:
    """Active rotation matrix about y by ``angle_rad``."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rotation_z(angle_rad: float) -> FloatArray:
    """Active rotation matrix about z by ``angle_rad``."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def matrix_from_euler_deg(roll_deg: float, pitch_deg: float, yaw_deg: float) -> FloatArray:
    """``Rz(yaw) Ry(pitch) Rx(roll)`` from degrees: the mounting rotation sensor → body uses this form."""
    return rotation_z(np.radians(yaw_deg)) @ rotation_y(np.radians(pitch_deg)) @ rotation_x(np.radians(roll_deg))


def field_ned(field_strength: float, dip_rad: float, declination_rad: float = 0.0) -> FloatArray:
    """Earth field vector in NED for total intensity, inclination (dip, positive down) and declination.

    ``[H cos I cos D, H cos I sin D, H sin I]``; with ``declination_rad = 0`` this is the field in the
    *magnetic* NED frame used for magnetic heading.
    """
    return field_strength * np.array(
        [np.cos(dip_rad) * np.cos(declination_rad), np.cos(dip_rad) * np.sin(declination_rad), np.sin(dip_rad)]
    )
