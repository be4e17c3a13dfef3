"""Fusion settings (the vehicle config's ``[fusion]`` section) and the declination source.

All angles at this interface are degrees (``_deg``, ``_dps``), all times seconds; the filter converts them once to
radians in :class:`Coefficients`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from headingkit.errors import ConfigError
from headingkit.fusion.wmm import EarthField, earth_field
from headingkit.ranges import check_range


@dataclass(frozen=True, slots=True, kw_only=True)
class FusionSettings:
    """Heading filter settings; every field has a unit and a default.

    Measurement scheduling
        update_rate_hz: measurement (accelerometer / magnetometer / rest) update rate, Hz; the gyro is integrated on
            every sample, and the samples between two updates are averaged into one measurement. Default 10.
        max_block_samples: at most this many samples are averaged into one update (bounds latency at high IMU
            rates). Default 256.
        max_gap_s: a time step longer than this is a gap: the gyro is not integrated across it and the attitude
            covariance is grown instead, s. Default 1.0.
        gap_rate_sigma_dps: attitude uncertainty added per second of gap, deg/s. Default 30.
    Gyroscope model
        gyro_noise_dps: angle random walk, deg/√s (= deg/s/√Hz). Default 0.03.
        gyro_scale_uncertainty: relative scale-factor/misalignment uncertainty; adds (k·|ω|)² to the attitude
            process noise during fast rotation. Default 0.003.
        gyro_bias_walk_dps: bias random walk, deg/s/√s. Default 0.002 (an automotive MEMS gyro; BROAD's is steadier).
        gyro_bias_sigma_dps: initial gyro bias uncertainty (1σ), deg/s. Default 0.5.
    Accelerometer (inclination) update
        acc_noise_deg: 1σ inclination noise of one update, deg. Default 4 (leave-one-out on BROAD).
        acc_rest_noise_deg: the same while at rest (no linear acceleration), deg. Default 0.5.
        acc_lowpass_s: time constant of the world-frame low-pass of the specific force the inclination update
            uses (linear accelerations of a bounded velocity average out), s; 0 uses each block alone. Default 3.
        acc_norm_gate_mps2: reject when the low-passed |a| departs from g by more than this, m/s². Default 3.
        acc_norm_scale_mps2: a low-passed |a|−g of this size doubles the update's variance (soft weighting below the
            gate), m/s². Default 1.
        manoeuvre_rate_dps: reject the accelerometer while the bias-corrected rate exceeds this, deg/s.
            Default 2000 (off for handheld data; a road vehicle may use ~60).
        acc_chi2_gate: χ² (2 dof) gate of the inclination innovation against its covariance ``H P Hᵀ + R``.
            Default 9.
        acc_chi2_timeout_s: after this long of continuous χ² rejection the tilt uncertainty is widened to the
            innovation and the accelerometer accepted again, s. Default 60.
        acc_speed_noise_deg: ``acc_noise_deg`` for blocks whose vehicle acceleration is removed with a known
            forward speed (only vibration and bumps remain), deg. Default 1.
        acc_speed_lowpass_s: ``acc_lowpass_s`` for such blocks, s. Default 0.5.
    Accelerometer bias (horizontal body x, y; observable through yaw rotation: a body-fixed bias turns with the
    vehicle while a tilt error stays fixed in the world; learned only while the vehicle acceleration is removed)
        acc_bias_sigma_mps2: initial 1σ of each horizontal accelerometer bias, m/s² (0: not estimated).
            Default 0.1 (≈ 10 mg).
        acc_bias_walk_mps2: its random walk, m/s²/√s. Default 0.0005.
        acc_bias_x_mps2, acc_bias_y_mps2: its initial value (body x forward, y right), m/s², e.g. what an earlier
            drive of the same vehicle learned (``HeadingFilter.state.acc_bias``): before the first turn a bias
            cannot be told from a tilt, so a known one shortens that phase. Default 0.
    Magnetometer (heading-only) update and the disturbance model (:mod:`headingkit.fusion.field_trust`)
        mag_noise_deg: 1σ heading noise of one averaged update, deg. Default 12 (chosen by leave-one-out
            cross-validation on the ten BROAD development trials; VQF's magnetometer time constant is as slow).
        mag_direction_sigma_deg: 1σ of the local field direction β (how far the field the sensor sees may point
            from the reference north: nearby steel, residual calibration error), deg. Bounds how well the
            magnetometer alone can know the heading, and so keeps the heading σ honest. Default 1.5.
        mag_direction_tau_s: correlation time of β, s. Default 30.
        mag_norm_gate: floor of the |B| gate, as a fraction of the reference (the gate is the larger of this and 4σ
            of the trusted scatter). Default 0.12.
        mag_dip_gate_deg: floor of the dip gate, deg (likewise). Default 8.
        mag_chi2_gate: χ² (1 dof) innovation gate of the heading update. Default 16.
        mag_window_s: longest window of the sensor-fixed / new-reference fit ``w = c + R̄ d``, s (the fit uses the
            shortest recent stretch in which the sensor turned enough). Default 30.
        mag_max_rejection_s: after this long without a usable field it is used again with inflated noise (and a
            consistent field the χ² gate keeps refusing re-acquires the heading), s. Default 60.
        mag_reference_tau_s: time constant with which the reference |B| and dip follow trusted fields, s.
            Default 60.
        mag_max_delay_s: the magnetometer's delay behind the gyro is learned online (the field turns in the body
            as ``ṁ = −ω × m``, so a delay τ leaves ``τ ω × m`` in every field; it is fitted over trusted blocks)
            and limited to [0, this], s. 0 disables the learning. Default 0.05.
        mag_range: magnetometer range (raw units); a sample with any |component| ≥ 0.999·range is saturated and
            unused. Default inf (unknown).
        mag_min_norm: a field with a smaller magnitude (calibrated units) is treated as a dead sensor. Default 1e-3.
    Rest detection (gyro bias learning)
        rest_gyro_dps: at rest the bias-corrected mean rate stays below this plus 3σ of the bias estimate, deg/s.
            Default 0.3.
        rest_gyro_scatter_dps: at rest the gyro scatter (RMS about its mean within a block) stays below this,
            deg/s. Default 2.
        rest_acc_mps2: at rest the accelerometer scatter, and the drift of its mean since the rest began, stay
            below this, m/s². Default 0.2.
        rest_min_s: rest must last this long before bias is learned, s. Default 1.0.
        rest_speed_mps: with a known forward speed, rest also needs its block mean below this, m/s (a vehicle
            cruising straight on a smooth road looks at rest to the gyro and accelerometer). Default 0.1.
    GNSS course over ground as a heading measurement (a ground vehicle moves where it points)
        gnss_course: use the GNSS course as a measurement of the *true* heading wherever it is a heading reference
            (``[gnss]``: speed, steadiness, σ from speed; and a yaw rate, bias removed by the filter, below
            ``[gnss] max_yaw_rate_dps``), so the heading stays bounded while the field is disturbed for a long
            time. Off by default: the course is the heading only for a vehicle that does not slip sideways and
            whose IMU is mounted straight (a boat's course differs by leeway and current, a mounting yaw error
            shows as an offset, see docs/fusion.md). Default False.
        gnss_chi2_gate: χ² (1 dof) gate of the course innovation against ``H P Hᵀ + σ²``. Default 16.
        gnss_max_rejection_s: after this long of usable courses all refused by the gate the heading itself is the
            suspect: its variance is widened to the innovation and the course used, s. Default 10.
    Initial uncertainty
        init_tilt_sigma_deg: 1σ of the initial roll/pitch, deg. Default 5.
        init_heading_sigma_deg: 1σ of the initial heading, deg. Default 10.
    Declination (true heading = magnetic + declination); give at most one source
        declination_deg: fixed declination, east-positive, deg. Default None.
        latitude_deg, longitude_deg: WGS 84 position for WMM2025, deg. Default None.
        altitude_m: altitude for WMM2025, m. Default 0.
        decimal_year: date for WMM2025 (e.g. 2026.5); None means today. Default None.
    With neither source the declination is 0 and true heading equals magnetic heading.
    """

    update_rate_hz: float = 10.0
    max_block_samples: int = 256
    max_gap_s: float = 1.0
    gap_rate_sigma_dps: float = 30.0
    gyro_noise_dps: float = 0.03
    gyro_scale_uncertainty: float = 0.003
    gyro_bias_walk_dps: float = 0.002
    gyro_bias_sigma_dps: float = 0.5
    acc_noise_deg: float = 4.0
    acc_rest_noise_deg: float = 0.5
    acc_lowpass_s: float = 3.0
    acc_norm_gate_mps2: float = 3.0
    acc_norm_scale_mps2: float = 1.0
    manoeuvre_rate_dps: float = 2000.0
    acc_chi2_gate: float = 9.0
    acc_chi2_timeout_s: float = 60.0
    acc_speed_noise_deg: float = 1.0
    acc_speed_lowpass_s: float = 0.5
    acc_bias_sigma_mps2: float = 0.1
    acc_bias_walk_mps2: float = 0.0005
    acc_bias_x_mps2: float = 0.0
    acc_bias_y_mps2: float = 0.0
    mag_noise_deg: float = 12.0
    mag_direction_sigma_deg: float = 1.5
    mag_direction_tau_s: float = 30.0
    mag_norm_gate: float = 0.12
    mag_dip_gate_deg: float = 8.0
    mag_chi2_gate: float = 16.0
    mag_window_s: float = 30.0
    mag_max_rejection_s: float = 60.0
    mag_reference_tau_s: float = 60.0
    mag_max_delay_s: float = 0.05
    mag_range: float = math.inf
    mag_min_norm: float = 1e-3
    rest_gyro_dps: float = 0.3
    rest_gyro_scatter_dps: float = 2.0
    rest_acc_mps2: float = 0.2
    rest_min_s: float = 1.0
    rest_speed_mps: float = 0.1
    gnss_course: bool = False
    gnss_chi2_gate: float = 16.0
    gnss_max_rejection_s: float = 10.0
    init_tilt_sigma_deg: float = 5.0
    init_heading_sigma_deg: float = 10.0
    declination_deg: float | None = None
    latitude_deg: float | None = None
    longitude_deg: float | None = None
    altitude_m: float = 0.0
    decimal_year: float | None = None

    def __post_init__(self) -> None:
        ranges: dict[str, tuple[float, float, bool]] = {
            "update_rate_hz": (0.0, 1000.0, True),
            "max_gap_s": (0.0, 3600.0, True),
            "gap_rate_sigma_dps": (0.0, 1000.0, False),
            "gyro_noise_dps": (0.0, 10.0, True),
            "gyro_scale_uncertainty": (0.0, 0.5, False),
            "gyro_bias_walk_dps": (0.0, 1.0, False),
            "gyro_bias_sigma_dps": (0.0, 100.0, True),
            "acc_noise_deg": (0.0, 90.0, True),
            "acc_rest_noise_deg": (0.0, 90.0, True),
            "acc_lowpass_s": (0.0, 600.0, False),
            "acc_norm_gate_mps2": (0.0, 100.0, True),
            "acc_norm_scale_mps2": (0.0, 100.0, True),
            "manoeuvre_rate_dps": (0.0, math.inf, True),
            "acc_chi2_gate": (0.0, math.inf, True),
            "mag_noise_deg": (0.0, 90.0, True),
            "mag_norm_gate": (0.0, 10.0, True),
            "mag_dip_gate_deg": (0.0, 180.0, True),
            "mag_direction_sigma_deg": (0.0, 90.0, True),
            "mag_direction_tau_s": (0.0, math.inf, True),
            "mag_chi2_gate": (0.0, math.inf, True),
            "mag_window_s": (0.0, 600.0, True),
            "mag_max_rejection_s": (0.0, math.inf, False),
            "mag_max_delay_s": (0.0, 1.0, False),
            "acc_chi2_timeout_s": (0.0, math.inf, False),
            "acc_speed_noise_deg": (0.0, 90.0, True),
            "acc_speed_lowpass_s": (0.0, 600.0, False),
            "acc_bias_sigma_mps2": (0.0, 10.0, False),
            "acc_bias_walk_mps2": (0.0, 1.0, False),
            "acc_bias_x_mps2": (-10.0, 10.0, False),
            "acc_bias_y_mps2": (-10.0, 10.0, False),
            "rest_speed_mps": (0.0, 100.0, True),
            "mag_reference_tau_s": (0.0, math.inf, True),
            "mag_range": (0.0, math.inf, True),
            "mag_min_norm": (0.0, math.inf, False),
            "rest_gyro_dps": (0.0, 100.0, True),
            "rest_gyro_scatter_dps": (0.0, 100.0, True),
            "rest_acc_mps2": (0.0, 100.0, True),
            "rest_min_s": (0.0, 3600.0, False),
            "gnss_chi2_gate": (0.0, math.inf, True),
            "gnss_max_rejection_s": (0.0, math.inf, False),
            "init_tilt_sigma_deg": (0.0, 180.0, True),
            "init_heading_sigma_deg": (0.0, 180.0, True),
            "altitude_m": (-1000.0, 850_000.0, False),
        }
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "max_block_samples":
                check_range("fusion", f.name, value, 1, 100_000, integer=True)
            elif f.name in ranges:
                low, high, low_open = ranges[f.name]
                check_range("fusion", f.name, value, low, high, low_open=low_open)
        if not isinstance(self.gnss_course, bool):
            raise ConfigError(f"fusion.gnss_course (={self.gnss_course!r}) must be true or false")
        if self.declination_deg is not None:
            check_range("fusion", "declination_deg", self.declination_deg, -180.0, 180.0)
        has_lat, has_lon = self.latitude_deg is not None, self.longitude_deg is not None
        if has_lat != has_lon:
            raise ConfigError("FusionSettings: latitude_deg and longitude_deg must be given together")
        if has_lat and self.declination_deg is not None:
            raise ConfigError(
                "FusionSettings: give either declination_deg (fixed) or latitude_deg/longitude_deg (WMM), not both"
            )
        if has_lat:
            check_range("fusion", "latitude_deg", self.latitude_deg, -90.0, 90.0)
            check_range("fusion", "longitude_deg", self.longitude_deg, -180.0, 180.0)

    def earth_field(self) -> EarthField | None:
        """WMM2025 field at the configured location (None without one). Raises InputError outside validity."""
        if self.latitude_deg is None or self.longitude_deg is None:
            return None
        return earth_field(self.latitude_deg, self.longitude_deg, self.altitude_m, self.decimal_year)

    def declination_rad(self) -> float:
        """Declination used for true heading, rad, east-positive: fixed, from WMM, or 0."""
        if self.declination_deg is not None:
            return math.radians(self.declination_deg)
        field = self.earth_field()
        return 0.0 if field is None else field.declination_rad
