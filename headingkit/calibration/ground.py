"""Calibration from planar data: a ground vehicle that only yaws (tilt within a few degrees).

Such a vehicle traces an ellipse, not an ellipsoid: the vertical hard iron, the vertical scale and the coupling of
the horizontal axes into the vertical are invisible to any sphere fit. Two models:

``planar``
    Horizontal only. A 2-D ellipse fit (algebraic start, robust geometric refinement) gives the x/y hard iron and
    a lower-triangular 2 × 2 soft iron; the z row is left identity with zero offset (unobservable, said so).

``ground``
    With the accelerometer and the expected field strength ``H`` and dip ``δ`` (from WMM), the vertical becomes
    observable: with ``c_i = K_c (h_i − b)`` and ``d_i`` the down direction from the accelerometer,

        r_i = ‖c_i‖ − H,       s_i = d_iᵀ c_i − H sin δ,

    both in field units, are minimised jointly over the full hard iron ``b`` (3) and the lower-triangular ``K_c`` (6)
    with a robust loss. The horizontal rows come from the yaw circle; ``s_i`` pins the vertical row (``k31, k32``
    from how the vertical must stay constant while the vehicle turns, ``k33`` and ``b_z`` from the few degrees of
    tilt the accelerometer sees). Samples must be quasi-static (dynamic acceleration tilts the apparent gravity);
    samples whose specific-force magnitude is more than ``max_acc_deviation`` off the median are left out.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from headingkit.calibration.alignment import down_directions
from headingkit.calibration.refine import MAD_TO_SIGMA, cauchy_weights, normal_stats, robust_lm, robust_sigma
from headingkit.conventions import FloatArray
from headingkit.errors import CalibrationError, ConfigError

_TRIL = (np.array([0, 1, 1, 2, 2, 2]), np.array([0, 0, 1, 0, 1, 2]))

STAGE1_MAX_NFEV = 200
"""Evaluations allowed per LM solve of the ground model's first stage."""


@dataclass(frozen=True, slots=True)
class PlanarFit:
    """Outcome of a planar (``planar`` or ``ground``) fit.

    Attributes:
        soft_iron: ``K_c`` (3 × 3) lower-triangular, scaled so the calibrated field has the target strength.
        hard_iron: ``b`` (3,).
        field_strength: ``H`` (total for ``ground``; horizontal for ``planar``).
        params, covariance, unpack_scale: parameters ``θ`` of the refinement, their covariance, and the factor
            relating ``L(θ)`` to ``soft_iron``.
        residuals: per-sample residuals used for the RMS (radial; for ``ground`` the radial part).
        weights: robust weights (N,).
        condition: condition number of the column-normalised Jacobian.
        used: boolean mask of the samples used (N,).
        output_residuals: for ``ground``, the sensor-space residuals ``h_i − (M ĥ_i + b)`` (N, 3).
    """

    soft_iron: FloatArray
    hard_iron: FloatArray
    field_strength: float
    params: FloatArray
    covariance: FloatArray
    residuals: FloatArray
    weights: FloatArray
    condition: float
    used: FloatArray
    output_residuals: FloatArray | None = None


def _conic_fit(xy: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Algebraic ellipse ``(p − c)ᵀ A2 (p − c) = 1`` of 2-D points (normalised SVD fit)."""
    off = xy.mean(axis=0)
    scale = float(np.sqrt(np.mean(np.sum((xy - off) ** 2, axis=1))))
    if scale <= 0:
        raise CalibrationError("degenerate_data", "all horizontal magnetometer samples are identical")
    u = (xy - off) / scale
    x, y = u[:, 0], u[:, 1]
    d = np.column_stack([x * x, y * y, 2 * x * y, 2 * x, 2 * y, np.ones_like(x)])
    _, vecs = np.linalg.eigh(d.T @ d)
    a, b, h, p, q, c0 = vecs[:, 0]
    quad = np.array([[a, h], [h, b]])
    if np.trace(quad) < 0:
        quad, p, q, c0 = -quad, -p, -q, -c0
    try:
        centre = -np.linalg.solve(quad, np.array([p, q]))
    except np.linalg.LinAlgError as err:
        raise CalibrationError("not_ellipsoid", "the horizontal samples do not trace an ellipse") from err
    level = centre @ quad @ centre - c0
    shape = quad / level
    if np.any(np.linalg.eigvalsh(shape) <= 0):
        raise CalibrationError("not_ellipsoid", "the horizontal samples do not trace an ellipse")
    return shape / scale**2, off + scale * centre


def _lower2(m: FloatArray) -> FloatArray:
    """Lower-triangular 2 × 2 ``L`` with ``Lᵀ L = m``."""
    l22 = np.sqrt(m[1, 1])
    l21 = m[0, 1] / l22
    l11 = np.sqrt(m[0, 0] - l21 * l21)
    return np.array([[l11, 0.0], [l21, l22]])


def _stats(jac: FloatArray, r: FloatArray, weights: FloatArray) -> tuple[FloatArray, float]:
    cov, cond, _ = normal_stats(jac, r, weights)
    return cov, cond


def fit_planar(mag: FloatArray, *, horizontal_strength: float | None = None, max_samples: int = 20_000) -> PlanarFit:
    """Horizontal-only calibration of yaw-only data (see module docstring). ``mag`` (N, 3).

    The refinement iterates on an evenly strided subset of at most ``max_samples``; residuals are for all.
    """
    xy_all = mag[:, :2]
    xy = xy_all[_stride(len(mag), max_samples)]
    shape, centre = _conic_fit(xy)
    r0 = float(np.linalg.det(shape) ** -0.25)
    l0 = r0 * _lower2(shape)

    def unpack(th: FloatArray) -> tuple[FloatArray, FloatArray]:
        return np.array([[th[0], 0.0], [th[1], th[2]]]), th[3:5]

    def resid(th: FloatArray) -> FloatArray:
        lmat, b = unpack(th)
        return np.linalg.norm((xy - b) @ lmat.T, axis=1) - r0

    def jac(th: FloatArray) -> FloatArray:
        lmat, b = unpack(th)
        e = xy - b
        c = e @ lmat.T
        u = c / np.maximum(np.linalg.norm(c, axis=1), 1e-300)[:, None]
        return np.column_stack([u[:, 0] * e[:, 0], u[:, 1] * e[:, 0], u[:, 1] * e[:, 1], -(u @ lmat)])

    theta0 = np.array([l0[0, 0], l0[1, 0], l0[1, 1], centre[0], centre[1]])
    f_scale = 3.0 * robust_sigma(resid(theta0), 1e-9 * r0)
    theta, w_sub = robust_lm(resid, jac, theta0, f_scale)
    cov, cond = _stats(jac(theta), resid(theta), w_sub)
    lmat, b = unpack(theta)
    r = np.linalg.norm((xy_all - b) @ lmat.T, axis=1) - r0
    weights = cauchy_weights(r, f_scale)
    delta = float(np.sqrt(abs(np.linalg.det(lmat))))
    radius = r0 / delta
    target = horizontal_strength if horizontal_strength is not None else radius
    k = np.eye(3)
    k[:2, :2] = lmat / delta * (target / radius)
    return PlanarFit(
        soft_iron=k,
        hard_iron=np.array([b[0], b[1], 0.0]),
        field_strength=float(target),
        params=np.concatenate([theta, [r0]]),
        covariance=cov,
        residuals=r * (target / r0),
        weights=weights,
        condition=cond,
        used=np.ones(len(mag), dtype=bool),
    )


def _inverse_unpack(theta: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``(K_c, b)`` of stage-1 parameters ``[l11, l21, l22, l31, l32, l33, bx, by, bz]`` (``K_c`` entries)."""
    lmat = np.zeros((3, 3))
    lmat[_TRIL] = theta[:6]
    return lmat, theta[6:9]


CONVENTIONS = ("lower", "symmetric")
"""Frame conventions of the ground model's forward matrix ``M = K_c⁻¹``: lower-triangular or symmetric."""


def forward_matrix(theta: FloatArray, convention: str = "lower") -> FloatArray:
    """``M`` (3 × 3) from the six entries ``theta[:6]`` (``[m11, m21, m22, m31, m32, m33]``)."""
    mmat = np.zeros((3, 3))
    mmat[_TRIL] = theta[:6]
    if convention == "symmetric":
        mmat = mmat + np.tril(mmat, -1).T
    return mmat


def ground_unpack(theta: FloatArray, convention: str = "lower") -> tuple[FloatArray, FloatArray]:
    """``(K_c, b)`` of the ground model's parameters ``[m11, m21, m22, m31, m32, m33, bx, by, bz]``.

    The ``m`` are the entries of the forward matrix ``M = K_c⁻¹`` (the sensor model's ``K_e``), lower-triangular
    or symmetric (then the upper entries mirror the lower ones).
    """
    return np.asarray(np.linalg.inv(forward_matrix(theta, convention)), dtype=float), theta[6:9]


def _symmetric_part(m: FloatArray) -> FloatArray:
    """Symmetric positive-definite polar factor ``S`` of ``m = Q S``."""
    w, v = np.linalg.eigh(m.T @ m)
    return (v * np.sqrt(w)) @ v.T


def _tilt_matrices(d: FloatArray) -> FloatArray:
    """``Ry(pitch) Rx(roll)`` (N, 3, 3) levelling body vectors, from unit down vectors ``d`` (N, 3)."""
    roll = np.arctan2(d[:, 1], d[:, 2])
    pitch = np.arctan2(-d[:, 0], np.hypot(d[:, 1], d[:, 2]))
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    z, o = np.zeros_like(cr), np.ones_like(cr)
    rx = np.stack([o, z, z, z, cr, -sr, z, sr, cr], axis=-1).reshape(-1, 3, 3)
    ry = np.stack([cp, z, sp, z, o, z, -sp, z, cp], axis=-1).reshape(-1, 3, 3)
    return ry @ rx


def fit_ground(
    mag: FloatArray,
    acc: FloatArray,
    *,
    field_strength: float,
    dip_deg: float,
    max_acc_deviation: float = 0.03,
    max_samples: int = 20_000,
    convention: str = "lower",
) -> PlanarFit:
    """Full hard iron + lower-triangular soft iron of yaw-only data with gravity, ``H`` and dip known.

    Args:
        mag: raw magnetometer (N, 3), field unit.
        acc: accelerometer specific force (N, 3), same frame, any unit.
        field_strength: expected ``H``, field unit.
        dip_deg: expected dip, deg (positive down).
        max_acc_deviation: samples whose ``‖a‖`` differs from the median by more than this fraction are not used.
        max_samples: the final (output-error) refinement iterates on an evenly strided subset of at most this
            many samples; residuals and weights are reported for all.
        convention: ``"lower"`` (lower-triangular ``K_c``, the seed's convention) or ``"symmetric"`` (symmetric
            ``K_c``, physical soft iron). A yaw-only drive cannot observe a rotation about the vertical, so this
            choice fixes the heading frame; pick the one that matches the sensor (see docs/calibration.md).
    """
    if convention not in CONVENTIONS:
        raise ConfigError(f"convention (={convention!r}) must be one of {', '.join(CONVENTIONS)}")
    norm_a = np.linalg.norm(acc, axis=1)
    used = np.abs(norm_a / np.median(norm_a) - 1.0) <= max_acc_deviation
    if used.sum() < 10:
        raise CalibrationError("too_few_samples", "fewer than 10 quasi-static samples for the ground model")
    m_all, d_all = mag[used], down_directions(acc[used])
    sub = _stride(len(m_all), max_samples)
    m, d = m_all[sub], d_all[sub]  # stage 1 works on the subset; stage 2 reports on all samples
    z_expected = field_strength * np.sin(np.radians(dip_deg))
    horizontal = field_strength * np.cos(np.radians(dip_deg))
    start = fit_planar(m, horizontal_strength=horizontal)
    k33 = float(np.sqrt(abs(np.linalg.det(start.soft_iron[:2, :2]))))
    # Start with the calibrated vertical equal to the expected one on average: k33 (h_z − b_z) ≈ Z (level).
    bz = float(np.mean(m[:, 2] - z_expected * d[:, 2] / k33))
    theta0 = np.concatenate(
        [
            [start.soft_iron[0, 0], start.soft_iron[1, 0], start.soft_iron[1, 1], 0.0, 0.0, k33],
            start.hard_iron[:2],
            [bz],
        ]
    )

    def resid(th: FloatArray) -> FloatArray:
        lmat, b = _inverse_unpack(th)
        c = (m - b) @ lmat.T
        return np.concatenate([np.linalg.norm(c, axis=1) - field_strength, np.einsum("ij,ij->i", d, c) - z_expected])

    def jac(th: FloatArray) -> FloatArray:
        lmat, b = _inverse_unpack(th)
        e = m - b
        c = e @ lmat.T
        u = c / np.maximum(np.linalg.norm(c, axis=1), 1e-300)[:, None]
        j_radial = np.column_stack([u[:, _TRIL[0]] * e[:, _TRIL[1]], -(u @ lmat)])
        j_vert = np.column_stack([d[:, _TRIL[0]] * e[:, _TRIL[1]], -(d @ lmat)])
        return np.vstack([j_radial, j_vert])

    r_init = resid(theta0)
    f_scale = 3.0 * max(MAD_TO_SIGMA * float(np.median(np.abs(r_init))), 1e-9 * field_strength)
    # A drive whose tilt does not determine the vertical makes LM wander: bound each solve (a determined one
    # converges in a few dozen evaluations) and let the gates judge the result.
    x1, _ = robust_lm(resid, jac, theta0, f_scale, max_nfev=STAGE1_MAX_NFEV)
    # Second pass with the noise scale of the converged residuals (the start can be far off vertically).
    f_scale = 3.0 * robust_sigma(resid(x1), 1e-9 * field_strength)
    x1, _ = robust_lm(resid, jac, x1, f_scale, max_nfev=STAGE1_MAX_NFEV)
    k_start, b_start = _inverse_unpack(x1)
    return _output_error(
        m_all, d_all, k_start, b_start, field_strength, horizontal, z_expected, used, max_samples, convention
    )


def _stride(n: int, max_samples: int) -> npt.NDArray[np.int64]:
    """Indices of an evenly strided subset of at most ``max_samples`` of ``n`` samples."""
    return np.arange(n) if n <= max_samples else np.linspace(0, n - 1, max_samples).astype(np.int64)


def _numeric_jacobian(fun: Callable[[FloatArray], FloatArray], x: FloatArray) -> FloatArray:
    """Central-difference Jacobian of ``fun`` at ``x``."""
    cols = []
    for j in range(x.size):
        h = 1e-6 * max(abs(float(x[j])), 1e-3)
        e = np.zeros_like(x)
        e[j] = h
        cols.append((fun(x + e) - fun(x - e)) / (2.0 * h))
    return np.column_stack(cols)


def _output_error(
    m: FloatArray,
    d: FloatArray,
    k_start: FloatArray,
    b_start: FloatArray,
    field_strength: float,
    horizontal: float,
    z_expected: float,
    used: FloatArray,
    max_samples: int,
    convention: str,
) -> PlanarFit:
    """Stage 2: residuals in sensor space, ``h_i − (M ĥ_i + b)``, with ``ĥ_i`` the earth field at the sample's tilt
    (from gravity) and heading (from the current calibration).

    Fitting the vertical row with the noisy ``h_z`` as a regressor (stage 1) is attenuated by regression dilution:
    the tilt signal in ``h_z`` is only ``H_h · tilt`` (~1 µT), so 0.1 µT of noise biases ``k33`` by ~1 %. Here the
    noise sits in the dependent variable only, which removes that bias.
    """

    def make_resid(mm: FloatArray, dd: FloatArray) -> Callable[[FloatArray], FloatArray]:
        tilt = _tilt_matrices(dd)
        tilt_t = np.swapaxes(tilt, 1, 2)
        n = len(mm)

        def resid(th: FloatArray) -> FloatArray:
            k, b = ground_unpack(th, convention)
            level = np.einsum("nij,nj->ni", tilt, (mm - b) @ k.T)
            psi = np.arctan2(-level[:, 1], level[:, 0])
            h_level = np.column_stack([horizontal * np.cos(psi), -horizontal * np.sin(psi), np.full(n, z_expected)])
            h_body = np.einsum("nij,nj->ni", tilt_t, h_level)
            return (mm - b - h_body @ forward_matrix(th, convention).T).ravel()

        return resid

    sub = _stride(len(m), max_samples)
    resid_sub = make_resid(m[sub], d[sub])
    m_start: FloatArray = np.asarray(np.linalg.inv(k_start), dtype=float)
    if convention == "symmetric":
        m_start = _symmetric_part(m_start)
    theta0 = np.concatenate([m_start[_TRIL], b_start])
    f_scale = 3.0 * robust_sigma(resid_sub(theta0), 1e-9 * field_strength)
    theta, w_sub = robust_lm(resid_sub, None, theta0, f_scale)
    r_sub = resid_sub(theta)
    cov, cond = _stats(_numeric_jacobian(resid_sub, theta), r_sub, w_sub)
    r = make_resid(m, d)(theta)
    weights = cauchy_weights(r, f_scale)
    n = len(m)
    k, b = ground_unpack(theta, convention)
    per_sample = np.linalg.norm((m - b) @ k.T, axis=1) - field_strength
    return PlanarFit(
        soft_iron=k,
        hard_iron=np.array(b, dtype=float),
        field_strength=float(field_strength),
        params=theta,
        covariance=cov,
        residuals=per_sample,
        weights=weights.reshape(n, 3).min(axis=1),
        condition=cond,
        used=used,
        output_residuals=r.reshape(n, 3),
    )
