"""Refitting a candidate calibration from the coverage-balanced buffer.

Which model the buffer supports (:func:`choose_model`):

* ``"sphere"`` — sphere coverage ≥ ``min_sphere_coverage`` (the sensor was turned through enough 3-D directions):
  the calibration stage's automatic model choice on the raw samples, without gravity (the accelerometer is not
  trustworthy while being turned around), keeping the incumbent's alignment (:func:`keep_alignment`);
* ``"ring"`` — only ring coverage ≥ ``min_ring_coverage`` and the gravity direction stays within
  ``ring_max_tilt_deg`` (a vehicle that only yaws; a sensor being turned around waits for sphere coverage): the
  calibration stage's ground model, given the WMM field strength and dip when the location is known (the
  incumbent's otherwise), falling back to :func:`fit_hard_iron_update` when it refuses.

:func:`fit_hard_iron_update` is the fallback for a ring when the calibration stage refuses: it keeps the incumbent's
soft iron and alignment and re-estimates only the offset ``c`` in the incumbent-calibrated space
``y = R K (raw − b_old)`` by Gauss–Newton on

    ‖y_i − c‖ − H = 0            (every sample)
    (y_i − c) · d̂_i − H sin I = 0  (samples with a trusted accelerometer, d̂ = −a/‖a‖)

which is well-posed from a ring of headings (the norm fixes the horizontal centre, the dip the vertical one).
The norm rows alone are used when they determine ``c`` (a ring of reasonable arc with H known); the dip rows,
which carry the accelerometer's dynamic errors (turns, braking), are added only when they do not. Each group of
rows is weighted by its robust spread (MAD) and Huber-clipped.
Each group of rows is weighted by its robust spread (MAD) and Huber-clipped, so the accelerometer's dynamic errors
in the dip rows cannot pull the solution.
The new hard iron is ``b_old + (R K)⁻¹ c``.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from headingkit.calibration.fitting import FitSettings
from headingkit.errors import CalibrationError
from headingkit.fusion.wmm import EarthField
from headingkit.recal.buffer import BufferData, CoverageBuffer
from headingkit.recal.gates import median_dip
from headingkit.recal.residual import CalibrationLike
from headingkit.recal.settings import RecalSettings

_MAD_TO_SIGMA = 1.4826
_COND_NORM_ONLY = 1e4
"""Norm rows alone are used when their weighted normal matrix is at least this well conditioned."""
_COND_MAX = 1e8

Fitter = Callable[[BufferData, CalibrationLike, str, EarthField | None], CalibrationLike]
"""``fitter(data, incumbent, model, earth_field) -> candidate``; raises :class:`CalibrationError` to refuse."""


def choose_model(buffer: CoverageBuffer, settings: RecalSettings) -> str | None:
    """``"sphere"``, ``"ring"`` or None (not enough coverage yet) for the buffer's current contents."""
    if buffer.sphere_coverage() >= settings.min_sphere_coverage:
        return "sphere"
    if buffer.tilt_spread_deg() <= settings.ring_max_tilt_deg and buffer.ring_coverage() >= settings.min_ring_coverage:
        return "ring"
    return None


def _references(incumbent: CalibrationLike, data: BufferData, earth: EarthField | None) -> tuple[float, float | None]:
    """Field strength and dip (rad) to constrain a reduced fit: WMM when known, else the incumbent's."""
    if earth is not None:
        return float(earth.field_strength_ut), float(earth.dip_rad)
    dip = getattr(incumbent, "dip_deg", None)
    return float(incumbent.field_strength), (math.radians(dip) if dip is not None else median_dip(incumbent, data))


def _calibration_fit(mag: np.ndarray, **kwargs: Any) -> CalibrationLike:
    from headingkit.calibration import fit

    accepted = inspect.signature(fit).parameters
    return fit(mag, **{k: v for k, v in kwargs.items() if k in accepted and v is not None})


def fit_candidate(
    data: BufferData, incumbent: CalibrationLike, model: str, earth: EarthField | None
) -> CalibrationLike:
    """Default :data:`Fitter`: the calibration stage's fit for the buffer's model (see module docstring)."""
    if len(data) < 10:
        raise CalibrationError("too_few_samples", f"only {len(data)} buffered samples")
    ok = data.acc_ok
    strength, dip = _references(incumbent, data, earth)
    if model == "sphere":
        wmm_strength = float(earth.field_strength_ut) if earth is not None else None
        cand = _calibration_fit(data.mag, model="auto", field_strength=wmm_strength)
        return keep_alignment(cand, incumbent)
    if dip is not None and int(ok.sum()) >= 10:
        try:  # the ground model needs gravity: only the samples the EKF did not reject for dynamics
            # the gate judges the estimation noise (more data shrinks it), not the yaw no ring fit can see
            return _calibration_fit(
                data.mag[ok], accel=data.acc[ok], model="ground", field_strength=strength, dip_deg=math.degrees(dip),
                settings=FitSettings(unobservable_yaw_deg=0.0),
            )  # fmt: skip
        except CalibrationError:
            pass  # typically "poorly_determined" on a partial ring: fall back to the 3-parameter update
    return fit_hard_iron_update(data, incumbent, field_strength=strength, dip_rad=dip)


def nearest_rotation(m: np.ndarray) -> np.ndarray:
    """The proper rotation closest to ``m`` (3 × 3) in the Frobenius norm (SVD polar factor)."""
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def keep_alignment(candidate: CalibrationLike, incumbent: CalibrationLike) -> CalibrationLike:
    """Carry the incumbent's magnetometer → accelerometer alignment over to a sphere fit made without gravity.

    A magnet or toolbox changes the iron, not the mounting: with the true correction ``M = R_old K_old`` unchanged
    in shape, the new soft iron ``K_new`` needs ``R_new = M K_new⁻¹``, projected onto the rotations. A candidate
    that estimated its own rotation is returned unchanged.
    """
    if getattr(candidate, "rotation_estimated", False) or not dataclasses.is_dataclass(candidate):
        return candidate
    m_old = np.asarray(incumbent.rotation) @ np.asarray(incumbent.soft_iron)
    r_new = nearest_rotation(m_old @ np.linalg.inv(np.asarray(candidate.soft_iron)))
    return dataclasses.replace(candidate, rotation=r_new)


def fit_hard_iron_update(
    data: BufferData,
    incumbent: CalibrationLike,
    *,
    field_strength: float | None = None,
    dip_rad: float | None = None,
    iterations: int = 15,
) -> CalibrationLike:
    """Re-estimate only the hard iron of ``incumbent`` (module docstring); ``field_strength`` in the field unit."""
    m = np.asarray(incumbent.rotation) @ np.asarray(incumbent.soft_iron)
    y = np.atleast_2d(incumbent.apply(data.mag))
    strength = float(field_strength if field_strength is not None else incumbent.field_strength)
    ok = data.acc_ok & np.all(np.isfinite(data.acc), axis=1)
    use_dip = dip_rad is not None and int(ok.sum()) >= 3
    down = -data.acc[ok] / np.linalg.norm(data.acc[ok], axis=1, keepdims=True) if use_dip else np.empty((0, 3))
    y_ok = y[ok] if use_dip else np.empty((0, 3))
    target_v = strength * math.sin(dip_rad) if use_dip and dip_rad is not None else 0.0
    c, cond, cov = _gauss_newton(y, strength, None, None, 0.0, iterations)
    if use_dip and cond > _COND_NORM_ONLY:
        c, cond, cov = _gauss_newton(y, strength, y_ok, down, target_v, iterations)
    if cond > _COND_MAX:
        raise CalibrationError("ill_conditioned", "hard-iron update is not observable from these directions")
    residual = np.linalg.norm(y - c, axis=1) - strength
    b_new = np.asarray(incumbent.hard_iron) + np.linalg.solve(m, c)
    changes: dict[str, Any] = {"hard_iron": b_new, "field_strength": strength}
    # 1σ heading error from the offset's covariance: the horizontal part over the horizontal field.
    horizontal = strength * math.cos(dip_rad) if dip_rad is not None else strength * 0.5
    sigma_heading_deg = math.degrees(math.sqrt(max(float(cov[0, 0] + cov[1, 1]), 0.0)) / max(horizontal, 1e-12))
    names = {f.name for f in dataclasses.fields(incumbent)}  # type: ignore[arg-type]
    extra = {
        "residual_rms": float(np.sqrt(np.mean(residual**2))),
        "n_samples": len(data),
        "expected_heading_error_deg": sigma_heading_deg,
        "model": "offset" if getattr(incumbent, "model", "") == "identity" else getattr(incumbent, "model", ""),
        "reason": "recalibration: hard-iron update (soft iron and alignment kept)",
    }
    if dip_rad is not None:
        extra["dip_deg"] = math.degrees(dip_rad)
    changes.update({k: v for k, v in extra.items() if k in names})
    if "created_utc" in names:
        import datetime as _dt

        changes["created_utc"] = _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat().replace("+00:00", "Z")
    return dataclasses.replace(incumbent, **changes)  # type: ignore[type-var]


def _gauss_newton(
    y: np.ndarray,
    strength: float,
    y_ok: np.ndarray | None,
    down: np.ndarray | None,
    target_v: float,
    iterations: int,
) -> tuple[np.ndarray, float, np.ndarray]:
    """Offset ``c``, the condition number of the weighted normal matrix and the covariance of ``c`` (field unit²,
    from the rows weighted by their robust σ), for the hard-iron update."""
    c = np.zeros(3)
    floor = 1e-6 * strength
    j_all = np.eye(3)
    for _ in range(iterations):
        diff = y - c
        norms = np.linalg.norm(diff, axis=1)
        rows = [(norms - strength, -diff / np.maximum(norms, 1e-12)[:, None])]
        if y_ok is not None and down is not None:
            rows.append((np.sum((y_ok - c) * down, axis=1) - target_v, -down))
        r_parts, j_parts = [], []
        for r, j in rows:
            # Each group weighted by its own robust spread and Huber-clipped at 3σ.
            sigma = max(_MAD_TO_SIGMA * float(np.median(np.abs(r - np.median(r)))), floor)
            w = np.minimum(1.0, 3.0 * sigma / np.maximum(np.abs(r), 1e-300)) / sigma
            r_parts.append(r * w)
            j_parts.append(j * w[:, None])
        r_all, j_all = np.concatenate(r_parts), np.vstack(j_parts)
        step, *_ = np.linalg.lstsq(j_all, -r_all, rcond=None)
        c = c + step
        if float(np.linalg.norm(step)) < 1e-9 * strength:
            break
    jtj = j_all.T @ j_all
    cond = float(np.linalg.cond(jtj))
    cov = np.linalg.pinv(jtj) if np.isfinite(cond) else np.full((3, 3), np.inf)
    return c, cond, cov
