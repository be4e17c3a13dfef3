"""Geometric refinement: Levenberg–Marquardt-type least squares on the radial residual, with a robust loss.

For a model with parameters ``θ`` (soft iron ``L(θ)``, hard iron ``b(θ)``) the residual of sample ``h_i`` is

    r_i(θ) = ‖L (h_i − b)‖ − H₀,

the distance (in field units) of the calibrated sample from the sphere of radius ``H₀``. ``H₀`` is fixed at the
algebraic fit's radius for ``diag``/``full`` (``L`` then absorbs the scale) and is a free parameter for ``offset``
(``L = I``). The Jacobian is analytic: with ``c = L e``, ``e = h − b``, ``u = c/‖c‖``,

    ∂r/∂L_jk = u_j e_k,    ∂r/∂b = −Lᵀ u.

Levenberg–Marquardt (``scipy.optimize.least_squares``, ``method="lm"``) minimises ``Σ ρ(r_i²)`` with a Cauchy loss
(by iteratively reweighted least squares) whose scale is a few robust standard deviations, so a handful of disturbed
samples cannot bend the fit.

Models (free parameters): ``offset`` b, H (4); ``diag`` b + three axis scales (6); ``full`` b + lower-triangular
``L`` (9). The overall scale of ``L`` is fixed afterwards (to the given field strength, or det ``K_c`` = 1).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.optimize import least_squares

from headingkit.conventions import FloatArray

SphereModel = Literal["offset", "diag", "full"]

_TRIL = (np.array([0, 1, 1, 2, 2, 2]), np.array([0, 0, 1, 0, 1, 2]))
N_PARAMS: dict[str, int] = {"offset": 4, "diag": 6, "full": 9}

MAD_TO_SIGMA = 1.4826
"""Standard deviation per median absolute deviation for Gaussian noise."""


@dataclass(frozen=True, slots=True)
class Refined:
    """Outcome of one geometric refinement.

    Attributes:
        model: ``offset``, ``diag`` or ``full``.
        soft_iron: ``L`` (3 × 3) with ``‖L (h − b)‖ ≈ radius``.
        hard_iron: ``b`` (3,).
        radius: ``H₀`` (field unit).
        params: final ``θ``; ``covariance``: its covariance (p × p).
        residuals: ``r_i`` (N,); ``sigma``: robust residual standard deviation (field unit).
        weights: robust-loss weights ``ρ'(r_i²/f²)`` in (0, 1] (1 = full inlier).
        condition: condition number of the column-normalised Jacobian.
        cost: ``½ Σ ρ`` at the solution.
    """

    model: str
    soft_iron: FloatArray
    hard_iron: FloatArray
    radius: float
    params: FloatArray
    covariance: FloatArray
    residuals: FloatArray
    sigma: float
    weights: FloatArray
    condition: float
    cost: float

    @property
    def n_params(self) -> int:
        """Number of free parameters."""
        return int(self.params.size)


def unpack(model: str, theta: FloatArray, radius: float) -> tuple[FloatArray, FloatArray, float]:
    """``(L, b, H₀)`` of parameter vector ``θ`` for ``model``."""
    if model == "offset":
        return np.eye(3), theta[:3], float(theta[3])
    lmat = np.zeros((3, 3))
    if model == "diag":
        lmat[np.diag_indices(3)] = theta[:3]
        return lmat, theta[3:6], radius
    lmat[_TRIL] = theta[:6]
    return lmat, theta[6:9], radius


def pack(model: str, lmat: FloatArray, b: FloatArray, radius: float) -> FloatArray:
    """Inverse of :func:`unpack` (``L`` is projected onto the model's structure)."""
    if model == "offset":
        return np.concatenate([b, [radius]])
    if model == "diag":
        return np.concatenate([np.diag(lmat), b])
    return np.concatenate([lmat[_TRIL], b])


#: Columns of θ holding the diagonal of L, per model (the determinant depends on these only).
_DIAG_COLS: dict[str, list[int]] = {"diag": [0, 1, 2], "full": [0, 2, 5]}


def _scale(model: str, lmat: FloatArray) -> float:
    """``δ = det(L)^(1/3)`` (1 for ``offset``)."""
    if model == "offset":
        return 1.0
    return float(np.cbrt(lmat[0, 0] * lmat[1, 1] * lmat[2, 2]))


def residuals(model: str, theta: FloatArray, mag: FloatArray, radius: float) -> FloatArray:
    """Radial residuals ``(‖L (h − b)‖ − H₀) / δ``, ``δ = det(L)^(1/3)`` (N,), in raw-like units.

    Dividing by ``δ`` measures the residual with the unit-determinant ``L/δ`` against the radius ``H₀/δ``: without
    it, shrinking ``L`` while moving ``b`` far away (a huge sphere through a patch of data) would shrink every
    residual and win — the degenerate "plane" solution on partial coverage.
    """
    lmat, b, r0 = unpack(model, theta, radius)
    c = (mag - b) @ lmat.T
    return (np.sqrt(np.einsum("ij,ij->i", c, c)) - r0) / _scale(model, lmat)


def jacobian(model: str, theta: FloatArray, mag: FloatArray, radius: float) -> FloatArray:
    """Analytic Jacobian ``∂r/∂θ`` (N, p) of :func:`residuals`."""
    lmat, b, r0 = unpack(model, theta, radius)
    e = mag - b
    c = e @ lmat.T
    norm = np.sqrt(np.einsum("ij,ij->i", c, c))
    u = c / np.maximum(norm, 1e-300)[:, None]
    n = len(mag)
    if model == "offset":
        out = np.empty((n, 4))
        out[:, :3] = -u
        out[:, 3] = -1.0
        return out
    delta = _scale(model, lmat)
    if model == "diag":
        out = np.empty((n, 6))
        out[:, :3] = u * e
    else:
        out = np.empty((n, 9))
        for col, (j, k) in enumerate(zip(*_TRIL, strict=True)):
            out[:, col] = u[:, j] * e[:, k]
    nb = out.shape[1] - 3
    out[:, nb:] = -(u @ lmat)
    out /= delta
    # ∂(1/δ)/∂l_jj = −1/(3 δ l_jj): the quotient rule on the diagonal entries.
    raw = (norm - r0) / delta
    for col, j in zip(_DIAG_COLS[model], range(3), strict=True):
        out[:, col] -= raw / (3.0 * lmat[j, j])
    return out


def robust_sigma(r: FloatArray, floor: float) -> float:
    """Robust standard deviation ``1.4826 · median|r − median r|`` (at least ``floor``)."""
    return max(float(MAD_TO_SIGMA * np.median(np.abs(r - np.median(r)))), floor)


def refine(
    model: SphereModel,
    mag: FloatArray,
    soft_iron: FloatArray,
    hard_iron: FloatArray,
    radius: float,
    *,
    robust: bool = True,
    loss_scale_sigma: float = 3.0,
    max_samples: int = 20_000,
) -> Refined:
    """Refine an initial ``(L, b, H₀)`` on the radial residual.

    Args:
        model: which parameters are free.
        mag: raw samples (N, 3).
        soft_iron, hard_iron, radius: the starting point (``‖L (h − b)‖ ≈ H₀``).
        robust: use the Cauchy loss (else plain least squares).
        loss_scale_sigma: Cauchy scale in robust standard deviations of the starting residuals.
        max_samples: the refinement iterates on at most this many samples (an evenly strided subset): beyond
            ~10⁴ samples the estimation noise is far below any systematic error, while each iteration costs a pass
            over the data. Residuals and weights are returned for all samples; the covariance is that of the
            subset's estimate (the one actually used), so the accuracy figure stays honest.
    """
    theta0 = pack(model, soft_iron, hard_iron, radius)
    probe = mag if len(mag) <= max_samples else mag[np.linspace(0, len(mag) - 1, max_samples).astype(np.int64)]
    r_init = residuals(model, theta0, probe, radius)
    floor = 1e-9 * radius
    f_scale = loss_scale_sigma * robust_sigma(r_init, floor)
    return _solve(model, theta0, mag, radius, robust, f_scale, max_samples)


def normal_stats(jac: FloatArray, r: FloatArray, weights: FloatArray) -> tuple[FloatArray, float, float]:
    """Covariance ``s² (JᵀWJ)⁻¹``, condition number of the column-normalised Jacobian, and ``s²``.

    Computed from the p × p normal matrix (cheap for tall Jacobians: forming ``JᵀWJ`` costs ``N p²``, while an SVD
    of the N × p Jacobian is far slower in practice). ``cond(J) = √cond(JᵀWJ)``.
    """
    p = jac.shape[1]
    normal = jac.T @ (jac * weights[:, None])
    s2 = float(np.sum(weights * r * r) / max(float(weights.sum()) - p, 1.0))
    d = np.sqrt(np.clip(np.diag(normal), 1e-300, None))
    ev = np.linalg.eigvalsh(normal / np.outer(d, d))
    condition = float(np.sqrt(ev[-1] / ev[0])) if ev[0] > 0 else float("inf")
    return np.asarray(s2 * np.linalg.pinv(normal), dtype=float), condition, s2


def cauchy_weights(r: FloatArray, f_scale: float) -> FloatArray:
    """IRLS weights ``1 / (1 + (r/f)²)`` of the Cauchy loss ``ρ(z) = ln(1 + z)``, ``z = (r/f)²``."""
    return 1.0 / (1.0 + (r / f_scale) ** 2)


def robust_lm(
    fun: Callable[[FloatArray], FloatArray],
    jac: Callable[[FloatArray], FloatArray] | None,
    x0: FloatArray,
    f_scale: float,
    *,
    robust: bool = True,
    max_outer: int = 8,
    xtol: float = 1e-10,
    max_nfev: int | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Levenberg–Marquardt (``scipy.optimize.least_squares``, MINPACK) with a robust Cauchy loss by IRLS.

    Each outer pass fixes the weights ``w_i`` at the current residuals and solves the weighted problem
    ``min Σ w_i r_i²`` with LM; the fixed point is the Cauchy M-estimate. MINPACK's LM works on a QR of the Jacobian
    and, unlike the trust-region-reflective solver (which takes an SVD each step), stays fast for tall problems.

    ``max_nfev`` bounds the evaluations of each LM solve (None: MINPACK's default, 100 × (parameters + 1)).

    Returns:
        ``(x, weights)`` at the solution.
    """
    x = np.asarray(x0, dtype=float)
    # Start from the weights of the starting point (a good algebraic start already marks the gross outliers).
    w = cauchy_weights(fun(x), f_scale) if robust else np.ones_like(fun(x))
    for _ in range(max_outer if robust else 1):
        sw = np.sqrt(w)
        res = least_squares(
            lambda th, sw=sw: sw * fun(th),
            x,
            jac=(lambda th, sw=sw: sw[:, None] * jac(th)) if jac is not None else "2-point",
            method="lm",
            xtol=xtol,
            max_nfev=max_nfev,
        )
        change = np.abs(res.x - x)
        x = res.x
        if not robust:
            break
        w_new = cauchy_weights(fun(x), f_scale)
        # Stop once a reweighting moves no parameter by more than 1 % of its standard error.
        jw = res.jac
        r_w = res.fun
        s2 = float(r_w @ r_w) / max(len(r_w) - len(x), 1)
        try:
            std = np.sqrt(np.maximum(np.diag(np.linalg.inv(jw.T @ jw)) * s2, 0.0))
        except np.linalg.LinAlgError:
            std = np.full_like(x, np.inf)
        w = w_new
        if np.all(change <= 0.01 * std + 1e-15 * np.abs(x)):
            break
    return x, w


def _solve(
    model: str, theta0: FloatArray, mag: FloatArray, radius: float, robust: bool, f_scale: float, max_samples: int
) -> Refined:
    sub = mag if len(mag) <= max_samples else mag[np.linspace(0, len(mag) - 1, max_samples).astype(np.int64)]
    theta, w_sub = robust_lm(
        lambda th: residuals(model, th, sub, radius),
        lambda th: jacobian(model, th, sub, radius),
        theta0,
        f_scale,
        robust=robust,
    )
    r_sub = residuals(model, theta, sub, radius)
    covariance, condition, s2 = normal_stats(jacobian(model, theta, sub, radius), r_sub, w_sub)
    r = r_sub if sub is mag else residuals(model, theta, mag, radius)
    weights = w_sub if sub is mag else (cauchy_weights(r, f_scale) if robust else np.ones_like(r))
    lmat, b, r0 = unpack(model, theta, radius)
    return Refined(
        model=model,
        soft_iron=lmat,
        hard_iron=np.array(b, dtype=float),
        radius=r0,
        params=theta,
        covariance=covariance,
        residuals=r,
        sigma=float(np.sqrt(s2)),
        weights=weights,
        condition=condition,
        cost=float(0.5 * np.sum(f_scale**2 * np.log1p((r / f_scale) ** 2))),
    )
