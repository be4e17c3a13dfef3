"""Residual monitor and sequential drift detector.

Per monitored sample (decimated to ``monitor_rate_hz``) the normalised deviation is

    x = max(|r| / θ_r, |δI| / θ_I)        θ_r = max(k σ_r, min_norm_shift),  θ_I = max(k σ_I, min_dip_shift)

(the dip term only on samples the EKF did not reject for dynamics, and once a dip reference is known), so ``x > 1``
means "beyond threshold". The norm term uses every sample by default: ‖h‖ does not depend on the vehicle's
acceleration, and an EKF with a tight accelerometer gate rejects most samples of a drive (a minute at a time has
been seen), which would leave the monitor blind; ``norm_needs_dynamics_ok`` restores the strict rule.

The robust level ``L`` is the sliding median of ``x`` over ``level_window_s``: a transient shorter than
half the window cannot move it past the upper quantiles of the nominal noise — as long as the samples are spread
evenly in time. They are not always (the EKF rejects many samples for dynamics, so a burst during steady driving
can dominate the window), hence also the short level ``S``, the median over ``short_window_s``, which drops as soon
as a burst ends. A CUSUM over the excess of both,

    g_k = max(0, g_{k−1} + Δt · clip(min(L_k, S_k) − 1, −1, 1)),

fires when ``g ≥ persist_s`` — the level must stay above threshold for a while (``persist_s`` seconds at twice the
threshold, longer for smaller shifts, and longer than any transient), which separates a persistent shift from a
burst.

σ_r comes from the calibration itself (``residual_rms / H``, floored); the dip reference is learned from the first
level window after a calibration starts unless given; σ_I then follows the spread of the nominal dip residuals
(90th percentile of |δI| / 1.645 over ``dip_learn_window_s``), because the accelerometer-derived dip carries the
vehicle's own accelerations.
"""

from __future__ import annotations

import copy
import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from headingkit.calibration.result import Calibration
from headingkit.conventions import wrap_pi
from headingkit.recal.residual import CalibrationLike, SlidingMedian
from headingkit.recal.settings import RecalSettings

_MAD_TO_SIGMA = 1.4826
_TWO_PI = 2.0 * math.pi


def _dip(hx: float, hy: float, hz: float, h_norm: float, ax: float, ay: float, az: float) -> float:
    """:func:`headingkit.recal.residual.dip_angle` of one sample, on floats (``h_norm`` = ‖h‖)."""
    a_norm = math.sqrt(ax * ax + ay * ay + az * az)
    s = -(hx * ax + hy * ay + hz * az) / max(h_norm * a_norm, 1e-12)
    return math.asin(min(1.0, max(-1.0, s)))


def _horizontal(qw: float, qx: float, qy: float, qz: float, hx: float, hy: float, hz: float) -> tuple[float, float]:
    """North and east components of ``quat_to_matrix(q) @ h`` (q normalised first, as there)."""
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    w, x, y, z = qw / n, qx / n, qy / n, qz / n
    r00, r01, r02 = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    r10, r11, r12 = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    return r00 * hx + r01 * hy + r02 * hz, r10 * hx + r11 * hy + r12 * hz


class _OneSampleApply:
    """``calibration.apply`` of one raw (3,) sample, as a float64 array.

    For a :class:`~headingkit.calibration.result.Calibration` (immutable: frozen, its arrays read-only) that is
    ``(raw − b) @ (R K)ᵀ`` — the very expression of ``Calibration.apply`` — with ``R K`` formed once here instead
    of on every call, so the numbers are the same bit for bit. Any other calibration (or input shape) goes through
    its own ``apply``.
    """

    __slots__ = ("_calibration", "_hard_iron", "_matrix_t")

    def __init__(self, calibration: CalibrationLike) -> None:
        self._calibration = calibration
        self._hard_iron: np.ndarray | None = None
        self._matrix_t: np.ndarray | None = None
        if isinstance(calibration, Calibration) and getattr(type(calibration), "apply", None) is Calibration.apply:
            self._hard_iron = calibration.hard_iron
            self._matrix_t = calibration.matrix.T

    def __call__(self, raw: np.ndarray) -> np.ndarray:
        """Calibrated field (3,) of the raw field ``raw`` (float64)."""
        if self._matrix_t is not None and raw.shape == (3,):
            return (raw - self._hard_iron) @ self._matrix_t
        return np.asarray(self._calibration.apply(raw), dtype=float)


class AngleChannel:
    """An angular residual (dip or heading) with a learned reference and a spread that follows the data.

    The reference is the median of the first ``level_window_s`` (≥ ``min_window_samples`` values) unless given;
    σ is then ``max(floor, q90(|residual|) / 1.645)`` over ``dip_learn_window_s`` of nominal samples, and the
    threshold ``max(k σ, min_shift)``.
    """

    def __init__(
        self, settings: RecalSettings, *, floor_rad: float, min_shift_rad: float, ref: float | None = None,
        sigma: float | None = None,
    ) -> None:  # fmt: skip
        self.settings = settings
        self.floor = floor_rad
        self.min_shift = min_shift_rad
        self.ref = ref
        self.sigma = max(sigma, floor_rad) if sigma is not None else None
        self._learn: list[float] = []
        self._learn_t0: float | None = None
        self._abs = SlidingMedian(settings.dip_learn_window_s)

    @property
    def threshold(self) -> float | None:
        """θ (rad), None until σ is known."""
        return None if self.sigma is None else max(self.settings.threshold_sigmas * self.sigma, self.min_shift)

    def relearn(self) -> None:
        """Forget the reference (learned again from the next level window); σ and its window are kept."""
        self.ref = None
        self._learn, self._learn_t0 = [], None

    def inherit(self, other: AngleChannel) -> None:
        """Continue ``other``'s spread window and σ (the vehicle's dynamics did not change with the calibration)."""
        self._abs = other._abs.copy()
        if other.sigma is not None:
            self.sigma = other.sigma

    def residual(self, t: float, value: float, nominal: bool) -> float:
        """``wrap(value − ref)`` (rad), nan while the reference is being learned; tracks σ on nominal samples."""
        return self.deviation(t, value, nominal)[0]

    def deviation(self, t: float, value: float, nominal: bool) -> tuple[float, float]:
        """The residual ``res = wrap(value − ref)`` (rad) and its normalised size ``|res| / θ`` (nan while the
        reference or σ is being learned); on nominal samples σ then follows ``q90(|res|) / 1.645`` (see class)."""
        if self.ref is None or self.sigma is None:
            self._learn_step(t, value)
            if self.ref is None or self.sigma is None:
                return math.nan, math.nan
        res = (value - self.ref + math.pi) % _TWO_PI - math.pi  # wrap_pi on a float
        if nominal and self._abs.push(t, abs(res)) >= self.settings.min_window_samples:
            self.sigma = max(self.floor, self._abs.quantile(0.9) / 1.645)
        theta = max(self.settings.threshold_sigmas * self.sigma, self.min_shift)  # self.threshold; σ is known here
        return res, (abs(res) / theta if math.isfinite(res) else math.nan)

    def _learn_step(self, t: float, value: float) -> None:
        if self._learn_t0 is None:
            self._learn_t0 = t
        self._learn.append(value)
        if t - self._learn_t0 >= self.settings.level_window_s and len(self._learn) >= self.settings.min_window_samples:
            values = np.asarray(self._learn)
            med = float(np.median(values))
            if self.ref is None:
                self.ref = med
            if self.sigma is None:
                spread = _MAD_TO_SIGMA * float(np.median(np.abs(wrap_pi(values - med))))
                self.sigma = max(spread, self.floor)
            self._learn, self._learn_t0 = [], None


class MonitorSample(NamedTuple):
    """One monitored sample: residuals (r fraction of H; dip and heading residuals rad, nan when not available),
    normalised deviation, level, CUSUM, verdicts.

    An immutable record; a named tuple because one is made per monitored sample (~10 Hz), and a tuple is built
    several times faster than a frozen dataclass.
    """

    t: float
    norm_residual: float
    dip_residual_rad: float
    heading_residual_rad: float
    deviation: float
    level: float
    cusum: float
    drifting: bool
    triggered: bool


class DriftMonitor:
    """Robust running statistics of the residual of one calibration plus the CUSUM drift detector.

    Channels: the norm residual (every sample), the dip residual (samples the EKF did not reject for dynamics) and,
    when the caller passes the EKF attitude, the heading residual — the calibrated field's horizontal direction in
    the EKF's (magnetic) NED frame, i.e. mag heading − EKF heading. The heading channel catches the one change the
    other two cannot see: an offset perpendicular to the horizontal field changes neither ‖h‖ nor the dip but turns
    the heading. While the mag is forced rejected the EKF heading rides on the gyro, so a persistent shift stays
    visible there.

    Args:
        calibration: the calibration being watched (``apply``, ``field_strength``, ``residual_rms``).
        settings: :class:`RecalSettings`.
        dip_ref_rad: reference dip (rad) of this calibration; learned from the first level window when None.
        sigma_dip_rad: dip noise σ_I (rad); learned with the reference when None.
        heading_enabled: use the heading channel (when attitudes are given); can be switched later.
    """

    def __init__(
        self,
        calibration: CalibrationLike,
        settings: RecalSettings,
        *,
        dip_ref_rad: float | None = None,
        sigma_dip_rad: float | None = None,
        heading_enabled: bool = True,
    ) -> None:
        self.calibration = calibration
        self.settings = settings
        h = float(calibration.field_strength)
        self._strength = h
        self._apply = _OneSampleApply(calibration)
        rate = settings.monitor_rate_hz
        # Smallest spacing of two monitored samples, s (None: every sample), so that due(t) ⇔ t − t_last ≥ it.
        self._min_dt = 1.0 / rate - 1e-9 if rate > 0 else None
        rms = float(getattr(calibration, "residual_rms", 0.0) or 0.0)
        self.sigma_norm = max(rms / h if h > 0 and math.isfinite(rms) else 0.0, settings.norm_sigma_floor)
        self.threshold_norm = max(settings.threshold_sigmas * self.sigma_norm, settings.min_norm_shift)
        self.dip = AngleChannel(
            settings,
            floor_rad=math.radians(settings.dip_sigma_floor_deg),
            min_shift_rad=math.radians(settings.min_dip_shift_deg),
            ref=dip_ref_rad,
            sigma=sigma_dip_rad,
        )
        self.heading = AngleChannel(
            settings,
            floor_rad=math.radians(settings.heading_sigma_floor_deg),
            min_shift_rad=math.radians(settings.min_heading_shift_deg),
        )
        self.heading_enabled = heading_enabled
        self._level = SlidingMedian(settings.level_window_s)
        self._short = SlidingMedian(settings.short_window_s)
        self.short_level = float("nan")
        self._signed = SlidingMedian(settings.level_window_s)
        self.cusum = 0.0
        self.level = float("nan")
        self._t_last: float | None = None
        self._t_level: float | None = None
        self.last: MonitorSample | None = None

    # ------------------------------------------------------------------ thresholds
    @property
    def dip_ref_rad(self) -> float | None:
        """Reference dip (rad) of the watched calibration, None while learning."""
        return self.dip.ref

    @property
    def sigma_dip_rad(self) -> float | None:
        """Dip residual noise σ_I (rad), None while learning."""
        return self.dip.sigma

    @property
    def threshold_dip_rad(self) -> float | None:
        """Dip threshold θ_I (rad), None until σ_I is known."""
        return self.dip.threshold

    def inherit_dip_spread(self, other: DriftMonitor) -> None:
        """Continue ``other``'s dip and heading spread windows (after a swap the vehicle's dynamics are the same)."""
        self.dip.inherit(other.dip)
        self.heading.inherit(other.heading)

    @property
    def median_norm_residual(self) -> float:
        """Robust running level (median) of the signed norm residual r over the window."""
        return self._signed.median()

    def window_stats(self) -> dict[str, float | int | bool]:
        """Residual statistics over the level window, shaped for ``/calibration/residual`` (field unit = µT).

        ``field_strength`` H, ``mean_norm``/``std_norm`` of ‖h‖, ``rms_residual`` of ‖h‖ − H, ``relative_rms``,
        ``n_samples``, ``window_s``, ``drift_detected`` (CUSUM above zero or level above threshold), plus the
        detector's ``level``, ``cusum``, ``median_norm_residual`` and ``threshold_norm``.
        """
        h = float(self.calibration.field_strength)
        r = np.asarray(self._signed.values(), dtype=float)
        norms = h * (1.0 + r)
        n = int(r.size)
        last = self.last
        out: dict[str, float | int | bool] = {
            "field_strength": h,
            "mean_norm": float(norms.mean()) if n else float("nan"),
            "std_norm": float(norms.std()) if n else float("nan"),
            "rms_residual": float(h * np.sqrt(np.mean(r**2))) if n else float("nan"),
            "relative_rms": float(np.sqrt(np.mean(r**2))) if n else float("nan"),
            "n_samples": n,
            "window_s": float(self.settings.level_window_s),
            "drift_detected": bool(last.drifting) if last is not None else False,
            "level": float(self.level),
            "cusum": float(self.cusum),
            "median_norm_residual": float(self.median_norm_residual),
            "threshold_norm": float(self.threshold_norm),
        }
        return out

    def copy(self) -> DriftMonitor:
        """Independent deep copy (state included)."""
        return copy.deepcopy(self)

    def reset_detector(self) -> None:
        """Clear the level window and the CUSUM (keeps the learned dip reference)."""
        self._level.clear()
        self._short.clear()
        self.short_level = float("nan")
        self._signed.clear()
        self.cusum = 0.0
        self.level = float("nan")
        self._t_level = None

    # ------------------------------------------------------------------ step
    def due(self, t: float) -> bool:
        """Whether a sample at ``t`` (s) is due under the ``monitor_rate_hz`` decimation."""
        return self._t_last is None or self._min_dt is None or t - self._t_last >= self._min_dt

    def first_due(self, t: np.ndarray) -> int:
        """Index of the first sample of the time array ``t`` (s) that :meth:`due` accepts (``len(t)`` if none).

        The same comparison as :meth:`due`, vectorised, so a caller may skip the samples before it exactly.
        """
        if self._t_last is None or self._min_dt is None or t.size == 0:
            return 0
        due = (t - self._t_last) >= self._min_dt
        first = int(due.argmax())  # the first True, or 0 when there is none
        return first if due[first] else int(t.size)

    def push(
        self,
        t: float,
        mag_raw: ArrayLike,
        acc: ArrayLike | None,
        dynamics_ok: bool,
        quat_nb: ArrayLike | None = None,
    ) -> MonitorSample | None:
        """Feed one sample: raw mag (3,), specific force (3,) m/s² or None, the EKF's dynamics verdict and
        optionally its attitude ``quat_nb`` (4,) in the magnetic NED frame. None if skipped (decimation).

        The dip residual is used only when ``dynamics_ok`` (it needs the accelerometer's gravity); the norm residual
        on every sample unless ``settings.norm_needs_dynamics_ok``.
        """
        settings = self.settings
        if (settings.norm_needs_dynamics_ok and not dynamics_ok) or not self.due(t):
            return None
        self._t_last = t
        # Scalar arithmetic on Python floats: for one 3-vector numpy's per-call overhead dominates.
        hx, hy, hz = self._apply(np.asarray(mag_raw, dtype=float)).tolist()
        strength = self._strength
        h_norm = math.sqrt(hx * hx + hy * hy + hz * hz)
        r = h_norm / strength - 1.0
        level, short = self.level, self.short_level
        nominal = self.cusum == 0.0 and not (1.0 < level < math.inf or 1.0 < short < math.inf)  # finite and > 1
        x = abs(r) / self.threshold_norm
        dip_res = heading_res = math.nan
        if settings.use_dip and dynamics_ok and acc is not None:
            ax, ay, az = np.asarray(acc, dtype=float).tolist()
            if math.isfinite(ax) and math.isfinite(ay) and math.isfinite(az):
                dip_res, dev = self.dip.deviation(t, _dip(hx, hy, hz, h_norm, ax, ay, az), nominal)
                if dev > x:  # max(x, dev), no change when dev is nan
                    x = dev
        if self.heading_enabled and settings.use_heading and quat_nb is not None:
            qw, qx, qy, qz = np.asarray(quat_nb, dtype=float).tolist()
            if math.isfinite(qw) and math.isfinite(qx) and math.isfinite(qy) and math.isfinite(qz):
                hn_x, hn_y = _horizontal(qw, qx, qy, qz, hx, hy, hz)
                if math.hypot(hn_x, hn_y) > 0.05 * strength:
                    heading_res, dev = self.heading.deviation(t, math.atan2(hn_y, hn_x), nominal)
                    if dev > x:
                        x = dev
        n_level = self._level.push(t, x)
        self._short.push(t, x)
        self.short_level = short = self._short.median()
        self._signed.push(t, r)
        dt = 0.0 if self._t_level is None else t - self._t_level
        self._t_level = t
        cusum = self.cusum
        if n_level >= settings.min_window_samples:
            self.level = level = self._level.median()
            excess = min(level, short) - 1.0
            excess = math.nan if math.isnan(excess) else min(1.0, max(-1.0, excess))  # np.clip semantics
            self.cusum = cusum = max(0.0, cusum + dt * excess)
        else:
            self.level = level = math.nan
        triggered = cusum >= settings.persist_s
        drifting = cusum > 0.0 or (math.isfinite(level) and level > 1.0)
        self.last = sample = MonitorSample(t, r, dip_res, heading_res, x, level, cusum, drifting, triggered)
        return sample
