"""Acceptance gates for a candidate calibration, each failure with a named reason.

A candidate is accepted only if, in this order:

1. ``insufficient_coverage`` — the buffer's coverage suffices for the candidate's model (sphere coverage for the
   3-D models, ring coverage for ``ground``/``planar``);
2. ``poorly_determined`` — its ``expected_heading_error_deg`` (1σ, from the parameter covariance) is at most
   ``max_expected_heading_error_deg`` (keep collecting: more directions shrink it);
3. ``fit_residual_too_high`` — its own ``residual_rms / H`` ≤ ``max_fit_residual``;
4. ``field_strength_implausible`` — ``|H_c / H_ref − 1|`` ≤ ``max_field_strength_error`` with ``H_ref`` the WMM
   intensity when the location is known, else the incumbent's H;
5. ``dip_implausible`` — median dip of the fit samples under the candidate within ``max_dip_error_deg`` of the WMM
   dip (or the incumbent's reference dip);
6. ``parameter_change_too_large`` — ‖Δb‖/H, ‖S_new S_old⁻¹ − I‖_F and the angle of ``R_new R_oldᵀ`` bounded;
7. ``course_disagrees`` — where there is GNSS course, the candidate's heading agrees with it as well as the
   incumbent's did while trusted, within ``max_course_offset_deg`` (:mod:`headingkit.recal.course`);
8. ``insufficient_validation`` / ``no_improvement`` — on held-back recent samples its score beats the incumbent's by
   ``improvement_margin`` (score: :func:`headingkit.recal.residual.score`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from headingkit.recal.buffer import BufferData
from headingkit.recal.course import CourseCheck
from headingkit.recal.residual import CalibrationLike, dip_angle, score
from headingkit.recal.settings import RecalSettings

RING_MODELS = ("ground", "planar")
"""Models a ring of directions (yaw-only vehicle) can support."""

MIN_VALIDATION_SAMPLES = 8
"""Held-back samples needed before a candidate is judged."""


@dataclass(frozen=True, slots=True, kw_only=True)
class GateContext:
    """What the gates compare against.

    Attributes:
        sigma_norm: σ_r of the norm residual (fraction of H).
        sigma_dip_rad: σ_I of the dip residual, rad.
        incumbent_dip_rad: the incumbent's reference dip, rad, or None.
        wmm_field_strength: WMM intensity in the calibration's unit (µT), or None.
        wmm_dip_rad: WMM dip, rad, or None.
        sphere_coverage / ring_coverage: of the buffer the candidate was fitted on, 0..1.
        course: GNSS course references since the trigger and the incumbent's baseline, or None (no GNSS).
    """

    sigma_norm: float
    sigma_dip_rad: float
    incumbent_dip_rad: float | None
    wmm_field_strength: float | None
    wmm_dip_rad: float | None
    sphere_coverage: float
    ring_coverage: float
    course: CourseCheck | None = None


@dataclass(frozen=True, slots=True)
class GateResult:
    """Verdict: ``accepted``, the first failing gate's ``reason`` (``"passed"`` when accepted), and figures."""

    accepted: bool
    reason: str
    metrics: dict[str, Any] = field(default_factory=dict)
    dip_ref_rad: float | None = None


def median_dip(calibration: CalibrationLike, data: BufferData) -> float | None:
    """Median dip (rad) of the accelerometer-trusted samples of ``data`` under ``calibration`` (None if none)."""
    ok = data.acc_ok
    if not np.any(ok):
        return None
    return float(np.median(dip_angle(calibration.apply(data.mag[ok]), data.acc[ok])))


def rotation_angle_deg(r: np.ndarray) -> float:
    """Angle (deg) of a rotation matrix."""
    c = (float(np.trace(r)) - 1.0) / 2.0
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def parameter_change(candidate: CalibrationLike, incumbent: CalibrationLike) -> dict[str, float]:
    """Hard-iron change (fraction of H), soft-iron change (Frobenius) and rotation change (deg)."""
    h = float(incumbent.field_strength)
    db = float(np.linalg.norm(np.asarray(candidate.hard_iron) - np.asarray(incumbent.hard_iron))) / h
    ds = float(np.linalg.norm(np.asarray(candidate.soft_iron) @ np.linalg.inv(incumbent.soft_iron) - np.eye(3)))
    dr = rotation_angle_deg(np.asarray(candidate.rotation) @ np.asarray(incumbent.rotation).T)
    return {"hard_iron_change": db, "soft_iron_change": ds, "rotation_change_deg": dr}


def evaluate_candidate(
    candidate: CalibrationLike,
    incumbent: CalibrationLike,
    fit_data: BufferData,
    validation: BufferData,
    context: GateContext,
    settings: RecalSettings,
    *,
    requested: str | None = None,
) -> GateResult:
    """Run the gates of the module docstring in order; the first failure names the reason.

    ``requested`` is the buffer model the fit was asked for (``"sphere"``/``"ring"``); when None the candidate's
    own model name decides which coverage applies.
    """
    model = str(getattr(candidate, "model", "full"))
    m: dict[str, Any] = {
        "model": model,
        "sphere_coverage": context.sphere_coverage,
        "ring_coverage": context.ring_coverage,
        "n_fit": len(fit_data),
        "n_validation": len(validation),
    }
    ring = requested == "ring" if requested is not None else model in RING_MODELS
    enough = (
        context.ring_coverage >= settings.min_ring_coverage
        if ring
        else context.sphere_coverage >= settings.min_sphere_coverage
    )
    if not enough:
        return GateResult(False, "insufficient_coverage", m)

    expected = float(getattr(candidate, "expected_heading_error_deg", 0.0) or 0.0)
    m["expected_heading_error_deg"] = expected
    if not math.isfinite(expected) or expected > settings.max_expected_heading_error_deg:
        return GateResult(False, "poorly_determined", m)

    h_c = float(candidate.field_strength)
    fit_res = float(getattr(candidate, "residual_rms", 0.0)) / h_c
    m["fit_residual"] = fit_res
    if not math.isfinite(fit_res) or fit_res > settings.max_fit_residual:
        return GateResult(False, "fit_residual_too_high", m)

    h_ref: float | None = (
        context.wmm_field_strength if context.wmm_field_strength is not None else float(incumbent.field_strength)
    )
    if model == "planar":
        h_ref = None if context.wmm_dip_rad is None or h_ref is None else h_ref * math.cos(context.wmm_dip_rad)
    if h_ref is not None:
        m["field_strength_error"] = h_c / h_ref - 1.0
        if abs(h_c / h_ref - 1.0) > settings.max_field_strength_error:
            return GateResult(False, "field_strength_implausible", m)

    cand_dip = median_dip(candidate, fit_data) if model != "planar" else None
    dip_ref = context.wmm_dip_rad if context.wmm_dip_rad is not None else context.incumbent_dip_rad
    if cand_dip is not None:
        m["dip_deg"] = math.degrees(cand_dip)
        if dip_ref is not None:
            m["dip_error_deg"] = math.degrees(cand_dip - dip_ref)
            if abs(cand_dip - dip_ref) > math.radians(settings.max_dip_error_deg):
                return GateResult(False, "dip_implausible", m)

    change = parameter_change(candidate, incumbent)
    m.update(change)
    if (
        change["hard_iron_change"] > settings.max_hard_iron_change
        or change["soft_iron_change"] > settings.max_soft_iron_change
        or change["rotation_change_deg"] > settings.max_rotation_change_deg
    ):
        return GateResult(False, "parameter_change_too_large", m)

    if context.course is not None:
        agrees, course_metrics = context.course.judge(
            candidate, settings.max_course_offset_deg, settings.min_course_refs
        )
        m.update(course_metrics)
        if not agrees:
            return GateResult(False, "course_disagrees", m)

    if len(validation) < MIN_VALIDATION_SAMPLES:
        return GateResult(False, "insufficient_validation", m)
    common = {"sigma_norm": context.sigma_norm, "sigma_dip_rad": context.sigma_dip_rad}
    use_wmm_dip = context.wmm_dip_rad is not None
    s_new = score(
        candidate,
        validation.mag,
        validation.acc,
        validation.acc_ok,
        dip_ref_rad=context.wmm_dip_rad if use_wmm_dip else cand_dip,
        **common,
    )
    s_old = score(
        incumbent,
        validation.mag,
        validation.acc,
        validation.acc_ok,
        dip_ref_rad=context.wmm_dip_rad if use_wmm_dip else context.incumbent_dip_rad,
        **common,
    )
    m["validation_score"] = s_new
    m["incumbent_score"] = s_old
    if not (s_new <= (1.0 - settings.improvement_margin) * s_old):
        return GateResult(False, "no_improvement", m)
    return GateResult(True, "passed", m, dip_ref_rad=cand_dip)
