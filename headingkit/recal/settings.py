"""Settings of the online recalibration (the vehicle config's ``[recalibration]`` section).

Time constants are chosen for a road vehicle: transients (a passing truck, a bridge, a level crossing) last seconds
to ~10 s, so the robust level window is three times longer than the longest transient and the detector additionally
requires the level to stay high for ``persist_s``. A hand-held sensor (BROAD) uses much shorter windows.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from headingkit.errors import ConfigError
from headingkit.ranges import check_range


@dataclass(frozen=True, slots=True, kw_only=True)
class RecalSettings:
    """Thresholds, windows and margins of the residual monitor, drift detector, buffer and acceptance gates.

    Monitor / detector:
        enabled: run the recalibration at all (default True); off → the monitor still reports, never triggers.
        monitor_rate_hz: residual samples fed to the detector per second, Hz (default 10.0; 0 = every sample).
        level_window_s: sliding window of the robust (median) residual level, s (default 30.0); must exceed twice the
            longest transient disturbance so that a transient never holds the median.
        short_window_s: window of the short robust level, s (default 3.0): the detector needs both levels above
            threshold, and the short one above threshold also forces the mag rejected right away.
        min_window_samples: samples in the window before the level counts (default 8; the EKF may reject most
            samples for dynamics).
        norm_sigma_floor: lower bound of the norm-residual noise σ_r, fraction of H (default 0.002). σ_r is
            ``max(residual_rms / H, norm_sigma_floor)`` of the incumbent calibration.
        dip_sigma_floor_deg: lower bound of the dip-residual noise σ_I, deg (default 1.0); σ_I is otherwise the robust
            spread of the nominal dip residuals (see ``dip_learn_window_s``).
        dip_learn_window_s: window over which σ_I follows the spread of nominal dip residuals, s (default 300.0).
        threshold_sigmas: drift threshold in σ of the residual (default 5.0).
        min_norm_shift: smallest norm residual |r| = |‖h‖/H − 1| treated as drift, fraction of H (default 0.015).
        min_dip_shift_deg: smallest dip residual treated as drift, deg (default 3.0).
        norm_needs_dynamics_ok: monitor the norm residual only on samples the EKF did not reject for dynamics
            (default False: the norm does not depend on acceleration; the dip residual always needs it).
        use_heading: also monitor the heading residual (mag heading − EKF heading) when the caller passes the EKF
            attitude (default True).
        heading_sigma_floor_deg: lower bound of the heading-residual noise σ_ψ, deg (default 1.0).
        min_heading_shift_deg: smallest heading residual treated as drift, deg (default 6.0).
        use_dip: also monitor the dip residual when the accelerometer is trusted (default True).
        persist_s: detector (CUSUM over the level excess) trigger height: seconds of level at twice the threshold,
            s (default 15.0).
        clear_s: while collecting, residual back under threshold this long under the incumbent → drift cleared, s
            (default 120.0).
    Buffer:
        direction_bands: equal-area bands (of the field's z component) of the direction grid (default 6); the grid
            has ``direction_bands × ring_sectors`` bins.
        bin_capacity: raw samples kept per bin, oldest retired (default 40).
        min_bin_samples: samples for a bin to count as covered (default 2).
        ring_sectors: azimuth sectors of the direction grid and of the ring about the up axis (default 12).
        sample_interval_s: minimum time between two samples admitted to the same bin, s (default 0.2).
        buffer_max_age_s: samples older than this are retired, s (default 900.0).
        holdout_every: every n-th admitted sample is held back from the fit for validation (default 4).
        min_sphere_coverage: sphere coverage for a full (3-D) model, 0..1 (default 0.4).
        min_ring_coverage: ring coverage for the reduced/ground model, 0..1 (default 0.4: with the field strength
            and dip known an arc of ~150° determines the offset; ``max_expected_heading_error_deg`` decides).
        ring_max_tilt_deg: the ring (yaw-only) model is used only while 90 % of the buffered gravity directions lie
            within this angle of their mean, deg (default 20.0); beyond it the sensor is being turned in 3-D and
            the buffer waits for sphere coverage.
        min_fit_samples: admitted samples before a fit is tried (default 40).
        min_collect_s: collection time before a fit is tried, s (default 10.0).
        retry_interval_s: wait after a rejected candidate before the next fit, s (default 10.0).
    Gates:
        candidate_eval_s: candidate held back this long while fresh samples are added to the validation set, s
            (default 5.0).
        improvement_margin: candidate validation score must be ≤ (1 − margin) × incumbent's (default 0.3).
        confirm_score: a rejected candidate whose incumbent scores at most this on the validation data (RMS in σ)
            confirms the incumbent: collection ends, the mag is no longer forced out (default 3.0).
        max_expected_heading_error_deg: candidate's 1σ heading error from its parameter covariance above this →
            rejected as poorly determined, deg (default 0.5, so that 2σ ≤ 1°).
        max_fit_residual: candidate residual_rms / H above this → rejected (default 0.05).
        max_field_strength_error: |H_candidate / H_ref − 1|, H_ref = WMM when known else incumbent (default 0.15).
        max_dip_error_deg: |dip_candidate − dip_ref|, dip_ref = WMM when known else incumbent's, deg (default 6.0).
        max_hard_iron_change: ‖Δ hard iron‖ / H (default 2.0).
        max_soft_iron_change: ‖S_new S_old⁻¹ − I‖_F (default 0.35).
        max_rotation_change_deg: angle of R_new R_oldᵀ, deg (default 10.0).
        max_course_offset_deg: where the vehicle has GNSS course (``[can.gnss]``), the candidate's heading must agree
            with the course as well as the incumbent's did while trusted, within this, deg (default 2.0; see
            :mod:`headingkit.recal.course`).
        min_course_refs: course references since the trigger needed to judge that (default 20; fewer: no
            course gate).
        course_capacity: course references kept (per list: trusted, since the trigger), newest first (default 2000).
    Probation / rollback:
        probation_s: after an accept the new calibration is watched this long, s (default 60.0).
        rollback_margin: roll back when the new score over the probation window (or up to the moment the detector
            fires again during it) exceeds the previous calibration's by more than this fraction (default 0.0);
            a new trigger with the previous calibration no better starts a fresh collection instead.
    """

    enabled: bool = True
    monitor_rate_hz: float = 10.0
    level_window_s: float = 30.0
    short_window_s: float = 3.0
    min_window_samples: int = 8
    norm_sigma_floor: float = 0.002
    dip_sigma_floor_deg: float = 1.0
    dip_learn_window_s: float = 300.0
    threshold_sigmas: float = 5.0
    min_norm_shift: float = 0.015
    min_dip_shift_deg: float = 3.0
    norm_needs_dynamics_ok: bool = False
    use_heading: bool = True
    heading_sigma_floor_deg: float = 1.0
    min_heading_shift_deg: float = 6.0
    use_dip: bool = True
    persist_s: float = 15.0
    clear_s: float = 120.0
    direction_bands: int = 6
    bin_capacity: int = 40
    min_bin_samples: int = 2
    ring_sectors: int = 12
    sample_interval_s: float = 0.2
    buffer_max_age_s: float = 900.0
    holdout_every: int = 4
    min_sphere_coverage: float = 0.4
    min_ring_coverage: float = 0.4
    ring_max_tilt_deg: float = 20.0
    min_fit_samples: int = 40
    min_collect_s: float = 10.0
    retry_interval_s: float = 10.0
    candidate_eval_s: float = 5.0
    improvement_margin: float = 0.3
    confirm_score: float = 3.0
    max_expected_heading_error_deg: float = 0.5
    max_fit_residual: float = 0.05
    max_field_strength_error: float = 0.15
    max_dip_error_deg: float = 6.0
    max_hard_iron_change: float = 2.0
    max_soft_iron_change: float = 0.35
    max_rotation_change_deg: float = 10.0
    max_course_offset_deg: float = 2.0
    min_course_refs: int = 20
    course_capacity: int = 2000
    probation_s: float = 60.0
    rollback_margin: float = 0.0

    def __post_init__(self) -> None:
        integers = {f.name for f in fields(self) if f.type in ("int", int)}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.type in ("bool", bool) and not isinstance(value, bool):
                raise ConfigError(f"RecalSettings.{f.name} (={value!r}) must be true or false")

        def check(name: str, lo: float, hi: float, *, lo_open: bool = False) -> None:
            check_range("recalibration", name, getattr(self, name), lo, hi, low_open=lo_open, integer=name in integers)

        check("monitor_rate_hz", 0.0, 10_000.0)
        check("level_window_s", 0.0, 3600.0, lo_open=True)
        check("short_window_s", 0.0, self.level_window_s, lo_open=True)
        check("min_window_samples", 3, 100_000)
        check("norm_sigma_floor", 0.0, 1.0, lo_open=True)
        check("dip_sigma_floor_deg", 0.0, 45.0, lo_open=True)
        check("dip_learn_window_s", 0.0, 86_400.0, lo_open=True)
        check("threshold_sigmas", 0.0, 100.0, lo_open=True)
        check("min_norm_shift", 0.0, 1.0)
        check("min_dip_shift_deg", 0.0, 90.0)
        check("heading_sigma_floor_deg", 0.0, 45.0, lo_open=True)
        check("min_heading_shift_deg", 0.0, 180.0)
        check("persist_s", 0.0, 3600.0, lo_open=True)
        check("clear_s", 0.0, 86_400.0, lo_open=True)
        check("direction_bands", 2, 90)
        check("bin_capacity", 1, 10_000)
        check("min_bin_samples", 1, self.bin_capacity)
        check("ring_sectors", 4, 360)
        check("sample_interval_s", 0.0, 3600.0)
        check("buffer_max_age_s", 0.0, 86_400.0, lo_open=True)
        check("holdout_every", 2, 100)
        check("min_sphere_coverage", 0.0, 1.0, lo_open=True)
        check("min_ring_coverage", 0.0, 1.0, lo_open=True)
        check("ring_max_tilt_deg", 0.0, 180.0)
        check("min_fit_samples", 10, 1_000_000)
        check("min_collect_s", 0.0, 86_400.0)
        check("retry_interval_s", 0.0, 86_400.0)
        check("candidate_eval_s", 0.0, 3600.0)
        check("improvement_margin", 0.0, 0.99)
        check("confirm_score", 0.0, 1000.0)
        check("max_expected_heading_error_deg", 0.0, 90.0, lo_open=True)
        check("max_fit_residual", 0.0, 1.0, lo_open=True)
        check("max_field_strength_error", 0.0, 1.0, lo_open=True)
        check("max_dip_error_deg", 0.0, 90.0, lo_open=True)
        check("max_hard_iron_change", 0.0, 100.0, lo_open=True)
        check("max_soft_iron_change", 0.0, 10.0, lo_open=True)
        check("max_rotation_change_deg", 0.0, 180.0, lo_open=True)
        check("max_course_offset_deg", 0.0, 180.0, lo_open=True)
        check("min_course_refs", 3, 1_000_000)
        check("course_capacity", 10, 10_000_000)
        check("probation_s", 0.0, 86_400.0)
        check("rollback_margin", 0.0, 10.0)
