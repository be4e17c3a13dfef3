"""``fit``: from raw samples to a checked :class:`~headingkit.calibration.result.Calibration`.

Pipeline: validate and drop non-finite rows → shape of the point cloud (degenerate, planar?) → model(s):
algebraic ellipsoid start (:mod:`.ellipsoid`, one outlier-screening pass) → robust geometric refinement
(:mod:`.refine`) → model choice (``auto``: well-conditioned models only, lowest BIC on a common robust loss) →
scale to ``H`` → alignment rotation from the dip when the accelerometer is given (:mod:`.alignment`) → coverage,
expected heading error → sanity gates. Every refusal is a :class:`CalibrationError` with a named reason.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from headingkit.calibration.accuracy import DEFAULT_DIP_DEG, heading_sigma_deg
from headingkit.calibration.alignment import estimate_alignment
from headingkit.calibration.coverage import coverage, spread
from headingkit.calibration.ellipsoid import fit_ellipsoid, lower_triangular_root
from headingkit.calibration.gravity import GravityEstimate, estimate_gravity
from headingkit.calibration.ground import PlanarFit, fit_ground, fit_planar, ground_unpack
from headingkit.calibration.models import FIT_MODELS
from headingkit.calibration.refine import Refined, refine, robust_sigma, unpack
from headingkit.calibration.result import Calibration, suggest_units
from headingkit.conventions import MAG_UNITS_UT, FloatArray
from headingkit.errors import CalibrationError, ConfigError, InputError
from headingkit.ranges import check_range

_SPHERE_MODELS = ("offset", "diag", "full")


@dataclass(frozen=True, slots=True, kw_only=True)
class FitSettings:
    """Settings of :func:`fit` (the vehicle config's ``[calibration]`` options).

    Attributes:
        min_samples: fewest valid samples accepted (default 10, ≥ 10).
        planar_ratio: raw point cloud counts as planar when its smallest/largest principal extent is below this
            (default 0.15; yaw-only driving with ±5° tilt gives about 0.05, a full tumble 0.6–1).
        max_condition: largest condition number of ``K_c`` accepted (default 4.0; soft iron rarely exceeds 1.5).
        max_jacobian_condition: a model whose refinement Jacobian is worse conditioned than this is not
            identifiable from the data (default 1e3).
        max_offset_ratio: largest ``‖b‖ / H`` accepted (default 20).
        max_offset: largest ``‖b‖`` in field units (sensor range), or 0 to use only the ratio (default 0).
        field_range: ``(low, high)`` plausible field strength in the input unit, or ``()`` to skip
            (default ``()``: unit-agnostic; the CLI passes (10, 100) for µT).
        min_coverage: smallest sphere coverage accepted for the sphere models (default 0.05).
        misfit_bic: refuse when an unidentifiable bigger model beats the chosen one by more than this BIC margin
            (default 10: "very strong" evidence that the smaller models are wrong).
        max_heading_error_deg: refuse when the expected heading error exceeds this, deg (default 2.0).
        min_azimuth_coverage: planar/ground models need the calibrated horizontal field in at least this fraction
            of 16 azimuth sectors, i.e. the vehicle must turn (default 0.75).
        max_planar_residual: planar/ground models refuse when the residual RMS exceeds this fraction of the
            horizontal field (the samples do not trace an ellipse; default 0.3 — tilt alone adds
            ``Z sin(tilt)``, 0.2 of the horizontal field at 5° tilt and 64° dip, to the 2-D model's residual).
        max_acc_deviation: samples whose specific-force magnitude differs from the median by more than this
            fraction are not quasi-static and are left out of the gravity-based estimates (default 0.03).
        min_attitude_coverage: the alignment rotation is only estimated when the quasi-static gravity directions
            cover at least this fraction of the equal-area sphere grid (default 0.25): a few distinct poses cannot
            determine it.
        ground_convention: frame convention of the ``ground`` model: ``"lower"`` (lower-triangular ``K_c``, as
            the sphere models), ``"symmetric"`` (physical soft iron) or ``"auto"`` (default: fit both, keep the
            lower residual — a convention that cannot represent the sensor's tilt-axis rotation misfits visibly).
            A yaw-only drive cannot observe a rotation about the vertical, so this choice fixes the heading frame.
        max_vertical_gain_ratio: the ``ground`` model refuses when the vertical gain differs from the horizontal
            ones by more than this factor either way (default 1.35); the usual cause
            is gravity directions corrupted by dynamic acceleration.
        robust: robust (Cauchy) loss in the refinement (default True).
        loss_scale_sigma: Cauchy scale in robust standard deviations (default 3.0).
        outlier_sigma: samples beyond this many robust σ are screened out of the algebraic start (default 5.0).
        max_vehicle_tilt_deg: with the accelerometer, data whose gravity directions stay within this of their mean
            (95th percentile) come from a vehicle that only yaws, however far the field's point cloud is from a
            plane (at a high dip a few degrees of road tilt spread it), deg (default 15.0).
        unobservable_yaw_deg: 1σ of what a yaw-only drive cannot see, the magnetometer's rotation about the vertical
            (its alignment to the IMU, the part of the soft iron the ``K_c`` convention fixes), deg; added to the
            expected heading error of the ``ground`` and ``planar`` models (default 1.0, a MEMS magnetometer's
            alignment; 0 for the estimation noise alone). A heading reference removes it (GNSS course, offline).
    """

    min_samples: int = 10
    planar_ratio: float = 0.15
    max_condition: float = 4.0
    max_jacobian_condition: float = 1e3
    max_offset_ratio: float = 20.0
    max_offset: float = 0.0
    field_range: tuple[float, ...] = ()
    min_coverage: float = 0.05
    misfit_bic: float = 10.0
    max_heading_error_deg: float = 2.0
    min_azimuth_coverage: float = 0.75
    max_planar_residual: float = 0.3
    max_acc_deviation: float = 0.03
    min_attitude_coverage: float = 0.25
    ground_convention: str = "auto"
    max_vertical_gain_ratio: float = 1.35
    robust: bool = True
    loss_scale_sigma: float = 3.0
    outlier_sigma: float = 5.0
    max_vehicle_tilt_deg: float = 15.0
    unobservable_yaw_deg: float = 1.0

    def __post_init__(self) -> None:
        check_range("FitSettings", "min_samples", self.min_samples, 10, 10**9, integer=True)
        check_range("FitSettings", "planar_ratio", self.planar_ratio, 0.0, 1.0)
        check_range("FitSettings", "max_condition", self.max_condition, 1.0, 1e6)
        check_range("FitSettings", "max_jacobian_condition", self.max_jacobian_condition, 1.0, 1e16)
        check_range("FitSettings", "max_offset_ratio", self.max_offset_ratio, 0.0, 1e6)
        check_range("FitSettings", "max_offset", self.max_offset, 0.0, 1e12)
        check_range("FitSettings", "min_coverage", self.min_coverage, 0.0, 1.0)
        check_range("FitSettings", "misfit_bic", self.misfit_bic, 0.0, 1e9)
        check_range("FitSettings", "max_heading_error_deg", self.max_heading_error_deg, 0.0, 180.0)
        check_range("FitSettings", "min_azimuth_coverage", self.min_azimuth_coverage, 0.0, 1.0)
        check_range("FitSettings", "max_planar_residual", self.max_planar_residual, 0.0, 1.0)
        check_range("FitSettings", "loss_scale_sigma", self.loss_scale_sigma, 0.5, 100.0)
        check_range("FitSettings", "outlier_sigma", self.outlier_sigma, 1.0, 1000.0)
        if self.ground_convention not in ("auto", "lower", "symmetric"):
            raise ConfigError(f"ground_convention (={self.ground_convention!r}) must be 'auto', 'lower' or 'symmetric'")
        check_range("FitSettings", "max_acc_deviation", self.max_acc_deviation, 0.0, 1.0)
        check_range("FitSettings", "min_attitude_coverage", self.min_attitude_coverage, 0.0, 1.0)
        check_range("FitSettings", "max_vertical_gain_ratio", self.max_vertical_gain_ratio, 1.0, 100.0)
        check_range("FitSettings", "max_vehicle_tilt_deg", self.max_vehicle_tilt_deg, 0.0, 90.0)
        check_range("FitSettings", "unobservable_yaw_deg", self.unobservable_yaw_deg, 0.0, 45.0)
        fr = self.field_range
        if fr and not (len(fr) == 2 and 0.0 <= fr[0] < fr[1]):
            raise ConfigError(f"field_range (={fr!r}) must be () or (low, high) with 0 ≤ low < high")


# ------------------------------------------------------------------------------------------------ inputs
def _validate(mag: ArrayLike, accel: ArrayLike | None) -> tuple[FloatArray, FloatArray | None, np.ndarray]:
    try:
        m = np.asarray(mag, dtype=float)
    except (TypeError, ValueError) as err:
        raise InputError(f"magnetometer samples are not numeric: {err}") from err
    if m.ndim != 2 or m.shape[1] != 3:
        raise InputError(f"magnetometer samples must have shape (N, 3), got {m.shape}")
    a = None
    good = np.all(np.isfinite(m), axis=1)
    if accel is not None:
        try:
            a = np.asarray(accel, dtype=float)
        except (TypeError, ValueError) as err:
            raise InputError(f"accelerometer samples are not numeric: {err}") from err
        if a.shape != m.shape:
            raise InputError(f"accelerometer samples must have the magnetometer's shape {m.shape}, got {a.shape}")
        good &= np.all(np.isfinite(a), axis=1) & (np.linalg.norm(np.nan_to_num(a), axis=1) > 0)
    return m[good], (a[good] if a is not None else None), good


# ------------------------------------------------------------------------------------------------ sphere models
def _algebraic_start(mag: FloatArray, settings: FitSettings) -> tuple[FloatArray, FloatArray, float] | None:
    """``(L0, b0, H0)`` from the algebraic fit, with one pass that screens gross outliers; None if it fails."""
    subset = mag
    for _ in range(2):
        try:
            e = fit_ellipsoid(subset)
            l_unit = lower_triangular_root(e.shape)
        except (CalibrationError, np.linalg.LinAlgError):
            return None
        h0 = float(np.linalg.det(e.shape) ** (-1.0 / 6.0))
        l0, b0 = h0 * l_unit, e.centre
        r = np.linalg.norm((mag - b0) @ l0.T, axis=1) - h0
        sigma = robust_sigma(r, 1e-12 * h0)
        inliers = np.abs(r - np.median(r)) <= settings.outlier_sigma * sigma
        if inliers.all() or inliers.sum() < max(settings.min_samples, len(mag) // 2) or subset is not mag:
            return l0, b0, h0
        subset = mag[inliers]
    return l0, b0, h0


def _refine_model(
    model: str, mag: FloatArray, start: tuple[FloatArray, FloatArray, float] | None, settings: FitSettings
) -> Refined:
    if start is None:
        b0 = mag.mean(axis=0)
        h0 = float(np.sqrt(np.mean(np.sum((mag - b0) ** 2, axis=1))))
        l0 = np.eye(3)
    else:
        l0, b0, h0 = start
    if model == "offset":
        radius = float(np.median(np.linalg.norm(mag - b0, axis=1)))
        return refine(
            "offset", mag, np.eye(3), b0, radius, robust=settings.robust, loss_scale_sigma=settings.loss_scale_sigma
        )
    if model == "diag":
        l0 = np.diag(np.sqrt(np.sum(l0 * l0, axis=0)))
    return refine(model, mag, l0, b0, h0, robust=settings.robust, loss_scale_sigma=settings.loss_scale_sigma)  # type: ignore[arg-type]


def _bic(r: FloatArray, n_params: int, f_scale: float) -> float:
    """BIC on a common Cauchy loss ``Σ f² ln(1 + r²/f²)`` (so models fitted with different scales compare)."""
    n = r.size
    cost = float(np.sum(f_scale**2 * np.log1p((r / f_scale) ** 2)))
    return n * np.log(max(cost / n, 1e-300)) + n_params * np.log(n)


def _choose(mag: FloatArray, model: str, settings: FitSettings) -> tuple[Refined, str]:
    start = _algebraic_start(mag, settings)
    if model != "auto":
        ref = _refine_model(model, mag, start, settings)
        if not ref.condition < settings.max_jacobian_condition:
            raise CalibrationError(
                "ill_conditioned",
                f"the {model} model is not identifiable from these samples "
                f"(Jacobian condition {ref.condition:.3g}); try a smaller model",
            )
        return ref, f"{model} requested"
    fits = {m: _refine_model(m, mag, start, settings) for m in _SPHERE_MODELS}
    usable = {m: f for m, f in fits.items() if f.condition < settings.max_jacobian_condition}
    noise = min(f.sigma for f in fits.values())
    f_scale = settings.loss_scale_sigma * max(noise, 1e-12)
    bic = {m: _bic(f.residuals, f.n_params, f_scale) for m, f in fits.items()}
    parts = ", ".join(f"{m} {bic[m]:.1f}" + ("" if m in usable else " (ill-conditioned)") for m in _SPHERE_MODELS)
    if not usable:
        raise CalibrationError("ill_conditioned", f"no model is identifiable from these samples (BIC {parts})")
    best = min(usable, key=lambda m: bic[m])
    best_any = min(bic, key=lambda m: bic[m])
    if bic[best] - bic[best_any] > settings.misfit_bic:
        # A bigger model fits much better but the data cannot pin it down: the identifiable ones are wrong.
        raise CalibrationError(
            "insufficient_coverage",
            f"the samples need the {best_any} model (BIC {parts}) but do not determine it (Jacobian condition "
            f"{fits[best_any].condition:.3g}); turn the sensor through more orientations — or, for a vehicle that "
            "only yaws, give the accelerometer (auto then recognises it) or use model 'planar'",
        )
    why = f"auto: lowest BIC ({parts})"
    return usable[best], why


# ------------------------------------------------------------------------------------------------ gates
def _units_hint(value: float, units: str) -> str:
    """`` (data read as uT; a field of 0.51 looks like G: use --units G)`` when another unit makes ``value`` an
    Earth field."""
    if not units or units not in MAG_UNITS_UT:
        return ""
    unit = suggest_units(value, units)
    if unit is None:
        return f" (the data was read as {units})"
    return f" (the data was read as {units}; a field of {value:.4g} looks like {unit}: use --units {unit})"


def _gates(
    cal_k: FloatArray,
    b: FloatArray,
    h_nat: float,
    field_strength: float | None,
    settings: FitSettings,
    *,
    horizontal_only: bool = False,
    units: str = "",
    dip_deg: float | None = None,
) -> None:
    """Sanity gates. ``h_nat`` is the measured field: the total field, or for a ``horizontal_only`` (planar) fit the
    horizontal one, which is judged as a total field of ``h_nat / cos(dip)`` when the dip is known, else only
    against the range's upper end (near a magnetic pole the horizontal field tends to zero)."""
    if not (np.all(np.isfinite(cal_k)) and np.all(np.isfinite(b)) and np.isfinite(h_nat)):
        raise CalibrationError("non_finite", "the fit produced non-finite parameters")
    if settings.field_range:
        low, high = settings.field_range
        measured: tuple[str, float, float] = ("measured", h_nat, low)
        if horizontal_only:
            cos_dip = float(np.cos(np.radians(dip_deg))) if dip_deg is not None else 0.0
            measured = (
                ("measured (horizontal / cos dip)", h_nat / cos_dip, low)
                if cos_dip > 0.05
                else ("measured", h_nat, 0.0)
            )
        for label, value, lo in (measured, ("given", field_strength, low)):
            if value is not None and not lo <= value <= high:
                raise CalibrationError(
                    "field_strength_implausible",
                    f"{label} field strength {value:.4g} is outside the plausible range [{lo:g}, {high:g}]"
                    + _units_hint(value, units),
                )
    cond = float(np.linalg.cond(cal_k[:2, :2] if horizontal_only else cal_k))
    if not cond <= settings.max_condition:
        raise CalibrationError(
            "ill_conditioned",
            f"soft-iron matrix condition {cond:.3g} exceeds "
            f"{settings.max_condition:g}: distortion implausible or samples inconsistent",
        )
    offset = float(np.linalg.norm(b))
    if settings.max_offset and offset > settings.max_offset:
        raise CalibrationError(
            "offset_out_of_range", f"hard-iron offset {offset:.4g} exceeds the sensor range {settings.max_offset:g}"
        )
    if offset > settings.max_offset_ratio * h_nat:
        raise CalibrationError(
            "offset_out_of_range",
            f"hard-iron offset {offset:.4g} is more than {settings.max_offset_ratio:g}× the field strength {h_nat:.4g}",
        )


def _heading_gate(sigma_deg: float, model: str, settings: FitSettings) -> None:
    if not sigma_deg <= settings.max_heading_error_deg:
        raise CalibrationError(
            "poorly_determined",
            f"the {model} calibration would give an expected heading error of {sigma_deg:.3g}° (1σ; maximum "
            f"{settings.max_heading_error_deg:g}°): more samples or more orientations needed",
        )


def _azimuth_coverage(calibrated: FloatArray, n_sectors: int = 16) -> float:
    """Fraction of ``n_sectors`` azimuth sectors hit by the calibrated horizontal field (x, y)."""
    az = np.arctan2(calibrated[:, 1], calibrated[:, 0])
    cells = np.clip(((az + np.pi) / (2 * np.pi) * n_sectors).astype(int), 0, n_sectors - 1)
    return float(np.unique(cells).size / n_sectors)


# ------------------------------------------------------------------------------------------------ fit
def fit(
    mag: ArrayLike,
    *,
    accel: ArrayLike | None = None,
    gyro: ArrayLike | None = None,
    t: ArrayLike | None = None,
    model: str = "auto",
    field_strength: float | None = None,
    dip_deg: float | None = None,
    settings: FitSettings | None = None,
    units: str = "",
) -> Calibration:
    """Fit a magnetometer calibration.

    Args:
        mag: raw magnetometer samples (N, 3), any field unit; non-finite rows are dropped and counted.
        accel: accelerometer specific force (N, 3), same sensor frame and instants, any unit, or ``None``. Enables
            the alignment rotation (sphere models) and the ``ground`` model, and tells a vehicle that only yaws.
        gyro: angular rate (N, 3), rad/s, same frame and instants, with ``t`` (N,) s: the ``ground`` model then
            uses a gyro-aided gravity estimate (:mod:`headingkit.calibration.gravity`) instead of the raw
            accelerometer, and leaves the samples it cannot trust (manoeuvres) out.
        model: ``auto`` | ``offset`` | ``diag`` | ``full`` | ``planar`` | ``ground``.
        field_strength: expected ``H`` (field unit) to scale to, or ``None`` (then ``det K_c = 1`` and ``H`` is the
            measured radius).
        dip_deg: expected dip, deg (required by ``ground``; otherwise used for the accuracy figure).
        settings: :class:`FitSettings` (defaults if ``None``).
        units: field unit label carried into the result.

    Returns:
        A :class:`Calibration` that passed every gate.

    Raises:
        InputError: wrong shapes or non-numeric input.
        CalibrationError: named refusals — ``too_few_samples``, ``degenerate_data``, ``planar_data``,
            ``missing_reference``, ``not_ellipsoid``, ``ill_conditioned``, ``offset_out_of_range``,
            ``field_strength_implausible``, ``insufficient_coverage``, ``poorly_determined``, ``non_finite``.
    """
    settings = settings or FitSettings()
    if model not in FIT_MODELS:
        raise ConfigError(f"model (={model!r}) must be one of {', '.join(FIT_MODELS)}")
    if field_strength is not None and not (np.isfinite(field_strength) and field_strength > 0):
        raise ConfigError(f"field_strength (={field_strength}) must be finite and > 0")
    if dip_deg is not None and not (np.isfinite(dip_deg) and -90.0 <= dip_deg <= 90.0):
        raise ConfigError(f"dip_deg (={dip_deg}) must be in [-90, 90]")
    gravity = _gravity_estimate(mag, accel, gyro, t)
    m, a, good = _validate(mag, accel)
    n_dropped = int(good.size - good.sum())
    if gravity is not None:
        gravity = GravityEstimate(
            gravity.down[good], gravity.trusted[good], gravity.quiet[good], gravity.bias[good], gravity.stops
        )
    if len(m) < settings.min_samples:
        raise CalibrationError(
            "too_few_samples",
            f"{len(m)} valid samples ({n_dropped} non-finite dropped); at least {settings.min_samples} needed",
        )
    shape = spread(m)
    if shape.singular_values[0] <= 1e-12 * max(float(np.abs(m).max()), 1e-300):
        raise CalibrationError(
            "degenerate_data", "all magnetometer samples are identical: the sensor is stuck or the vehicle never turned"
        )
    if shape.linearity < 0.02:
        raise CalibrationError("degenerate_data", "the magnetometer samples lie on a line: the vehicle never turned")
    tilt = _tilt_spread_deg(a, gravity, settings)
    planar = shape.planarity < settings.planar_ratio or (tilt is not None and tilt < settings.max_vehicle_tilt_deg)
    why = _yaw_only_reason(shape.planarity, tilt, settings)
    common = {"n_samples": len(m), "n_dropped": n_dropped, "units": units}
    if model == "ground" or (model == "planar") or (planar and model == "auto"):
        vertical = _VerticalReference.of(a, gravity)
        return _fit_planar_family(m, vertical, model, planar, field_strength, dip_deg, why, common, settings)
    if planar:
        raise CalibrationError(
            "planar_data",
            f"{why}: a vehicle that only yaws cannot determine the {model} model; use model 'auto' (it chooses "
            "planar or ground; give the location for ground) or give tilted samples",
        )
    ref, reason = _choose(m, model, settings)
    return _finish_sphere(m, a, ref, reason, field_strength, dip_deg, common, settings)


def _finish_sphere(
    m: FloatArray,
    a: FloatArray | None,
    ref: Refined,
    reason: str,
    field_strength: float | None,
    dip_deg: float | None,
    common: dict[str, Any],
    settings: FitSettings,
) -> Calibration:
    warnings: list[str] = []
    if ref.model == "offset":
        k_nat, h_nat = np.eye(3), ref.radius
    else:
        delta = float(abs(np.linalg.det(ref.soft_iron)) ** (1.0 / 3.0))
        k_nat, h_nat = ref.soft_iron / delta, ref.radius / delta
    h_out = float(field_strength) if field_strength is not None else h_nat
    k = k_nat * (h_out / h_nat)
    b = ref.hard_iron
    _gates(k, b, h_nat, field_strength, settings, units=common.get("units", ""))
    cal_raw = (m - b) @ k.T
    cov_dirs = coverage(cal_raw)
    if cov_dirs < settings.min_coverage:
        raise CalibrationError(
            "insufficient_coverage",
            f"samples cover {cov_dirs:.0%} of directions (minimum "
            f"{settings.min_coverage:.0%}): turn the sensor through more orientations",
        )
    rotation, rot_cov, estimated, dip_est = np.eye(3), None, False, None
    if a is not None:
        norm_a = np.linalg.norm(a, axis=1)
        quasi_static = np.abs(norm_a / np.median(norm_a) - 1.0) <= settings.max_acc_deviation
        attitudes = coverage(-a[quasi_static]) if quasi_static.any() else 0.0
        if attitudes < settings.min_attitude_coverage:
            al = None
            warnings.append(
                f"alignment not estimated: the quasi-static gravity directions cover {attitudes:.0%} of the sphere "
                f"(need {settings.min_attitude_coverage:.0%}); frame convention: lower-triangular K_c"
            )
        else:
            al = estimate_alignment(cal_raw[quasi_static], a[quasi_static], dip_deg=dip_deg)
            dip_est = al.dip_deg
        if al is None:
            pass
        elif al.observable:
            # "Identity suffices": the data show no rotation worth applying; its (small) uncertainty is not counted.
            rotation, estimated = al.rotation, True
            rot_cov = None if al.note else al.covariance
        else:
            warnings.append(
                f"alignment rotation not observable from these attitudes ({al.note}); frame convention: "
                "lower-triangular K_c"
            )
    elif ref.model == "full":
        warnings.append(
            "no accelerometer data: alignment not estimated; frame convention: lower-triangular K_c "
            "(sensor x axis and xy plane kept)"
        )
    dip_use = dip_deg if dip_deg is not None else (dip_est if dip_est is not None else DEFAULT_DIP_DEG)
    radius = ref.radius
    sigma_deg = heading_sigma_deg(
        lambda th: unpack(ref.model, th, radius)[:2],
        ref.params,
        ref.covariance,
        rotation=rotation,
        rotation_covariance=rot_cov,
        field_strength=h_out,
        dip_deg=dip_use,
    )
    _heading_gate(sigma_deg, ref.model, settings)
    inl = ref.weights > 0.5
    r_final = np.linalg.norm(cal_raw, axis=1) - h_out
    return Calibration(
        soft_iron=k,
        hard_iron=b,
        rotation=rotation,
        field_strength=h_out,
        model=ref.model,
        residual_rms=float(np.sqrt(np.mean(r_final[inl] ** 2))) if inl.any() else float("nan"),
        coverage=cov_dirs,
        expected_heading_error_deg=sigma_deg,
        reason=reason,
        warnings=tuple(warnings),
        dip_deg=dip_est if dip_est is not None else dip_deg,
        rotation_estimated=estimated,
        n_outliers=int(np.count_nonzero(~inl)),
        **common,
    )


@dataclass(frozen=True, slots=True)
class _PlanarChoice:
    """The planar-family fit chosen (``ground`` or ``planar``), with what its finish needs."""

    name: str
    fit: PlanarFit
    reason: str
    unpack: Callable[[FloatArray], tuple[FloatArray, FloatArray]]
    dip_deg: float
    warnings: list[str]


def _fit_planar_family(
    m: FloatArray,
    vertical: _VerticalReference | None,
    model: str,
    planar: bool,
    field_strength: float | None,
    dip_deg: float | None,
    why: str,
    common: dict[str, Any],
    settings: FitSettings,
) -> Calibration:
    """``ground`` when the vertical is observable (gravity, dip and H known), else — or when ``auto``'s ground fit
    is refused — ``planar``; refusals and warnings name what the data lack."""
    if field_strength is None and dip_deg is not None and vertical is not None:
        field_strength = _field_from_horizontal(m, dip_deg)  # the input unit is unknown: H from the data and dip
    missing = _missing_for_ground(vertical, field_strength, dip_deg)
    if model == "ground" and missing:
        raise CalibrationError("missing_reference", f"the ground model needs {'; '.join(missing)}")
    if vertical is not None and not vertical.gyro_aided:
        missing = [*missing, "the gyro and time (columns gx,gy,gz and t) for gravity through the manoeuvres"]
    refused = ""
    if vertical is not None and field_strength is not None and dip_deg is not None and model in ("ground", "auto"):
        sub = vertical.trusted
        try:
            choice = _ground_choice(m[sub], vertical, model, planar, field_strength, dip_deg, why, settings)
            return _finish_planar_family(m[sub], choice, field_strength, dip_deg, common, settings)
        except CalibrationError as err:
            if model == "ground":
                raise
            refused = f"the ground fit was refused ({err.reason}: {err.detail})"
    choice = _planar_choice(m, model, field_strength, dip_deg, why, refused, missing, settings)
    return _finish_planar_family(m, choice, field_strength, dip_deg, common, settings)


@dataclass(frozen=True, slots=True)
class _VerticalReference:
    """What the ground model knows of the vertical: the specific force of gravity per sample, which samples to use,
    and where it came from."""

    gravity: FloatArray
    trusted: np.ndarray
    source: str
    gyro_aided: bool

    @staticmethod
    def of(a: FloatArray | None, gravity: GravityEstimate | None) -> _VerticalReference | None:
        if a is None:
            return None
        if gravity is None:
            return _VerticalReference(a, np.ones(len(a), dtype=bool), "accelerometer", False)
        source = (
            f"gyro-aided gravity ({gravity.trusted.mean():.0%} of the samples trusted, gyro bias from "
            f"{gravity.stops} s standing still)"
        )
        return _VerticalReference(gravity.specific_force, gravity.trusted, source, True)


def _gravity_estimate(
    mag: ArrayLike, accel: ArrayLike | None, gyro: ArrayLike | None, t: ArrayLike | None
) -> GravityEstimate | None:
    """The gyro-aided gravity estimate when gyro, t and accel are all given (the fit's frame and instants)."""
    if gyro is None and t is None:
        return None
    if gyro is None or t is None or accel is None:
        raise InputError("the gyro-aided gravity estimate needs gyro, t and accel together")
    n = np.asarray(mag).shape[0] if np.ndim(mag) == 2 else -1
    if np.shape(gyro) != (n, 3) or np.shape(t) != (n,):
        raise InputError(f"gyro must have shape ({n}, 3) and t shape ({n},), got {np.shape(gyro)}, {np.shape(t)}")
    return estimate_gravity(np.asarray(t, dtype=float), np.asarray(gyro, dtype=float), np.asarray(accel, dtype=float))


def _tilt_spread_deg(a: FloatArray | None, gravity: GravityEstimate | None, settings: FitSettings) -> float | None:
    """95th percentile of the angle between each gravity direction and their mean, deg (None without accel):
    the gyro-aided estimate's where trusted, else the quasi-static accelerometer's."""
    if a is None:
        return None
    if gravity is not None and gravity.trusted.any():
        down = gravity.down[gravity.trusted]
    else:
        norm = np.linalg.norm(a, axis=1)
        quiet = np.abs(norm / np.median(norm) - 1.0) <= settings.max_acc_deviation
        if not quiet.any():
            return None
        down = -a[quiet] / norm[quiet, None]
    mean = down.mean(axis=0)
    mean /= np.linalg.norm(mean)
    return float(np.percentile(np.degrees(np.arccos(np.clip(down @ mean, -1.0, 1.0))), 95))


def _yaw_only_reason(planarity: float, tilt_deg: float | None, settings: FitSettings) -> str:
    """Why the data count as a yaw-only drive (or what they look like)."""
    parts = [f"field extent ratio {planarity:.3f}" + (" < " if planarity < settings.planar_ratio else " ≥ ")]
    parts[0] += f"{settings.planar_ratio:g}"
    if tilt_deg is not None:
        parts.append(f"gravity within {tilt_deg:.1f}° of its mean (95 %)")
    return "yaw-only drive (" + ", ".join(parts) + ")"


def _missing_for_ground(
    vertical: _VerticalReference | None, field_strength: float | None, dip_deg: float | None
) -> list[str]:
    """What a yaw-only drive lacks for the ground model (the gyro is advice on top, see the caller)."""
    out = []
    if vertical is None:
        out.append("the accelerometer (columns ax,ay,az)")
    if field_strength is None or dip_deg is None:
        out.append("the field strength and dip (the location: --lat-deg/--lon-deg, or field_strength and dip_deg)")
    return out


def _field_from_horizontal(m: FloatArray, dip_deg: float) -> float:
    """``H`` in the input's (unknown) unit: the horizontal radius of a planar fit over ``cos(dip)``."""
    return float(fit_planar(m).field_strength / np.cos(np.radians(dip_deg)))


def _ground_choice(
    m: FloatArray,
    vertical: _VerticalReference,
    model: str,
    planar: bool,
    field_strength: float,
    dip_deg: float,
    why: str,
    settings: FitSettings,
) -> _PlanarChoice:
    """The ``ground`` fit (gravity, H and dip known; ``m`` the trusted samples), in the better-fitting ``K_c``
    convention."""
    a = vertical.gravity[vertical.trusted]
    candidates = ("lower", "symmetric") if settings.ground_convention == "auto" else (settings.ground_convention,)
    fits: dict[str, PlanarFit] = {
        cv: fit_ground(
            m,
            a,
            field_strength=field_strength,
            dip_deg=dip_deg,
            convention=cv,
            max_acc_deviation=settings.max_acc_deviation,
        )
        for cv in candidates
    }
    # Compare on the fitted (sensor-space) residuals with one common Cauchy scale.
    out = {cv: np.ravel(_output_residuals(f)) for cv, f in fits.items()}
    scale = 3.0 * min(robust_sigma(r, 1e-12 * field_strength) for r in out.values())
    rms = {cv: float(np.sqrt(np.mean(scale**2 * np.log1p((r / scale) ** 2)))) for cv, r in out.items()}
    conv = min(rms, key=lambda cv: rms[cv])
    pf = fits[conv]
    forward = np.linalg.inv(pf.soft_iron)
    gain_ratio = float(forward[2, 2] / np.sqrt(abs(forward[0, 0] * forward[1, 1])))
    if not 1.0 / settings.max_vertical_gain_ratio <= gain_ratio <= settings.max_vertical_gain_ratio:
        raise CalibrationError(
            "poorly_determined",
            f"the ground fit's vertical gain is {gain_ratio:.2f}× the horizontal: the vertical terms are not "
            "determined — usually gravity directions corrupted by dynamic acceleration"
            + (
                "; give the gyro and time (columns gx,gy,gz and t) for a gravity estimate through the manoeuvres"
                if not vertical.gyro_aided
                else " that the gyro could not bridge (long manoeuvres, or no standing still for the gyro bias)"
            ),
        )
    reason = (
        f"ground requested; vertical from the {vertical.source}"
        if model == "ground"
        else f"auto: {why} with H and dip known → ground; vertical from the {vertical.source}"
    )
    if len(fits) > 1:
        parts = ", ".join(f"{cv} {v:.4g}" for cv, v in rms.items())
        reason += f"; {conv} K_c convention (robust sensor-space residual {parts})"
    else:
        reason += f"; {conv} K_c convention"

    def unpack_fn(th: FloatArray, conv: str = conv) -> tuple[FloatArray, FloatArray]:
        return ground_unpack(th, conv)

    warnings = [] if planar else ["ground model on non-planar data: a sphere model may be better"]
    left_out = int((~vertical.trusted).sum()) + len(m) - int(pf.used.sum())
    if left_out:
        warnings.append(f"{left_out} samples with dynamic acceleration (manoeuvres) left out")
    return _PlanarChoice("ground", pf, reason, unpack_fn, dip_deg, warnings)


def _output_residuals(pf: PlanarFit) -> FloatArray:
    if pf.output_residuals is None:  # pragma: no cover - fit_ground always sets them
        raise CalibrationError("internal", "ground fit without sensor-space residuals")
    return pf.output_residuals


def _planar_choice(
    m: FloatArray,
    model: str,
    field_strength: float | None,
    dip_deg: float | None,
    why: str,
    refused: str,
    missing: list[str],
    settings: FitSettings,
) -> _PlanarChoice:
    """The reduced ``planar`` fit: only the horizontal terms (yaw-only data without a usable vertical reference)."""
    horizontal = None
    if field_strength is not None and dip_deg is not None:
        horizontal = field_strength * float(np.cos(np.radians(dip_deg)))
    pf = fit_planar(m, horizontal_strength=horizontal)
    if model == "planar":
        reason = "planar requested"
    elif refused:
        reason = f"auto: {why}; {refused} → planar, only the horizontal terms"
    else:
        reason = f"auto: {why}, no vertical reference → planar, only the horizontal terms are observable"
    advice = "; ".join(missing) if missing else "fewer manoeuvres, or standing still for a few seconds at the start"
    warnings = [
        "vertical hard iron and soft iron unobservable from these data: z left uncalibrated (heading is right on "
        f"level ground only); for the ground model give {advice}"
    ]
    r0 = float(pf.params[-1])

    def unpack_fn(th: FloatArray) -> tuple[FloatArray, FloatArray]:
        k = np.eye(3)
        k[:2, :2] = [[th[0], 0.0], [th[1], th[2]]]
        return k / r0, np.array([th[3], th[4], 0.0])

    # only the horizontal is calibrated: quote the level, horizontal-field figure (dip 0)
    return _PlanarChoice("planar", replace(pf, params=pf.params[:5]), reason, unpack_fn, 0.0, warnings)


def _finish_planar_family(
    m: FloatArray,
    choice: _PlanarChoice,
    field_strength: float | None,
    dip_deg: float | None,
    common: dict[str, Any],
    settings: FitSettings,
) -> Calibration:
    """Gates, expected heading error, residual and coverage checks of a planar-family fit; the calibration."""
    pf, name, unpack_fn, dip_use, warnings, reason = (
        choice.fit,
        choice.name,
        choice.unpack,
        choice.dip_deg,
        choice.warnings,
        choice.reason,
    )
    k, b = pf.soft_iron, pf.hard_iron
    try:
        _gates(
            k,
            b,
            pf.field_strength,
            field_strength if name == "ground" else None,
            settings,
            horizontal_only=name == "planar",
            units=common.get("units", ""),
            dip_deg=dip_deg,
        )
    except CalibrationError as err:
        if err.reason != "ill_conditioned":
            raise
        raise CalibrationError(
            err.reason, f"{err.detail}; on a yaw-only drive: too little of the circle — drive full circles both ways"
        ) from err
    if not pf.condition < settings.max_jacobian_condition:
        raise CalibrationError(
            "ill_conditioned",
            f"the {name} model is not identifiable from these samples (Jacobian condition {pf.condition:.3g})",
        )
    cal = (m - b) @ k.T
    sigma_deg = heading_sigma_deg(
        unpack_fn, pf.params, pf.covariance, rotation=np.eye(3), field_strength=pf.field_strength, dip_deg=dip_use
    )
    sigma_deg = float(np.hypot(sigma_deg, settings.unobservable_yaw_deg))  # the rotation about the vertical
    inl = pf.weights > 0.5
    if name == "ground":
        r_final = np.linalg.norm(cal, axis=1) - pf.field_strength
        horizontal_strength = pf.field_strength * float(np.cos(np.radians(dip_use)))
    else:
        r_final = np.linalg.norm(cal[:, :2], axis=1) - pf.field_strength
        horizontal_strength = pf.field_strength
    rms = float(np.sqrt(np.mean(r_final[pf.used][inl] ** 2)))
    if rms > settings.max_planar_residual * horizontal_strength:
        raise CalibrationError(
            "not_ellipsoid",
            f"the horizontal samples do not trace an ellipse (residual RMS {rms:.3g} is "
            f"{rms / horizontal_strength:.1%} of the horizontal field): not a vehicle turning on level ground",
        )
    az = _azimuth_coverage(cal)
    if az < settings.min_azimuth_coverage:
        raise CalibrationError(
            "insufficient_coverage",
            f"the vehicle turned through only {az:.0%} of the compass (minimum {settings.min_azimuth_coverage:.0%}):"
            " drive full circles both ways",
        )
    _heading_gate(sigma_deg, name, settings)
    return Calibration(
        soft_iron=k,
        hard_iron=b,
        rotation=np.eye(3),
        field_strength=pf.field_strength,
        model=name,
        residual_rms=rms,
        coverage=coverage(cal),
        expected_heading_error_deg=sigma_deg,
        reason=reason,
        warnings=tuple(warnings),
        dip_deg=dip_deg,
        n_outliers=int(np.count_nonzero(~inl)),
        **common,
    )
