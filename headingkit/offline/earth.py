"""Earth-frame field-vector fit: calibrate against the WMM field vector using a logged attitude.

As ArduPilot's MagFit does against WMM: with the attitude ``R_nb,i`` of every sample known (roll, pitch *and*
heading), the field the magnetometer should see in body axes is known too, ``x_i = R_nb,iᵀ B_n`` (``B_n`` the WMM
vector, true-north NED, µT). The sensor model ``h_i = M x_i + b + noise`` is then *linear* in the forward matrix
``M`` (9) and the hard iron ``b`` (3): a (robustly re-weighted) least-squares problem with a unique solution, and

    calibrated = K (h − b),   K = M⁻¹ = R L   (R a rotation, L lower-triangular: the Calibration form)

recovers the field in body axes including the misalignment rotation, which a sphere or ground fit cannot see about
the vertical. Observability from a yaw-only drive: the horizontal columns of ``M`` come from the turns, the
vertical column and ``b_z`` from the few degrees of tilt (as in the ground model). The yaw part of the misalignment
is only as good as the heading of the attitude: with a reference attitude (``/truth/pose``: simulation truth or an
external INS) it is determined; with the logged EKF attitude, whose heading comes from the magnetometer itself, it
is not (the fit then reproduces the EKF's heading convention — said in a warning).
"""

from __future__ import annotations

import numpy as np

from headingkit.calibration import Calibration
from headingkit.calibration.accuracy import heading_sigma_deg
from headingkit.calibration.coverage import coverage
from headingkit.conventions import FloatArray, quat_from_euler, quat_to_matrix
from headingkit.errors import CalibrationError

__all__ = ["azimuth_coverage", "body_field", "fit_earth", "split_rotation"]

MIN_SAMPLES = 50
"""Fewest samples the earth-frame fit accepts."""


def body_field(
    roll_deg: FloatArray, pitch_deg: FloatArray, true_heading_deg: FloatArray, field_ned: FloatArray
) -> FloatArray:
    """Expected field in body axes ``R_nbᵀ B_n`` (N, 3) for attitudes (deg; heading from true north)."""
    q = quat_from_euler(np.radians(roll_deg), np.radians(pitch_deg), np.radians(true_heading_deg))
    r_nb = quat_to_matrix(q)
    return np.einsum("nji,j->ni", r_nb, np.asarray(field_ned, dtype=float))


def azimuth_coverage(vectors: FloatArray, n_sectors: int = 16) -> float:
    """Fraction of ``n_sectors`` azimuth sectors hit by the horizontal (x, y) part of ``vectors`` (N, 3)."""
    az = np.arctan2(vectors[:, 1], vectors[:, 0])
    cells = np.clip(((az + np.pi) / (2 * np.pi) * n_sectors).astype(int), 0, n_sectors - 1)
    return float(np.unique(cells).size / n_sectors)


def split_rotation(k: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``K = R L`` with ``R`` a proper rotation and ``L`` lower-triangular with a positive diagonal."""
    # K = R L  ⇔  Kᵀ = Lᵀ Rᵀ (upper-triangular × orthogonal): an RQ decomposition of Kᵀ, done as a QR of the
    # row-reversed transpose.
    a = k.T
    p = np.eye(3)[::-1]
    q2, r2 = np.linalg.qr((p @ a).T)
    upper = p @ r2.T @ p
    orth = p @ q2.T
    sign = np.diag(np.sign(np.diag(upper)))
    upper, orth = upper @ sign, sign @ orth  # Kᵀ = upper @ orth, positive diagonal
    lower, rot = upper.T, orth.T  # K = orthᵀ upperᵀ = rot @ lower
    return rot, lower


def fit_earth(
    mag: FloatArray,
    expected: FloatArray,
    *,
    field_strength: float,
    dip_deg: float,
    iterations: int = 5,
    loss_scale_sigma: float = 3.0,
    min_azimuth_coverage: float = 0.75,
    max_condition: float = 4.0,
) -> Calibration:
    """Fit ``h = M x + b`` (Cauchy-IRLS least squares) and return the calibration ``K = M⁻¹``.

    Args:
        mag: raw magnetometer in body axes (N, 3), µT.
        expected: the field expected in body axes at each sample (N, 3), µT (:func:`body_field`).
        field_strength: WMM ``H``, µT. dip_deg: WMM dip, deg (for the accuracy figure).
        iterations: re-weighting passes. loss_scale_sigma: Cauchy scale in robust σ.
        min_azimuth_coverage: fraction of 16 heading sectors the drive must cover.
        max_condition: largest condition number of ``K`` accepted.

    Raises:
        CalibrationError: ``too_few_samples``, ``insufficient_coverage``, ``ill_conditioned``, ``non_finite``.
    """
    ok = np.all(np.isfinite(mag), axis=1) & np.all(np.isfinite(expected), axis=1)
    m, x = mag[ok], expected[ok]
    if len(m) < MIN_SAMPLES:
        raise CalibrationError("too_few_samples", f"{len(m)} samples with attitude; the earth fit needs {MIN_SAMPLES}")
    az = azimuth_coverage(x)
    if az < min_azimuth_coverage:
        raise CalibrationError(
            "insufficient_coverage",
            f"the vehicle turned through only {az:.0%} of the compass (minimum {min_azimuth_coverage:.0%}): "
            "drive a full circle",
        )
    design = np.column_stack([x, np.ones(len(x))])
    w = np.ones(len(m))
    sol = np.zeros((4, 3))
    sigma = 1.0
    for _ in range(max(1, iterations)):
        sw = np.sqrt(w)[:, None]
        sol, *_ = np.linalg.lstsq(design * sw, m * sw, rcond=None)
        res = np.linalg.norm(m - design @ sol, axis=1)
        sigma = max(1.4826 * float(np.median(res)) / np.sqrt(3.0), 1e-9 * field_strength)  # per-axis σ
        c = loss_scale_sigma * sigma * np.sqrt(3.0)
        w = 1.0 / (1.0 + (res / c) ** 2)
    forward = sol[:3].T  # h = forward @ x + b
    b = sol[3]
    if not (np.all(np.isfinite(forward)) and np.all(np.isfinite(b))):
        raise CalibrationError("non_finite", "the earth-frame fit produced non-finite parameters")
    cond = float(np.linalg.cond(forward))
    if not cond <= max_condition or np.linalg.det(forward) <= 0:
        raise CalibrationError(
            "ill_conditioned",
            f"earth-frame fit: forward matrix condition {cond:.3g} (maximum {max_condition:g}) or a mirrored axis: "
            "the attitude and the magnetometer do not agree (wrong mounting, location or attitude source?)",
        )
    k: FloatArray = np.asarray(np.linalg.inv(forward), dtype=float)
    rot, lower = split_rotation(k)
    # Parameter covariance: per output axis j, θ_j = (M_j0, M_j1, M_j2, b_j) with Cov = σ² (Xᵀ W X)⁻¹.
    xtwx = (design * w[:, None]).T @ design
    block = np.asarray(sigma**2 * np.linalg.inv(xtwx), dtype=float)
    cov = np.kron(np.eye(3), block)
    theta = np.concatenate([np.append(forward[j], b[j]) for j in range(3)])

    def unpack(th: FloatArray) -> tuple[FloatArray, FloatArray]:
        t = th.reshape(3, 4)
        return np.asarray(np.linalg.inv(t[:, :3]), dtype=float), t[:, 3]

    sigma_deg = heading_sigma_deg(
        unpack, theta, cov, rotation=np.eye(3), field_strength=field_strength, dip_deg=dip_deg
    )
    cal = (m - b) @ k.T
    inl = w > 0.5
    r = np.linalg.norm(cal, axis=1) - field_strength
    n_out = int(np.count_nonzero(~inl))
    return Calibration(
        soft_iron=lower,
        hard_iron=b,
        rotation=rot,
        field_strength=float(field_strength),
        model="full",
        residual_rms=float(np.sqrt(np.mean(r[inl] ** 2))) if inl.any() else float("nan"),
        coverage=coverage(cal),
        expected_heading_error_deg=sigma_deg,
        n_samples=len(m),
        units="uT",
        reason="earth-frame field-vector fit against WMM with the logged attitude",
        dip_deg=dip_deg,
        rotation_estimated=True,
        n_dropped=int(np.count_nonzero(~ok)),
        n_outliers=n_out,
    )
