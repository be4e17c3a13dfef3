"""Exact inertial truth from an attitude/velocity history: ``q_nb``, body angular rate, specific force.

Angular rate convention (the one a strap-down integrator uses): the gyro sample ``k`` is the constant body rate over
the interval ``(t_{k−1}, t_k]``, so integrating it reproduces the attitude exactly:

    q_k = q_{k−1} ⊗ exp(½ ω_k Δt),   ω_k = 2·log(q_{k−1}* ⊗ q_k) / Δt     (ω_0 := ω_1)

Specific force in body FRD: ``f_b = R_nbᵀ (a_n − g_n)`` with ``a_n = dv_n/dt`` (central differences of a smooth
velocity) and ``g_n = [0, 0, g₀]``, so a level vehicle at rest reads ``[0, 0, −g₀]``. Earth rotation (7.3e-5 rad/s)
and transport rate are neglected — far below MEMS gyro noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from headingkit.conventions import (
    GRAVITY_NED,
    FloatArray,
    quat_conjugate,
    quat_from_euler,
    quat_multiply,
    unit_quat_to_matrix,
)


@dataclass(frozen=True, slots=True, kw_only=True)
class InertialTruth:
    """Noise-free inertial truth at N samples.

    Attributes:
        quat_nb: (N, 4) w-first body → NED (geographic north), continuous sign (not forced to w ≥ 0).
        omega_body: (N, 3) body angular rate over the interval ending at each sample, rad/s, FRD.
        specific_force_body: (N, 3) specific force, m/s², FRD.
        accel_ned: (N, 3) kinematic acceleration in NED, m/s².
    """

    quat_nb: FloatArray
    omega_body: FloatArray
    specific_force_body: FloatArray
    accel_ned: FloatArray


def quat_log_rotvec(dq: FloatArray) -> FloatArray:
    """Rotation vector (rad) of unit quaternion(s) ``dq`` (the shorter of the two signs)."""
    dq = np.where(dq[..., :1] < 0.0, -dq, dq)
    vec = dq[..., 1:]
    s = np.linalg.norm(vec, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, dq[..., :1])
    small = s < 1e-12
    factor = np.where(small, 2.0, angle / np.where(small, 1.0, s))
    return vec * factor


def rotate_inverse(r_nb: FloatArray, v_n: FloatArray) -> FloatArray:
    """``R_nbᵀ v_n`` for stacks (N,3,3) × (N,3): NED → body."""
    return np.einsum("nji,nj->ni", r_nb, v_n)


def transform_rows(matrix: FloatArray, v: FloatArray) -> FloatArray:
    """``v @ matrixᵀ`` for (N,3) rows and one 3×3 matrix, each row computed on its own (no BLAS call, whose
    rounding may depend on N): a drive made range by range gets the same bits as one made at once."""
    return np.einsum("ij,nj->ni", matrix, v)


def rotate(r_nb: FloatArray, v_b: FloatArray) -> FloatArray:
    """``R_nb v_b`` for stacks (N,3,3) × (N,3): body → NED."""
    return np.einsum("nij,nj->ni", r_nb, v_b)


def inertial_truth(
    roll: FloatArray,
    pitch: FloatArray,
    yaw: FloatArray,
    velocity_ned: FloatArray,
    rate_hz: float,
    *,
    differentiate: bool | None = None,
) -> tuple[InertialTruth, FloatArray]:
    """Attitude, body rate and specific force from Euler angles (rad) and NED velocity (m/s) at ``rate_hz``.

    ``differentiate``: take the kinematic acceleration as central differences of the velocity (one-sided at the
    ends); default: when there are more than two samples (otherwise it is zero). A drive evaluated in ranges passes
    each range with one sample more on either side and says whether the whole drive has more than two.

    Returns the truth and the (N,3,3) rotation matrices ``R_nb`` (reused by the magnetometer model).
    """
    q = quat_from_euler(roll, pitch, yaw)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    n = q.shape[0]
    omega = np.zeros((n, 3))
    if n > 1:
        dq = quat_multiply(quat_conjugate(q[:-1]), q[1:])
        omega[1:] = quat_log_rotvec(dq) * rate_hz
        omega[0] = omega[1]
    r_nb = unit_quat_to_matrix(q)
    if differentiate is None:
        differentiate = n > 2
    acc_n = np.gradient(velocity_ned, 1.0 / rate_hz, axis=0) if differentiate and n > 1 else np.zeros((n, 3))
    f_b = rotate_inverse(r_nb, acc_n - GRAVITY_NED)
    return InertialTruth(quat_nb=q, omega_body=omega, specific_force_body=f_b, accel_ned=acc_n), r_nb
