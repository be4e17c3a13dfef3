"""Magnetometer → accelerometer alignment from the constant dip angle.

``A = K_cᵀ K_c`` fixes ``K_c`` only up to a rotation, and that rotation is heading error one-for-one. When the
accelerometer is sampled with the magnetometer, the angle between gravity and the earth field is the same in every
sample (the dip ``δ``): with ``d_i = −a_i/‖a_i‖`` the down direction and ``ĉ_i`` the unit calibrated field,

    d_iᵀ R ĉ_i = sin δ   for all i.

For attitudes spread over SO(3) this determines ``R`` (3 DOF) and ``δ``. A linear start solves
``min ‖[d_i ⊗ ĉ_i, −1] x‖`` over ``x = [vec M, s]`` (smallest singular vector) and projects ``M`` onto SO(3);
Gauss–Newton with Cauchy weights then refines ``R = exp([ω]×) R₀`` using ``∂r/∂ω = (R₀ĉ) × d``.
If the data cannot see all three rotation directions (a vehicle that only yaws cannot see a rotation about the
vertical) the alignment is reported unobservable and not applied.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from headingkit.calibration.refine import normal_stats
from headingkit.conventions import FloatArray

MAX_CONDITION = 1e3
"""Largest acceptable condition number of the (column-normalised) alignment Jacobian."""


@dataclass(frozen=True, slots=True)
class Alignment:
    """Estimated alignment.

    Attributes:
        rotation: ``R`` (3 × 3), calibrated-magnetometer frame → accelerometer frame.
        dip_deg: estimated dip, deg.
        angle_deg: rotation angle of ``R``, deg.
        covariance: covariance of the rotation vector perturbation (3 × 3, rad²).
        residual_rms_deg: RMS of the dip residual, deg.
        condition: condition number of the Jacobian (large = unobservable).
        observable: whether ``R`` is determined by the data.
        note: why the rotation is identity, when it is (empty otherwise).
    """

    rotation: FloatArray
    dip_deg: float
    angle_deg: float
    covariance: FloatArray
    residual_rms_deg: float
    condition: float
    observable: bool
    note: str = ""


def down_directions(acc: FloatArray) -> FloatArray:
    """Unit down vectors ``−a/‖a‖`` from specific force (N, 3)."""
    return -acc / np.linalg.norm(acc, axis=1, keepdims=True)


def _project_so3(m: FloatArray) -> FloatArray:
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def _angle_residuals(c: FloatArray, d: FloatArray, rot: FloatArray, dip: float) -> tuple[FloatArray, FloatArray]:
    """Residuals ``asin(d_iᵀ R ĉ_i) − δ`` (rad) and the rotated samples ``R ĉ_i``."""
    v = c @ rot.T
    x = np.clip(np.einsum("ij,ij->i", d, v), -1.0 + 1e-12, 1.0 - 1e-12)
    return np.arcsin(x) - dip, v


def _gauss_newton(
    c: FloatArray, d: FloatArray, rot: FloatArray, dip: float, *, fit_dip: bool, iterations: int
) -> tuple[FloatArray, float, FloatArray, FloatArray, FloatArray]:
    """Robust Gauss–Newton on the dip-angle residual: returns ``(R, δ, residuals, weights, Jacobian)``.

    The residual is an angle, not ``sin``: near δ = ±90° the sine is flat in ``R`` and would reward the degenerate
    solution ``R ĉ ∥ d``. ``∂r/∂ω = ((R ĉ) × d) / √(1 − (dᵀRĉ)²)``, ``∂r/∂δ = −1``.
    """
    n = len(c)
    weights = np.ones(n)
    jac = np.zeros((n, 4 if fit_dip else 3))
    r, v = _angle_residuals(c, d, rot, dip)
    for _ in range(iterations):
        x = np.einsum("ij,ij->i", d, v)
        j_rot = np.cross(v, d) / np.sqrt(np.maximum(1.0 - x * x, 1e-12))[:, None]
        jac = np.column_stack([j_rot, -np.ones(n)]) if fit_dip else j_rot
        sigma = max(1.4826 * float(np.median(np.abs(r - np.median(r)))), 1e-12)
        weights = 1.0 / (1.0 + (r / (3.0 * sigma)) ** 2)
        normal = jac.T @ (jac * weights[:, None])
        try:
            step = np.linalg.solve(normal, -(jac.T @ (weights * r)))
        except np.linalg.LinAlgError:
            break
        rot = Rotation.from_rotvec(step[:3]).as_matrix() @ rot
        if fit_dip:
            dip += float(step[3])
        r, v = _angle_residuals(c, d, rot, dip)
        if np.linalg.norm(step) < 1e-13:
            break
    return rot, dip, r, weights, jac


def _cauchy_cost(r: FloatArray, scale: float) -> float:
    return float(np.sum(np.log1p((r / scale) ** 2)) * scale**2)


def estimate_alignment(
    calibrated: FloatArray,
    acc: FloatArray,
    *,
    dip_deg: float | None = None,
    iterations: int = 12,
    max_samples: int = 20_000,
    min_bic_gain: float = 10.0,
    min_sigma_reduction: float = 0.3,
) -> Alignment:
    """Estimate ``R`` and the dip from calibrated field samples and accelerometer samples (both (N, 3)).

    Args:
        calibrated: calibrated field (N, 3), any unit.
        acc: specific force (N, 3), same instants and frame.
        dip_deg: the known dip (e.g. from WMM), deg; fixes ``sin δ`` (3 unknowns instead of 4), else estimated.
        iterations: Gauss–Newton iterations per start.
        max_samples: at most this many samples (an evenly strided subset) are used; the covariance is that of
            this estimate.
        min_bic_gain: a rotation is only reported when it beats ``R = I`` by this BIC margin ...
        min_sigma_reduction: ... and shrinks the robust spread of the dip residual by at least this fraction
            (default 0.3). With many samples any systematic error (dynamic acceleration correlated with the motion)
            is "significant" by BIC alone; a rotation that really exists collapses the dip spread to the noise.
            Otherwise ``R = I`` (the identity explains the data as well) with the estimate's covariance.

    Two Gauss–Newton starts (identity and the linear solution) guard against local minima; a solution with the dip
    within 5° of ±90° is degenerate (``d ∥ Rĉ`` makes the residual flat in ``R``) and discarded. The returned
    rotation is identity when ``observable`` is false.
    """
    if len(calibrated) > max_samples:
        idx = np.linspace(0, len(calibrated) - 1, max_samples).astype(np.int64)
        calibrated, acc = calibrated[idx], acc[idx]
    c = calibrated / np.linalg.norm(calibrated, axis=1, keepdims=True)
    d = down_directions(acc)
    n = len(c)
    fit_dip = dip_deg is None
    # Linear start: smallest singular vector of [d_i ⊗ ĉ_i, −1] via the 10 × 10 normal matrix.
    rows = np.empty((n, 10))
    rows[:, :9] = (d[:, :, None] * c[:, None, :]).reshape(n, 9)
    rows[:, 9] = -1.0
    _, vecs = np.linalg.eigh(rows.T @ rows)
    m = vecs[:9, 0].reshape(3, 3)
    starts = [np.eye(3), _project_so3(m if np.linalg.det(m) > 0 else -m)]
    # The identity hypothesis: R = I, only δ fitted (or none).
    r_id = np.arcsin(np.clip(np.einsum("ij,ij->i", d, c), -1.0, 1.0))
    dip_id = float(np.median(r_id)) if dip_deg is None else float(np.radians(dip_deg))
    r_id = r_id - dip_id
    scale = 3.0 * max(1.4826 * float(np.median(np.abs(r_id - np.median(r_id)))), 1e-12)
    sols = [_gauss_newton(c, d, st, dip_id, fit_dip=fit_dip, iterations=iterations) for st in starts]
    valid = [sol for sol in sols if abs(sol[1]) < np.radians(85.0)]
    note = ""
    if not valid:
        rot, dip, r, weights, jac = sols[0]
        observable = False
        note = "degenerate (dip near ±90°)"
    else:
        costs = [_cauchy_cost(sol[2], scale) for sol in valid]
        rot, dip, r, weights, jac = valid[int(np.argmin(costs))]
        observable = True
    cov_full, condition, _ = normal_stats(jac, r, weights)
    cov = cov_full[:3, :3]
    if condition >= MAX_CONDITION:
        observable, note = False, f"ill-conditioned (condition {condition:.3g})"
    if observable:
        k = 4 if fit_dip else 3
        k_id = 1 if fit_dip else 0
        cost, cost_id = _cauchy_cost(r, scale), _cauchy_cost(r_id, scale)
        bic = n * np.log(max(cost / n, 1e-300)) + k * np.log(n)
        bic_id = n * np.log(max(cost_id / n, 1e-300)) + k_id * np.log(n)
        sigma_r = 1.4826 * float(np.median(np.abs(r - np.median(r))))
        sigma_id = 1.4826 * float(np.median(np.abs(r_id - np.median(r_id))))
        significant = bic <= bic_id - min_bic_gain and sigma_r <= (1.0 - min_sigma_reduction) * sigma_id
        if not significant:
            # The identity explains the data as well: keep it, with the uncertainty of the estimate around it.
            rot, dip, r = np.eye(3), dip_id, r_id
            x = np.einsum("ij,ij->i", d, c)
            j_rot = np.cross(c, d) / np.sqrt(np.maximum(1.0 - x * x, 1e-12))[:, None]
            jac = np.column_stack([j_rot, -np.ones(n)]) if fit_dip else j_rot
            weights = 1.0 / (1.0 + (r / scale) ** 2)
            cov = normal_stats(jac, r, weights)[0][:3, :3]
            note = "identity suffices"
    dip_out = float(np.degrees(dip))
    if not observable:
        rot = np.eye(3)
    angle = float(np.degrees(np.linalg.norm(Rotation.from_matrix(rot).as_rotvec())))
    return Alignment(
        rotation=rot,
        dip_deg=dip_out,
        angle_deg=angle,
        covariance=cov,
        residual_rms_deg=float(np.degrees(np.sqrt(np.mean(r * r)))),
        condition=condition,
        observable=observable,
        note=note,
    )
